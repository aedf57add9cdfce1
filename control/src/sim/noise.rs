//! The random draws of the simulation: one ChaCha stream per source, and the checks of
//! the parameters that shape them.

use crate::error::{ControlError, Result};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::Normal;

/// ChaCha stream of the plant's noise; the sensors use [`SENSOR_STREAM`] and the
/// measurement noise on x̂ [`MEASUREMENT_STREAM`], so parts built from the same seed draw
/// independent sequences.
pub(crate) const PLANT_STREAM: u64 = 0;
pub(crate) const SENSOR_STREAM: u64 = 1;
pub(crate) const MEASUREMENT_STREAM: u64 = 2;
/// Streams added with the accelerometer and the bias walk: new draws never shift old ones.
pub(crate) const GYRO_WALK_STREAM: u64 = 3;
pub(crate) const ACCEL_STREAM: u64 = 4;
pub(crate) const ENCODER_STREAM: u64 = 5;

pub(crate) fn seeded_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Zero-mean Gaussian with standard deviation `sigma`; σ = 0 is allowed and draws 0.
pub(crate) fn gaussian(sigma: f64, what: &str) -> Result<Normal<f64>> {
    Normal::new(0.0, sigma)
        .map_err(|e| ControlError::InvalidParameter(format!("{what} = {sigma}: {e}")))
}

pub(crate) fn require(ok: bool, what: &str, value: f64, rule: &str) -> Result<()> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ControlError::InvalidParameter(format!(
            "{what} = {value}, must be {rule}"
        )))
    }
}
