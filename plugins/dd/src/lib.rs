//! The data-driven controller plugin (`libpoise_plugin_dd.so`): the shared state-feedback
//! law, with gains designed offline from a recording — pole placement straight from the
//! data or system identification then placement (DESIGN.md) — for discrete poles given as
//! a table and settling time (`itae:1`) or a list.
//!
//! Design parameters: `data` (a reference-firmware log), `method` (`place` | `sysid`),
//! `poles`, `window` (`A:B` s), `prefilter` (`motor` = u − b·φ̇ − c·sgn(φ̇), `coulomb` =
//! u − c·sgn(u), `none`, or `auto`: `coulomb` for firmware logs, whose firmware folded b
//! into K₃), and `gains` (`k1,k2,k3,k4`: skip the design and use these, e.g. a set the tuner
//! computed). The reply carries the MRE against the model-based gain for the same poles,
//! the closed-loop poles of the result on the model, and the excitation diagnostic.

#![forbid(unsafe_code)]
#![deny(missing_docs)]

use poise_control::design::{DdMethod, dd_design};
use poise_control::metrics::Window;
use poise_control::poles::{PoleSpec, to_discrete};
use poise_control::{BalboaParams, DataSet, Prefilter, StateSpace, c2d, read_log};
use poise_plugin::{BoxError, DesignRequest};
use serde_json::json;
use std::path::Path;

poise_plugin::state_feedback_plugin!(
    name = "dd",
    description = "Data-driven design: pole placement from recorded data (place) or identify then place (sysid)",
    design_keys = ["data", "method", "poles", "window", "prefilter", "gains"],
    design_schema = r#"
 {"name":"data","type":"string","default":"","unit":"","description":"recording to design from (reference-firmware log)"},
 {"name":"method","type":"string","default":"place","unit":"","description":"place (null-space columns per pole) or sysid (identify [A B], then place)"},
 {"name":"poles","type":"string","default":"itae:1","unit":"","description":"table:ts (bessel:0.6, itae:1) or a list of continuous poles p1,p2,..."},
 {"name":"window","type":"string","default":"","unit":"s","description":"A:B, the part of the recording to use (default: all of it)"},
 {"name":"prefilter","type":"string","default":"auto","unit":"","description":"motor, coulomb, none or auto"},
 {"name":"gains","type":"string","default":"","unit":"","description":"k1,k2,k3,k4: use these instead of designing"},"#,
    design = design_dd,
);

/// `design` entry.
///
/// # Errors
/// A message for a malformed request, an unknown or invalid parameter, a recording that
/// cannot be read, or a design the data do not support.
pub fn design_dd(request: &str) -> Result<String, BoxError> {
    let req = DesignRequest::parse(request)?;
    let p = req.design_params();
    p.check_known(DESIGN_KEYS)?;
    let sys = StateSpace::from_rows(&req.a, &req.b)?;
    let model_d = c2d(&sys, req.dt_s)?;
    if let Some(g) = p.get("gains").filter(|g| !g.is_empty()) {
        let k: Vec<f64> = g
            .split(',')
            .map(|v| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("gains: `{v}` is not a number"))
            })
            .collect::<Result<_, _>>()?;
        let poles =
            model_d.closed_loop_poles(&nalgebra::DMatrix::from_row_slice(1, k.len(), &k))?;
        let poles: Vec<[f64; 2]> = poles.iter().map(|p| [p.re, p.im]).collect();
        return Ok(
            json!({"k": k, "poles": poles, "discrete": true, "note": "gains given"}).to_string(),
        );
    }
    let path = p
        .get("data")
        .filter(|d| !d.is_empty())
        .ok_or("dd: parameter `data` (a recording) is required")?;
    let method: DdMethod = p.get("method").unwrap_or("place").parse()?;
    let spec: PoleSpec = p.get("poles").unwrap_or("itae:1").parse()?;
    let poles_d = to_discrete(&spec.resolve(sys.n_states())?, req.dt_s);
    let log = read_log(Path::new(path))?;
    let t = log.t_s();
    let range = match p.get("window").filter(|w| !w.is_empty()) {
        Some(w) => w.parse::<Window>()?.range(&t),
        None => 0..t.len(),
    };
    let params = BalboaParams::default();
    let prefilter = match p.get("prefilter").unwrap_or("auto") {
        "motor" => Prefilter::motor_model(&params),
        "coulomb" | "auto" => Prefilter::coulomb_on_input(&params),
        "none" => Prefilter::None,
        other => {
            return Err(
                format!("prefilter `{other}`: expected motor, coulomb, none or auto").into(),
            );
        }
    };
    let data = DataSet::from_trajectory(&log.x[range.clone()], &log.u_v[range.clone()])
        .and_then(|d| d.with_prefilter(prefilter))
        .map_err(|e| format!("{path} window {range:?}: {e}"))?;
    let r = dd_design(&data, method, &poles_d, &model_d)?;
    let k: Vec<f64> = r.k.iter().copied().collect();
    let poles: Vec<[f64; 2]> = r.poles_model.iter().map(|p| [p.re, p.im]).collect();
    Ok(json!({
        "k": k,
        "poles": poles,
        "discrete": true,
        "mre": r.mre,
        "k_model": r.k_model.iter().copied().collect::<Vec<f64>>(),
        "spectral_radius": r.spectral_radius,
        "excitation": {
            "rank": r.excitation.rank,
            "condition": r.excitation.condition,
            "running_controller_only": r.excitation.running_controller_only,
            "fit_residual": r.excitation.fit_residual,
        },
        "prefilter": format!("{:?}", r.prefilter),
        "note": format!("dd {method:?} on {path}, {} samples", data.samples()),
    })
    .to_string())
}
