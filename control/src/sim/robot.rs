//! A whole simulated Balboa: plant + motor + sensors, one call per tick.

use crate::c2d::c2d;
use crate::error::Result;
use crate::estimator::RawMeasurement;
use crate::model::BalboaParams;
use crate::sim::linear::LinearPlant;
use crate::sim::motor::MotorModel;
use crate::sim::noise::{MEASUREMENT_STREAM, gaussian, require, seeded_rng};
use crate::sim::nonlinear::{NonlinearPlant, NonlinearPlantConfig};
use crate::sim::sensors::{SensorConfig, SensorReading, Sensors};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Which plant model a [`SimulatedRobot`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlantKind {
    /// The nonlinear wheel–pendulum ([`NonlinearPlant`]).
    #[default]
    Nonlinear,
    /// The ZOH discretization of `BalboaParams::model()` ([`LinearPlant`]) behind the same
    /// motor model: no floor, a fall diverges.
    Linear,
}

/// What the controller's state estimate x̂ is made from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Estimate {
    /// The robot's sensors and firmware estimate ([`Sensors`]): quantized encoders with
    /// φ̂̇ a one-tick difference, gyro with θ̂ integrated.
    #[default]
    Sensors,
    /// The true state, as a simulation of the model with full state measurement has it
    /// (measurement noise, if any, still added). The sensors still run, for the raw fields.
    Ideal,
}

/// A simulated robot's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Plant model.
    pub plant: PlantKind,
    /// Physical and motor parameters (SI units, motor constants in V).
    pub params: BalboaParams,
    /// Seed of every random draw (plant and sensors use separate streams of it).
    pub seed: u64,
    /// Tick length \[s\]; the command is held over a tick.
    pub dt_s: f64,
    /// RK4 sub-steps per tick of the nonlinear plant.
    pub substeps: usize,
    /// Initial pitch \[deg\]; the robot starts at rest with φ = 0.
    pub theta0_deg: f64,
    /// Nonlinear plant: motor reaction torque on the body, see [`NonlinearPlantConfig`].
    pub reaction_torque: bool,
    /// Nonlinear plant: |θ| where the body lies on the floor \[rad\].
    pub floor_rad: f64,
    /// Half-width of the motor's static-friction band \[rad/s\] (see [`MotorModel`]).
    pub stiction_speed_radps: f64,
    /// Nonlinear plant: σ of the disturbance torque on the body, held per tick \[N m\].
    pub disturbance_sigma_nm: f64,
    /// Linear plant: σ of the additive process noise per tick \[deg\], as σ·π/180 on angles
    /// \[rad\] and rates \[rad/s\] alike. It enters the dynamics: it moves the plant.
    pub linear_noise_sigma_deg: f64,
    /// Either plant: σ of white Gaussian noise on the estimate x̂ the controller reads
    /// \[deg\], as σ·π/180 on angles \[rad\] and rates \[rad/s\] alike. It does not move the
    /// plant, only what the controller believes; the true state stays clean.
    pub measurement_noise_deg: f64,
    /// What x̂ is made from.
    pub estimate: Estimate,
    /// Zero error of the measured pitch \[deg\]: θ̂ = θ + offset, as an IMU not mounted at
    /// the balance point gives. The robot then balances with θ̂ at the offset and the
    /// wheels off by −K₂/K₁ times it (the reference run shows 8.5°).
    pub pitch_offset_deg: f64,
    /// Encoder resolution \[counts/rad\].
    pub counts_per_rad: f64,
    /// Gyro white-noise σ \[deg/s\].
    pub gyro_sigma_degps: f64,
    /// Gyro bias \[deg/s\].
    pub gyro_bias_degps: f64,
    /// Random walk of the gyro bias \[deg/s per √s\] (0: constant bias).
    pub gyro_bias_walk_degps_per_sqrt_s: f64,
    /// Accelerometer white noise per axis \[g\].
    pub accel_sigma_g: f64,
    /// Accelerometer bias \[x, z\] \[g\].
    pub accel_bias_g: [f64; 2],
    /// Distance of the IMU from the axle along the body axis \[m\].
    pub imu_height_m: f64,
    /// Gaussian jitter on the encoder count before rounding \[counts\] (0: none).
    pub encoder_sigma_counts: f64,
    /// Dead time between the command and the motors \[s\] (0: none): a command given at a
    /// tick starts acting this long later, as a loop that computes u some time after its
    /// sensors were sampled. Whole ticks shift the command; a fraction of one holds the
    /// previous command for that part of the tick.
    pub input_delay_s: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        let plant = NonlinearPlantConfig::default();
        let sensors = SensorConfig::default();
        Self {
            plant: PlantKind::Nonlinear,
            params: plant.params,
            seed: 0,
            dt_s: plant.dt_s,
            substeps: plant.substeps,
            theta0_deg: 0.0,
            reaction_torque: plant.reaction_torque,
            floor_rad: plant.floor_rad,
            stiction_speed_radps: plant.stiction_speed_radps,
            disturbance_sigma_nm: plant.disturbance_sigma_nm,
            linear_noise_sigma_deg: 0.0,
            measurement_noise_deg: 0.0,
            estimate: Estimate::Sensors,
            pitch_offset_deg: 0.0,
            counts_per_rad: sensors.counts_per_rad,
            gyro_sigma_degps: sensors.gyro_sigma_degps,
            gyro_bias_degps: sensors.gyro_bias_degps,
            gyro_bias_walk_degps_per_sqrt_s: sensors.gyro_bias_walk_degps_per_sqrt_s,
            accel_sigma_g: sensors.accel_sigma_g,
            accel_bias_g: sensors.accel_bias_g,
            imu_height_m: sensors.imu_height_m,
            encoder_sigma_counts: sensors.encoder_sigma_counts,
            input_delay_s: 0.0,
        }
    }
}

impl SimConfig {
    /// The nonlinear plant's part of this configuration (used when `plant` is
    /// [`PlantKind::Nonlinear`]).
    pub fn nonlinear_plant(&self) -> NonlinearPlantConfig {
        NonlinearPlantConfig {
            params: self.params,
            dt_s: self.dt_s,
            substeps: self.substeps,
            reaction_torque: self.reaction_torque,
            floor_rad: self.floor_rad,
            stiction_speed_radps: self.stiction_speed_radps,
            disturbance_sigma_nm: self.disturbance_sigma_nm,
            seed: self.seed,
        }
    }

    /// The sensor model's configuration; the accelerometer is mounted at the pitch offset
    /// (the IMU reads θ + `pitch_offset_deg`, as the estimate x̂ does).
    pub fn sensors(&self) -> SensorConfig {
        SensorConfig {
            counts_per_rad: self.counts_per_rad,
            gyro_sigma_degps: self.gyro_sigma_degps,
            gyro_bias_degps: self.gyro_bias_degps,
            gyro_bias_walk_degps_per_sqrt_s: self.gyro_bias_walk_degps_per_sqrt_s,
            accel_sigma_g: self.accel_sigma_g,
            accel_bias_g: self.accel_bias_g,
            imu_height_m: self.imu_height_m,
            accel_mount_pitch_deg: self.pitch_offset_deg,
            encoder_sigma_counts: self.encoder_sigma_counts,
            wheel_radius_m: self.params.r_m,
            g_mps2: self.params.g_mps2,
            dt_s: self.dt_s,
        }
    }
}

/// The plant inside a [`SimulatedRobot`].
#[derive(Debug, Clone)]
pub enum Plant {
    /// The nonlinear wheel–pendulum ([`PlantKind::Nonlinear`]).
    Nonlinear(NonlinearPlant),
    /// The linear discrete plant ([`PlantKind::Linear`]).
    Linear(LinearPlant),
}

impl Plant {
    /// The plant's true state \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub fn state(&self) -> [f64; 4] {
        match self {
            Plant::Nonlinear(p) => p.state(),
            Plant::Linear(p) => p.state(),
        }
    }
}

/// Plant, motor and sensors. Each [`SimulatedRobot::step`] holds the motor voltage over one
/// tick and returns the sensors' reading at its end; [`SimulatedRobot::reading`] is the
/// newest one, so a driver reads, computes u, steps.
///
/// With [`PlantKind::Linear`] the voltage goes through the same motor model (saturation,
/// b·φ̇, friction, at the true φ̇ of the tick's start) and the model voltage a·τ drives
/// x⁺ = A_d x + B_d (a·τ) + n: a controller that compensates b·φ̇ + c·sgn(φ̇) sees the
/// linear model, as on the nonlinear plant.
#[derive(Debug, Clone)]
pub struct SimulatedRobot {
    plant: Plant,
    motor: MotorModel,
    sensors: Sensors,
    estimate: Estimate,
    pitch_offset_rad: f64,
    /// Measurement noise on x̂, and its own random stream.
    noise: Normal<f64>,
    rng: ChaCha8Rng,
    reading: SensorReading,
    /// The measurement noise drawn onto the newest reading's x̂.
    noise_drawn: [f64; 4],
    raw: RawMeasurement,
    /// Linear plant: rows 3–4 of the continuous (A, B), \[φ̈, θ̈\] = a x + b v, and the model
    /// voltage of the last tick, for the linearised accelerometer.
    lin_acc: ([[f64; 4]; 2], [f64; 2]),
    lin_v: f64,
    tick: u64,
    /// Tick length \[µs\], for the board time.
    dt_us: f64,
    /// The input delay: the last commands, newest at `delay_head` (allocated once; 0 V
    /// before the first), the whole ticks of delay, and the nonlinear plant's sub-steps
    /// (or for the linear plant 1) of the fraction: the old command's share of a tick.
    delay_line: Box<[f64]>,
    delay_head: usize,
    delay_ticks: usize,
    delay_split: usize,
}

impl SimulatedRobot {
    /// The robot of `cfg`, at rest with θ = `theta0_deg` and φ = 0, sensors and estimate
    /// reset there (tick 0).
    ///
    /// # Errors
    ///
    /// [`ControlError::InvalidParameter`](crate::ControlError::InvalidParameter), naming the
    /// value, for `theta0_deg` beyond the floor, `pitch_offset_deg` beyond ±45, a negative
    /// `measurement_noise_deg`, or an invalid plant, motor or sensor parameter (see
    /// [`NonlinearPlant::new`], [`LinearPlant::new`], [`MotorModel::new`], [`Sensors::new`]);
    /// any error of [`c2d`] for the linear plant.
    pub fn new(cfg: &SimConfig) -> Result<Self> {
        require(
            cfg.theta0_deg.abs() <= cfg.floor_rad.to_degrees(),
            "theta0_deg",
            cfg.theta0_deg,
            "within the floor",
        )?;
        let x0 = [0.0, cfg.theta0_deg.to_radians(), 0.0, 0.0];
        let motor = MotorModel::new(&cfg.params, cfg.stiction_speed_radps)?;
        let plant = match cfg.plant {
            PlantKind::Nonlinear => {
                Plant::Nonlinear(NonlinearPlant::new(&cfg.nonlinear_plant(), x0)?)
            }
            PlantKind::Linear => {
                require(cfg.dt_s > 0.0, "dt_s", cfg.dt_s, "positive")?;
                let d = c2d(&cfg.params.model(), cfg.dt_s)?;
                Plant::Linear(LinearPlant::new(
                    &d,
                    cfg.linear_noise_sigma_deg,
                    cfg.seed,
                    x0,
                )?)
            }
        };
        require(
            cfg.input_delay_s.is_finite() && (0.0..=1.0).contains(&cfg.input_delay_s),
            "input_delay_s",
            cfg.input_delay_s,
            "within 0 to 1 s",
        )?;
        let mut plant = plant;
        let delay = cfg.input_delay_s / cfg.dt_s;
        // A delay within a microsecond of whole ticks is whole ticks.
        let mut delay_ticks = (delay + 1e-6 / cfg.dt_s).floor();
        let frac = (delay - delay_ticks).max(0.0);
        let delay_split = match &mut plant {
            Plant::Nonlinear(p) => {
                let n = (frac * p.substeps() as f64).round() as usize;
                if n == p.substeps() {
                    delay_ticks += 1.0;
                    0
                } else {
                    n
                }
            }
            Plant::Linear(p) if frac * cfg.dt_s > 1e-6 => {
                let m = cfg.params.model();
                p.set_input_split(
                    &c2d(&m, frac * cfg.dt_s)?,
                    &c2d(&m, (1.0 - frac) * cfg.dt_s)?,
                );
                1
            }
            Plant::Linear(_) => 0,
        };
        let delay_ticks = delay_ticks as usize;
        let sensors = Sensors::new(&cfg.sensors(), cfg.seed, &x0)?;
        require(
            cfg.pitch_offset_deg.abs() <= 45.0,
            "pitch_offset_deg",
            cfg.pitch_offset_deg,
            "within ±45",
        )?;
        require(
            cfg.measurement_noise_deg >= 0.0,
            "measurement_noise_deg",
            cfg.measurement_noise_deg,
            ">= 0",
        )?;
        let mut robot = Self {
            plant,
            motor,
            sensors,
            estimate: cfg.estimate,
            pitch_offset_rad: cfg.pitch_offset_deg.to_radians(),
            noise: gaussian(
                cfg.measurement_noise_deg.to_radians(),
                "measurement noise sigma [rad]",
            )?,
            rng: seeded_rng(cfg.seed, MEASUREMENT_STREAM),
            reading: SensorReading {
                counts: [0; 2],
                gyro_radps: 0.0,
                x_hat: [0.0; 4],
            },
            noise_drawn: [0.0; 4],
            raw: RawMeasurement::default(),
            lin_acc: {
                let m = cfg.params.model();
                (
                    [
                        [m.a[(2, 0)], m.a[(2, 1)], m.a[(2, 2)], m.a[(2, 3)]],
                        [m.a[(3, 0)], m.a[(3, 1)], m.a[(3, 2)], m.a[(3, 3)]],
                    ],
                    [m.b[2], m.b[3]],
                )
            },
            lin_v: 0.0,
            tick: 0,
            dt_us: cfg.dt_s * 1e6,
            delay_line: vec![0.0; delay_ticks + 2].into_boxed_slice(),
            delay_head: 0,
            delay_ticks,
            delay_split,
        };
        robot.reading = robot.measured(robot.sensors.last_reading(), x0);
        robot.raw = robot.raw_of(robot.reading, x0, true);
        Ok(robot)
    }

    /// The raw measurement of a reading: counts (wrapping to the wire's i32), gyro, and
    /// the accelerometer sampled now (at rest if `at_rest`, the robot held by hand).
    fn raw_of(&mut self, r: SensorReading, x: [f64; 4], at_rest: bool) -> RawMeasurement {
        let accel = match &self.plant {
            _ if at_rest => self.sensors.accelerometer(&x, [0.0; 2]),
            Plant::Nonlinear(p) => {
                let q_ddot = p.accelerations();
                self.sensors.accelerometer(&x, q_ddot)
            }
            Plant::Linear(_) => {
                let (a, b) = self.lin_acc;
                let q_ddot: [f64; 2] = std::array::from_fn(|i| {
                    a[i][0] * x[0]
                        + a[i][1] * x[1]
                        + a[i][2] * x[2]
                        + a[i][3] * x[3]
                        + b[i] * self.lin_v
                });
                self.sensors.accelerometer_linearized(&x, q_ddot)
            }
        };
        RawMeasurement {
            // Board time of the tick's end, wrapping like the firmware's micros().
            time_us: (self.tick as f64 * self.dt_us).round() as u64 as u32,
            encoder_counts: [r.counts[0] as i32, r.counts[1] as i32],
            gyro_radps: r.gyro_radps,
            accel_lsb: accel,
        }
    }

    /// The sensors' reading (x̂ the true `x` if the estimate is ideal) with the pitch
    /// offset and measurement noise on x̂. The sensors keep their own clean copy, so
    /// neither accumulates in the integrated θ̂.
    fn measured(&mut self, mut r: SensorReading, x: [f64; 4]) -> SensorReading {
        if self.estimate == Estimate::Ideal {
            r.x_hat = x;
        }
        r.x_hat[1] += self.pitch_offset_rad;
        for (v, n) in r.x_hat.iter_mut().zip(&mut self.noise_drawn) {
            *n = self.noise.sample(&mut self.rng);
            *v += *n;
        }
        r
    }

    /// One tick with motor voltage `u_v` \[V\] held; returns the reading at the tick's end.
    pub fn step(&mut self, u_v: f64) -> SensorReading {
        let (u_old, u_new) = self.delayed(u_v);
        let split = self.delay_split;
        let x = match &mut self.plant {
            Plant::Nonlinear(p) if split > 0 => p.step_split(u_old, u_new, split),
            Plant::Nonlinear(p) => p.step(u_new),
            Plant::Linear(p) => {
                let w = p.state()[2];
                let v = self.motor.model_voltage_v(u_new, w);
                self.lin_v = v;
                if split > 0 {
                    let v_old = self.motor.model_voltage_v(u_old, w);
                    p.step_split(v_old, v)
                } else {
                    p.step(v)
                }
            }
        };
        let clean = self.sensors.read(&x);
        self.reading = self.measured(clean, x);
        self.tick += 1;
        self.raw = self.raw_of(clean, x, false);
        self.reading
    }

    /// Push command `u_v` into the delay line; the commands that act over this tick:
    /// (the one before, for the delay's fraction of a tick; the one for the rest).
    fn delayed(&mut self, u_v: f64) -> (f64, f64) {
        let n = self.delay_line.len();
        self.delay_head = (self.delay_head + 1) % n;
        self.delay_line[self.delay_head] = u_v;
        let back = |k: usize| self.delay_line[(self.delay_head + n - k) % n];
        (back(self.delay_ticks + 1), back(self.delay_ticks))
    }

    /// The newest raw measurement, in the form of the firmware's SENSOR frame: the
    /// reading's counts and gyro, the accelerometer, and the board time (tick × Δt).
    pub fn raw_measurement(&self) -> RawMeasurement {
        self.raw
    }

    /// The white noise drawn onto the newest reading's x̂ (`measurement_noise_deg`): what
    /// a driver that estimates from [`raw_measurement`](Self::raw_measurement) itself adds
    /// to its estimate, so the controller reads the same noise either way.
    pub fn measurement_noise(&self) -> [f64; 4] {
        self.noise_drawn
    }

    /// The gyro's true bias now \[rad/s\] (constant part plus walk).
    pub fn gyro_bias_radps(&self) -> f64 {
        self.sensors.gyro_bias_radps()
    }

    /// The newest sensor reading (at reset, before any step: the reset reading).
    pub fn reading(&self) -> SensorReading {
        self.reading
    }

    /// The plant's true state \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub fn true_state(&self) -> [f64; 4] {
        self.plant.state()
    }

    /// The plant, to reach what the robot does not forward (such as
    /// [`NonlinearPlant::on_floor`]).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Ticks stepped since construction.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// One tick in the hand: the tick (and the board time) advances with the robot held
    /// at rest at `x`, the sensors sampling it (accelerometer at rest), as a hand holds it
    /// on the bench before it is armed. The estimate restarts at `x` like [`reset`].
    ///
    /// [`reset`]: SimulatedRobot::reset
    pub fn hold(&mut self, x: [f64; 4]) -> SensorReading {
        self.tick += 1;
        self.reset(x)
    }

    /// Pick the robot up: put the plant at `x` and restart the estimate there. The random
    /// sequences carry on, they are not re-seeded.
    pub fn reset(&mut self, x: [f64; 4]) -> SensorReading {
        match &mut self.plant {
            Plant::Nonlinear(p) => p.set_state(x),
            Plant::Linear(p) => p.set_state(x),
        }
        if let Plant::Nonlinear(p) = &mut self.plant {
            p.hold();
        }
        self.lin_v = 0.0;
        // Commands given before the pick-up do not reach the motors after it.
        self.delay_line.fill(0.0);
        let clean = self.sensors.reset(&self.plant.state());
        self.reading = self.measured(clean, self.plant.state());
        self.raw = self.raw_of(clean, self.plant.state(), true);
        self.reading
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DT_S, place};
    use nalgebra::DMatrix;
    use num_complex::Complex64;

    /// K from discrete placement of exp(Δt·p), p the Bessel-4 set scaled to t_s = 0.6 s.
    fn bessel_k() -> [f64; 4] {
        let d = c2d(&BalboaParams::default().model(), DT_S).unwrap();
        let poles: Vec<Complex64> = [
            (-4.016, 5.072),
            (-4.016, -5.072),
            (-5.528, 1.655),
            (-5.528, -1.655),
        ]
        .iter()
        .map(|&(re, im)| (Complex64::new(re, im) / 0.6 * DT_S).exp())
        .collect();
        let k: DMatrix<f64> = place(&d.a, &d.b, &poles).unwrap();
        [k[0], k[1], k[2], k[3]]
    }

    fn control(k: &[f64; 4], x_hat: &[f64; 4], p: &BalboaParams) -> f64 {
        let fb: f64 = -(0..4).map(|i| k[i] * x_hat[i]).sum::<f64>();
        let sgn = if x_hat[2] > 0.0 {
            1.0
        } else if x_hat[2] < 0.0 {
            -1.0
        } else {
            0.0
        };
        fb + p.motor_b_v_per_radps * x_hat[2] + p.motor_c_v * sgn
    }

    struct Run {
        theta_max_after_settling_deg: f64,
        theta_rms_deg: f64,
        phi_max_rad: f64,
        u_max_v: f64,
    }

    fn balance(cfg: &SimConfig, seconds: f64, settle_s: f64) -> Run {
        let k = bessel_k();
        let mut robot = SimulatedRobot::new(cfg).unwrap();
        let n = (seconds / DT_S).round() as usize;
        let n_settle = (settle_s / DT_S).round() as usize;
        let (mut theta_max, mut sum_sq, mut phi_max, mut u_max) = (0.0f64, 0.0, 0.0f64, 0.0f64);
        for i in 0..n {
            let u = control(&k, &robot.reading().x_hat, &cfg.params);
            robot.step(u);
            let x = robot.true_state();
            if i >= n_settle {
                theta_max = theta_max.max(x[1].abs());
                sum_sq += x[1] * x[1];
                phi_max = phi_max.max(x[0].abs());
                u_max = u_max.max(u.abs());
            }
        }
        Run {
            theta_max_after_settling_deg: theta_max.to_degrees(),
            theta_rms_deg: (sum_sq / (n - n_settle) as f64).sqrt().to_degrees(),
            phi_max_rad: phi_max,
            u_max_v: u_max,
        }
    }

    fn noisy(plant: PlantKind) -> SimConfig {
        SimConfig {
            plant,
            seed: 2024,
            theta0_deg: 3.0,
            gyro_sigma_degps: 0.5,
            disturbance_sigma_nm: 2e-3,
            linear_noise_sigma_deg: 0.01,
            ..Default::default()
        }
    }

    #[test]
    fn bessel_gain_has_the_reference_sign() {
        let k = bessel_k();
        assert!(k.iter().all(|v| *v < 0.0), "{k:?}");
    }

    #[test]
    fn bessel_placement_balances_the_nonlinear_robot_with_sensor_noise() {
        // Motor without Coulomb friction (c = 0; saturation and back-EMF b·φ̇ stay, b is
        // compensated by the law): the reference design holds |θ| well inside 5°.
        let mut cfg = noisy(PlantKind::Nonlinear);
        cfg.params.motor_c_v = 0.0;
        let r = balance(&cfg, 32.0, 2.0);
        eprintln!(
            "nonlinear, c = 0: max|θ| {:.3}°, rms θ {:.3}°, max|φ| {:.3} rad, max|u| {:.2} V",
            r.theta_max_after_settling_deg, r.theta_rms_deg, r.phi_max_rad, r.u_max_v
        );
        assert!(r.theta_max_after_settling_deg < 5.0);
        assert!(r.phi_max_rad < 1.0, "wandered off: {}", r.phi_max_rad);
    }

    #[test]
    fn coulomb_friction_drives_a_limit_cycle_but_the_robot_stays_up() {
        // With c = 0.4 V the compensation c·sgn(φ̂̇) switches a tick or two after the wheel
        // reverses (speed from one-count differences, u held over the tick): the mismatch
        // lowers the loop gain at small amplitudes and the loop settles into a limit cycle
        // of about ±9° at ≈1.5 Hz. Measured: max|θ| 9.98°, rms 5.98° (seed 2024).
        let r = balance(&noisy(PlantKind::Nonlinear), 32.0, 2.0);
        eprintln!(
            "nonlinear, c = 0.4 V: max|θ| {:.3}°, rms θ {:.3}°, max|φ| {:.3} rad, max|u| {:.2} V",
            r.theta_max_after_settling_deg, r.theta_rms_deg, r.phi_max_rad, r.u_max_v
        );
        assert!(r.theta_max_after_settling_deg < 12.0);
        assert!((3.0..9.0).contains(&r.theta_rms_deg), "{}", r.theta_rms_deg);
        assert!(r.phi_max_rad < 2.0, "wandered off: {}", r.phi_max_rad);
    }

    #[test]
    fn reaction_torque_tames_the_friction_limit_cycle() {
        let cfg = SimConfig {
            reaction_torque: true,
            ..noisy(PlantKind::Nonlinear)
        };
        let r = balance(&cfg, 32.0, 2.0);
        eprintln!(
            "nonlinear, reaction torque: max|θ| {:.3}°, rms θ {:.3}°, max|φ| {:.3} rad, max|u| {:.2} V",
            r.theta_max_after_settling_deg, r.theta_rms_deg, r.phi_max_rad, r.u_max_v
        );
        assert!(r.theta_rms_deg < 2.5, "{}", r.theta_rms_deg);
        assert!(r.theta_max_after_settling_deg < 8.0);
    }

    #[test]
    fn bessel_placement_balances_the_linear_robot() {
        let r = balance(&noisy(PlantKind::Linear), 32.0, 2.0);
        eprintln!(
            "linear: max|θ| {:.3}°, rms θ {:.3}°, max|φ| {:.3} rad, max|u| {:.2} V",
            r.theta_max_after_settling_deg, r.theta_rms_deg, r.phi_max_rad, r.u_max_v
        );
        assert!(r.theta_max_after_settling_deg < 5.0);
        assert!(r.phi_max_rad < 2.0, "wandered off: {}", r.phi_max_rad);
    }

    #[test]
    fn without_control_the_robot_falls_and_lies_on_the_floor() {
        let cfg = SimConfig {
            theta0_deg: 3.0,
            ..Default::default()
        };
        let mut robot = SimulatedRobot::new(&cfg).unwrap();
        for _ in 0..200 {
            robot.step(0.0);
        }
        let x = robot.true_state();
        assert_eq!((x[1], x[3]), (1.5, 0.0));
        // The gyro-integrated estimate follows the fall (noise 0.2°/s, no bias).
        // Rectangular integration loses part of the last tick's rate at impact.
        assert!(
            (robot.reading().x_hat[1] - 1.5).abs() < 0.1,
            "{:?}",
            robot.reading()
        );
    }

    fn trajectory(cfg: &SimConfig) -> Vec<(SensorReading, [f64; 4])> {
        let k = bessel_k();
        let mut robot = SimulatedRobot::new(cfg).unwrap();
        (0..300)
            .map(|_| {
                let u = control(&k, &robot.reading().x_hat, &cfg.params);
                (robot.step(u), robot.true_state())
            })
            .collect()
    }

    fn bits(t: &[(SensorReading, [f64; 4])]) -> Vec<u64> {
        t.iter()
            .flat_map(|(r, x)| {
                r.x_hat
                    .iter()
                    .chain(x)
                    .chain([r.gyro_radps].iter())
                    .map(|v| v.to_bits())
                    .chain(r.counts.iter().map(|c| *c as u64))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    #[test]
    fn same_seed_same_closed_loop_bit_for_bit_on_both_plants() {
        for kind in [PlantKind::Nonlinear, PlantKind::Linear] {
            let cfg = noisy(kind);
            let a = bits(&trajectory(&cfg));
            assert_eq!(a, bits(&trajectory(&cfg)), "{kind:?}");
            let other = SimConfig { seed: 2025, ..cfg };
            assert_ne!(a, bits(&trajectory(&other)), "{kind:?}");
        }
    }

    #[test]
    fn an_input_delay_of_d_ticks_shifts_the_applied_command_by_d_ticks() {
        for plant in [PlantKind::Linear, PlantKind::Nonlinear] {
            let cfg = SimConfig {
                plant,
                theta0_deg: 1.0,
                ..SimConfig::default()
            };
            let d = 3;
            let mut now = SimulatedRobot::new(&cfg).unwrap();
            let mut late = SimulatedRobot::new(&SimConfig {
                input_delay_s: d as f64 * cfg.dt_s,
                ..cfg
            })
            .unwrap();
            let u: Vec<f64> = (0..40).map(|k| ((k * 7 % 11) as f64 - 5.0) * 0.3).collect();
            for k in 0..u.len() {
                // The delayed robot is given u[k] at tick k; it must move as the prompt
                // one given u[k - d] (0 V before the first command).
                late.step(u[k]);
                now.step(if k >= d { u[k - d] } else { 0.0 });
                assert_eq!(late.true_state(), now.true_state(), "{plant:?} tick {k}");
            }
            assert!(
                now.true_state()[2].abs() > 0.0,
                "the commands moved the wheels"
            );
        }
    }

    #[test]
    fn half_a_tick_of_input_delay_lies_between_none_and_a_whole_tick() {
        for plant in [PlantKind::Linear, PlantKind::Nonlinear] {
            let cfg = SimConfig {
                plant,
                ..SimConfig::default()
            };
            let wheel_rate = |delay_ticks: f64| {
                let mut r = SimulatedRobot::new(&SimConfig {
                    input_delay_s: delay_ticks * cfg.dt_s,
                    ..cfg
                })
                .unwrap();
                // A 3 V step at tick 0: the wheel speed one tick later.
                r.step(3.0);
                r.true_state()[2]
            };
            let (w0, w_half, w1) = (wheel_rate(0.0), wheel_rate(0.5), wheel_rate(1.0));
            assert_eq!(w1, 0.0, "{plant:?}: a whole tick late, nothing yet");
            assert!(w0 > w_half && w_half > 0.0, "{plant:?}: {w0} {w_half} {w1}");
        }
    }

    #[test]
    fn reset_restarts_the_estimate_at_the_true_state() {
        let mut robot = SimulatedRobot::new(&noisy(PlantKind::Nonlinear)).unwrap();
        for _ in 0..300 {
            robot.step(0.0);
        }
        let r = robot.reset([0.0, 0.02, 0.0, 0.0]);
        assert_eq!(r.x_hat[1], 0.02);
        assert_eq!(r.counts, [0, 0]);
        assert_eq!(robot.true_state(), [0.0, 0.02, 0.0, 0.0]);
    }

    #[test]
    fn measurement_noise_is_on_the_estimate_only() {
        // The same seed and the same open-loop input with and without measurement noise:
        // the plants move identically, the estimates differ by white noise of σ = 0.5°.
        let base = SimConfig {
            plant: PlantKind::Nonlinear,
            seed: 11,
            theta0_deg: 1.0,
            ..Default::default()
        };
        let noisy_cfg = SimConfig {
            measurement_noise_deg: 0.5,
            ..base
        };
        let (mut clean, mut noisy) = (
            SimulatedRobot::new(&base).unwrap(),
            SimulatedRobot::new(&noisy_cfg).unwrap(),
        );
        let n = 20_000;
        let mut sums = [0.0f64; 4];
        let mut sq = [0.0f64; 4];
        for k in 0..n {
            let u = 0.5 * (k as f64 * 0.05).sin();
            let (a, b) = (clean.step(u), noisy.step(u));
            assert_eq!(clean.true_state(), noisy.true_state(), "tick {k}");
            for i in 0..4 {
                let d = b.x_hat[i] - a.x_hat[i];
                sums[i] += d;
                sq[i] += d * d;
            }
            assert_eq!(a.counts, b.counts);
            assert_eq!(a.gyro_radps, b.gyro_radps);
        }
        for i in 0..4 {
            let mean = sums[i] / n as f64;
            let std = (sq[i] / n as f64 - mean * mean).sqrt().to_degrees();
            // 20 000 draws: the sample σ is within 2 % of 0.5 and the mean near 0.
            assert!((std - 0.5).abs() < 0.01, "state {i}: σ = {std}°");
            assert!(mean.to_degrees().abs() < 0.02, "state {i}: mean {mean}");
        }
        assert!(
            SimulatedRobot::new(&SimConfig {
                measurement_noise_deg: -1.0,
                ..base
            })
            .is_err()
        );
    }

    #[test]
    fn a_pitch_offset_shifts_the_wheels_by_k2_over_k1_times_it() {
        // At rest the plant needs θ = 0 and u = 0, so −K·(φ, θ + b, 0, 0) = 0 puts the
        // wheels at φ = −K₂/K₁·b while the estimate reads θ̂ = b.
        let b_deg = 5.0;
        let mut cfg = SimConfig {
            plant: PlantKind::Linear,
            pitch_offset_deg: b_deg,
            gyro_sigma_degps: 0.0,
            ..Default::default()
        };
        cfg.params.motor_c_v = 0.0;
        let k = bessel_k();
        let mut robot = SimulatedRobot::new(&cfg).unwrap();
        assert!((robot.reading().x_hat[1] - b_deg.to_radians()).abs() < 1e-15);
        // Means over the last 20 s: the encoder's counts keep a small limit cycle going.
        let (mut phi, mut theta, mut theta_hat) = (0.0, 0.0, 0.0);
        for i in 0..3000 {
            let u = control(&k, &robot.reading().x_hat, &cfg.params);
            robot.step(u);
            if i >= 1000 {
                phi += robot.true_state()[0] / 2000.0;
                theta += robot.true_state()[1] / 2000.0;
                theta_hat += robot.reading().x_hat[1].to_degrees() / 2000.0;
            }
        }
        let want = -k[1] / k[0] * b_deg.to_radians();
        assert!(
            (phi - want).abs() < 0.01 * want.abs(),
            "φ = {phi} vs {want}"
        );
        assert!(theta.abs() < 1e-3, "θ = {theta}");
        assert!((theta_hat - b_deg).abs() < 0.05, "θ̂ = {theta_hat}°");
        assert!(
            SimulatedRobot::new(&SimConfig {
                pitch_offset_deg: 60.0,
                ..cfg
            })
            .is_err()
        );
    }

    /// FNV-1a over the trajectory's bits: a fingerprint of the whole closed loop.
    fn fingerprint(cfg: &SimConfig) -> u64 {
        bits(&trajectory(cfg))
            .iter()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, v| {
                (h ^ v).wrapping_mul(0x0000_0100_0000_01b3)
            })
    }

    /// Taken at commit 283720d (before the accelerometer).
    const GOLDEN: [u64; 3] = [0x96274abcac04c82f, 0x06467102d6ed6f34, 0x5ce66fc12cbf00f1];

    #[test]
    fn the_default_sensor_model_is_unchanged_by_the_accelerometer() {
        // Fingerprints of `trajectory` taken before the accelerometer, the bias walk and
        // the encoder jitter existed: with those at their defaults every bit is the same.
        let got = [
            fingerprint(&noisy(PlantKind::Nonlinear)),
            fingerprint(&noisy(PlantKind::Linear)),
            fingerprint(&SimConfig {
                pitch_offset_deg: 8.45,
                gyro_bias_degps: 0.3,
                measurement_noise_deg: 0.1,
                ..noisy(PlantKind::Nonlinear)
            }),
        ];
        eprintln!("fingerprints {got:#x?}");
        assert_eq!(got, GOLDEN);
    }

    #[test]
    fn the_raw_measurement_has_the_sensor_frame_form_on_both_plants() {
        for kind in [PlantKind::Nonlinear, PlantKind::Linear] {
            let cfg = SimConfig {
                pitch_offset_deg: 8.45,
                accel_sigma_g: 0.0,
                ..noisy(kind)
            };
            let k = bessel_k();
            let mut robot = SimulatedRobot::new(&cfg).unwrap();
            assert_eq!(robot.raw_measurement().time_us, 0);
            let (mut err, n) = (0.0, 2000);
            for tick in 1..=n {
                let u = control(&k, &robot.reading().x_hat, &cfg.params);
                let r = robot.step(u);
                let m = robot.raw_measurement();
                assert_eq!(m.time_us, tick * 10_000);
                assert_eq!(m.encoder_counts, [r.counts[0] as i32, r.counts[1] as i32]);
                assert_eq!(m.gyro_radps, r.gyro_radps);
                // Apparent pitch = θ + mount − (r φ̈)/g: on average over the run the
                // wheel's acceleration averages out.
                err += m.accel_pitch_rad() - robot.true_state()[1] - 8.45f64.to_radians();
            }
            let mean = (err / n as f64).to_degrees();
            assert!(
                mean.abs() < 0.5,
                "{kind:?}: mean accelerometer pitch error {mean}°"
            );
            // Held in the hand, the accelerometer reads the mount pitch exactly.
            robot.hold([0.0; 4]);
            let m = robot.raw_measurement();
            assert_eq!(m.time_us, (n + 1) * 10_000);
            assert!((m.accel_pitch_rad() - 8.45f64.to_radians()).abs() < 1e-4);
        }
    }
}
