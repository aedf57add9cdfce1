//! The state estimate of the serial driver, from the raw readings of one SENSOR frame at a
//! time: encoders → φ, φ̇ by differencing; gyro → θ̇, and θ from a complementary filter that
//! integrates the gyro (trapezoidal) and pulls toward the accelerometer's pitch with time
//! constant τ. The filter and its constants are specified in `firmware/PROTOCOL.md`.

use poise_protocol::Sensor;

/// Constants of the estimate (from `\[driver\]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    pub counts_per_rad: f64,
    /// Gyro scale \[rad/s per LSB\].
    pub gyro_radps_per_lsb: f64,
    pub gyro_bias_radps: f64,
    /// Time constant of the accelerometer correction \[s\].
    pub accel_tau_s: f64,
    /// The accelerometer's pitch at the balance point \[rad\], subtracted from it.
    pub pitch_zero_rad: f64,
    /// Nominal frame period \[s\], used when the board time is not usable.
    pub period_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Last {
    board_time_us: u32,
    raw_counts: [i32; 2],
    phi_rad: f64,
    omega_radps: f64,
    theta_rad: f64,
}

#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    /// Unwrapped encoder counts (the wire's i32 wraps).
    counts: [i64; 2],
    last: Option<Last>,
}

impl Estimator {
    pub fn new(cfg: EstimatorConfig) -> Self {
        Self {
            cfg,
            counts: [0; 2],
            last: None,
        }
    }

    /// Start over at the next frame (after a reconnect or a robot restart).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The estimate \[φ, θ, φ̇, θ̇\] after frame `s`.
    pub fn update(&mut self, s: &Sensor) -> [f64; 4] {
        let c = &self.cfg;
        let omega = s.gyro[1] as f64 * c.gyro_radps_per_lsb - c.gyro_bias_radps;
        let theta_acc = (s.accel[0] as f64).atan2(s.accel[2] as f64) - c.pitch_zero_rad;
        let Some(last) = self.last else {
            self.counts = [s.encoder[0] as i64, s.encoder[1] as i64];
            let phi = self.phi();
            self.last = Some(Last {
                board_time_us: s.board_time_us,
                raw_counts: s.encoder,
                phi_rad: phi,
                omega_radps: omega,
                theta_rad: theta_acc,
            });
            return [phi, theta_acc, 0.0, omega];
        };
        for i in 0..2 {
            self.counts[i] += s.encoder[i].wrapping_sub(last.raw_counts[i]) as i64;
        }
        let phi = self.phi();
        let dt_us = s.board_time_us.wrapping_sub(last.board_time_us);
        // A zero or absurd step (board reset, wrap confusion) falls back to the nominal period.
        let dt = if (100..=500_000).contains(&dt_us) {
            dt_us as f64 * 1e-6
        } else {
            c.period_s
        };
        let predicted = last.theta_rad + 0.5 * (last.omega_radps + omega) * dt;
        let alpha = (dt / c.accel_tau_s).min(1.0);
        let theta = predicted + alpha * (theta_acc - predicted);
        let phi_dot = (phi - last.phi_rad) / dt;
        self.last = Some(Last {
            board_time_us: s.board_time_us,
            raw_counts: s.encoder,
            phi_rad: phi,
            omega_radps: omega,
            theta_rad: theta,
        });
        [phi, theta, phi_dot, omega]
    }

    fn phi(&self) -> f64 {
        0.5 * (self.counts[0] + self.counts[1]) as f64 / self.cfg.counts_per_rad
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
        let mut e = Estimator::new(cfg());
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
        let mut e = Estimator::new(cfg());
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
        let mut e = Estimator::new(cfg());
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
        });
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
