//! The reference work's metrics of a run — ū = mean|u|, |ε_φ| = |mean(φ − r)|,
//! σ_φ = std(φ − r), σ_θ = rms(θ) — over a window of a recording, as the JSON every tool
//! reads and as the table `poise report` and `poise experiment` print.

use poise_control::{ControlError, Metrics, Window, metrics};
use poise_record::recording::Recording;
use serde_json::{Value, json};

/// Why the metrics of a recording could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// `--window START:END` does not parse or is empty.
    #[error("--window: {0}")]
    Window(#[source] ControlError),
    /// The recording has no usable time axis for a window.
    #[error("{0}")]
    WholeRun(#[source] ControlError),
    /// The metrics refused the recording's data (its name is given).
    #[error("{name}: {source}")]
    Data {
        /// The recording's name.
        name: String,
        /// What the metrics said.
        #[source]
        source: ControlError,
    },
}

/// The JSON every tool reads: `{"samples", "u_mean_abs_v", "phi_err_mean_abs_deg",
/// "phi_std_deg", "theta_rms_deg"}`.
pub fn metrics_json(m: &Metrics) -> Value {
    json!({
        "samples": m.samples,
        "u_mean_abs_v": m.u_mean_abs_v,
        "phi_err_mean_abs_deg": m.phi_err_mean_abs_deg,
        "phi_std_deg": m.phi_std_deg,
        "theta_rms_deg": m.theta_rms_deg,
    })
}

/// Round to 2 significant digits, as the reference work reports.
pub fn sig2(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let p = 10f64.powi(1 - v.abs().log10().floor() as i32);
    (v * p).round() / p
}

/// Print the four metrics, rounded as the reference work reports them and in full.
pub fn print_metrics(m: &Metrics) {
    println!(
        "  ū     = mean|u|        {:>8} V    ({:.4})",
        sig2(m.u_mean_abs_v),
        m.u_mean_abs_v
    );
    println!(
        "  |ε_φ| = |mean(φ − r)|  {:>8} °    ({:.4})",
        if m.phi_err_mean_abs_deg >= 100.0 {
            m.phi_err_mean_abs_deg.round()
        } else {
            sig2(m.phi_err_mean_abs_deg)
        },
        m.phi_err_mean_abs_deg
    );
    println!(
        "  σ_φ   = std(φ − r)     {:>8} °    ({:.4})",
        sig2(m.phi_std_deg),
        m.phi_std_deg
    );
    println!(
        "  σ_θ   = rms(θ)         {:>8} °    ({:.4})",
        sig2(m.theta_rms_deg),
        m.theta_rms_deg
    );
}

/// The window a recording is judged over: the one given (`START:END` [s]), or all of it.
///
/// # Errors
/// [`MetricsError::Window`] when the text is not a window.
pub fn window_of(rec: &Recording, text: Option<&str>) -> Result<Window, MetricsError> {
    match text {
        Some(t) => t.parse::<Window>().map_err(MetricsError::Window),
        None => {
            let end = rec.t_s.last().copied().unwrap_or(0.0);
            Window::new(0.0, end + 1e-6).map_err(MetricsError::WholeRun)
        }
    }
}

/// The metrics of `rec` over `w`.
///
/// # Errors
/// [`MetricsError::Data`], naming the recording, when the window holds no usable samples.
pub fn recording_metrics(rec: &Recording, w: Window) -> Result<Metrics, MetricsError> {
    metrics(&rec.t_s, &rec.x, &rec.u_v, &rec.r_rad, w).map_err(|source| MetricsError::Data {
        name: rec.name.clone(),
        source,
    })
}
