//! The janitor thread: every [`CLEANUP_EVERY`] it cleans up the iceoryx2 nodes of peers
//! that died (a watch, a recorder or a CLI call killed with SIGKILL). Nobody else does
//! between two starts of the daemon: a CLI call skips iceoryx2's scans to stay fast, and
//! the tools that run for long scan only when they start, so every killed peer's files
//! under the iceoryx2 root and its port slot would stay (the soak's root grew by one
//! node's four files per kill, and new subscribers were refused once the dead held every
//! slot). A scan reads each node's details file, milliseconds that a control request must
//! not wait behind: so it runs here, on a thread and node of its own, never on the service
//! thread or the loop.

use crate::error::RunError;
use poise_ipc::IpcConfig;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often the janitor scans for dead nodes.
pub const CLEANUP_EVERY: Duration = Duration::from_secs(10);

/// The running janitor; dropping it stops the thread and waits for it (at most one scan).
pub struct Janitor {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Janitor {
    /// Start the thread with a node of its own under `ipc`. Call it from a thread whose
    /// CPU set and scheduling class the janitor may inherit (not the loop's).
    ///
    /// # Errors
    /// [`RunError::Node`] when its node cannot be created.
    pub fn spawn(ipc: &IpcConfig) -> Result<Janitor, RunError> {
        // Created here, so a failure stops the start; moved into the thread (a node is Send).
        let node = ipc.open_node("poised-janitor").map_err(RunError::Node)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("poised-janitor".into())
            .spawn(move || {
                let mut last = Instant::now();
                while !flag.load(Ordering::Acquire) {
                    std::thread::park_timeout(Duration::from_millis(500));
                    if last.elapsed() < CLEANUP_EVERY {
                        continue;
                    }
                    let cleaned = node.cleanup_dead_nodes();
                    if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
                        tracing::debug!(
                            "cleaned up {} dead iceoryx2 node(s) ({} could not be cleaned)",
                            cleaned.cleanups,
                            cleaned.failed_cleanups
                        );
                    }
                    last = Instant::now();
                }
            })
            .map_err(|source| RunError::Thread {
                which: "janitor",
                source,
            })?;
        Ok(Janitor {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Janitor {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}
