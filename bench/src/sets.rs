//! The gain sets a swap benchmark alternates.

use poise_control::design::{Method, Spec, design};
use poise_control::model::BalboaParams;

/// The two sets swapped between: LQR at cost factors 4 and 8 on the physical model (also
/// the soak's churn).
///
/// # Errors
/// The design failed (it does not on the physical model).
pub fn two_sets() -> Result<[Vec<f64>; 2], poise_control::ControlError> {
    let sys = BalboaParams::default().model();
    let k = |r: f64| -> Result<Vec<f64>, poise_control::ControlError> {
        let d = design(
            &sys,
            &Spec {
                method: Method::Lqr { cost_factor: r },
                discrete: false,
                dt_s: poise_control::DT_S,
            },
        )?;
        Ok(d.k.iter().copied().collect())
    };
    Ok([k(4.0)?, k(8.0)?])
}
