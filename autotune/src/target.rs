//! What autotune designs for (`--target lqr:R[:Q_INT] | bessel:TS | itae:TS`, with or
//! without integral action), the cost J it is judged by, and the design itself on a
//! discrete model (identified, nominal or exact: the same call for all three).

use nalgebra::DMatrix;
use poise_control::integral::augment_integral_discrete;
use poise_control::{DiscreteStateSpace, PoleTable, dlqr, place, to_discrete};

/// The cost factor of the `lqr` plugin's default design, whose weights judge a pole
/// target: J = mean(φ̃² + R·u²) with R = 4².
pub const LQR_PLUGIN_COST_FACTOR: f64 = 4.0;
/// The `lqr` plugin's default weight on ∫(φ − r) dt with integral action.
pub const LQR_PLUGIN_Q_INT: f64 = 1.0;

/// The design autotune makes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// LQR with Q = diag(1, 0, 0, 0[, q_int]) and R = cost_factor².
    Lqr {
        /// The cost factor c (R = c²).
        cost_factor: f64,
        /// The weight on ∫(φ − r) dt (integral action only).
        q_int: f64,
    },
    /// A pole table scaled to a settling time.
    Poles {
        /// Bessel or ITAE.
        table: PoleTable,
        /// Settling time \[s\].
        ts_s: f64,
    },
}

/// A target: the goal, and whether the controller runs integral action (five gains).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// The design.
    pub goal: Goal,
    /// Integral action: the design is on the model augmented with ∫(φ − r) dt.
    pub integral: bool,
}

/// Why a target text was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// Not one of the kinds.
    #[error("--target {0:?}: expected lqr:R[:Q_INT], bessel:TS or itae:TS")]
    Unknown(String),
    /// A number that is not positive and finite.
    #[error("--target {text:?}: {field} must be a positive number, got {value:?}")]
    Field {
        /// The whole text.
        text: String,
        /// Which field.
        field: &'static str,
        /// What it said.
        value: String,
    },
}

impl Target {
    /// Parse `lqr:R[:Q_INT]`, `bessel:TS` or `itae:TS`.
    ///
    /// ```
    /// use poise_autotune::target::{Goal, Target};
    /// let t = Target::parse("lqr:4", false)?;
    /// assert_eq!(t.goal, Goal::Lqr { cost_factor: 4.0, q_int: 1.0 });
    /// assert!(Target::parse("bessel:0", false).is_err());
    /// # Ok::<(), poise_autotune::target::TargetError>(())
    /// ```
    ///
    /// # Errors
    /// [`TargetError`] naming the field.
    pub fn parse(text: &str, integral: bool) -> Result<Self, TargetError> {
        let parts: Vec<&str> = text.split(':').collect();
        let num = |i: usize, field: &'static str| -> Result<f64, TargetError> {
            match parts[i].trim().parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                _ => Err(TargetError::Field {
                    text: text.to_string(),
                    field,
                    value: parts[i].to_string(),
                }),
            }
        };
        let goal = match (parts[0], parts.len()) {
            ("lqr", 2) => Goal::Lqr {
                cost_factor: num(1, "R")?,
                q_int: LQR_PLUGIN_Q_INT,
            },
            ("lqr", 3) => Goal::Lqr {
                cost_factor: num(1, "R")?,
                q_int: num(2, "Q_INT")?,
            },
            ("bessel", 2) => Goal::Poles {
                table: PoleTable::Bessel,
                ts_s: num(1, "TS")?,
            },
            ("itae", 2) => Goal::Poles {
                table: PoleTable::Itae,
                ts_s: num(1, "TS")?,
            },
            _ => return Err(TargetError::Unknown(text.to_string())),
        };
        Ok(Self { goal, integral })
    }

    /// As `--target` writes it.
    pub fn text(&self) -> String {
        match self.goal {
            Goal::Lqr { cost_factor, q_int } if self.integral => {
                format!("lqr:{cost_factor}:{q_int}")
            }
            Goal::Lqr { cost_factor, .. } => format!("lqr:{cost_factor}"),
            Goal::Poles { table, ts_s } => format!("{table}:{ts_s}"),
        }
    }

    /// The gains the controller takes: 4, or 5 with integral action.
    pub fn gain_count(&self) -> usize {
        if self.integral { 5 } else { 4 }
    }

    /// The weights J is measured with: Q (on [φ − r, θ, φ̇, θ̇, ∫(φ − r)]) and R. A pole
    /// target takes the `lqr` plugin's.
    pub fn weights(&self) -> Weights {
        let (c, q_int) = match self.goal {
            Goal::Lqr { cost_factor, q_int } => (cost_factor, q_int),
            Goal::Poles { .. } => (LQR_PLUGIN_COST_FACTOR, LQR_PLUGIN_Q_INT),
        };
        Weights {
            q_phi: 1.0,
            q_int: if self.integral { q_int } else { 0.0 },
            r: c * c,
        }
    }

    /// K for the discrete 4-state model `d` (input: the law's output, the controller's
    /// friction compensation counted in `d`): dlqr, or the table's poles exp(Δt·p).
    ///
    /// # Errors
    /// What the solver reports (a model that is not stabilizable, a table order).
    pub fn design(&self, d: &DiscreteStateSpace) -> poise_control::Result<Vec<f64>> {
        let model = if self.integral {
            augment_integral_discrete(d)?
        } else {
            d.clone()
        };
        let n = model.n_states();
        let k = match self.goal {
            Goal::Lqr { cost_factor, q_int } => {
                let mut q = DMatrix::zeros(n, n);
                q[(0, 0)] = 1.0;
                if self.integral {
                    q[(n - 1, n - 1)] = q_int;
                }
                let r = DMatrix::from_element(1, 1, cost_factor * cost_factor);
                dlqr(&model.a, &model.b, &q, &r)?.k
            }
            Goal::Poles { table, ts_s } => {
                let p = table.poles(n, ts_s)?;
                place(&model.a, &model.b, &to_discrete(&p, d.dt_s))?
            }
        };
        Ok(k.iter().copied().collect())
    }

    /// Largest closed-loop |z| of gains `k` on the discrete 4-state model `d`.
    ///
    /// # Errors
    /// A K of the wrong size.
    pub fn spectral_radius(&self, d: &DiscreteStateSpace, k: &[f64]) -> poise_control::Result<f64> {
        let model = if self.integral {
            augment_integral_discrete(d)?
        } else {
            d.clone()
        };
        model.spectral_radius(&DMatrix::from_row_slice(1, k.len(), k))
    }
}

/// The weights of J = mean(q_φ·(φ − r)² + q_int·x_I² + R·u²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    /// On (φ − r)².
    pub q_phi: f64,
    /// On x_I² = (∫(φ − r) dt)², 0 without integral action.
    pub q_int: f64,
    /// On u².
    pub r: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use poise_control::{BalboaParams, c2d};

    #[test]
    fn targets_parse_print_and_name_their_faults() {
        let t = Target::parse("bessel:0.6", false).unwrap();
        assert_eq!(t.text(), "bessel:0.6");
        assert_eq!(Target::parse("lqr:4:2", true).unwrap().text(), "lqr:4:2");
        assert_eq!(
            Target::parse("bessel:0", false).unwrap_err().to_string(),
            "--target \"bessel:0\": TS must be a positive number, got \"0\""
        );
        assert!(Target::parse("itae", false).is_err());
        assert!(Target::parse("lqr:NaN", false).is_err());
        // A pole target is judged with the lqr plugin's weights.
        assert_eq!(t.weights().r, 16.0);
    }

    #[test]
    fn designs_stabilize_the_model_they_are_made_on() {
        let d = c2d(&BalboaParams::default().model(), 0.01).unwrap();
        for (text, integral) in [
            ("lqr:4", false),
            ("bessel:0.6", false),
            ("itae:0.8", false),
            ("lqr:4", true),
            ("bessel:1", true),
        ] {
            let t = Target::parse(text, integral).unwrap();
            let k = t.design(&d).unwrap();
            assert_eq!(k.len(), t.gain_count());
            let rho = t.spectral_radius(&d, &k).unwrap();
            assert!(rho < 1.0, "{text}: |z| = {rho}");
        }
        // The dlqr gain of the reference convention: all negative on this robot.
        let k = Target::parse("lqr:4", false).unwrap().design(&d).unwrap();
        assert!(k.iter().all(|v| *v < 0.0), "{k:?}");
    }
}
