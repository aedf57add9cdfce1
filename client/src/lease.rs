//! The tuning lease, held for as long as a [`LeaseKeeper`] lives: a thread of its own
//! renews it over its own connection, so a client busy computing (an identification, a
//! design) cannot let it lapse, and a client that dies lets it lapse within
//! [`LEASE_MS`]: the daemon then ends what the lease held (an excitation, a confirm-trial).
//!
//! ```no_run
//! use poise_client::{Target, lease::LeaseKeeper};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let lease = LeaseKeeper::take(&Target::new("default"))?;
//! // … excite, trial: the daemon refuses any other process meanwhile …
//! assert!(!lease.lost());
//! drop(lease); // given up: anything it still held ends now
//! # Ok(())
//! # }
//! ```

use crate::control::Control;
use crate::error::ClientError;
use crate::reply::error_of;
use crate::target::Target;
use poise_ipc::ControlRequest;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long the lease lasts unrenewed \[ms\]: a killed holder's excitation ends within it.
pub const LEASE_MS: u32 = 1000;
/// How often the keeper renews it: four chances before it lapses.
pub const RENEW_EVERY: Duration = Duration::from_millis(250);

/// Why the lease could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LeaseError {
    /// No daemon, or the request failed on the way.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The daemon refused (another process holds it).
    #[error("{0}")]
    Refused(String),
}

/// The lease, renewed until dropped (then given up).
pub struct LeaseKeeper {
    stop: Arc<AtomicBool>,
    lost: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl LeaseKeeper {
    /// Take the lease of the daemon of `t` and keep renewing it.
    ///
    /// # Errors
    /// [`LeaseError::Refused`] when another process holds it; a client error otherwise.
    pub fn take(t: &Target) -> Result<Self, LeaseError> {
        let c = Control::connect_if_up(t)?;
        let reply = c.request(&ControlRequest::lease(LEASE_MS))?;
        if !reply.is_ok() {
            return Err(LeaseError::Refused(error_of(&reply)));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let lost = Arc::new(AtomicBool::new(false));
        let (t, s, l) = (t.clone(), stop.clone(), lost.clone());
        let thread = std::thread::Builder::new()
            .name("poise-lease".into())
            .spawn(move || renew(&t, &s, &l))
            .ok();
        if thread.is_none() {
            lost.store(true, Ordering::Release);
        }
        Ok(Self { stop, lost, thread })
    }

    /// The daemon refused a renewal, or could not be reached for longer than the lease:
    /// whatever it held has ended.
    pub fn lost(&self) -> bool {
        self.lost.load(Ordering::Acquire)
    }
}

fn renew(t: &Target, stop: &AtomicBool, lost: &AtomicBool) {
    // Its own connection: `Control` is not shared between threads.
    let Ok(c) = Control::connect_if_up(t) else {
        lost.store(true, Ordering::Release);
        return;
    };
    let mut last_ok = std::time::Instant::now();
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(RENEW_EVERY);
        if stop.load(Ordering::Acquire) {
            break;
        }
        match c.request(&ControlRequest::lease(LEASE_MS)) {
            Ok(r) if r.is_ok() => last_ok = std::time::Instant::now(),
            Ok(_) => lost.store(true, Ordering::Release),
            Err(_) if last_ok.elapsed() > Duration::from_millis(LEASE_MS as u64) => {
                lost.store(true, Ordering::Release)
            }
            Err(_) => {}
        }
    }
    // Given up: what it held ends at the next tick rather than when it would lapse.
    let _ = c.request(&ControlRequest::lease(0));
}

impl Drop for LeaseKeeper {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
