//! The state-feedback law every poise plugin runs (lqr, bessel, itae, dd differ only in how
//! they design K):
//!
//! `u = −K·(x − x_ref) + b·φ̇ + c·sgn(φ̇)`, `x_ref = [r, 0, 0, 0]`, `K = gains[0..4]`,
//!
//! with the friction compensation b, c from the create parameters.

use crate::abi::{Gains, StepInput};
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
 {"name":"friction_sign","type":"string","default":"command","unit":"","description":"sign source of the c term: command = sgn of the uncompensated command, as the reference firmware did (default); wheel_rate = sgn(phi_dot) as DESIGN.md writes it, which lags a quantized wheel speed and limit-cycles"}
"#
    };
}

/// The create parameters [`StateFeedback`] takes, as the vtable's `param_schema`.
pub const STATE_FEEDBACK_SCHEMA: &str = concat!("[", state_feedback_schema_entries!(), "]");

const KEYS: [&str; 5] = [
    "friction",
    "friction_b",
    "friction_c",
    "friction_deadband_rad_s",
    "friction_sign",
];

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
        Ok(Self {
            friction_b: if on { friction_b } else { 0.0 },
            friction_c: if on { friction_c } else { 0.0 },
            deadband_rad_s,
            sign,
        })
    }

    /// The law for gains `k` (reference-table sign convention), state `x`, reference `r`.
    #[inline]
    pub fn control(&self, k: &[f64; 4], x: &[f64; 4], r_rad: f64) -> f64 {
        let e = [x[0] - r_rad, x[1], x[2], x[3]];
        let feedback = -(k[0] * e[0] + k[1] * e[1] + k[2] * e[2] + k[3] * e[3]);
        let u0 = feedback + self.friction_b * x[2];
        let s = match self.sign {
            FrictionSign::WheelRate => sgn_deadband(x[2], self.deadband_rad_s),
            FrictionSign::Command => sgn_deadband(u0, 0.0),
        };
        u0 + self.friction_c * s
    }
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

    fn reset(&mut self, _x: &[f64; 4], _r_rad: f64) {}

    /// Exactly four finite gains.
    fn accepts_gains(&self, gains: &Gains) -> bool {
        gains.len == 4 && gains.values[..4].iter().all(|k| k.is_finite())
    }

    fn step(&mut self, input: &StepInput, gains: &Gains) -> f64 {
        let k = [
            gains.values[0],
            gains.values[1],
            gains.values[2],
            gains.values[3],
        ];
        self.control(&k, &input.x, input.r_rad)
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
