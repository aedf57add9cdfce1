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
    use poise_control::estimator::Complementary;

    // The filter itself is tested in poise_control::estimator (the same four cases this
    // driver had, ported there with it); here, that a frame reaches it as the raw
    // measurement it stands for: gyro y scaled, accelerometer x and z, both encoders, the
    // board time.
    #[test]
    fn a_frame_reaches_the_shared_filter_as_its_raw_measurement() {
        let cfg = EstimatorConfig {
            counts_per_rad: 161.0,
            gyro_radps_per_lsb: 0.035f64.to_radians(),
            gyro_bias_radps: 0.01,
            accel_tau_s: 2.0,
            pitch_zero_rad: 0.02,
            period_s: 0.01,
        };
        let mut ours = Estimator::new(cfg).unwrap();
        let mut shared = Complementary::new(&poise_control::EstimatorConfig {
            counts_per_rad: 161.0,
            period_s: 0.01,
            gyro_bias_radps: 0.01,
            pitch_zero_rad: 0.02,
            accel_tau_s: 2.0,
            ..Default::default()
        })
        .unwrap();
        for k in 0..500u32 {
            let theta = 0.1 * (k as f64 * 0.05).sin();
            let f = Sensor {
                board_time_us: k.wrapping_mul(10_000).wrapping_add(k % 7),
                encoder: [(k * 3) as i32, (k * 5) as i32 - 40],
                gyro: [11, (k as i16 % 200) - 100, -7],
                accel: [
                    (theta.sin() * 16_393.0) as i16,
                    123,
                    (theta.cos() * 16_393.0) as i16,
                ],
                ..Default::default()
            };
            let m = RawMeasurement {
                time_us: f.board_time_us,
                encoder_counts: f.encoder,
                gyro_radps: f.gyro[1] as f64 * 0.035f64.to_radians(),
                accel_lsb: [f.accel[0], f.accel[2]],
            };
            let (a, b) = (ours.update(&f), shared.update(&m));
            assert_eq!(a, b, "frame {k}");
            assert!(a.iter().all(|v| v.is_finite()), "frame {k}: {a:?}");
        }
        ours.reset();
        shared.reset();
        let f = Sensor::default();
        assert_eq!(
            ours.update(&Sensor {
                accel: [0, 0, 16_393],
                ..f
            })[1],
            shared.update(&RawMeasurement {
                accel_lsb: [0, 16_393],
                ..Default::default()
            })[1]
        );
    }
}
