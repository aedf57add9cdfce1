//! The ways to drive the engine: in real time on absolute CLOCK_MONOTONIC deadlines, paced
//! by the serial frames as they arrive, or in lockstep on a virtual clock as fast as the
//! CPU allows.

use crate::engine::{Engine, Mailbox, SampleSink, Wake};
use crate::rt::{now_ns, sleep_until_ns};
use std::sync::atomic::{AtomicU64, Ordering};

/// Test only: the tick number at which `run_realtime` stops ticking (sleeps until shutdown),
/// so the systemd watchdog test can see the daemon stop petting. `u64::MAX` = never. Set
/// from `POISE_TEST_STALL_AT_TICK` at start ([`stall_from_env`]); nothing else uses it.
pub static TEST_STALL_AT_TICK: AtomicU64 = AtomicU64::new(u64::MAX);

/// `POISE_TEST_STALL_AT_TICK` holds something other than a tick number.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("POISE_TEST_STALL_AT_TICK={0}: not a tick number")]
pub struct StallVarError(pub String);

/// Read `POISE_TEST_STALL_AT_TICK` (a tick number) into [`TEST_STALL_AT_TICK`]; the value,
/// or an error naming the variable.
///
/// # Errors
/// [`StallVarError`] when the variable is set but not a tick number.
pub fn stall_from_env() -> Result<Option<u64>, StallVarError> {
    match std::env::var("POISE_TEST_STALL_AT_TICK") {
        Ok(v) => {
            let k: u64 = v.trim().parse().map_err(|_| StallVarError(v.clone()))?;
            TEST_STALL_AT_TICK.store(k, Ordering::Relaxed);
            Ok(Some(k))
        }
        Err(_) => Ok(None),
    }
}

/// Tick in real time until shutdown is asked for or `max_ticks` have run. Deadline k is
/// t₀ + k·period; a wake-up past later deadlines counts them as overruns and skips them
/// rather than bursting to catch up, so the plant sees an even command rate.
pub fn run_realtime(
    engine: &mut Engine,
    mailbox: &Mailbox,
    period_ns: u64,
    max_ticks: Option<u64>,
    sink: &mut dyn SampleSink,
) {
    let t0 = now_ns() + period_ns;
    let mut slot = 0u64;
    let mut done = 0u64;
    while !mailbox.shutdown.load(Ordering::Acquire) && max_ticks.is_none_or(|m| done < m) {
        let deadline = t0 + slot * period_ns;
        sleep_until_ns(deadline);
        if done == TEST_STALL_AT_TICK.load(Ordering::Relaxed) {
            // A stuck loop, on purpose: no more ticks, but still stoppable.
            while !mailbox.shutdown.load(Ordering::Acquire) {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            break;
        }
        let now = now_ns();
        let late_ns = now as i64 - deadline as i64;
        let missed = if late_ns >= period_ns as i64 {
            late_ns as u64 / period_ns
        } else {
            0
        };
        slot += 1 + missed;
        engine.tick(
            Wake {
                now_ns: now,
                latency_ns: late_ns,
                missed,
            },
            sink,
        );
        done += 1;
    }
}

/// Tick `ticks` times on a virtual clock (time = k·period), or until shutdown.
pub fn run_lockstep(
    engine: &mut Engine,
    mailbox: &Mailbox,
    period_ns: u64,
    ticks: u64,
    sink: &mut dyn SampleSink,
) {
    for k in 0..ticks {
        if mailbox.shutdown.load(Ordering::Acquire) {
            break;
        }
        engine.tick(
            Wake {
                now_ns: k * period_ns,
                latency_ns: 0,
                missed: 0,
            },
            sink,
        );
    }
}

/// Tick once per arriving serial frame (woken by the reader thread, no lock), or after 1.5
/// periods without one, so a silent robot still ticks and the supervisor sees it go stale.
///
/// This is the serial driver's default (`[driver] paced_by_frames = true`): the command
/// follows its sensor frame by one wake-up and one tick, as on the reference firmware,
/// which computes u right after reading its sensors. A clock of the daemon's own, even one
/// phase-locked to the frames, would have to wait a margin past the expected arrival for
/// the frame's jitter (USB, the reader thread's wake-up) and would still drift against the
/// robot's crystal between corrections; the robot's timer is the plant's clock, so the loop
/// follows it.
///
/// The sample's wake latency is the time from the frame's arrival to the wake-up (from the
/// 1.5-period deadline on a tick without a frame). A frame that arrived while the loop was
/// still busy with an earlier one never gets its own tick: those are the overruns, as
/// missed deadlines are in [`run_realtime`].
pub fn run_paced(
    engine: &mut Engine,
    mailbox: &Mailbox,
    period_ns: u64,
    max_ticks: Option<u64>,
    sink: &mut dyn SampleSink,
    link: &crate::driver::serial::SerialHandle,
) {
    link.register_loop_thread();
    let mut seen = 0u64;
    let mut last_tick_ns = now_ns();
    let mut done = 0u64;
    while !mailbox.shutdown.load(Ordering::Acquire) && max_ticks.is_none_or(|m| done < m) {
        let generation = link.wait_frame(seen, last_tick_ns + period_ns * 3 / 2);
        let now = now_ns();
        let fresh = generation != seen;
        // Frames superseded before the loop got to them (none counted before the first).
        let missed = if fresh && seen != 0 {
            generation - seen - 1
        } else {
            0
        };
        seen = generation;
        let latency_ns = if fresh {
            now.saturating_sub(link.last_arrival_ns()) as i64
        } else {
            (now - last_tick_ns) as i64 - (period_ns * 3 / 2) as i64
        };
        last_tick_ns = now;
        engine.tick(
            Wake {
                now_ns: now,
                latency_ns,
                missed,
            },
            sink,
        );
        done += 1;
    }
}
