//! The motor model: drive voltage to wheel torque, with back-EMF and friction.

use crate::error::Result;
use crate::model::BalboaParams;
use crate::sim::noise::require;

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
    /// [`ControlError::InvalidParameter`](crate::ControlError::InvalidParameter), naming the parameter, when a ≤ 0, b < 0, c < 0,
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
