//! Run metrics of the reference work (DESIGN.md), over a time window of a run:
//! ū = mean|u| \[V\]; |ε_φ| = |mean(φ − r)|; σ_φ = std(φ − r); σ_θ = sqrt(mean(θ²)),
//! angles in degrees.
//!
//! Two choices the formulas leave open, settled against the reference figures for
//! `bessel_0.6_tracking.txt` over 0–40 s (ū = 0.82 V, |ε_φ| = 133°, σ_φ = 37°, σ_θ = 9.2°):
//! - time base: time since the first sample from the log's `millis` (3985 samples in
//!   [0, 40) s) gives ū = 0.8154 V, |ε_φ| = 132.91°, σ_φ = 37.154°, σ_θ = 9.2441°;
//!   `index × 10 ms` (4000 samples) gives ū = 0.8149 V, which rounds to 0.81, not 0.82.
//!   So the window is taken on the millis clock.
//! - std: population (divide by N) gives σ_φ = 37.154°, sample (N − 1) 37.159°; both round
//!   to 37°, so the figures cannot tell. We use the population std, numpy's default and
//!   the natural companion of the population RMS used for σ_θ.

use crate::error::{ControlError, Result};
use std::ops::Range;
use std::str::FromStr;

/// A half-open time window [start_s, end_s) on a run's time axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// First time in the window \[s\].
    pub start_s: f64,
    /// End of the window \[s\], excluded.
    pub end_s: f64,
}

impl Window {
    /// The window [start_s, end_s).
    ///
    /// # Errors
    /// [`ControlError::Data`] when the window is empty or a bound is not finite.
    pub fn new(start_s: f64, end_s: f64) -> Result<Self> {
        if !(start_s.is_finite() && end_s.is_finite() && start_s < end_s) {
            return Err(ControlError::Data(format!(
                "window [{start_s}, {end_s}) s is empty or not finite"
            )));
        }
        Ok(Self { start_s, end_s })
    }

    /// Indices of the samples with start_s ≤ t < end_s, for a non-decreasing time axis.
    pub fn range(&self, t_s: &[f64]) -> Range<usize> {
        let a = t_s.partition_point(|&t| t < self.start_s);
        let b = t_s.partition_point(|&t| t < self.end_s);
        a..b.max(a)
    }
}

impl FromStr for Window {
    type Err = ControlError;

    /// "A:B" in seconds, e.g. "0:40" or "5.5:30".
    fn from_str(s: &str) -> Result<Self> {
        let bad = || ControlError::Data(format!("window '{s}': expected START:END in seconds"));
        let (a, b) = s.split_once(':').ok_or_else(bad)?;
        let a: f64 = a.trim().parse().map_err(|_| bad())?;
        let b: f64 = b.trim().parse().map_err(|_| bad())?;
        Window::new(a, b)
    }
}

/// The run metrics of DESIGN.md over one window (angles in degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// Samples in the window.
    pub samples: usize,
    /// ū = mean|u| \[V\].
    pub u_mean_abs_v: f64,
    /// |ε_φ| = |mean(φ − r)| \[deg\].
    pub phi_err_mean_abs_deg: f64,
    /// σ_φ = population std of φ − r \[deg\].
    pub phi_std_deg: f64,
    /// σ_θ = sqrt(mean(θ²)) \[deg\].
    pub theta_rms_deg: f64,
}

/// Metrics of the samples whose time `t_s` lies in `window`. `x` rows are [φ, θ, φ̇, θ̇]
/// [rad, rad/s], `u_v` the input \[V\], `r_rad` the wheel-angle reference \[rad\].
///
/// # Errors
/// [`ControlError::Dimension`] when the series have different lengths,
/// [`ControlError::Data`] when no sample lies in the window.
pub fn metrics(
    t_s: &[f64],
    x: &[[f64; 4]],
    u_v: &[f64],
    r_rad: &[f64],
    window: Window,
) -> Result<Metrics> {
    let n = t_s.len();
    if x.len() != n || u_v.len() != n || r_rad.len() != n {
        return Err(ControlError::Dimension(format!(
            "metrics: t has {n} samples, x {}, u {}, r {}",
            x.len(),
            u_v.len(),
            r_rad.len()
        )));
    }
    if t_s
        .windows(2)
        .any(|w| w[0].partial_cmp(&w[1]).is_none_or(|o| o.is_gt()))
    {
        return Err(ControlError::Data(
            "metrics: time axis is not non-decreasing".into(),
        ));
    }
    let range = window.range(t_s);
    let samples = range.len();
    if samples == 0 {
        return Err(ControlError::Data(format!(
            "metrics: no samples in [{}, {}) s",
            window.start_s, window.end_s
        )));
    }
    let (x, u, r) = (&x[range.clone()], &u_v[range.clone()], &r_rad[range]);
    if x.iter().flatten().chain(u).chain(r).any(|v| !v.is_finite()) {
        return Err(ControlError::NonFinite("metrics input"));
    }
    let nf = samples as f64;
    let u_mean_abs_v = u.iter().map(|v| v.abs()).sum::<f64>() / nf;
    let err_mean = x.iter().zip(r).map(|(x, r)| x[0] - r).sum::<f64>() / nf;
    let err_var = x
        .iter()
        .zip(r)
        .map(|(x, r)| (x[0] - r - err_mean).powi(2))
        .sum::<f64>()
        / nf;
    let theta_ms = x.iter().map(|x| x[1] * x[1]).sum::<f64>() / nf;
    Ok(Metrics {
        samples,
        u_mean_abs_v,
        phi_err_mean_abs_deg: err_mean.abs().to_degrees(),
        phi_std_deg: err_var.sqrt().to_degrees(),
        theta_rms_deg: theta_ms.sqrt().to_degrees(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::read_log;
    use std::path::Path;

    const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/balboa/");

    /// Round to 2 significant digits, as the reference work reports.
    fn sig2(v: f64) -> f64 {
        let p = 10f64.powi(1 - v.abs().log10().floor() as i32);
        (v * p).round() / p
    }

    #[test]
    fn bessel_tracking_reproduces_the_reference_figures() {
        let log = read_log(Path::new(&format!("{DATA}bessel_0.6_tracking.txt"))).unwrap();
        let w: Window = "0:40".parse().unwrap();
        let m = metrics(&log.t_s(), &log.x, &log.u_v, &log.ref_col, w).unwrap();
        assert_eq!(m.samples, 3985);
        assert_eq!(sig2(m.u_mean_abs_v), 0.82);
        // Reported as 133°: three digits, integer degrees.
        assert_eq!(m.phi_err_mean_abs_deg.round(), 133.0);
        assert_eq!(sig2(m.phi_std_deg), 37.0);
        assert_eq!(sig2(m.theta_rms_deg), 9.2);
        // The exact values, to catch a change of definition that still rounds the same.
        assert!((m.u_mean_abs_v - 0.815383).abs() < 1e-6, "{m:?}");
        assert!((m.phi_err_mean_abs_deg - 132.9111).abs() < 1e-3, "{m:?}");
        assert!((m.phi_std_deg - 37.1544).abs() < 1e-3, "{m:?}");
        assert!((m.theta_rms_deg - 9.24407).abs() < 1e-4, "{m:?}");
    }

    #[test]
    fn the_index_time_base_does_not_reproduce_u_bar() {
        // Why the millis clock: on index × 10 ms the same window gives ū = 0.81 V.
        let log = read_log(Path::new(&format!("{DATA}bessel_0.6_tracking.txt"))).unwrap();
        let t: Vec<f64> = (0..log.len()).map(|k| k as f64 * 0.01).collect();
        let m = metrics(
            &t,
            &log.x,
            &log.u_v,
            &log.ref_col,
            Window::new(0.0, 40.0).unwrap(),
        )
        .unwrap();
        assert_eq!(m.samples, 4000);
        assert_eq!(sig2(m.u_mean_abs_v), 0.81);
    }

    #[test]
    fn hand_computed_example() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let x = [
            [0.1, 0.1, 0.0, 0.0],
            [0.3, -0.1, 0.0, 0.0],
            [0.2, 0.3, 0.0, 0.0],
            [9.0, 9.0, 0.0, 0.0],
        ];
        let u = [1.0, -3.0, 2.0, 100.0];
        let r = [0.0, 0.0, 0.3, 0.0];
        // Window [0, 3): the last sample is out. φ − r = 0.1, 0.3, −0.1.
        let m = metrics(&t, &x, &u, &r, "0:3".parse().unwrap()).unwrap();
        assert_eq!(m.samples, 3);
        assert!((m.u_mean_abs_v - 2.0).abs() < 1e-12);
        let mean = 0.1_f64;
        let std = ((0.0 + 0.04 + 0.04) / 3.0_f64).sqrt();
        let rms = ((0.01 + 0.01 + 0.09) / 3.0_f64).sqrt();
        assert!((m.phi_err_mean_abs_deg - mean.to_degrees()).abs() < 1e-9);
        assert!((m.phi_std_deg - std.to_degrees()).abs() < 1e-9);
        assert!((m.theta_rms_deg - rms.to_degrees()).abs() < 1e-9);
    }

    #[test]
    fn bad_windows_and_inputs_are_rejected() {
        assert!("5".parse::<Window>().is_err());
        assert!("a:3".parse::<Window>().is_err());
        assert!("3:3".parse::<Window>().is_err());
        assert!("4:3".parse::<Window>().is_err());
        assert_eq!(
            " 5 : 30.5".parse::<Window>().unwrap(),
            Window {
                start_s: 5.0,
                end_s: 30.5
            }
        );
        let t = [0.0, 1.0];
        let x = [[0.0; 4]; 2];
        let e = metrics(&t, &x, &[0.0], &[0.0, 0.0], Window::new(0.0, 1.0).unwrap());
        assert!(matches!(e, Err(ControlError::Dimension(_))), "{e:?}");
        let e = metrics(&t, &x, &[0.0; 2], &[0.0; 2], Window::new(5.0, 6.0).unwrap());
        assert!(e.unwrap_err().to_string().contains("no samples"));
        let e = metrics(
            &t,
            &x,
            &[f64::NAN, 0.0],
            &[0.0; 2],
            Window::new(0.0, 2.0).unwrap(),
        );
        assert!(matches!(e, Err(ControlError::NonFinite(_))), "{e:?}");
    }
}
