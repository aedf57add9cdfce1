//! SIGINT and SIGTERM ask for an orderly stop, SIGHUP for a configuration reload. The
//! handlers (signal-hook's) only set a flag; the service loop reads the flags between passes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The two flags the signals set. The default has no handler behind it: it never fires (an
/// embedded run, a test), unless [`Signals::request_stop`] is called.
#[derive(Debug, Clone, Default)]
pub struct Signals {
    stop: Arc<AtomicBool>,
    reload: Arc<AtomicBool>,
}

impl Signals {
    /// Route SIGINT and SIGTERM to the stop flag and SIGHUP to the reload flag.
    ///
    /// # Errors
    /// When the kernel refuses a handler (it does not for these signals in practice).
    pub fn install() -> std::io::Result<Signals> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let s = Signals::default();
        for sig in [SIGINT, SIGTERM] {
            signal_hook::flag::register(sig, s.stop.clone())?;
        }
        signal_hook::flag::register(SIGHUP, s.reload.clone())?;
        Ok(s)
    }

    /// A stop was asked for (it stays asked for).
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// Ask for a stop as SIGTERM would.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    /// A reload was asked for since the last call (the flag is cleared).
    pub fn take_reload(&self) -> bool {
        self.reload.swap(false, Ordering::AcqRel)
    }
}
