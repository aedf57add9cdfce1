//! The wheel–pendulum in (φ, θ) with its full trigonometric terms.
//!
//! With absolute wheel angle φ and pitch θ, the Lagrangian gives
//! `E(θ) q̈ = [Q_φ + m_p r l sinθ θ̇², Q_θ + m_p g l sinθ]`, E(θ) = `BalboaParams::mass_matrix`.
//! The motor torque enters as the generalized force `[τ, 0]`, as in DESIGN.md's linear
//! model, so the plant linearizes about upright to exactly `BalboaParams::model()` (input
//! a·τ). Physically the stator's reaction acts on the body too, `[τ, −τ]`; the
//! `reaction_torque` option turns that on (A unchanged, B = E⁻¹\[1, −1\]ᵀ/a).

use crate::error::{ControlError, Result};
use crate::model::BalboaParams;
use crate::sim::motor::MotorModel;
use crate::sim::noise::{PLANT_STREAM, gaussian, require, seeded_rng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Everything the nonlinear plant needs besides its initial state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NonlinearPlantConfig {
    /// Physical and motor parameters.
    pub params: BalboaParams,
    /// Tick length \[s\]; the command is held over a tick.
    pub dt_s: f64,
    /// RK4 sub-steps per tick (≥ 1).
    pub substeps: usize,
    /// Apply the motor's reaction torque to the body: generalized force \[τ, −τ\] instead of
    /// the reference model's \[τ, 0\].
    pub reaction_torque: bool,
    /// |θ| where the body lies on the floor \[rad\]; there θ stops and θ̇ is set to 0.
    pub floor_rad: f64,
    /// Half-width of the motor's static-friction band in wheel speed \[rad/s\]
    /// (see [`MotorModel`]).
    pub stiction_speed_radps: f64,
    /// Standard deviation of a disturbance torque on the body (generalized force \[0, d\])
    /// \[N m\], drawn once per tick and held over it. 0 switches process noise off.
    pub disturbance_sigma_nm: f64,
    /// Seed of the disturbance sequence.
    pub seed: u64,
}

impl Default for NonlinearPlantConfig {
    fn default() -> Self {
        Self {
            params: BalboaParams::default(),
            dt_s: crate::DT_S,
            substeps: 10,
            reaction_torque: false,
            floor_rad: 1.5,
            stiction_speed_radps: 0.05,
            disturbance_sigma_nm: 0.0,
            seed: 0,
        }
    }
}

/// The parts of the model the RK4 stages read, apart from the mutable noise state.
#[derive(Debug, Clone, Copy)]
struct Mechanics {
    params: BalboaParams,
    mrl: f64,
    mgl: f64,
    reaction_torque: bool,
    floor_rad: f64,
}

impl Mechanics {
    /// ẋ for motor torque `tau_nm` and body disturbance `body_nm`.
    fn derivative(&self, x: &[f64; 4], tau_nm: f64, body_nm: f64) -> [f64; 4] {
        let [_, theta, phi_dot, theta_dot] = *x;
        let (s, c) = theta.sin_cos();
        let q_phi = tau_nm;
        let q_theta = body_nm - if self.reaction_torque { tau_nm } else { 0.0 };
        let f_phi = q_phi + self.mrl * s * theta_dot * theta_dot;
        let f_theta = q_theta + self.mgl * s;
        let e = self.params.mass_matrix(theta);
        debug_assert_eq!(e.m12, self.mrl * c);
        let det = e.m11 * e.m22 - e.m12 * e.m21;
        let phi_ddot = (e.m22 * f_phi - e.m12 * f_theta) / det;
        let theta_ddot = (e.m11 * f_theta - e.m21 * f_phi) / det;
        // On the floor and pressed into it: the contact force takes the θ equation, θ̈ = 0,
        // and the wheels alone carry the φ equation, E₁₁ φ̈ = Q_φ.
        if theta.abs() >= self.floor_rad && theta * theta_dot >= 0.0 && theta * theta_ddot >= 0.0 {
            return [phi_dot, 0.0, q_phi / e.m11, 0.0];
        }
        [phi_dot, theta_dot, phi_ddot, theta_ddot]
    }
}

#[derive(Debug, Clone, Copy)]
enum Drive {
    Voltage(f64),
    Torque(f64),
}

/// The nonlinear Balboa: rigid wheel–pendulum, motor model, floor, optional disturbance.
///
/// Each tick of `dt_s` is integrated by `substeps` classic RK4 steps with the command held;
/// the motor torque is re-evaluated from the stage's wheel speed (back-EMF, friction) in
/// every RK4 stage. After each sub-step |θ| is clamped to `floor_rad` and a θ̇ into the
/// floor is zeroed, so a fall ends lying still like the real logs (the wheels can still
/// turn).
#[derive(Debug, Clone)]
pub struct NonlinearPlant {
    mech: Mechanics,
    motor: MotorModel,
    x: [f64; 4],
    h_s: f64,
    substeps: usize,
    disturbance: Normal<f64>,
    rng: ChaCha8Rng,
    /// The drive and body disturbance of the last tick, held until the next: what the
    /// accelerometer feels at the sampling instant.
    drive: Drive,
    body_nm: f64,
}

fn axpy(x: &[f64; 4], h: f64, k: &[f64; 4]) -> [f64; 4] {
    [
        x[0] + h * k[0],
        x[1] + h * k[1],
        x[2] + h * k[2],
        x[3] + h * k[3],
    ]
}

impl NonlinearPlant {
    /// The plant of `cfg`, started at `x0` = \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    ///
    /// # Errors
    ///
    /// [`ControlError::InvalidParameter`], naming the value, for `dt_s` ≤ 0, `substeps` = 0,
    /// `floor_rad` outside (0, π), a negative `disturbance_sigma_nm`, a negative mass,
    /// length, inertia or gravity, a singular mass matrix, invalid motor parameters (see
    /// [`MotorModel::new`]) or an initial θ beyond the floor; [`ControlError::NonFinite`]
    /// for a non-finite `x0`.
    pub fn new(cfg: &NonlinearPlantConfig, x0: [f64; 4]) -> Result<Self> {
        require(cfg.dt_s > 0.0, "dt_s", cfg.dt_s, "positive")?;
        if cfg.substeps == 0 {
            return Err(ControlError::InvalidParameter(
                "substeps = 0, need at least one RK4 step per tick".into(),
            ));
        }
        require(
            cfg.floor_rad > 0.0 && cfg.floor_rad < std::f64::consts::PI,
            "floor_rad",
            cfg.floor_rad,
            "in (0, π)",
        )?;
        require(
            cfg.disturbance_sigma_nm >= 0.0,
            "disturbance_sigma_nm",
            cfg.disturbance_sigma_nm,
            ">= 0",
        )?;
        let p = cfg.params;
        for (v, what) in [
            (p.m_p_kg, "m_p [kg]"),
            (p.m_w_kg, "m_w [kg]"),
            (p.l_m, "l [m]"),
            (p.r_m, "r [m]"),
            (p.i_p_kgm2, "I_p [kg m²]"),
            (p.i_w_kgm2, "I_w [kg m²]"),
            (p.g_mps2, "g [m/s²]"),
        ] {
            require(v >= 0.0, what, v, ">= 0")?;
        }
        // det E(θ) ≥ det E(0) > 0 for every θ; check it once.
        let e0 = p.mass_matrix(0.0);
        require(
            e0.m11 * e0.m22 - e0.m12 * e0.m21 > 0.0,
            "det E(0)",
            e0.m11 * e0.m22 - e0.m12 * e0.m21,
            "positive (inertias too small)",
        )?;
        if !x0.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("initial state"));
        }
        require(
            x0[1].abs() <= cfg.floor_rad,
            "initial θ [rad]",
            x0[1],
            "within the floor",
        )?;
        Ok(Self {
            mech: Mechanics {
                params: p,
                mrl: p.m_p_kg * p.r_m * p.l_m,
                mgl: p.m_p_kg * p.g_mps2 * p.l_m,
                reaction_torque: cfg.reaction_torque,
                floor_rad: cfg.floor_rad,
            },
            motor: MotorModel::new(&p, cfg.stiction_speed_radps)?,
            x: x0,
            h_s: cfg.dt_s / cfg.substeps as f64,
            substeps: cfg.substeps,
            disturbance: gaussian(cfg.disturbance_sigma_nm, "disturbance_sigma_nm")?,
            rng: seeded_rng(cfg.seed, PLANT_STREAM),
            drive: Drive::Torque(0.0),
            body_nm: 0.0,
        })
    }

    /// One tick with motor voltage `u_v` \[V\] held; returns the new state
    /// \[φ, θ, φ̇, θ̇\]. A non-finite voltage gives no torque (see [`MotorModel::torque_nm`]).
    pub fn step(&mut self, u_v: f64) -> [f64; 4] {
        self.advance(Drive::Voltage(u_v), Drive::Voltage(u_v), 0)
    }

    /// One tick whose command changes within it: `u_old_v` \[V\] held for the first
    /// `old_substeps` RK4 sub-steps, `u_new_v` for the rest (an input delay of a fraction of
    /// a tick); `old_substeps` = 0 is [`step`](Self::step) with `u_new_v`.
    pub fn step_split(&mut self, u_old_v: f64, u_new_v: f64, old_substeps: usize) -> [f64; 4] {
        self.advance(
            Drive::Voltage(u_old_v),
            Drive::Voltage(u_new_v),
            old_substeps,
        )
    }

    /// Sub-steps per tick.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// One tick with motor torque `tau_nm` \[N m\] held, bypassing the motor model (no
    /// saturation, back-EMF or friction); a non-finite torque is taken as 0.
    pub fn step_torque(&mut self, tau_nm: f64) -> [f64; 4] {
        let d = Drive::Torque(if tau_nm.is_finite() { tau_nm } else { 0.0 });
        self.advance(d, d, 0)
    }

    /// One tick: `first` drives the first `split` sub-steps, `drive` the rest.
    fn advance(&mut self, first: Drive, drive: Drive, split: usize) -> [f64; 4] {
        let body_nm = self.disturbance.sample(&mut self.rng);
        let mech = self.mech;
        let motor = self.motor;
        let f = |x: &[f64; 4], drive: Drive| {
            let tau = match drive {
                Drive::Voltage(u) => motor.torque_nm(u, x[2]),
                Drive::Torque(t) => t,
            };
            mech.derivative(x, tau, body_nm)
        };
        self.drive = drive;
        self.body_nm = body_nm;
        let h = self.h_s;
        let mut x = self.x;
        for i in 0..self.substeps {
            let d = if i < split { first } else { drive };
            let f = |x: &[f64; 4]| f(x, d);
            let k1 = f(&x);
            let k2 = f(&axpy(&x, 0.5 * h, &k1));
            let k3 = f(&axpy(&x, 0.5 * h, &k2));
            let k4 = f(&axpy(&x, h, &k3));
            for i in 0..4 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            if x[1].abs() >= mech.floor_rad {
                x[1] = mech.floor_rad.copysign(x[1]);
                if x[1] * x[3] > 0.0 {
                    x[3] = 0.0;
                }
            }
        }
        self.x = x;
        x
    }

    /// ẋ of the mechanics alone at `x` for motor torque `tau_nm` \[N m\], no disturbance
    /// (floor contact included). For linearization and for checking the model.
    pub fn derivative(&self, x: &[f64; 4], tau_nm: f64) -> [f64; 4] {
        self.mech.derivative(x, tau_nm, 0.0)
    }

    /// The state \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub fn state(&self) -> [f64; 4] {
        self.x
    }

    /// \[φ̈, θ̈\] now, under the last tick's command and disturbance still held (floor
    /// contact included): the body's acceleration at the sampling instant, for the
    /// accelerometer. Before the first step and after [`NonlinearPlant::hold`], no drive.
    pub fn accelerations(&self) -> [f64; 2] {
        let tau = match self.drive {
            Drive::Voltage(u) => self.motor.torque_nm(u, self.x[2]),
            Drive::Torque(t) => t,
        };
        let d = self.mech.derivative(&self.x, tau, self.body_nm);
        [d[2], d[3]]
    }

    /// Forget the held drive and disturbance (the robot is picked up): the next
    /// [`NonlinearPlant::accelerations`] sees none until the next step.
    pub fn hold(&mut self) {
        self.drive = Drive::Torque(0.0);
        self.body_nm = 0.0;
    }

    /// Put the plant at `x` (θ clamped to the floor; the noise sequence carries on).
    pub fn set_state(&mut self, x: [f64; 4]) {
        self.x = x;
        self.x[1] = x[1].clamp(-self.mech.floor_rad, self.mech.floor_rad);
    }

    /// True when the body lies on the floor.
    pub fn on_floor(&self) -> bool {
        self.x[1].abs() >= self.mech.floor_rad
    }

    /// The motor model that turns the commanded voltage into torque.
    pub fn motor(&self) -> &MotorModel {
        &self.motor
    }

    /// Tick length \[s\].
    pub fn dt_s(&self) -> f64 {
        self.h_s * self.substeps as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::StateSpace;
    use nalgebra::{DMatrix, Vector2};

    fn plant(reaction_torque: bool) -> NonlinearPlant {
        let cfg = NonlinearPlantConfig {
            reaction_torque,
            ..Default::default()
        };
        NonlinearPlant::new(&cfg, [0.0; 4]).unwrap()
    }

    /// Central-difference Jacobians of ẋ = f(x, v/a) at upright rest, v = a·τ the model input.
    fn linearize(p: &NonlinearPlant) -> StateSpace {
        let a_v = p.motor().a_v_per_nm;
        let h = 1e-6;
        let mut a = DMatrix::zeros(4, 4);
        for j in 0..4 {
            let mut xp = [0.0; 4];
            let mut xm = [0.0; 4];
            xp[j] = h;
            xm[j] = -h;
            let (fp, fm) = (p.derivative(&xp, 0.0), p.derivative(&xm, 0.0));
            for i in 0..4 {
                a[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let (fp, fm) = (
            p.derivative(&[0.0; 4], h / a_v),
            p.derivative(&[0.0; 4], -h / a_v),
        );
        let b = DMatrix::from_fn(4, 1, |i, _| (fp[i] - fm[i]) / (2.0 * h));
        StateSpace { a, b }
    }

    fn assert_close(got: &DMatrix<f64>, want: &DMatrix<f64>, what: &str) {
        for (g, w) in got.iter().zip(want.iter()) {
            assert!(
                (g - w).abs() <= 1e-6 * w.abs().max(1.0),
                "{what}: {g} vs {w}\n{got}{want}"
            );
        }
    }

    #[test]
    fn linearizes_to_the_reference_model() {
        let lin = linearize(&plant(false));
        let model = BalboaParams::default().model();
        assert_close(&lin.a, &model.a, "A");
        assert_close(&lin.b, &model.b, "B");
    }

    #[test]
    fn reaction_torque_changes_only_b() {
        let p = BalboaParams::default();
        let lin = linearize(&plant(true));
        let model = p.model();
        assert_close(&lin.a, &model.a, "A");
        let e_inv = p.mass_matrix(0.0).try_inverse().unwrap();
        let bb = e_inv * Vector2::new(1.0, -1.0) / p.motor_a_v_per_nm;
        let want = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, bb[0], bb[1]]);
        assert_close(&lin.b, &want, "B");
        // For the report: B = [0, 0, 402.8, −409.5]ᵀ instead of [0, 0, 273.0, −129.8]ᵀ.
        assert!(
            (bb[0] - 402.8).abs() < 0.1 && (bb[1] + 409.5).abs() < 0.1,
            "{bb}"
        );
    }

    #[test]
    fn free_fall_grows_at_the_unstable_pole_and_stops_on_the_floor() {
        let mut p = plant(false);
        let theta0 = 1e-3;
        p.set_state([0.0, theta0, 0.0, 0.0]);
        let lambda = BalboaParams::default().model().a[(3, 1)].sqrt(); // √149.57 = 12.23 1/s
        let mut t = 0.0;
        let mut landed_at = None;
        for _ in 0..200 {
            let x = p.step_torque(0.0);
            t += 0.01;
            if x[1] < 0.02 {
                // Linear regime: θ(t) = θ₀ cosh(λ t) from rest, the wheels rolling back.
                let want = theta0 * (lambda * t).cosh();
                assert!(
                    (x[1] - want).abs() < 2e-3 * want,
                    "t = {t}: {} vs {want}",
                    x[1]
                );
                assert!(x[0] < 0.0, "wheels roll opposite to the lean: φ = {}", x[0]);
            }
            if landed_at.is_none() && p.on_floor() {
                landed_at = Some(t);
            }
            if landed_at.is_some() {
                assert_eq!(x[1], 1.5);
                assert_eq!(x[3], 0.0);
            }
        }
        // cosh(λ t) = 1500 at t = 0.65 s; the nonlinear tail adds a little.
        let t_land = landed_at.expect("the body reaches the floor");
        assert!((0.65..0.9).contains(&t_land), "landed at {t_land} s");
    }

    #[test]
    fn falls_backwards_and_friction_stops_the_wheels_on_the_floor() {
        let mut p = plant(false);
        p.set_state([0.0, -0.05, 0.0, 0.0]);
        let mut x = p.state();
        for _ in 0..300 {
            x = p.step(0.0);
        }
        assert!(p.on_floor());
        assert_eq!(x[1], -1.5);
        assert_eq!(x[3], 0.0);
        assert!(x[2].abs() <= 0.05, "wheel speed on the floor: {}", x[2]);
    }

    fn trajectory(seed: u64) -> Vec<[f64; 4]> {
        let cfg = NonlinearPlantConfig {
            disturbance_sigma_nm: 2e-3,
            seed,
            ..Default::default()
        };
        let mut p = NonlinearPlant::new(&cfg, [0.0, 0.01, 0.0, 0.0]).unwrap();
        (0..150)
            .map(|k| p.step(2.0 * (k as f64 * 0.2).sin()))
            .collect()
    }

    #[test]
    fn same_seed_same_trajectory_bit_for_bit() {
        let a = trajectory(11);
        let b = trajectory(11);
        let c = trajectory(12);
        assert!(
            a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        assert!(a.iter().zip(&c).any(|(x, y)| x != y));
    }

    #[test]
    fn rk4_converges_with_substeps() {
        // Halving the sub-step of a 4th-order method cuts the error about 16-fold.
        let run = |substeps| {
            let cfg = NonlinearPlantConfig {
                substeps,
                ..Default::default()
            };
            let mut p = NonlinearPlant::new(&cfg, [0.0, 0.1, 0.0, 0.0]).unwrap();
            for _ in 0..20 {
                p.step_torque(0.01);
            }
            p.state()[1]
        };
        let (t2, t4, t64) = (run(2), run(4), run(64));
        let ratio = (t2 - t64).abs() / (t4 - t64).abs();
        assert!((10.0..22.0).contains(&ratio), "error ratio {ratio}");
    }

    #[test]
    fn bad_config_is_rejected() {
        let cfg = NonlinearPlantConfig {
            substeps: 0,
            ..Default::default()
        };
        assert!(NonlinearPlant::new(&cfg, [0.0; 4]).is_err());
        let e = NonlinearPlant::new(&NonlinearPlantConfig::default(), [0.0, 2.0, 0.0, 0.0])
            .unwrap_err();
        assert!(e.to_string().contains("initial θ"), "{e}");
    }
}
