//! The simulated driver: poise-control's `SimulatedRobot` (nonlinear or linear plant with
//! the sensor model) behind the driver interface. `read` returns the reading at the end of
//! the previous period; `write` holds the command over the next one and steps the plant,
//! like a real robot between two ticks.

use super::{Driver, DriverError, Reading};
use crate::config::{Config, EstimateKind, PlantKind};
use poise_control::sim::{self, SimConfig, SimulatedRobot};

/// The simulated Balboa (poise-control's plant and sensor models) behind the driver interface.
pub struct SimDriver {
    robot: SimulatedRobot,
}

impl SimDriver {
    /// The simulation `cfg.sim` describes.
    ///
    /// # Errors
    /// [`DriverError::Sim`] when poise-control refuses the plant.
    pub fn new(cfg: &Config) -> Result<SimDriver, DriverError> {
        let s = &cfg.sim;
        let sc = SimConfig {
            plant: match s.plant {
                PlantKind::Nonlinear => sim::PlantKind::Nonlinear,
                PlantKind::Linear => sim::PlantKind::Linear,
            },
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
            input_delay_s: s.input_delay_ms * 1e-3,
            ..SimConfig::default()
        };
        let robot = SimulatedRobot::new(&sc).map_err(DriverError::Sim)?;
        Ok(SimDriver { robot })
    }
}

impl Driver for SimDriver {
    fn read(&mut self, _tick: u64) -> Reading {
        Reading {
            x: self.robot.reading().x_hat,
            x_true: self.robot.true_state(),
            age_ticks: 0,
        }
    }

    fn write(&mut self, u_v: f64, armed: bool) {
        // Disarmed means the H-bridge is off: no torque at all, not even friction compensation.
        self.robot.step(if armed { u_v } else { 0.0 });
    }
}
