//! Putting `poised` together: the model, the controller, the driver and the engine; the
//! real-time thread with its state publisher; and the service thread (this one) with the
//! control server, the gains and stats publishers and the status line.

use crate::access::Access;
use crate::service::Service;
use crate::systemd::Systemd;
use crossbeam_queue::ArrayQueue;
use poise_engine::build::{BuildOptions, Built, OnLoadFailure};
use poise_engine::config::Config;
use poise_engine::engine::{Mailbox, SampleSink};
pub use poise_engine::stats::Percentiles;
use poise_ipc::{IpcConfig, StateSample};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How `run` drives the loop.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Virtual clock, as fast as the CPU allows.
    pub lockstep: bool,
    /// Stop after this much (robot) time; `None` = until a signal.
    pub duration_s: Option<f64>,
    /// Write every sample's raw bytes here (`#[repr(C)]` StateSample, native endian).
    pub samples_out: Option<PathBuf>,
    /// Before the first tick, wait (up to 10 s) for this many state subscribers.
    pub wait_subscribers: usize,
    /// Keep every tick's timing and report it in `Summary::bench`.
    pub bench: bool,
    /// Where the configuration came from: what SIGHUP reloads.
    pub source: crate::reload::ConfigSource,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchFigures {
    pub ticks: u64,
    pub overruns: u64,
    pub wake_latency_us: Percentiles,
    pub compute_us: Percentiles,
}

impl BenchFigures {
    /// The JSON `poised --bench` prints.
    pub fn to_json(&self) -> serde_json::Value {
        let c = self.compute_us;
        serde_json::json!({
            "ticks": self.ticks,
            "overruns": self.overruns,
            "wake_latency_us": self.wake_latency_us,
            "compute_us": {"p50": c.p50, "p99": c.p99, "max": c.max},
        })
    }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Summary {
    pub ticks: u64,
    pub last: Option<StateSample>,
    pub events_dropped: u64,
    pub last_stats: Option<poise_ipc::LoopStats>,
    pub bench: Option<BenchFigures>,
}

/// Set by the signal handler; `run` turns it into an orderly shutdown.
pub static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Release);
}

/// Set by SIGHUP; the service loop reloads the configuration file.
pub static RELOAD: AtomicBool = AtomicBool::new(false);

extern "C" fn on_hangup(_: libc::c_int) {
    RELOAD.store(true, Ordering::Release);
}

/// Route SIGINT and SIGTERM to [`STOP`], SIGHUP to [`RELOAD`].
pub fn install_signal_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
    // SAFETY: as above.
    unsafe { libc::signal(libc::SIGHUP, on_hangup as *const () as libc::sighandler_t) };
}

/// Answer a control request if the sender may make it (see `access.rs`).
fn answer(
    access: &Access,
    service: &mut Service,
    req: &poise_ipc::ControlRequest,
    pid: Option<u32>,
) -> poise_ipc::ControlReply {
    match access.check(req, pid) {
        Ok(()) => service.handle(req),
        Err(e) => {
            tracing::warn!("control request (kind {}) refused: {e}", req.kind);
            poise_ipc::ControlReply::failure(req.kind, &e)
        }
    }
}

/// The one-line summary systemd shows (`systemctl status`).
fn status_summary(m: &Mailbox, s: &Service) -> String {
    let stats = s.last_stats.map_or(String::new(), |st| {
        format!(
            ", wake p99 {:.0} us, overruns {}",
            st.window.latency_p99_ns as f64 / 1e3,
            st.total.overruns
        )
    });
    format!(
        "tick {}, {}, controller {}, gain set {}{}",
        m.last_tick.load(Ordering::Acquire),
        if s.armed() { "armed" } else { "disarmed" },
        s.active().controller,
        s.active().gain_id,
        stats
    )
}

/// Give the robot's link a moment before the first tick, so arming at start does not meet
/// an empty sensor slot (the supervisor would refuse it as stale).
fn wait_first_frame(serial: &poise_engine::driver::serial::SerialHandle) {
    let t0 = Instant::now();
    while serial.frames_ok() == 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    if serial.frames_ok() == 0 {
        tracing::warn!("serial: no sensor frame within 5 s; starting disarmed and stale");
    }
}

/// The tick's sample sink: a preallocated queue to the publisher thread. iceoryx2 0.10
/// allocates on every loan, so the tick itself never touches shared memory; it pushes the
/// 144-byte sample and wakes the publisher (a futex wake: no allocation, no lock).
pub struct QueueSink {
    queue: Arc<ArrayQueue<StateSample>>,
    publisher: std::thread::Thread,
    /// Lockstep may outrun the publisher: wait for room instead of dropping.
    lossless: bool,
    dropped: u64,
    /// Ticks flagged OVERRUN.
    overruns: u64,
    /// `--bench`: every tick's wake latency and compute time, in buffers reserved up front.
    timing: Option<(Vec<i64>, Vec<u32>)>,
}

impl QueueSink {
    pub fn new(
        queue: Arc<ArrayQueue<StateSample>>,
        publisher: std::thread::Thread,
        lossless: bool,
    ) -> Self {
        QueueSink {
            queue,
            publisher,
            lossless,
            dropped: 0,
            overruns: 0,
            timing: None,
        }
    }

    /// Also keep the timing of up to `ticks` ticks (for `poised --bench`).
    pub fn with_timing(mut self, ticks: usize) -> Self {
        self.timing = Some((Vec::with_capacity(ticks), Vec::with_capacity(ticks)));
        self
    }

    /// The timing kept with `with_timing`, as figures.
    pub fn take_bench(&mut self) -> Option<BenchFigures> {
        let (lat, comp) = self.timing.take()?;
        let mut l: Vec<f64> = lat.iter().map(|&v| v as f64 / 1e3).collect();
        let mut c: Vec<f64> = comp.iter().map(|&v| v as f64 / 1e3).collect();
        Some(BenchFigures {
            ticks: lat.len() as u64,
            overruns: self.overruns,
            wake_latency_us: Percentiles::of(&mut l),
            compute_us: Percentiles::of(&mut c),
        })
    }

    /// Samples that found the queue full (never in lossless mode).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

impl SampleSink for QueueSink {
    fn publish(&mut self, sample: &StateSample) {
        if let Some((lat, comp)) = &mut self.timing
            && lat.len() < lat.capacity()
        {
            lat.push(sample.wake_latency_ns);
            comp.push(sample.compute_ns);
        }
        if sample.flags & poise_ipc::state_flags::OVERRUN != 0 {
            self.overruns += 1;
        }
        let mut s = *sample;
        loop {
            match self.queue.push(s) {
                Ok(()) => break,
                Err(back) if self.lossless => {
                    s = back;
                    self.publisher.unpark();
                    std::thread::yield_now();
                }
                Err(_) => {
                    self.dropped += 1;
                    break;
                }
            }
        }
        self.publisher.unpark();
    }
}

/// Samples the queue holds: 10 s at 100 Hz.
const SAMPLE_QUEUE: usize = 1024;

/// The publisher thread: moves samples from the tick's queue to shared memory (and the raw
/// samples file), in order, one event notification per sample.
struct PublisherArgs {
    ipc: IpcConfig,
    queue: Arc<ArrayQueue<StateSample>>,
    lossless: bool,
    wait_subscribers: usize,
    file: Option<std::io::BufWriter<std::fs::File>>,
    /// The state service exists (or could not be opened).
    opened: std::sync::mpsc::Sender<Result<(), String>>,
    /// The subscribers waited for are there: the loop may start.
    start: std::sync::mpsc::Sender<()>,
    /// The loop has ended: drain the queue and stop.
    done: Arc<AtomicBool>,
}

fn publisher_thread(args: PublisherArgs) -> Result<u64, String> {
    let PublisherArgs {
        ipc,
        queue,
        lossless,
        wait_subscribers,
        mut file,
        opened,
        start,
        done,
    } = args;
    let open_result = ipc
        .open_node("poised-pub")
        .and_then(|n| {
            if lossless {
                n.state_publisher_lossless()
            } else {
                n.state_publisher()
            }
            .map(|p| (n, p))
        })
        .map_err(|e| format!("cannot open the state service: {e}"));
    let (_node, publisher) = match open_result {
        Ok(v) => v,
        Err(e) => {
            let _ = opened.send(Err(e.clone()));
            return Err(e);
        }
    };
    let _ = opened.send(Ok(()));
    let t0 = Instant::now();
    while (publisher.subscriber_count() < wait_subscribers
        || publisher.listener_count() < wait_subscribers)
        && t0.elapsed() < Duration::from_secs(10)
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
                && f.write_all(bytemuck::bytes_of(&s)).is_err()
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
        f.flush().map_err(|e| format!("samples file: {e}"))?;
    }
    Ok(errors)
}

/// Run the daemon until `opts.duration_s` elapses or a signal arrives.
pub fn run(cfg: Config, opts: RunOptions) -> Result<Summary, String> {
    let ipc = cfg.ipc.ipc_config(&cfg.instance);
    for w in poise_engine::rt::setup_process(&cfg.realtime) {
        tracing::warn!("{w}");
    }
    let Built {
        mut engine,
        mailbox,
        serial,
        controller,
        models,
    } = poise_engine::build::build(
        &cfg,
        BuildOptions {
            virtual_clock: opts.lockstep,
            on_load_failure: OnLoadFailure::RunWithout,
        },
    )
    .map_err(|e| e.to_string())?;
    let period_ns = cfg.period_ns();
    if let Some(h) = &serial {
        wait_first_frame(h);
    }
    let mut service = Service::new(
        cfg.clone(),
        mailbox.clone(),
        models,
        &controller.name,
        &controller.k,
    );
    service.config_source = opts.source.describe();
    let mut access = Access::from_config(&cfg.control)?;
    service.serial = serial.clone();
    let paced = serial.filter(|_| cfg.driver.paced_by_frames && !opts.lockstep);

    let max_ticks = opts.duration_s.map(|d| cfg.ticks_in(d));
    let file = match &opts.samples_out {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| format!("{}: {e}", p.display()))?,
        )),
        None => None,
    };
    // The state service first (a lossless one must exist before any reader opens it), then
    // control, which answers while the loop waits for its subscribers.
    let queue = Arc::new(ArrayQueue::new(SAMPLE_QUEUE));
    let done = Arc::new(AtomicBool::new(false));
    let (opened_tx, opened_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let (start_tx, start_rx) = std::sync::mpsc::channel::<()>();
    let lossless = opts.lockstep;
    let publisher = {
        let (ipc, queue, done, wait) = (
            ipc.clone(),
            queue.clone(),
            done.clone(),
            opts.wait_subscribers,
        );
        std::thread::Builder::new()
            .name("poise-pub".into())
            .spawn(move || {
                publisher_thread(PublisherArgs {
                    ipc,
                    queue,
                    lossless,
                    wait_subscribers: wait,
                    file,
                    opened: opened_tx,
                    start: start_tx,
                    done,
                })
            })
            .map_err(|e| format!("cannot start the publisher thread: {e}"))?
    };
    opened_rx
        .recv()
        .map_err(|_| "the publisher thread died at start".to_string())??;
    let node = ipc
        .open_node("poised-svc")
        .map_err(|e| format!("cannot open iceoryx2 node: {e}"))?;
    // iceoryx2 also does this when a node is created; say what an earlier crash left.
    let cleaned = node.cleanup_dead_nodes();
    if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
        tracing::info!(
            "cleaned up {} dead iceoryx2 node(s) of an earlier run ({} could not be cleaned)",
            cleaned.cleanups,
            cleaned.failed_cleanups
        );
    }
    let gains_pub = node
        .gains_publisher()
        .map_err(|e| format!("cannot open the gains service: {e}"))?;
    let stats_pub = node
        .stats_publisher()
        .map_err(|e| format!("cannot open the stats service: {e}"))?;
    let server = node
        .control_server()
        .map_err(|e| format!("cannot open the control service: {e}"))?;

    loop {
        match start_rx.try_recv() {
            Ok(()) => break,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                return Err("the publisher thread died at start".into());
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
        }
        if let Err(e) = server.serve_with_origin(|req, pid| answer(&access, &mut service, req, pid))
        {
            tracing::warn!("control service: {e}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let rt_cfg = cfg.realtime.clone();
    let rt_mailbox = mailbox.clone();
    let mut sink = QueueSink::new(queue, publisher.thread().clone(), lossless);
    if opts.bench {
        sink = sink.with_timing(max_ticks.unwrap_or(0) as usize);
    }
    let rt_done = done.clone();
    let rt = std::thread::Builder::new()
        .name("poise-rt".into())
        .spawn(move || -> (u64, u64, u64, Option<BenchFigures>) {
            for w in poise_engine::rt::setup_thread(&rt_cfg) {
                tracing::warn!("{w}");
            }
            if let Some(link) = paced {
                poise_engine::run::run_paced(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks,
                    &mut sink,
                    &link,
                );
            } else if lossless {
                poise_engine::run::run_lockstep(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks.unwrap_or(u64::MAX),
                    &mut sink,
                );
            } else {
                poise_engine::run::run_realtime(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks,
                    &mut sink,
                );
            }
            rt_done.store(true, Ordering::Release);
            sink.publisher.unpark();
            (
                engine.tick_count(),
                engine.events_dropped,
                sink.dropped,
                sink.take_bench(),
            )
        })
        .map_err(|e| format!("cannot start the loop thread: {e}"))?;
    tracing::info!(
        "poised instance `{}` running: {} Hz, driver {:?}, controller {}{}",
        cfg.instance,
        cfg.loop_.rate_hz,
        cfg.driver.kind,
        controller.name,
        if opts.lockstep { ", lockstep" } else { "" }
    );

    let status_line = cfg.loop_.status_line && std::io::stdout().is_terminal();
    let mut last_status = Instant::now();
    let mut last_update = Instant::now();
    let mut sd = Systemd::from_env(period_ns);
    let mut stopping = false;
    while !rt.is_finished() {
        if STOP.load(Ordering::Acquire) && !stopping {
            stopping = true;
            sd.stopping();
            mailbox.shutdown.store(true, Ordering::Release);
        }
        if RELOAD.swap(false, Ordering::AcqRel) {
            sd.reloading();
            let outcome = crate::reload::reload(&opts.source, &mut service, &mut access);
            sd.reloaded(&outcome.summary());
        }
        sd.poll(&mailbox, || status_summary(&mailbox, &service));
        service.drain_events();
        for g in service.to_publish.drain(..) {
            let _ = gains_pub.publish(&g);
        }
        for s in service.stats_to_publish.drain(..) {
            let _ = stats_pub.publish(&s);
        }
        if let Err(e) = server.serve_with_origin(|req, pid| answer(&access, &mut service, req, pid))
        {
            tracing::warn!("control service: {e}");
        }
        if last_update.elapsed() > Duration::from_millis(10) {
            let _ = gains_pub.update_connections();
            let _ = stats_pub.update_connections();
            last_update = Instant::now();
        }
        if status_line && last_status.elapsed() > Duration::from_millis(250) {
            print_status(&mailbox, &service);
            last_status = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if !stopping {
        sd.stopping();
    }
    if status_line {
        println!();
    }
    let (ticks, events_dropped, queue_dropped, bench) = rt
        .join()
        .map_err(|_| "the loop thread panicked".to_string())?;
    let sink_errors = publisher
        .join()
        .map_err(|_| "the publisher thread panicked".to_string())??;
    if queue_dropped > 0 {
        tracing::warn!("{queue_dropped} samples were dropped: the publisher thread fell behind");
    }
    service.drain_events();
    for g in service.to_publish.drain(..) {
        let _ = gains_pub.publish(&g);
    }
    if sink_errors > 0 {
        tracing::warn!("{sink_errors} samples could not be published or written");
    }
    let last = Some(latest_sample(&mailbox, ticks));
    Ok(Summary {
        ticks,
        last,
        events_dropped,
        last_stats: service.last_stats,
        bench,
    })
}

fn latest_sample(m: &Mailbox, ticks: u64) -> StateSample {
    let l = m.latest.snapshot();
    StateSample {
        tick: ticks.saturating_sub(1),
        x: l.x,
        r_rad: l.r_rad,
        u_v: l.u_v,
        flags: l.flags,
        ..Default::default()
    }
}

fn print_status(m: &Mailbox, s: &Service) {
    let l = m.latest.snapshot();
    let stats = s.last_stats.map_or(String::new(), |st| {
        format!(
            " | wake p99 {:.0} µs, overruns {}",
            st.window.latency_p99_ns as f64 / 1e3,
            st.total.overruns
        )
    });
    print!(
        "\r\x1b[2Ktick {:>7} {} {} | φ {:+7.2} rad  θ {:+6.2}°  u {:+5.2} V  r {:+6.2} | gains #{} {:?}{}",
        m.last_tick.load(Ordering::Acquire),
        if s.armed() { "ARMED   " } else { "disarmed" },
        s.active().controller,
        l.x[0],
        l.x[1].to_degrees(),
        l.u_v,
        l.r_rad,
        s.active().gain_id,
        s.active()
            .values
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        stats
    );
    let _ = std::io::stdout().flush();
}
