//! Gain validation, before anything reaches the tick: the right length, finite values, a
//! magnitude bound, and closed-loop discrete poles of the configured model inside the unit
//! circle with a margin. `force` waives the bound and the pole check, never the first two.

use crate::config::SafetyConfig;
use crate::model::Models;
use nalgebra::DMatrix;
use num_complex::Complex64;

/// Number of gains of the state-feedback law, one per state.
pub const K_LEN: usize = 4;

/// What the check of a gain set found.
#[derive(Debug, Clone, PartialEq)]
pub struct GainCheck {
    /// Closed-loop discrete poles of the set on the model.
    pub poles: Vec<Complex64>,
    /// The largest |z|.
    pub spectral_radius: f64,
}

/// Check `values` as state-feedback gains on `models` under the `\[safety\]` bounds; `force` waives the bound and the pole check. The error names the rule broken.
pub fn check_gains(
    values: &[f64],
    models: &Models,
    safety: &SafetyConfig,
    force: bool,
) -> Result<GainCheck, String> {
    if values.len() != K_LEN {
        return Err(format!(
            "expected {K_LEN} gains K1..K4, got {}",
            values.len()
        ));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "gain K{} is {}: gains must be finite",
            i + 1,
            values[i]
        ));
    }
    if !force && let Some(i) = values.iter().position(|v| v.abs() > safety.gain_bound) {
        return Err(format!(
            "gain K{} = {} exceeds the bound {} (safety.gain_bound); use force to override",
            i + 1,
            values[i],
            safety.gain_bound
        ));
    }
    let k = DMatrix::from_row_slice(1, K_LEN, values);
    let poles = models.d.closed_loop_poles(&k).map_err(|e| e.to_string())?;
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
        return Err(format!(
            "closed loop on the model is not stable enough: pole {:.4}{:+.4}i has |z| = {:.4} > {:.4} (decays at {:.3}/s, safety.min_decay_per_s = {}); use force to override",
            worst.re,
            worst.im,
            spectral_radius,
            limit,
            -spectral_radius.ln() / models.d.dt_s,
            safety.min_decay_per_s
        ));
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
            let e = check_gains(k, &m, &s, false).unwrap_err();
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
            let e = check_gains(&gain(-0.05), &m, &s, false).unwrap_err();
            assert!(e.contains("decays at 0.05"), "{rate} Hz: {e}");
            assert!(check_gains(&gain(-0.2), &m, &s, false).is_ok(), "{rate} Hz");
            assert!(check_gains(&GOOD, &m, &s, false).is_ok(), "{rate} Hz");
        }
    }
}
