//! The Balboa's sensors: wheel encoders, a pitch-rate gyro and a two-axis accelerometer,
//! with the firmware-style estimate on top.
//!
//! - Encoders: `round(φ·counts_per_rad + n_e)` counts on both wheels, n_e Gaussian jitter of
//!   `encoder_sigma_counts` (0 by default: quantization alone is the encoder's noise; an
//!   encoder has no bias, the zero of φ is arbitrary).
//! - Gyro: ω = θ̇ + β + n_g, n_g white of σ `gyro_sigma_degps`, β = `gyro_bias_degps` plus a
//!   random walk β_w,k = β_w,k−1 + σ_w·√Δt·n (σ_w = `gyro_bias_walk_degps_per_sqrt_s`).
//! - Accelerometer, in the body frame of `firmware/PROTOCOL.md` (x forward, z up, at rest
//!   θ = atan2(a_x, a_z)): the specific force at the IMU, a point `imu_height_m` = d up the
//!   body axis from the axle, seen in axes pitched by ψ = θ + μ (μ = `accel_mount_pitch_deg`,
//!   the pitch zero error of the mount):
//!   `f_h = r φ̈ + d(θ̈ cos θ − θ̇² sin θ)`, `f_v = g − d(θ̈ sin θ + θ̇² cos θ)`,
//!   `a_x = f_v sin ψ − f_h cos ψ`, `a_z = f_v cos ψ + f_h sin ψ`;
//!   linearised about upright (the linear plant): body axes `a_x = gθ − rφ̈ − dθ̈`, `a_z = g`,
//!   then rotated by μ exactly. Each axis \[g\] gets a bias (`accel_bias_g`) and white noise
//!   (`accel_sigma_g`), and is quantized to the wire's 0.061 mg LSB, saturating at ±2 g.
//!
//! Random streams: the gyro noise keeps the original stream; the gyro bias walk, the
//! accelerometer and the encoder jitter each draw from their own, so turning them on does
//! not change the other draws. With the defaults (no walk, no jitter) the counts, the gyro
//! and the estimate are bit-identical to the model without accelerometer.

use crate::error::Result;
use crate::sim::noise::{
    ACCEL_STREAM, ENCODER_STREAM, GYRO_WALK_STREAM, SENSOR_STREAM, gaussian, require, seeded_rng,
};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Accelerometer scale of the wire (LSM6DS33 at ±2 g) \[g per LSB\].
pub const ACCEL_G_PER_LSB: f64 = 0.061e-3;
/// Gyro scale of the wire (LSM6DS33 at ±1000 °/s) \[°/s per LSB\].
pub const GYRO_DPS_PER_LSB: f64 = 0.035;

/// Sensor model parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConfig {
    /// Encoder resolution \[counts/rad\].
    pub counts_per_rad: f64,
    /// Standard deviation of the gyro's white noise \[deg/s\].
    pub gyro_sigma_degps: f64,
    /// Constant gyro bias \[deg/s\].
    pub gyro_bias_degps: f64,
    /// Random-walk intensity of the gyro bias \[deg/s per √s\]; 0 keeps the bias constant.
    pub gyro_bias_walk_degps_per_sqrt_s: f64,
    /// σ of the accelerometer's white noise on each axis \[g\].
    pub accel_sigma_g: f64,
    /// Accelerometer bias \[x, z\] \[g\].
    pub accel_bias_g: [f64; 2],
    /// Distance of the IMU from the axle along the body axis \[m\].
    pub imu_height_m: f64,
    /// Pitch of the IMU's axes relative to the body's balance axis \[deg\]: the accelerometer
    /// reads the pitch θ + this (a pitch zero error).
    pub accel_mount_pitch_deg: f64,
    /// σ of a Gaussian jitter added to the count before rounding \[counts\]; 0 = none.
    pub encoder_sigma_counts: f64,
    /// Wheel radius \[m\] (the axle's acceleration r φ̈ is on the accelerometer).
    pub wheel_radius_m: f64,
    /// Gravity \[m/s²\].
    pub g_mps2: f64,
    /// Sampling period \[s\]: the differencing and integration step.
    pub dt_s: f64,
}

/// The accelerometer noise of the default sensor model \[g\] (as `poise fakebot` draws it).
pub const DEFAULT_ACCEL_SIGMA_G: f64 = 0.02;

impl Default for SensorConfig {
    fn default() -> Self {
        let p = crate::model::BalboaParams::default();
        Self {
            counts_per_rad: 161.0,
            gyro_sigma_degps: 0.2,
            gyro_bias_degps: 0.0,
            gyro_bias_walk_degps_per_sqrt_s: 0.0,
            accel_sigma_g: DEFAULT_ACCEL_SIGMA_G,
            accel_bias_g: [0.0; 2],
            imu_height_m: 0.0,
            accel_mount_pitch_deg: 0.0,
            encoder_sigma_counts: 0.0,
            wheel_radius_m: p.r_m,
            g_mps2: p.g_mps2,
            dt_s: crate::DT_S,
        }
    }
}

/// One tick's sensor output: the raw signals a serial bridge would send, and the estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Encoder counts, left and right wheel (equal here: the plant has one wheel angle).
    pub counts: [i64; 2],
    /// Raw gyro pitch rate \[rad/s\], bias and noise included.
    pub gyro_radps: f64,
    /// Estimate x̂ = \[φ̂, θ̂, φ̂̇, θ̂̇\] \[rad, rad, rad/s, rad/s\].
    pub x_hat: [f64; 4],
}

/// Encoders, gyro and accelerometer, and the estimate the firmware forms from the first
/// two: φ̂ = counts / `counts_per_rad`; φ̂̇ = the change of φ̂ over the tick / dt;
/// θ̂ = θ̂ + ½(ω_prev + ω)·dt each tick, starting from the true θ at reset; θ̂̇ = ω (the
/// `raw` estimator of [`crate::estimator`] is the same computation on the raw measurement).
/// Noise is drawn from `ChaCha8Rng`s seeded by `seed` on streams apart from the plant's, so
/// one seed may serve both.
#[derive(Debug, Clone)]
pub struct Sensors {
    counts_per_rad: f64,
    dt_s: f64,
    bias_radps: f64,
    noise: Normal<f64>,
    rng: ChaCha8Rng,
    /// Bias random walk: its step, the walked part, whether it is on, its stream.
    walk: Normal<f64>,
    walk_on: bool,
    drift_radps: f64,
    walk_rng: ChaCha8Rng,
    encoder_jitter: Normal<f64>,
    encoder_jitter_on: bool,
    encoder_rng: ChaCha8Rng,
    accel: Accelerometer,
    last: SensorReading,
}

/// The accelerometer's constants and noise.
#[derive(Debug, Clone)]
struct Accelerometer {
    r_m: f64,
    d_m: f64,
    g_mps2: f64,
    /// sin, cos of the mount pitch.
    mount: (f64, f64),
    bias_g: [f64; 2],
    noise: Normal<f64>,
    rng: ChaCha8Rng,
}

/// Saturating conversion to the wire's i16 (NaN gives 0).
fn to_lsb(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

impl Accelerometer {
    /// Noise, bias and quantization of a specific force \[x, z\] in the IMU's axes \[m/s²\].
    fn sample(&mut self, f: [f64; 2]) -> [i16; 2] {
        let mut out = [0i16; 2];
        for i in 0..2 {
            let g = f[i] / self.g_mps2 + self.bias_g[i] + self.noise.sample(&mut self.rng);
            out[i] = to_lsb(g / ACCEL_G_PER_LSB);
        }
        out
    }

    fn nonlinear(&mut self, x: &[f64; 4], q_ddot: [f64; 2]) -> [i16; 2] {
        let [_, theta, _, theta_dot] = *x;
        let [phi_ddot, theta_ddot] = q_ddot;
        let (s, c) = theta.sin_cos();
        let w2 = theta_dot * theta_dot;
        let f_h = self.r_m * phi_ddot + self.d_m * (theta_ddot * c - w2 * s);
        let f_v = self.g_mps2 - self.d_m * (theta_ddot * s + w2 * c);
        let (sm, cm) = self.mount;
        // sin/cos of ψ = θ + μ.
        let (sp, cp) = (s * cm + c * sm, c * cm - s * sm);
        self.sample([f_v * sp - f_h * cp, f_v * cp + f_h * sp])
    }

    fn linearized(&mut self, x: &[f64; 4], q_ddot: [f64; 2]) -> [i16; 2] {
        let ax = self.g_mps2 * x[1] - self.r_m * q_ddot[0] - self.d_m * q_ddot[1];
        let az = self.g_mps2;
        let (sm, cm) = self.mount;
        self.sample([ax * cm + az * sm, az * cm - ax * sm])
    }
}

impl Sensors {
    /// Sensors reset at the true state `true_x`.
    pub fn new(cfg: &SensorConfig, seed: u64, true_x: &[f64; 4]) -> Result<Self> {
        require(
            cfg.counts_per_rad > 0.0,
            "counts_per_rad",
            cfg.counts_per_rad,
            "positive",
        )?;
        require(cfg.dt_s > 0.0, "dt_s", cfg.dt_s, "positive")?;
        require(
            cfg.gyro_bias_degps.is_finite(),
            "gyro_bias_degps",
            cfg.gyro_bias_degps,
            "finite",
        )?;
        require(
            cfg.gyro_bias_walk_degps_per_sqrt_s >= 0.0,
            "gyro_bias_walk_degps_per_sqrt_s",
            cfg.gyro_bias_walk_degps_per_sqrt_s,
            ">= 0",
        )?;
        require(
            cfg.encoder_sigma_counts >= 0.0,
            "encoder_sigma_counts",
            cfg.encoder_sigma_counts,
            ">= 0",
        )?;
        require(
            cfg.accel_sigma_g >= 0.0,
            "accel_sigma_g",
            cfg.accel_sigma_g,
            ">= 0",
        )?;
        for (i, b) in cfg.accel_bias_g.iter().enumerate() {
            require(
                b.abs() <= 1.0,
                if i == 0 {
                    "accel_bias_g[x]"
                } else {
                    "accel_bias_g[z]"
                },
                *b,
                "within ±1 g",
            )?;
        }
        require(
            cfg.imu_height_m.abs() <= 1.0,
            "imu_height_m",
            cfg.imu_height_m,
            "within ±1 m",
        )?;
        require(
            cfg.accel_mount_pitch_deg.abs() <= 90.0,
            "accel_mount_pitch_deg",
            cfg.accel_mount_pitch_deg,
            "within ±90",
        )?;
        require(
            cfg.wheel_radius_m > 0.0,
            "wheel_radius_m",
            cfg.wheel_radius_m,
            "positive",
        )?;
        require(cfg.g_mps2 > 0.0, "g_mps2", cfg.g_mps2, "positive")?;
        let walk_sigma = cfg.gyro_bias_walk_degps_per_sqrt_s.to_radians() * cfg.dt_s.sqrt();
        let mut s = Self {
            counts_per_rad: cfg.counts_per_rad,
            dt_s: cfg.dt_s,
            bias_radps: cfg.gyro_bias_degps.to_radians(),
            noise: gaussian(cfg.gyro_sigma_degps.to_radians(), "gyro_sigma [rad/s]")?,
            rng: seeded_rng(seed, SENSOR_STREAM),
            walk: gaussian(walk_sigma, "gyro bias walk step [rad/s]")?,
            walk_on: walk_sigma > 0.0,
            drift_radps: 0.0,
            walk_rng: seeded_rng(seed, GYRO_WALK_STREAM),
            encoder_jitter: gaussian(cfg.encoder_sigma_counts, "encoder_sigma_counts")?,
            encoder_jitter_on: cfg.encoder_sigma_counts > 0.0,
            encoder_rng: seeded_rng(seed, ENCODER_STREAM),
            accel: Accelerometer {
                r_m: cfg.wheel_radius_m,
                d_m: cfg.imu_height_m,
                g_mps2: cfg.g_mps2,
                mount: cfg.accel_mount_pitch_deg.to_radians().sin_cos(),
                bias_g: cfg.accel_bias_g,
                noise: gaussian(cfg.accel_sigma_g, "accel_sigma_g")?,
                rng: seeded_rng(seed, ACCEL_STREAM),
            },
            last: SensorReading {
                counts: [0; 2],
                gyro_radps: 0.0,
                x_hat: [0.0; 4],
            },
        };
        s.reset(true_x);
        Ok(s)
    }

    /// Restart the estimate at `true_x`: θ̂ = θ, φ̂̇ = 0. Returns the reading at reset (no
    /// integration step yet). The bias walk carries on.
    pub fn reset(&mut self, true_x: &[f64; 4]) -> SensorReading {
        let count = self.count(true_x[0]);
        let gyro = self.gyro(true_x[3]);
        self.last = SensorReading {
            counts: [count; 2],
            gyro_radps: gyro,
            x_hat: [count as f64 / self.counts_per_rad, true_x[1], 0.0, gyro],
        };
        self.last
    }

    /// One tick's reading of the true state `true_x`.
    pub fn read(&mut self, true_x: &[f64; 4]) -> SensorReading {
        if self.walk_on {
            self.drift_radps += self.walk.sample(&mut self.walk_rng);
        }
        let count = self.count(true_x[0]);
        let gyro = self.gyro(true_x[3]);
        let prev = self.last;
        self.last = SensorReading {
            counts: [count; 2],
            gyro_radps: gyro,
            x_hat: [
                count as f64 / self.counts_per_rad,
                // Trapezoidal: the rate over the tick is the mean of its two end samples.
                // (Rectangular integration of the newest sample drifts by degrees per
                // minute in a limit cycle, far beyond the gyro noise's random walk.)
                prev.x_hat[1] + 0.5 * (prev.gyro_radps + gyro) * self.dt_s,
                (count - prev.counts[0]) as f64 / (self.counts_per_rad * self.dt_s),
                gyro,
            ],
        };
        self.last
    }

    /// One tick's estimate x̂ of the true state (the same step as [`Sensors::read`]).
    pub fn measure(&mut self, true_x: &[f64; 4]) -> [f64; 4] {
        self.read(true_x).x_hat
    }

    /// The accelerometer's raw \[x, z\] LSB for the true state `true_x` and the body's
    /// accelerations `q_ddot` = \[φ̈, θ̈\] (the nonlinear plant's derivative).
    pub fn accelerometer(&mut self, true_x: &[f64; 4], q_ddot: [f64; 2]) -> [i16; 2] {
        self.accel.nonlinear(true_x, q_ddot)
    }

    /// [`Sensors::accelerometer`] linearised about upright (for the linear plant): body axes
    /// a_x = gθ − rφ̈ − dθ̈, a_z = g, rotated by the mount pitch.
    pub fn accelerometer_linearized(&mut self, true_x: &[f64; 4], q_ddot: [f64; 2]) -> [i16; 2] {
        self.accel.linearized(true_x, q_ddot)
    }

    /// The newest reading.
    pub fn last_reading(&self) -> SensorReading {
        self.last
    }

    /// The gyro's bias now, constant part plus walk \[rad/s\]: what an estimator should find.
    pub fn gyro_bias_radps(&self) -> f64 {
        self.bias_radps + self.drift_radps
    }

    fn count(&mut self, phi_rad: f64) -> i64 {
        let mut c = phi_rad * self.counts_per_rad;
        if self.encoder_jitter_on {
            c += self.encoder_jitter.sample(&mut self.encoder_rng);
        }
        // `as` saturates and maps NaN to 0: a broken state cannot panic the tick.
        c.round() as i64
    }

    fn gyro(&mut self, theta_dot_radps: f64) -> f64 {
        // Kept as (θ̇ + β) + n with β the constant bias when the walk is off, so the
        // default model's values do not change by a rounding.
        let bias = if self.walk_on {
            self.bias_radps + self.drift_radps
        } else {
            self.bias_radps
        };
        theta_dot_radps + bias + self.noise.sample(&mut self.rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noiseless() -> SensorConfig {
        SensorConfig {
            gyro_sigma_degps: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn encoder_quantizes_at_one_count_per_161th_radian() {
        let mut s = Sensors::new(&noiseless(), 0, &[0.0; 4]).unwrap();
        let q = 1.0 / 161.0;
        let mut steps = Vec::new();
        let mut prev = s.last_reading();
        // Sweep φ slowly over 10 counts, 0.1 count per tick.
        for k in 1..=100 {
            let phi = k as f64 * 0.1 * q;
            let r = s.read(&[phi, 0.0, 0.1 * q / 0.01, 0.0]);
            let n = (r.x_hat[0] / q).round();
            assert!(
                (r.x_hat[0] - n * q).abs() < 1e-15,
                "φ̂ = {} not on the grid",
                r.x_hat[0]
            );
            assert!((r.x_hat[0] - phi).abs() <= 0.5 * q + 1e-15);
            assert_eq!(r.counts[0], r.counts[1]);
            assert_eq!(r.counts[0] as f64, n);
            if r.counts != prev.counts {
                steps.push(r.x_hat[0] - prev.x_hat[0]);
                // One count over one tick: φ̂̇ = (1/161)/0.01 = 0.621 rad/s.
                assert!((r.x_hat[2] - q / 0.01).abs() < 1e-12, "{}", r.x_hat[2]);
            } else {
                assert_eq!(r.x_hat[2], 0.0);
            }
            prev = r;
        }
        assert_eq!(steps.len(), 10);
        assert!(steps.iter().all(|d| (d - q).abs() < 1e-15), "{steps:?}");
    }

    #[test]
    fn gyro_bias_makes_theta_hat_drift_at_the_bias_rate() {
        let cfg = SensorConfig {
            gyro_sigma_degps: 0.5,
            gyro_bias_degps: 2.0,
            ..Default::default()
        };
        let theta0 = 0.03;
        let mut s = Sensors::new(&cfg, 5, &[0.0, theta0, 0.0, 0.0]).unwrap();
        assert_eq!(s.last_reading().x_hat[1], theta0);
        let n = 1000; // 10 s at rest
        let mut r = s.last_reading();
        for _ in 0..n {
            r = s.read(&[0.0, theta0, 0.0, 0.0]);
        }
        let drift = r.x_hat[1] - theta0;
        let want = 2f64.to_radians() * 10.0;
        // Noise adds a random walk of σ·dt·√n = 1.6e-3 rad; the drift is 0.349 rad.
        assert!((drift - want).abs() < 5e-3, "drift {drift} vs {want}");
        let mean_gyro_offset = r.gyro_radps - 2f64.to_radians();
        assert!(mean_gyro_offset.abs() < 5.0 * 0.5f64.to_radians());
    }

    #[test]
    fn gyro_noise_has_the_configured_sigma_and_is_seeded() {
        let cfg = SensorConfig {
            gyro_sigma_degps: 1.0,
            ..Default::default()
        };
        let x = [0.0, 0.0, 0.0, 0.2];
        let read_all = |seed| {
            let mut s = Sensors::new(&cfg, seed, &x).unwrap();
            (0..10_000)
                .map(|_| s.read(&x).gyro_radps)
                .collect::<Vec<_>>()
        };
        let a = read_all(1);
        assert_eq!(a, read_all(1));
        assert_ne!(a, read_all(2));
        let var = a.iter().map(|g| (g - 0.2).powi(2)).sum::<f64>() / a.len() as f64;
        // Relative standard error of σ̂ at n = 10⁴: 0.7 %.
        assert!(
            (var.sqrt() / 1f64.to_radians() - 1.0).abs() < 0.03,
            "{}",
            var.sqrt()
        );
    }

    fn pitch(a: [i16; 2]) -> f64 {
        (a[0] as f64).atan2(a[1] as f64)
    }

    fn quiet_accel(mount_deg: f64, height_m: f64) -> Sensors {
        let cfg = SensorConfig {
            accel_sigma_g: 0.0,
            accel_mount_pitch_deg: mount_deg,
            imu_height_m: height_m,
            ..noiseless()
        };
        Sensors::new(&cfg, 0, &[0.0; 4]).unwrap()
    }

    #[test]
    fn the_accelerometer_at_rest_reads_gravity_at_the_mount_pitch() {
        let mut s = quiet_accel(8.45, 0.03);
        for theta in [-0.3, 0.0, 0.1, 0.5] {
            let a = s.accelerometer(&[0.0, theta, 0.0, 0.0], [0.0; 2]);
            let want = theta + 8.45f64.to_radians();
            // 1 g = 16 393 LSB: quantization moves the angle by < 1e-4 rad.
            assert!((pitch(a) - want).abs() < 1e-4, "{theta}: {}", pitch(a));
            let norm = (a[0] as f64).hypot(a[1] as f64) * ACCEL_G_PER_LSB;
            assert!((norm - 1.0).abs() < 1e-4, "{norm} g");
            let l = s.accelerometer_linearized(&[0.0, theta, 0.0, 0.0], [0.0; 2]);
            if theta == 0.0 {
                assert_eq!(l, a);
            }
        }
    }

    #[test]
    fn forward_acceleration_tilts_the_apparent_pitch_back() {
        // Upright, wheels accelerating forward at φ̈ = 50 rad/s² (r φ̈ = 2 m/s²): the
        // specific force leans forward, so the IMU reads a backward pitch
        // atan2(−r φ̈, g); an IMU d up the body adds d θ̈, and θ̇² pulls toward the axle.
        let mut s = quiet_accel(0.0, 0.0);
        let a = s.accelerometer(&[0.0, 0.0, 0.0, 0.0], [50.0, 0.0]);
        assert!(
            (pitch(a) - (-2.0f64).atan2(9.81)).abs() < 1e-4,
            "{}",
            pitch(a)
        );
        let mut s = quiet_accel(0.0, 0.05);
        let a = s.accelerometer(&[0.0, 0.0, 0.0, 3.0], [0.0, -40.0]);
        let g = 1.0 / ACCEL_G_PER_LSB;
        assert!((a[0] as f64 - 0.05 * 40.0 / 9.81 * g).abs() <= 1.0, "{a:?}");
        assert!(
            (a[1] as f64 - (1.0 - 0.05 * 9.0 / 9.81) * g).abs() <= 1.0,
            "{a:?}"
        );
    }

    #[test]
    fn the_linearised_accelerometer_is_the_first_order_of_the_nonlinear_one() {
        let mut s = quiet_accel(8.45, 0.03);
        for (x, q) in [
            ([0.0, 0.002, 0.3, 0.01], [2.0, -3.0]),
            ([0.0, -0.004, 0.0, -0.02], [-1.0, 4.0]),
        ] {
            let (n, l) = (s.accelerometer(&x, q), s.accelerometer_linearized(&x, q));
            for i in 0..2 {
                // Second-order terms (θ·r φ̈, θ², d θ̇²) are below 2e-4 g here.
                assert!((n[i] - l[i]).abs() <= 4, "{x:?} {q:?}: {n:?} vs {l:?}");
            }
        }
    }

    #[test]
    fn the_new_sensors_draw_from_their_own_streams() {
        let base = SensorConfig {
            gyro_sigma_degps: 0.5,
            accel_sigma_g: 0.0,
            ..Default::default()
        };
        let on = SensorConfig {
            accel_sigma_g: 0.05,
            encoder_sigma_counts: 0.4,
            ..base
        };
        let x = |k: usize| [k as f64 * 1e-3, 0.01, 0.1, 0.02 * (k as f64 * 0.1).sin()];
        let (mut a, mut b) = (
            Sensors::new(&base, 9, &x(0)).unwrap(),
            Sensors::new(&on, 9, &x(0)).unwrap(),
        );
        let mut jittered = 0;
        for k in 1..2000 {
            let (ra, rb) = (a.read(&x(k)), b.read(&x(k)));
            // The gyro draws are the same bits; the encoder jitter moves some counts.
            assert_eq!(ra.gyro_radps.to_bits(), rb.gyro_radps.to_bits(), "tick {k}");
            jittered += (ra.counts != rb.counts) as usize;
            a.accelerometer(&x(k), [0.0; 2]);
            b.accelerometer(&x(k), [0.0; 2]);
        }
        assert!(jittered > 100, "{jittered}");
    }

    #[test]
    fn the_gyro_bias_walks_at_the_configured_intensity() {
        let cfg = SensorConfig {
            gyro_bias_walk_degps_per_sqrt_s: 0.1,
            ..noiseless()
        };
        let mut s = Sensors::new(&cfg, 4, &[0.0; 4]).unwrap();
        let n = 40_000;
        let mut prev = s.gyro_bias_radps();
        let mut sq = 0.0;
        for _ in 0..n {
            let r = s.read(&[0.0; 4]);
            let b = s.gyro_bias_radps();
            assert_eq!(
                r.gyro_radps, b,
                "the gyro reads the bias at rest without noise"
            );
            sq += (b - prev).powi(2);
            prev = b;
        }
        // Step σ = 0.1°/s·√0.01 = 0.01°/s; its estimate's relative error is 1/√(2n) = 0.35 %.
        let step = (sq / n as f64).sqrt().to_degrees();
        assert!((step / 0.01 - 1.0).abs() < 0.02, "{step}");
    }
}
