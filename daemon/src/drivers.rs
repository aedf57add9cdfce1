//! The serial driver's start: the engine's build opens the driver
//! (`poise_engine::build`); the daemon gives a real robot a moment to send its first frame.

use poise_engine::driver::serial::SerialHandle;
use std::time::{Duration, Instant};

/// Give the robot's link a moment before the first tick, so arming at start does not meet
/// an empty sensor slot (the supervisor would refuse it as stale).
pub fn wait_first_frame(serial: &SerialHandle) {
    let t0 = Instant::now();
    while serial.frames_ok() == 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    if serial.frames_ok() == 0 {
        tracing::warn!("serial: no sensor frame within 5 s; starting disarmed and stale");
    }
}
