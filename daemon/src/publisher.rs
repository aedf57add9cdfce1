//! The publisher thread: moves samples from the tick's queue to the `state` service (and
//! the raw samples file), in order, one event notification per sample. It opens the state
//! service before the loop starts (a lossless one must exist before any reader opens it)
//! and holds the loop back until the subscribers asked for are there.

use crate::error::RunError;
use crossbeam_queue::ArrayQueue;
use poise_ipc::{IpcConfig, StateSample};
use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long the loop waits for `--wait-subscribers`.
const WAIT_SUBSCRIBERS: Duration = Duration::from_secs(10);

/// The raw samples file of `--samples-out`: each sample's `#[repr(C)]` bytes, native endian.
pub struct SamplesFile {
    path: std::path::PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

impl SamplesFile {
    /// Create (truncate) `path`.
    pub fn create(path: &Path) -> Result<SamplesFile, RunError> {
        let file = std::fs::File::create(path).map_err(|source| RunError::SamplesFile {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(SamplesFile {
            path: path.to_path_buf(),
            out: std::io::BufWriter::new(file),
        })
    }

    fn write(&mut self, s: &StateSample) -> std::io::Result<()> {
        self.out.write_all(bytemuck::bytes_of(s))
    }

    fn flush(&mut self) -> Result<(), RunError> {
        self.out.flush().map_err(|source| RunError::SamplesWrite {
            path: self.path.clone(),
            source,
        })
    }
}

/// What the publisher thread is given.
pub struct PublisherSetup {
    /// Where the state service lives.
    pub ipc: IpcConfig,
    /// The tick's samples.
    pub queue: Arc<ArrayQueue<StateSample>>,
    /// Lockstep: a lossless state service (readers apply back-pressure).
    pub lossless: bool,
    /// Subscribers (and listeners) to wait for before the loop starts.
    pub wait_subscribers: usize,
    /// `--samples-out`.
    pub file: Option<SamplesFile>,
}

/// The running publisher thread.
pub struct Publisher {
    thread: JoinHandle<Result<u64, RunError>>,
    start: Receiver<()>,
    done: Arc<AtomicBool>,
}

impl Publisher {
    /// Start the thread and wait until it has opened the state service.
    pub fn spawn(setup: PublisherSetup) -> Result<Publisher, RunError> {
        let done = Arc::new(AtomicBool::new(false));
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        let (start_tx, start_rx) = std::sync::mpsc::channel();
        let thread_done = done.clone();
        let thread = std::thread::Builder::new()
            .name("poise-pub".into())
            .spawn(move || publish(setup, opened_tx, start_tx, thread_done))
            .map_err(|e| RunError::Thread {
                which: "publisher",
                source: e,
            })?;
        opened_rx.recv().map_err(|_| RunError::PublisherDied)??;
        Ok(Publisher {
            thread,
            start: start_rx,
            done,
        })
    }

    /// The thread, to wake it.
    pub fn thread(&self) -> &std::thread::Thread {
        self.thread.thread()
    }

    /// Whether the subscribers waited for are there (or the wait is over): the loop may start.
    pub fn may_start(&self) -> Result<bool, RunError> {
        match self.start.try_recv() {
            Ok(()) => Ok(true),
            Err(TryRecvError::Empty) => Ok(false),
            Err(TryRecvError::Disconnected) => Err(RunError::PublisherDied),
        }
    }

    /// The loop has ended: let the thread drain the queue and stop, and wait for it. Gives the
    /// number of samples that could not be published or written.
    pub fn join(self) -> Result<u64, RunError> {
        self.done.store(true, Ordering::Release);
        self.thread.thread().unpark();
        self.thread
            .join()
            .map_err(|_| RunError::Panicked("publisher"))?
    }
}

fn publish(
    setup: PublisherSetup,
    opened: Sender<Result<(), RunError>>,
    start: Sender<()>,
    done: Arc<AtomicBool>,
) -> Result<u64, RunError> {
    let PublisherSetup {
        ipc,
        queue,
        lossless,
        wait_subscribers,
        mut file,
    } = setup;
    let open_result = ipc.open_node("poised-pub").and_then(|n| {
        if lossless {
            n.state_publisher_lossless()
        } else {
            n.state_publisher()
        }
        .map(|p| (n, p))
    });
    let (_node, publisher) = match open_result {
        Ok(v) => v,
        Err(e) => {
            // `spawn` returns this error; nobody joins the thread.
            let _ = opened.send(Err(RunError::Service {
                what: "state",
                source: e,
            }));
            return Ok(0);
        }
    };
    let _ = opened.send(Ok(()));
    let t0 = Instant::now();
    while (publisher.subscriber_count() < wait_subscribers
        || publisher.listener_count() < wait_subscribers)
        && t0.elapsed() < WAIT_SUBSCRIBERS
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = publisher.update_connections();
    let _ = start.send(());
    let mut errors = 0u64;
    loop {
        let finished = done.load(Ordering::Acquire);
        while let Some(s) = queue.pop() {
            if publisher.publish(&s).is_err() {
                errors += 1;
            }
            if let Some(f) = &mut file
                && f.write(&s).is_err()
            {
                errors += 1;
            }
        }
        if finished && queue.is_empty() {
            break;
        }
        std::thread::park_timeout(Duration::from_millis(20));
    }
    if let Some(f) = &mut file {
        f.flush()?;
    }
    Ok(errors)
}
