//! Deterministic plant simulation: a linear discrete plant, the nonlinear wheel–pendulum,
//! the robot's sensors, and [`SimulatedRobot`] which ties them together for the daemon's
//! simulated driver.
//!
//! Every random draw comes from a `ChaCha8Rng` seeded by the caller, so one seed gives a
//! bit-identical trajectory on every run and platform. The per-tick calls (`step`,
//! `measure`, `read`) allocate nothing, take no lock and do not block: all state is in
//! fixed-size arrays and nalgebra's stack matrices, and any `DMatrix` is converted once at
//! construction (tests/alloc.rs counts the allocations of `step`).

mod linear;
mod nonlinear;
mod robot;
mod sensors;

pub use linear::LinearPlant;
pub use nonlinear::{NonlinearPlant, NonlinearPlantConfig};
pub use robot::{Estimate, Plant, PlantKind, SimConfig, SimulatedRobot};
pub use sensors::{
    ACCEL_G_PER_LSB, DEFAULT_ACCEL_SIGMA_G, GYRO_DPS_PER_LSB, SensorConfig, SensorReading, Sensors,
};

use crate::error::{ControlError, Result};
use crate::model::BalboaParams;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::Normal;

/// ChaCha stream of the plant's noise; the sensors use [`SENSOR_STREAM`] and the
/// measurement noise on x̂ [`MEASUREMENT_STREAM`], so parts built from the same seed draw
/// independent sequences.
const PLANT_STREAM: u64 = 0;
const SENSOR_STREAM: u64 = 1;
const MEASUREMENT_STREAM: u64 = 2;
/// Streams added with the accelerometer and the bias walk: new draws never shift old ones.
const GYRO_WALK_STREAM: u64 = 3;
const ACCEL_STREAM: u64 = 4;
const ENCODER_STREAM: u64 = 5;

fn seeded_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Zero-mean Gaussian with standard deviation `sigma`; σ = 0 is allowed and draws 0.
fn gaussian(sigma: f64, what: &str) -> Result<Normal<f64>> {
    Normal::new(0.0, sigma)
        .map_err(|e| ControlError::InvalidParameter(format!("{what} = {sigma}: {e}")))
}

fn require(ok: bool, what: &str, value: f64, rule: &str) -> Result<()> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ControlError::InvalidParameter(format!(
            "{what} = {value}, must be {rule}"
        )))
    }
}

/// The motor model of DESIGN.md, `u = a·τ + b·φ̇ + c·sgn(φ̇)`, solved for the torque.
///
/// The command saturates at ±`battery_v`. Below `stiction_speed_radps` the wheel is in the
/// static-friction band: friction takes up as much of the drive `u − b·φ̇` as it can, up to
/// `c`, so a drive with |u − b·φ̇| ≤ c gives τ = 0 and a larger one gives
/// τ = (u − b·φ̇ − c·sgn(u − b·φ̇))/a. This is continuous with the kinetic law at the edge of
/// the band for a drive in the direction of motion, and keeps the sub-steps from chattering
/// between ±c at φ̇ ≈ 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    /// Torque constant a: volts per newton metre of wheel torque \[V/(N m)\].
    pub a_v_per_nm: f64,
    /// Back-EMF constant b: volts per unit of wheel speed \[V/(rad/s)\].
    pub b_v_per_radps: f64,
    /// Coulomb friction offset c \[V\], also the breakaway drive.
    pub c_v: f64,
    /// Saturation of the command \[V\].
    pub battery_v: f64,
    /// Half-width of the static-friction band in wheel speed \[rad/s\].
    pub stiction_speed_radps: f64,
}

impl MotorModel {
    /// The motor of `params` (a, b, c and the battery voltage) with a static-friction band
    /// of half-width `stiction_speed_radps` \[rad/s\].
    ///
    /// # Errors
    ///
    /// [`ControlError::InvalidParameter`], naming the parameter, when a ≤ 0, b < 0, c < 0,
    /// the battery voltage ≤ 0, the band width < 0, or any of them is not finite.
    pub fn new(params: &BalboaParams, stiction_speed_radps: f64) -> Result<Self> {
        require(
            params.motor_a_v_per_nm > 0.0,
            "motor a [V/Nm]",
            params.motor_a_v_per_nm,
            "positive",
        )?;
        require(
            params.motor_b_v_per_radps >= 0.0,
            "motor b [V/(rad/s)]",
            params.motor_b_v_per_radps,
            ">= 0",
        )?;
        require(
            params.motor_c_v >= 0.0,
            "motor c [V]",
            params.motor_c_v,
            ">= 0",
        )?;
        require(
            params.battery_v > 0.0,
            "battery [V]",
            params.battery_v,
            "positive",
        )?;
        require(
            stiction_speed_radps >= 0.0,
            "stiction speed [rad/s]",
            stiction_speed_radps,
            ">= 0",
        )?;
        Ok(Self {
            a_v_per_nm: params.motor_a_v_per_nm,
            b_v_per_radps: params.motor_b_v_per_radps,
            c_v: params.motor_c_v,
            battery_v: params.battery_v,
            stiction_speed_radps,
        })
    }

    /// Motor torque \[N m\] for the command `u_v` \[V\] at wheel speed `phi_dot_radps`
    /// \[rad/s\]. A non-finite command gives no torque, as a driver that drops a bad frame
    /// would.
    pub fn torque_nm(&self, u_v: f64, phi_dot_radps: f64) -> f64 {
        let u = if u_v.is_finite() {
            u_v.clamp(-self.battery_v, self.battery_v)
        } else {
            0.0
        };
        let drive = u - self.b_v_per_radps * phi_dot_radps;
        let friction = if phi_dot_radps.abs() > self.stiction_speed_radps {
            self.c_v * crate::sgn(phi_dot_radps)
        } else {
            drive.clamp(-self.c_v, self.c_v)
        };
        (drive - friction) / self.a_v_per_nm
    }

    /// The model voltage a·τ \[V\] for the command `u_v` \[V\] at wheel speed
    /// `phi_dot_radps` \[rad/s\]: the input of [`BalboaParams::model`].
    pub fn model_voltage_v(&self, u_v: f64, phi_dot_radps: f64) -> f64 {
        self.a_v_per_nm * self.torque_nm(u_v, phi_dot_radps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motor() -> MotorModel {
        MotorModel::new(&BalboaParams::default(), 0.05).unwrap()
    }

    #[test]
    fn kinetic_friction_and_back_emf_are_taken_out() {
        let m = motor();
        // u = aτ + bφ̇ + c sgn φ̇ at φ̇ = 10 rad/s: 3 V − 1.9 V − 0.4 V = 0.7 V → 0.7/7.5 N m.
        assert!((m.torque_nm(3.0, 10.0) - 0.7 / 7.5).abs() < 1e-15);
        assert!((m.torque_nm(-3.0, -10.0) + 0.7 / 7.5).abs() < 1e-15);
        // Saturation at the battery voltage.
        assert!((m.torque_nm(100.0, 10.0) - (7.2 - 1.9 - 0.4) / 7.5).abs() < 1e-15);
        assert_eq!(m.torque_nm(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn static_friction_holds_below_breakaway() {
        let m = motor();
        assert_eq!(m.torque_nm(0.39, 0.0), 0.0);
        assert_eq!(m.torque_nm(-0.39, 0.01), 0.0);
        assert!((m.torque_nm(1.0, 0.0) - 0.6 / 7.5).abs() < 1e-15);
        assert!((m.torque_nm(-1.0, 0.0) + 0.6 / 7.5).abs() < 1e-15);
        // Just outside the band the kinetic law applies: friction opposes the motion.
        assert!((m.torque_nm(0.0, 0.06) - (-0.19 * 0.06 - 0.4) / 7.5).abs() < 1e-15);
    }

    #[test]
    fn invalid_motor_parameters_are_named() {
        let p = BalboaParams {
            motor_c_v: -0.1,
            ..BalboaParams::default()
        };
        let e = MotorModel::new(&p, 0.05).unwrap_err();
        assert!(e.to_string().contains("motor c"), "{e}");
    }
}
