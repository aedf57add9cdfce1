//! The state estimate of the serial driver: one SENSOR frame at a time, through the
//! complementary filter of `poise_control::estimator` — the same code the simulation and
//! the offline tools use. Encoders → φ, φ̇ by differencing; gyro → θ̇; θ from a filter
//! that integrates the gyro (trapezoidal) and pulls toward the accelerometer's pitch with
//! time constant τ. The filter and its constants are specified in `firmware/PROTOCOL.md`.

use poise_control::estimator::{Complementary, EstimatorError, RawMeasurement};
use poise_protocol::Sensor;

/// Constants of the estimate (from `[driver]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// Encoder resolution \[counts/rad\].
    pub counts_per_rad: f64,
    /// Gyro scale \[rad/s per LSB\].
    pub gyro_radps_per_lsb: f64,
    /// Gyro bias \[rad/s\], subtracted.
    pub gyro_bias_radps: f64,
    /// Time constant of the accelerometer correction \[s\].
    pub accel_tau_s: f64,
    /// The accelerometer's pitch at the balance point \[rad\], subtracted from it.
    pub pitch_zero_rad: f64,
    /// Nominal frame period \[s\], used when the board time is not usable.
    pub period_s: f64,
}

/// The serial driver's estimator: frames in, x̂ out.
#[derive(Debug, Clone)]
pub struct Estimator {
    gyro_radps_per_lsb: f64,
    filter: Complementary,
}

impl Estimator {
    /// An estimator with these constants.
    ///
    /// # Errors
    /// [`EstimatorError`] naming a constant that is not positive and finite.
    pub fn new(cfg: EstimatorConfig) -> Result<Self, EstimatorError> {
        let shared = poise_control::EstimatorConfig {
            counts_per_rad: cfg.counts_per_rad,
            period_s: cfg.period_s,
            gyro_bias_radps: cfg.gyro_bias_radps,
            pitch_zero_rad: cfg.pitch_zero_rad,
            accel_tau_s: cfg.accel_tau_s,
            ..Default::default()
        };
        Ok(Self {
            gyro_radps_per_lsb: cfg.gyro_radps_per_lsb,
            filter: Complementary::new(&shared)?,
        })
    }

    /// Start over at the next frame (after a reconnect or a robot restart).
    pub fn reset(&mut self) {
        self.filter.reset();
    }

    /// The estimate \[φ, θ, φ̇, θ̇\] after frame `s`.
    pub fn update(&mut self, s: &Sensor) -> [f64; 4] {
        let m = RawMeasurement::from_lsb(
            s.board_time_us,
            s.encoder,
            s.gyro[1],
            [s.accel[0], s.accel[2]],
            self.gyro_radps_per_lsb,
        );
        self.filter.update(&m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> EstimatorConfig {
        EstimatorConfig {
            counts_per_rad: 161.0,
            gyro_radps_per_lsb: 0.035f64.to_radians(),
            gyro_bias_radps: 0.0,
            accel_tau_s: 2.0,
            pitch_zero_rad: 0.0,
            period_s: 0.01,
        }
    }

    fn frame(k: u32, counts: i32, gyro: i16, theta: f64) -> Sensor {
        Sensor {
            board_time_us: k.wrapping_mul(10_000),
            encoder: [counts, counts],
            gyro: [0, gyro, 0],
            accel: [
                (theta.sin() * 16_393.0) as i16,
                0,
                (theta.cos() * 16_393.0) as i16,
            ],
            ..Default::default()
        }
    }

    #[test]
    fn encoders_give_phi_and_its_rate_across_the_wrap() {
        let mut e = Estimator::new(cfg()).unwrap();
        let start = i32::MAX - 5;
        e.update(&frame(0, start, 0, 0.0));
        let x = e.update(&frame(1, start.wrapping_add(10), 0, 0.0));
        assert!((x[0] - (start as f64 + 10.0) / 161.0).abs() < 1e-6, "{x:?}");
        // 10 counts in 10 ms: 1000/161 rad/s.
        // (φ near 1.3e7 rad here: differencing loses digits, hence the tolerance.)
        assert!((x[2] - 1000.0 / 161.0).abs() < 1e-5, "{}", x[2]);
    }

    #[test]
    fn a_gyro_bias_is_held_to_bias_times_tau_by_the_accelerometer() {
        // 1 deg/s of uncorrected bias at rest upright: pure integration would drift 60° in a
        // minute; the correction holds the error at bias·τ = 2°.
        let bias_lsb = (1.0 / 0.035f64) as i16;
        let mut e = Estimator::new(cfg()).unwrap();
        let mut x = [0.0; 4];
        for k in 0..6000 {
            x = e.update(&frame(k, 0, bias_lsb, 0.0));
        }
        let err_deg = x[1].to_degrees();
        let want = (bias_lsb as f64 * 0.035) * 2.0;
        assert!((err_deg - want).abs() < 0.1, "{err_deg} vs {want}");
    }

    #[test]
    fn the_first_frame_takes_the_accelerometer_pitch() {
        let mut e = Estimator::new(cfg()).unwrap();
        let x = e.update(&frame(0, 0, 0, 0.05));
        assert!((x[1] - 0.05).abs() < 1e-3, "{x:?}");
        e.reset();
        let x = e.update(&frame(5, 0, 0, -0.02));
        assert!((x[1] + 0.02).abs() < 1e-3, "{x:?}");
    }

    #[test]
    fn the_pitch_zero_is_taken_off_the_accelerometer() {
        // An IMU that reads 8.45° at the balance point: with the zero set, the estimate
        // there is 0, at once and after the filter has run a while.
        let zero = 8.45f64.to_radians();
        let mut e = Estimator::new(EstimatorConfig {
            pitch_zero_rad: zero,
            ..cfg()
        })
        .unwrap();
        let x = e.update(&frame(0, 0, 0, zero));
        assert!(x[1].abs() < 1e-3, "{x:?}");
        let mut x = x;
        for k in 1..1000 {
            x = e.update(&frame(k, 0, 0, zero + 0.01));
        }
        // Tilted 0.01 rad past the balance point: θ̂ converges to 0.01.
        assert!((x[1] - 0.01).abs() < 1e-3, "{x:?}");
    }
}
