//! The driver factory: the configured driver, and for a serial one the handle on its link.

use crate::error::RunError;
use poise_engine::config::{Config, DriverKind};
use poise_engine::driver::Driver;
use poise_engine::driver::serial::{SerialDriver, SerialHandle};
use poise_engine::driver::sim::SimDriver;
use std::time::{Duration, Instant};

/// The configured driver, and for a serial one the handle on its link (status, pacing).
pub fn make_driver(cfg: &Config) -> Result<(Box<dyn Driver>, Option<SerialHandle>), RunError> {
    match cfg.driver.kind {
        DriverKind::Sim => Ok((
            Box::new(SimDriver::new(cfg).map_err(RunError::Driver)?),
            None,
        )),
        DriverKind::Serial => {
            let d = SerialDriver::new(cfg).map_err(RunError::Driver)?;
            let h = d.handle();
            Ok((Box::new(d), Some(h)))
        }
    }
}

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
