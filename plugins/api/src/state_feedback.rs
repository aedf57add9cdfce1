//! The state-feedback law every poise plugin runs (lqr, bessel, itae, dd differ only in how
//! they design K):
//!
//! `u = −K·(x − x_ref) + b·φ̇ + c·sgn(φ̇)`, `x_ref = [r, 0, 0, 0]`, `K = gains[0..4]`,
//!
//! with the friction compensation b, c from the create parameters. With `integral = true`
//! the state is augmented by x₅ = ∫(φ − r) dt, held by the instance ([`Integrator`]), and
//! K has five gains, K₅ the integral gain: `u = −K·(x − x_ref) − K₅·x₅ + b·φ̇ + c·sgn`.
//! That removes the steady-state error a constant disturbance (a pitch-zero error, a slope)
//! leaves a 4-state loop at.
//!
//! The integrator, per instance:
//! - it integrates with the forward-Euler row `x₅⁺ = x₅ + Δt·(φ − r)` after computing u
//!   (u uses x₅ of this tick), the loop the engine's validation checks;
//! - anti-windup by *conditional integration*: no integration on a tick whose command is
//!   at or beyond `u_max_v` when integrating would push it further out. Chosen over
//!   back-calculation because it needs nothing but the limit (back-calculation needs the
//!   applied, saturated u, which only the supervisor knows after adding the excitation
//!   and the switch transfer, plus a tracking time constant to tune), and it can never
//!   move x₅ away from where the unsaturated loop would settle;
//! - `reset` (the engine calls it at a controller switch and on every tick while disarmed,
//!   so on the tick that arms) sets x₅ = 0: it holds at 0 while the motors are off and
//!   starts from 0 when armed, and a switch from a 4-state controller starts it at 0;
//! - on a new gain set (another gain id) x₅ is rescaled by K₅,old/K₅,new so the integral
//!   term K₅·x₅ is continuous: a gain change puts no step on u from the integrator.

use crate::abi::{Gains, StepInput, StepReport};
use crate::export::{BoxError, Controller};
use crate::params::{ParamError, Params};

/// Motor viscous friction / back-EMF slope b [V/(rad/s)] (DESIGN.md).
pub const FRICTION_B_DEFAULT: f64 = 0.19;
/// Motor Coulomb friction offset c \[V\] (DESIGN.md).
pub const FRICTION_C_DEFAULT: f64 = 0.4;
/// Half-width of the band around φ̇ = 0 where sgn(φ̇) is taken as 0 [rad/s]. The reference
/// firmware quantises φ̇ to multiples of 1.25 rad/s, so on the robot this only means
/// sgn(0) = 0; in simulation it stops ±c chatter from numerically tiny wheel speeds.
pub const FRICTION_DEADBAND_DEFAULT_RAD_S: f64 = 0.1;

/// The create parameters of [`StateFeedback`] as JSON objects, without the brackets, so a
/// plugin can `concat!` its own parameters in front (see [`state_feedback_plugin!`]).
///
/// [`state_feedback_plugin!`]: crate::state_feedback_plugin
#[macro_export]
macro_rules! state_feedback_schema_entries {
    () => {
        r#"
 {"name":"friction","type":"bool","default":true,"unit":"","description":"friction compensation on/off (off sets b and c to 0)"},
 {"name":"friction_b","type":"f64","default":0.19,"unit":"V/(rad/s)","description":"viscous compensation b: adds b*phi_dot"},
 {"name":"friction_c","type":"f64","default":0.4,"unit":"V","description":"Coulomb compensation c: adds c*sgn"},
 {"name":"friction_deadband_rad_s","type":"f64","default":0.1,"unit":"rad/s","description":"|phi_dot| at or below this counts as standstill: sgn = 0"},
 {"name":"friction_sign","type":"string","default":"command","unit":"","description":"sign source of the c term: command = sgn of the uncompensated command, as the reference firmware did (default); wheel_rate = sgn(phi_dot) as DESIGN.md writes it, which lags a quantized wheel speed and limit-cycles"},
 {"name":"integral","type":"bool","default":false,"unit":"","description":"integral action: a fifth state x5 = integral of (phi - r) dt and five gains, K5 the integral gain"},
 {"name":"u_max_v","type":"f64","default":6.0,"unit":"V","description":"saturation limit the integrator's anti-windup assumes (conditional integration); the daemon fills in safety.u_max_v"}
"#
    };
}

/// The create parameters [`StateFeedback`] takes, as the vtable's `param_schema`.
pub const STATE_FEEDBACK_SCHEMA: &str = concat!("[", state_feedback_schema_entries!(), "]");

/// The create keys of [`StateFeedback`].
pub const KEYS: [&str; 7] = [
    "friction",
    "friction_b",
    "friction_c",
    "friction_deadband_rad_s",
    "friction_sign",
    "integral",
    "u_max_v",
];

/// The keys the law reads and a design does not: the friction compensation and the
/// saturation limit (`integral` is read by both: it decides the number of gains).
pub fn is_law_only_key(key: &str) -> bool {
    key.starts_with("friction") || key == "u_max_v"
}

/// Saturation limit the anti-windup assumes when the host does not fill in `u_max_v` \[V\]
/// (the daemon's default `safety.u_max_v`).
pub const U_MAX_DEFAULT_V: f64 = 6.0;

/// The integral state x₅ = ∫(φ − r) dt of one instance, and what it needs for
/// anti-windup and a bumpless gain change (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    /// The saturation limit of u \[V\] (anti-windup).
    pub u_max_v: f64,
    /// x₅ = ∫(φ − r) dt \[rad·s\].
    pub x_int_rad_s: f64,
    /// The id and K₅ of the gain set of the last step, to rescale x₅ on a change.
    last_gains: Option<(u64, f64)>,
}

impl Integrator {
    /// At rest (x₅ = 0), saturating at ±`u_max_v`.
    pub fn new(u_max_v: f64) -> Self {
        Self {
            u_max_v,
            x_int_rad_s: 0.0,
            last_gains: None,
        }
    }

    /// Keep K₅·x₅ continuous across a change of gain set to (`id`, `k5`).
    #[inline]
    fn follow_gains(&mut self, id: u64, k5: f64) {
        if let Some((last_id, last_k5)) = self.last_gains
            && last_id != id
        {
            // K₅ = 0 on either side: no integral term to keep; restart from 0.
            self.x_int_rad_s = if k5 != 0.0 && last_k5 != 0.0 {
                self.x_int_rad_s * last_k5 / k5
            } else {
                0.0
            };
        }
        self.last_gains = Some((id, k5));
    }

    /// Conditional integration of `error_rad` = φ − r over `dt_s`, given the command `u_v`
    /// of this tick and the integral gain `k5`: skipped when u is saturated and the
    /// integral term −K₅·x₅ would grow in u's direction.
    #[inline]
    fn integrate(&mut self, error_rad: f64, dt_s: f64, u_v: f64, k5: f64) {
        let du = -k5 * error_rad; // d(−K₅·x₅)/dt
        let saturated = u_v.abs() >= self.u_max_v;
        if saturated && du * u_v > 0.0 {
            return;
        }
        self.x_int_rad_s += dt_s * error_rad;
    }
}

/// What the sign of the Coulomb term follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrictionSign {
    /// sgn(φ̇) with the deadband (the law of DESIGN.md).
    WheelRate,
    /// sgn(−K·e + b·φ̇) (what the reference firmware's logs show: |u| ≥ c always).
    Command,
}

/// `u = −K·(x − x_ref) + b·φ̇ + c·sgn(φ̇)`; stateless, so `reset` is trivially bumpless.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateFeedback {
    /// Viscous compensation b [V/(rad/s)]: adds b·φ̇.
    pub friction_b: f64,
    /// Coulomb compensation c \[V\]: adds c·sgn.
    pub friction_c: f64,
    /// |φ̇| at or below this counts as standstill (sgn = 0) [rad/s].
    pub deadband_rad_s: f64,
    /// What the sign of the Coulomb term follows.
    pub sign: FrictionSign,
    /// Integral action (`integral = true`): five gains and the instance's x₅.
    pub integral: Option<Integrator>,
    /// What the last `step` computed, for [`Controller::report`].
    pub last: LastStep,
}

/// The report of the last step. Equal when bit-for-bit equal, so two laws that have not
/// stepped (NaN report) compare equal.
#[derive(Debug, Clone, Copy)]
pub struct LastStep(pub StepReport);

impl Default for LastStep {
    fn default() -> Self {
        Self(StepReport::UNKNOWN)
    }
}

impl PartialEq for LastStep {
    fn eq(&self, other: &Self) -> bool {
        self.0.u_fb_v.to_bits() == other.0.u_fb_v.to_bits()
            && self.0.x_int.to_bits() == other.0.x_int.to_bits()
    }
}

impl Default for StateFeedback {
    fn default() -> Self {
        Self {
            friction_b: FRICTION_B_DEFAULT,
            friction_c: FRICTION_C_DEFAULT,
            deadband_rad_s: FRICTION_DEADBAND_DEFAULT_RAD_S,
            // sgn(φ̇) from a quantized, differenced wheel speed switches a tick or two late
            // and drives a friction limit cycle (±7–24° in simulation); the sign of the
            // command leads instead, and is what the reference firmware's logs show.
            sign: FrictionSign::Command,
            integral: None,
            last: LastStep::default(),
        }
    }
}

impl StateFeedback {
    /// Without friction compensation: `u = −K·(x − x_ref)`.
    pub fn without_friction() -> Self {
        Self {
            friction_b: 0.0,
            friction_c: 0.0,
            ..Self::default()
        }
    }

    /// From create parameters (see [`STATE_FEEDBACK_SCHEMA`]); unknown keys are rejected.
    ///
    /// # Errors
    /// [`ParamError`] for an unknown key or a value of the wrong type or choice.
    pub fn from_params(p: &Params) -> Result<Self, ParamError> {
        p.check_known(&KEYS)?;
        let on = p.bool_or("friction", true)?;
        let friction_b = non_negative(p, "friction_b", FRICTION_B_DEFAULT)?;
        let friction_c = non_negative(p, "friction_c", FRICTION_C_DEFAULT)?;
        let deadband_rad_s = non_negative(
            p,
            "friction_deadband_rad_s",
            FRICTION_DEADBAND_DEFAULT_RAD_S,
        )?;
        let sign = match p.choice_or("friction_sign", &["wheel_rate", "command"], "command")? {
            "wheel_rate" => FrictionSign::WheelRate,
            _ => FrictionSign::Command,
        };
        let u_max_v = p.f64_or("u_max_v", U_MAX_DEFAULT_V)?;
        if u_max_v <= 0.0 {
            return Err(ParamError::Invalid {
                key: "u_max_v".to_owned(),
                value: p.get("u_max_v").unwrap_or_default().to_owned(),
                expected: "a number > 0",
            });
        }
        let integral = p
            .bool_or("integral", false)?
            .then(|| Integrator::new(u_max_v));
        Ok(Self {
            friction_b: if on { friction_b } else { 0.0 },
            friction_c: if on { friction_c } else { 0.0 },
            deadband_rad_s,
            sign,
            integral,
            last: LastStep::default(),
        })
    }

    /// The number of gains the law takes: 4, or 5 with integral action.
    pub fn gain_count(&self) -> usize {
        if self.integral.is_some() { 5 } else { 4 }
    }

    /// x₅ = ∫(φ − r) dt \[rad·s\], if the law has integral action.
    pub fn integral_state(&self) -> Option<f64> {
        self.integral.map(|i| i.x_int_rad_s)
    }

    /// The law for gains `k` (reference-table sign convention), state `x`, reference `r`.
    #[inline]
    pub fn control(&self, k: &[f64; 4], x: &[f64; 4], r_rad: f64) -> f64 {
        self.control_with(k, x, r_rad, 0.0)
    }

    /// The law with an extra feedback term `u_int_v` (the integral term −K₅·x₅) added
    /// before the friction compensation, so the Coulomb sign follows the whole command.
    #[inline]
    fn control_with(&self, k: &[f64; 4], x: &[f64; 4], r_rad: f64, u_int_v: f64) -> f64 {
        self.compensate(feedback(k, x, r_rad, u_int_v), x)
    }

    /// The feedback part `u_fb` plus the friction compensation b·φ̇ + c·sgn.
    #[inline]
    fn compensate(&self, feedback: f64, x: &[f64; 4]) -> f64 {
        let u0 = feedback + self.friction_b * x[2];
        let s = match self.sign {
            FrictionSign::WheelRate => sgn_deadband(x[2], self.deadband_rad_s),
            FrictionSign::Command => sgn_deadband(u0, 0.0),
        };
        u0 + self.friction_c * s
    }
}

/// The feedback part of the law, −K·(x − x_ref) + `u_int_v`, before any compensation.
#[inline]
fn feedback(k: &[f64; 4], x: &[f64; 4], r_rad: f64, u_int_v: f64) -> f64 {
    let e = [x[0] - r_rad, x[1], x[2], x[3]];
    -(k[0] * e[0] + k[1] * e[1] + k[2] * e[2] + k[3] * e[3]) + u_int_v
}

/// sgn(v), 0 within `[−band, band]` (so exactly 0 maps to 0 even with no band).
#[inline]
pub fn sgn_deadband(v: f64, band: f64) -> f64 {
    if v > band {
        1.0
    } else if v < -band {
        -1.0
    } else {
        0.0
    }
}

fn non_negative(p: &Params, key: &str, default: f64) -> Result<f64, ParamError> {
    let v = p.f64_or(key, default)?;
    if v < 0.0 {
        return Err(ParamError::Invalid {
            key: key.to_owned(),
            value: p.get(key).unwrap_or_default().to_owned(),
            expected: "a number >= 0",
        });
    }
    Ok(v)
}

impl Controller for StateFeedback {
    fn create(params: &Params) -> Result<Self, BoxError> {
        Ok(Self::from_params(params)?)
    }

    /// x₅ = 0 (the 4-state law has no state: nothing to do).
    fn reset(&mut self, _x: &[f64; 4], _r_rad: f64) {
        if let Some(i) = &mut self.integral {
            i.x_int_rad_s = 0.0;
        }
    }

    /// Exactly four finite gains, five with integral action.
    fn accepts_gains(&self, gains: &Gains) -> bool {
        let n = self.gain_count();
        gains.len as usize == n && gains.values[..n].iter().all(|k| k.is_finite())
    }

    fn step(&mut self, input: &StepInput, gains: &Gains) -> f64 {
        let k = [
            gains.values[0],
            gains.values[1],
            gains.values[2],
            gains.values[3],
        ];
        let Some(mut integ) = self.integral else {
            let u_fb = feedback(&k, &input.x, input.r_rad, 0.0);
            self.last = LastStep(StepReport {
                u_fb_v: u_fb,
                x_int: f64::NAN,
            });
            return self.compensate(u_fb, &input.x);
        };
        let k5 = gains.values[4];
        integ.follow_gains(gains.id, k5);
        let x_int = integ.x_int_rad_s;
        let u_fb = feedback(&k, &input.x, input.r_rad, -k5 * x_int);
        let u = self.compensate(u_fb, &input.x);
        integ.integrate(input.x[0] - input.r_rad, input.dt_s, u, k5);
        self.integral = Some(integ);
        self.last = LastStep(StepReport {
            u_fb_v: u_fb,
            x_int,
        });
        u
    }

    /// The feedback part −K·(x − x_ref) − K₅·x₅ of the last step and the x₅ it used.
    fn report(&self) -> StepReport {
        self.last.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A gain of the reference tables' sign (all negative for this robot).
    const K: [f64; 4] = [-0.5, -30.0, -1.2, -2.5];

    fn input(x: [f64; 4], r: f64) -> StepInput {
        StepInput {
            tick: 0,
            dt_s: 0.01,
            x,
            r_rad: r,
        }
    }

    #[test]
    fn law_matches_hand_computation() {
        let sf = StateFeedback::default();
        let x = [1.0, 0.05, 2.5, -0.3];
        // −K·(x − [2,0,0,0]) = −(−0.5·−1 + −30·0.05 + −1.2·2.5 + −2.5·−0.3) = 3.25
        // + b·φ̇ = 0.475, + c·sgn(2.5) = 0.4
        let u = sf.control(&K, &x, 2.0);
        assert!((u - (3.25 + 0.475 + 0.4)).abs() < 1e-12, "u = {u}");
        let u_off = StateFeedback::without_friction().control(&K, &x, 2.0);
        assert!((u_off - 3.25).abs() < 1e-12, "u = {u_off}");
        // Tracking: at x = x_ref the feedback term vanishes.
        assert_eq!(sf.control(&K, &[0.7, 0.0, 0.0, 0.0], 0.7), 0.0);
    }

    #[test]
    fn coulomb_term_has_a_deadband_and_follows_the_sign() {
        let sf = StateFeedback {
            sign: FrictionSign::WheelRate,
            ..StateFeedback::default()
        };
        let k0 = [0.0; 4];
        let b = FRICTION_B_DEFAULT;
        assert_eq!(sf.control(&k0, &[0.0, 0.0, 0.0, 0.0], 0.0), 0.0);
        let inside = sf.control(&k0, &[0.0, 0.0, 0.05, 0.0], 0.0);
        assert!((inside - b * 0.05).abs() < 1e-15);
        let above = sf.control(&k0, &[0.0, 0.0, 1.25, 0.0], 0.0);
        assert!((above - (b * 1.25 + 0.4)).abs() < 1e-12);
        let below = sf.control(&k0, &[0.0, 0.0, -1.25, 0.0], 0.0);
        assert!((below - (-b * 1.25 - 0.4)).abs() < 1e-12);
        // The default, command sign: |u| >= c whenever the command is non-zero, as in the logs.
        let cmd = StateFeedback::default();
        assert_eq!(cmd.sign, FrictionSign::Command);
        let u = cmd.control(&K, &[0.0, 0.001, 0.0, 0.0], 0.0);
        assert!((u - (0.03 + 0.4)).abs() < 1e-12, "u = {u}");
    }

    #[test]
    fn params_select_friction_and_reject_nonsense() {
        let p = |s: &str| StateFeedback::from_params(&Params::parse(s).unwrap());
        assert_eq!(p("").unwrap(), StateFeedback::default());
        let off = p("friction=off\nfriction_b=0.3").unwrap();
        assert_eq!((off.friction_b, off.friction_c), (0.0, 0.0));
        let custom = p("friction_b=0.25\nfriction_c=0\nfriction_deadband_rad_s=0").unwrap();
        assert_eq!((custom.friction_b, custom.friction_c), (0.25, 0.0));
        assert_eq!(custom.deadband_rad_s, 0.0);
        assert_eq!(
            p("friction_c=-0.4").unwrap_err().to_string(),
            "parameter `friction_c`: expected a number >= 0, got `-0.4`"
        );
        assert!(
            matches!(p("friction_bb=1"), Err(ParamError::Unknown { key, .. }) if key == "friction_bb")
        );
        assert_eq!(
            p("friction_sign=u").unwrap_err().to_string(),
            "parameter `friction_sign`: expected one of wheel_rate, command, got `u`"
        );
    }

    #[test]
    fn step_uses_the_first_four_gains_and_rejects_other_lengths() {
        let mut sf = StateFeedback::without_friction();
        let g = Gains::new(7, &K).unwrap();
        assert!(sf.accepts_gains(&g));
        let u = sf.step(&input([0.0, 0.1, 0.0, 0.0], 0.0), &g);
        assert!((u - 3.0).abs() < 1e-12);
        assert!(!sf.accepts_gains(&Gains::new(8, &K[..3]).unwrap()));
        assert!(!sf.accepts_gains(&Gains::new(9, &[1.0; 5]).unwrap()));
        let mut bad = g;
        bad.values[2] = f64::NAN;
        assert!(!sf.accepts_gains(&bad));
    }

    #[test]
    fn the_report_is_the_feedback_before_compensation_and_the_x5_used() {
        // With friction on, u ≠ u_fb: the report takes b·φ̇ + c·sgn back out.
        let mut sf = StateFeedback::default();
        assert!(sf.report().u_fb_v.is_nan(), "no step yet");
        let g = Gains::new(1, &K).unwrap();
        let x = [0.3, 0.02, 1.5, -0.4];
        let u = sf.step(&input(x, 0.5), &g);
        let e = [x[0] - 0.5, x[1], x[2], x[3]];
        let u_fb: f64 = -(0..4).map(|i| K[i] * e[i]).sum::<f64>();
        let rep = sf.report();
        assert_eq!(rep.u_fb_v, u_fb);
        assert!(rep.x_int.is_nan(), "no integral action");
        let comp = FRICTION_B_DEFAULT * x[2] + FRICTION_C_DEFAULT * (u_fb + 0.19 * x[2]).signum();
        assert!((u - (u_fb + comp)).abs() < 1e-12, "u = {u}, u_fb = {u_fb}");

        // Integral action: the x₅ this tick used (before its integration), −K₅·x₅ in u_fb.
        let mut sf = StateFeedback::from_params(&Params::parse("integral=true").unwrap()).unwrap();
        let g = Gains::new(1, &K5).unwrap();
        sf.step(&input(x, 0.5), &g);
        assert_eq!(sf.report().x_int, 0.0);
        let x5 = sf.integral_state().unwrap();
        assert!((x5 - 0.01 * (x[0] - 0.5)).abs() < 1e-15, "x5 = {x5}");
        sf.step(&input(x, 0.5), &g);
        let rep = sf.report();
        assert_eq!(rep.x_int, x5);
        let want = -(0..4).map(|i| K5[i] * e[i]).sum::<f64>() - K5[4] * x5;
        assert!((rep.u_fb_v - want).abs() < 1e-12, "{rep:?}, want {want}");
    }

    const K5: [f64; 5] = [-0.5, -30.0, -1.2, -2.5, -0.4];

    fn integral_law(extra: &str) -> StateFeedback {
        StateFeedback::from_params(
            &Params::parse(&format!("integral=true\nfriction=off\n{extra}")).unwrap(),
        )
        .unwrap()
    }

    #[test]
    fn the_integral_law_takes_five_gains_and_integrates_phi_minus_r() {
        let mut sf = integral_law("");
        assert_eq!(sf.gain_count(), 5);
        let g = Gains::new(1, &K5).unwrap();
        assert!(sf.accepts_gains(&g));
        assert!(!sf.accepts_gains(&Gains::new(2, &K).unwrap()));
        assert!(!StateFeedback::default().accepts_gains(&g));
        // φ − r = 0.2 rad for 3 ticks of 10 ms: u uses x₅ before this tick's integration.
        let x = [0.7, 0.0, 0.0, 0.0];
        let mut want_x5 = 0.0;
        for _ in 0..3 {
            let u = sf.step(&input(x, 0.5), &g);
            let want = -(K5[0] * 0.2) - K5[4] * want_x5;
            assert!((u - want).abs() < 1e-12, "{u} vs {want}");
            want_x5 += 0.01 * 0.2;
            assert!((sf.integral_state().unwrap() - want_x5).abs() < 1e-15);
        }
        // reset: x₅ = 0 again.
        sf.reset(&x, 0.5);
        assert_eq!(sf.integral_state(), Some(0.0));
        assert_eq!(StateFeedback::default().integral_state(), None);
    }

    #[test]
    fn a_gain_change_keeps_the_integral_term_continuous() {
        let mut sf = integral_law("");
        let x = [0.3, 0.0, 0.0, 0.0];
        let g1 = Gains::new(1, &K5).unwrap();
        for _ in 0..50 {
            sf.step(&input(x, 0.0), &g1);
        }
        let term1 = -K5[4] * sf.integral_state().unwrap();
        let mut k = K5;
        k[4] = -1.6;
        let g2 = Gains::new(2, &k).unwrap();
        let u2 = sf.step(&input(x, 0.0), &g2);
        // The integral term at the change equals the old one: only K₁ acts on the rest.
        assert!((u2 - (-K5[0] * 0.3 + term1)).abs() < 1e-12, "{u2}");
        // Same id again: no further rescaling.
        let before = sf.integral_state().unwrap();
        sf.step(&input([0.0; 4], 0.0), &g2);
        assert_eq!(sf.integral_state().unwrap(), before);
    }

    #[test]
    fn anti_windup_stops_integrating_only_into_saturation() {
        let mut sf = integral_law("u_max_v=1");
        let g = Gains::new(1, &K5).unwrap();
        // φ − r = 4 rad: −K₁·4 = 2 V > 1 V and −K₅·Δt·4 pushes u up: no integration.
        for _ in 0..10 {
            sf.step(&input([4.0, 0.0, 0.0, 0.0], 0.0), &g);
        }
        assert_eq!(sf.integral_state(), Some(0.0));
        // Saturated the other way by θ while φ − r > 0 drives u back: integrates.
        sf.step(&input([4.0, -0.2, 0.0, 0.0], 0.0), &g);
        assert!((sf.integral_state().unwrap() - 0.04).abs() < 1e-15);
        // Unsaturated: integrates.
        let mut free = integral_law("");
        free.step(&input([1.0, 0.0, 0.0, 0.0], 0.0), &g);
        assert!((free.integral_state().unwrap() - 0.01).abs() < 1e-15);
    }

    #[test]
    fn integral_parameters_are_checked() {
        let p = |s: &str| StateFeedback::from_params(&Params::parse(s).unwrap());
        assert_eq!(
            p("integral=maybe").unwrap_err().to_string(),
            "parameter `integral`: expected true/false, on/off, yes/no or 1/0, got `maybe`"
        );
        assert_eq!(
            p("integral=true\nu_max_v=0").unwrap_err().to_string(),
            "parameter `u_max_v`: expected a number > 0, got `0`"
        );
        assert!(
            p("u_max_v=inf")
                .unwrap_err()
                .to_string()
                .contains("u_max_v")
        );
        assert!(is_law_only_key("u_max_v") && is_law_only_key("friction_c"));
        assert!(!is_law_only_key("integral") && !is_law_only_key("q_int"));
    }

    #[test]
    fn schema_is_json_listing_every_key() {
        let v: serde_json::Value = serde_json::from_str(STATE_FEEDBACK_SCHEMA).unwrap();
        let names: Vec<&str> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["name"].as_str().unwrap())
            .collect();
        assert_eq!(names, KEYS);
    }
}
