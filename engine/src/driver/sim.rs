//! The simulated driver: poise-control's `SimulatedRobot` (nonlinear or linear plant with
//! the sensor model) behind the driver interface. The robot produces the raw measurement
//! the firmware sends (encoders, gyro, accelerometer, board time) and the driver turns it
//! into x̂ with the same estimator the serial driver runs ([`super::estimator`]), then adds
//! `sim.measurement_noise_deg` (noise on what the controller reads, not on the plant).
//! `read` returns the estimate at the end of the previous period; `write` holds the
//! command over the next one, steps the plant and estimates, like a real robot between
//! two ticks. With `sim.estimate = "ideal"` x̂ is the true state instead (pitch offset and
//! measurement noise included), and the raw measurement is still recorded.
//! The robot's plant, motor and sensors take `[sim.plant]`'s physical parameters
//! ([`Config::plant_params`]); nothing else does.

use super::estimator::loop_estimator;
use super::{Driver, DriverError, Reading};
use crate::config::{Config, EstimateKind, PlantKind};
use poise_control::estimator::LoopEstimator;
use poise_control::sim::{self, SimConfig, SimulatedRobot};

/// The simulated Balboa (poise-control's plant and sensor models) behind the driver interface.
pub struct SimDriver {
    robot: SimulatedRobot,
    /// None with `sim.estimate = "ideal"`.
    estimator: Option<LoopEstimator>,
    x_hat: [f64; 4],
}

impl SimDriver {
    /// The simulation `cfg.sim` describes, estimated as `cfg.estimator` says.
    ///
    /// # Errors
    /// [`DriverError::Sim`] when poise-control refuses the plant, [`DriverError::Estimator`]
    /// when it refuses the estimator's constants.
    pub fn new(cfg: &Config) -> Result<SimDriver, DriverError> {
        let s = &cfg.sim;
        let sc = SimConfig {
            plant: match s.plant.kind {
                PlantKind::Nonlinear => sim::PlantKind::Nonlinear,
                PlantKind::Linear => sim::PlantKind::Linear,
            },
            // The robot's own parameters (`[sim.plant]`); the estimator below, like the
            // designs, keeps the model's.
            params: cfg.plant_params(),
            seed: s.seed,
            reaction_torque: s.reaction_torque,
            disturbance_sigma_nm: s.disturbance_nm,
            dt_s: 1.0 / cfg.loop_.rate_hz,
            theta0_deg: s.theta0_deg,
            linear_noise_sigma_deg: s.process_noise_deg,
            measurement_noise_deg: s.measurement_noise_deg,
            pitch_offset_deg: s.pitch_offset_deg,
            estimate: match s.estimate {
                EstimateKind::Sensors => sim::Estimate::Sensors,
                EstimateKind::Ideal => sim::Estimate::Ideal,
            },
            counts_per_rad: s.encoder_ticks_per_rad,
            gyro_sigma_degps: s.gyro_noise_dps,
            gyro_bias_degps: s.gyro_bias_dps,
            gyro_bias_walk_degps_per_sqrt_s: s.gyro_bias_walk_dps_per_sqrt_s,
            accel_sigma_g: s.accel_noise_g,
            accel_bias_g: s.accel_bias_g,
            imu_height_m: s.imu_height_m,
            encoder_sigma_counts: s.encoder_jitter_counts,
            input_delay_s: s.input_delay_ms * 1e-3,
            ..SimConfig::default()
        };
        let robot = SimulatedRobot::new(&sc).map_err(DriverError::Sim)?;
        let estimator = match s.estimate {
            EstimateKind::Sensors => {
                let mut e = loop_estimator(cfg).map_err(DriverError::Estimator)?;
                e.reset(Some(start_pitch_rad(cfg)));
                Some(e)
            }
            EstimateKind::Ideal => None,
        };
        let mut d = SimDriver {
            robot,
            estimator,
            x_hat: [0.0; 4],
        };
        d.estimate();
        Ok(d)
    }

    /// x̂ from the robot's newest raw measurement.
    fn estimate(&mut self) {
        self.x_hat = match &mut self.estimator {
            None => self.robot.reading().x_hat,
            Some(e) => {
                let x = e.update(&self.robot.raw_measurement());
                let n = self.robot.measurement_noise();
                std::array::from_fn(|i| x[i] + n[i])
            }
        };
    }
}

/// Where θ̂ starts in simulation \[rad\]: the robot is picked up at rest at θ₀, and θ̂
/// starts where its accelerometer, without noise, puts it (θ₀ plus the mounting offset
/// `sim.pitch_offset_deg`, minus the configured pitch zero), as the historical simulated
/// estimate did. (The serial driver starts at the first frame's accelerometer pitch.)
pub fn start_pitch_rad(cfg: &Config) -> f64 {
    (cfg.sim.theta0_deg + cfg.sim.pitch_offset_deg - cfg.driver.pitch_zero_deg).to_radians()
}

impl Driver for SimDriver {
    fn read(&mut self, _tick: u64) -> Reading {
        Reading {
            x: self.x_hat,
            x_true: self.robot.true_state(),
            age_ticks: 0,
            raw: self.robot.raw_measurement(),
        }
    }

    fn write(&mut self, u_v: f64, armed: bool) {
        // Disarmed means the H-bridge is off: no torque at all, not even friction compensation.
        let u = if armed { u_v } else { 0.0 };
        if let Some(e) = &mut self.estimator {
            e.command(u);
        }
        self.robot.step(u);
        self.estimate();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::PlantKey;

    fn true_states(cfg: &Config, ticks: u64) -> Vec<[f64; 4]> {
        let mut d = SimDriver::new(cfg).unwrap();
        (0..ticks)
            .map(|k| {
                d.write(0.3, true);
                d.read(k).x_true
            })
            .collect()
    }

    #[test]
    fn the_robot_takes_sim_plant() {
        let cfg = Config::default();
        let nominal = true_states(&cfg, 30);
        let mut heavy = cfg.clone();
        heavy.sim.plant.overrides.set(PlantKey::MP, 0.4);
        let h = true_states(&heavy, 30);
        assert_ne!(nominal[0], h[0]);
        assert!(
            (nominal[29][1] - h[29][1]).abs() > 1e-4,
            "{:?} vs {:?}",
            nominal[29],
            h[29]
        );
        // An override at the nominal value is the nominal robot, bit for bit.
        let mut same = cfg.clone();
        same.sim.plant.overrides.set(PlantKey::MP, 0.316);
        assert_eq!(true_states(&same, 30), nominal);
        // The linear plant takes it too.
        let mut lin = cfg.clone();
        lin.sim.plant.kind = PlantKind::Linear;
        lin.sim.process_noise_deg = 0.0;
        let mut lin_heavy = lin.clone();
        lin_heavy.sim.plant.overrides.set(PlantKey::L, 0.03);
        assert_ne!(true_states(&lin, 30), true_states(&lin_heavy, 30));
    }
}
