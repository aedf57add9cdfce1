//! Gain validation, before anything reaches the tick: the right length, finite values, a
//! magnitude bound, and closed-loop discrete poles of the configured model inside the unit
//! circle with a margin. `force` waives the bound and the pole check, never the first two.

use crate::config::SafetyConfig;
use crate::model::Models;
use nalgebra::DMatrix;
use num_complex::Complex64;

/// Number of gains of the state-feedback law, one per state.
pub const K_LEN: usize = 4;

/// Why a gain set was refused; each names the gain, the value and the bound at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainError {
    /// Not one gain per state.
    #[error("expected {K_LEN} gains K1..K4, got {0}")]
    Count(usize),
    /// A NaN or infinite gain (`index` counts from 1).
    #[error("gain K{index} is {value}: gains must be finite")]
    NotFinite {
        /// Which gain, from 1.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A gain beyond `safety.gain_bound` (`index` counts from 1).
    #[error(
        "gain K{index} = {value} exceeds the bound {bound} (safety.gain_bound); use force to override"
    )]
    Bound {
        /// Which gain, from 1.
        index: usize,
        /// Its value.
        value: f64,
        /// `safety.gain_bound`.
        bound: f64,
    },
    /// The closed-loop poles could not be computed.
    #[error(transparent)]
    Poles(#[from] poise_control::ControlError),
    /// The slowest closed-loop pole decays slower than `safety.min_decay_per_s`.
    #[error(
        "closed loop on the model is not stable enough: pole {:.4}{:+.4}i has |z| = {radius:.4} > {limit:.4} (decays at {decay_per_s:.3}/s, safety.min_decay_per_s = {min_decay_per_s}); use force to override",
        pole.re,
        pole.im
    )]
    NotStable {
        /// The slowest closed-loop pole.
        pole: Complex64,
        /// Its |z|.
        radius: f64,
        /// The largest |z| allowed.
        limit: f64,
        /// Its decay rate \[1/s\].
        decay_per_s: f64,
        /// `safety.min_decay_per_s`.
        min_decay_per_s: f64,
    },
}

/// What the check found for an accepted set.
#[derive(Debug, Clone, PartialEq)]
pub struct GainCheck {
    /// Closed-loop discrete poles of the set on the model.
    pub poles: Vec<Complex64>,
    /// The largest |z|.
    pub spectral_radius: f64,
}

/// Validate `values` on `models` against `safety`; `force` waives the bound and the pole
/// check.
///
/// # Errors
/// [`GainError`] naming the gain, value and bound at fault.
pub fn check_gains(
    values: &[f64],
    models: &Models,
    safety: &SafetyConfig,
    force: bool,
) -> Result<GainCheck, GainError> {
    if values.len() != K_LEN {
        return Err(GainError::Count(values.len()));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(GainError::NotFinite {
            index: i + 1,
            value: values[i],
        });
    }
    if !force && let Some(i) = values.iter().position(|v| v.abs() > safety.gain_bound) {
        return Err(GainError::Bound {
            index: i + 1,
            value: values[i],
            bound: safety.gain_bound,
        });
    }
    let k = DMatrix::from_row_slice(1, K_LEN, values);
    let poles = models.d.closed_loop_poles(&k)?;
    let (worst, spectral_radius) =
        poles
            .iter()
            .map(|p| (*p, p.norm()))
            .fold((Complex64::new(0.0, 0.0), 0.0), |a, b| {
                if b.1 > a.1 { b } else { a }
            });
    // A decay rate, not a per-tick margin, so the same setting means the same at any rate.
    let limit = (-safety.min_decay_per_s * models.d.dt_s).exp();
    if !force && spectral_radius > limit {
        return Err(GainError::NotStable {
            pole: worst,
            radius: spectral_radius,
            limit,
            decay_per_s: -spectral_radius.ln() / models.d.dt_s,
            min_decay_per_s: safety.min_decay_per_s,
        });
    }
    Ok(GainCheck {
        poles,
        spectral_radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn setup() -> (Models, SafetyConfig) {
        let cfg = Config::default();
        (Models::from_config(&cfg), cfg.safety)
    }

    // LQR at cost factor 4 from the reference tables: stabilizing.
    const GOOD: [f64; 4] = [-0.25, -5.3, -0.091, -0.46];

    #[test]
    fn a_published_gain_passes_with_its_poles() {
        let (m, s) = setup();
        let c = check_gains(&GOOD, &m, &s, false).unwrap();
        assert_eq!(c.poles.len(), 4);
        assert!(
            c.spectral_radius < 1.0 && c.spectral_radius > 0.9,
            "{}",
            c.spectral_radius
        );
    }

    #[test]
    fn each_rejection_names_its_reason() {
        let (m, s) = setup();
        let cases: [(&[f64], &str); 6] = [
            (&[1.0, 2.0, 3.0], "expected 4 gains"),
            (&[f64::NAN, -5.3, -0.091, -0.46], "K1 is NaN"),
            (&[-0.25, f64::INFINITY, -0.091, -0.46], "K2 is inf"),
            (&[-0.25, -5.3, f64::NEG_INFINITY, -0.46], "K3 is -inf"),
            (&[-0.25, -5000.0, -0.091, -0.46], "exceeds the bound"),
            (&[0.25, 5.3, 0.091, 0.46], "not stable enough"),
        ];
        for (k, why) in cases {
            let e = check_gains(k, &m, &s, false).unwrap_err().to_string();
            assert!(e.contains(why), "{k:?}: {e}");
        }
    }

    #[test]
    fn force_waives_bound_and_poles_but_not_finiteness() {
        let (m, s) = setup();
        let c = check_gains(&[0.25, 5.3, 0.091, 0.46], &m, &s, true).unwrap();
        assert!(c.spectral_radius > 1.0);
        assert!(check_gains(&[-0.25, -5000.0, -0.091, -0.46], &m, &s, true).is_ok());
        assert!(check_gains(&[f64::NAN, 0.0, 0.0, 0.0], &m, &s, true).is_err());
        assert!(check_gains(&[0.0; 3], &m, &s, true).is_err());
    }

    #[test]
    fn the_decay_rule_means_the_same_at_every_loop_rate() {
        // Continuous designs with the slowest pole at −0.05/s and at −0.2/s: the first is
        // refused and the second accepted against 0.1/s at 100 Hz and at 10 kHz alike
        // (a per-tick margin refused the default LQR gain at 10 kHz).
        let model = crate::model::Models::from_config(&Config::default());
        let gain = |slowest: f64| {
            let poles: Vec<Complex64> = [slowest, -3.0, -4.0, -5.0]
                .iter()
                .map(|&p| Complex64::new(p, 0.0))
                .collect();
            let k = poise_control::place_continuous(&model.c, &poles).unwrap();
            [k[0], k[1], k[2], k[3]]
        };
        for rate in [100.0, 10_000.0] {
            let mut cfg = Config::default();
            cfg.loop_.rate_hz = rate;
            let (m, s) = (Models::from_config(&cfg), cfg.safety);
            let e = check_gains(&gain(-0.05), &m, &s, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains("decays at 0.05"), "{rate} Hz: {e}");
            assert!(check_gains(&gain(-0.2), &m, &s, false).is_ok(), "{rate} Hz");
            assert!(check_gains(&GOOD, &m, &s, false).is_ok(), "{rate} Hz");
        }
    }
}
