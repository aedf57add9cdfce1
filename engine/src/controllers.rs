//! Loading controllers off the real-time thread: resolve a plugin name inside the plugin
//! directory, load and create it, and get its gains (given, or designed by the plugin from
//! the configured model). The result is boxed, ready to hand to the tick.

use crate::engine::{ControllerSlot, Stepper};
use crate::model::Models;
use crate::validate::GainLayout;
use poise_plugin::{
    Instance, ParamError, Plugin, PoiseGains, PoiseStepInput, PoiseStepReport, StepFault,
    resolve_plugin, split_pair,
};
use std::path::Path;

impl Stepper for Instance {
    fn reset(&mut self, x: &[f64; 4], r_rad: f64) -> Result<(), StepFault> {
        Instance::reset(self, x, r_rad)
    }
    fn step(&mut self, input: &PoiseStepInput, gains: &PoiseGains) -> Result<f64, StepFault> {
        Instance::step(self, input, gains)
    }
    fn report(&mut self) -> PoiseStepReport {
        Instance::report(self)
    }
}

/// The controller of a daemon whose configured plugin could not be loaded: every step is
/// a fault, so the supervisor holds the motors off until a working controller is switched in.
pub struct NoController;

impl Stepper for NoController {
    fn reset(&mut self, _x: &[f64; 4], _r_rad: f64) -> Result<(), StepFault> {
        Ok(())
    }
    fn step(&mut self, _input: &PoiseStepInput, _gains: &PoiseGains) -> Result<f64, StepFault> {
        Err(StepFault::Status(poise_plugin::abi::POISE_STATUS_FAULT))
    }
}

/// Why a controller could not be loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LoadError {
    /// The plugin does not resolve, load, create or design (the error names its file).
    #[error(transparent)]
    Plugin(#[from] poise_plugin::PluginError),
    /// A parameter the host reads (`integral`) is malformed.
    #[error(transparent)]
    Params(#[from] ParamError),
    /// The plugin's design reply carries no usable gains.
    #[error("plugin `{name}` design reply: {source}")]
    DesignReply {
        /// The plugin.
        name: String,
        /// What is wrong with its reply.
        source: DesignReplyError,
    },
}

/// What is wrong with a design reply.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignReplyError {
    /// The reply does not parse (the parser's message).
    #[error("not JSON: {0}")]
    NotJson(String),
    /// The reply has no `k` array.
    #[error("no \"k\" array")]
    NoK,
    /// An entry of `k` that is not a number (as JSON).
    #[error("non-numeric gain {0}")]
    NonNumeric(String),
}

/// A created controller and the gains it starts with.
pub struct Loaded {
    /// The created controller, ready for the tick.
    pub slot: Box<ControllerSlot>,
    /// Its gains K.
    pub k: Vec<f64>,
    /// The plugin designed K (rather than the config giving it).
    pub designed: bool,
    /// The gains it takes: 4, or 5 with `integral = true`.
    pub layout: GainLayout,
}

/// Whether the plugin's parameter schema lists `key` (a JSON array of `{name, …}`).
fn schema_lists(schema: &str, key: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(schema)
        .ok()
        .and_then(|v| {
            v.as_array()
                .map(|a| a.iter().any(|e| e["name"].as_str() == Some(key)))
        })
        .unwrap_or(false)
}

/// The design request a plugin's `design` receives (JSON):
/// `{"model": {"a": [\[…\]], "b": [\[…\]]}, "dt_s": 0.01, "params": {"key": "value", …}}`.
/// The reply carries at least `{"k": \[k1, k2, k3, k4\]}`.
pub fn design_request(models: &Models, params: &[(String, String)]) -> String {
    let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
        (0..m.nrows())
            .map(|i| m.row(i).iter().copied().collect())
            .collect()
    };
    let params: serde_json::Map<String, serde_json::Value> = params
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
        .collect();
    serde_json::json!({
        "model": {"a": rows(&models.c.a), "b": rows(&models.c.b)},
        "dt_s": models.d.dt_s,
        "params": params,
    })
    .to_string()
}

/// Parse "key=value" lines or `;`/whitespace-separated pairs (each read by
/// [`poise_plugin::split_pair`]).
///
/// # Errors
/// [`ParamError::NotAPair`] naming the first item that is not `key=value`.
pub fn parse_pairs(text: &str) -> Result<Vec<(String, String)>, ParamError> {
    text.split(|c: char| c == '\n' || c == ';' || c.is_whitespace())
        .filter(|p| !p.trim().is_empty())
        .map(|p| split_pair(p).map(|(k, v)| (k.to_string(), v.to_string())))
        .collect()
}

/// Load plugin `name` from `dir`, create it with `params`, and take `gains` or design them.
/// A plugin whose schema lists `u_max_v` (the state-feedback law's anti-windup limit) is
/// created with `u_max_v` = the supervisor's saturation unless `params` set it: only the
/// host knows the limit.
///
/// # Errors
/// [`LoadError`]: the plugin does not resolve, load, create or design, its `integral`
/// parameter is malformed, or its design reply carries no gains.
pub fn load(
    dir: &Path,
    name: &str,
    params: &[(String, String)],
    gains: Option<&[f64]>,
    models: &Models,
    u_max_v: f64,
    id: u32,
) -> Result<Loaded, LoadError> {
    let layout = GainLayout::of_params(params)?;
    let path = resolve_plugin(dir, name)?;
    let plugin = Plugin::load(&path)?;
    let mut text: String = params.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
    if !params.iter().any(|(k, _)| k == "u_max_v") && schema_lists(plugin.param_schema(), "u_max_v")
    {
        text.push_str(&format!("u_max_v={u_max_v}\n"));
    }
    let instance = plugin.create(&text)?;
    let (k, designed) = match gains {
        Some(k) => (k.to_vec(), false),
        None => {
            let reply = plugin.design(&design_request(models, params))?;
            let k = parse_design_reply(&reply).map_err(|source| LoadError::DesignReply {
                name: name.to_string(),
                source,
            })?;
            (k, true)
        }
    };
    Ok(Loaded {
        slot: Box::new(ControllerSlot {
            stepper: Box::new(instance),
            id,
            name: plugin.name().to_string(),
        }),
        k,
        designed,
        layout,
    })
}

/// The gains `k` of a plugin's design reply.
pub fn parse_design_reply(reply: &str) -> Result<Vec<f64>, DesignReplyError> {
    let v: serde_json::Value =
        serde_json::from_str(reply).map_err(|e| DesignReplyError::NotJson(e.to_string()))?;
    let k = v
        .get("k")
        .and_then(|k| k.as_array())
        .ok_or(DesignReplyError::NoK)?;
    k.iter()
        .map(|e| {
            e.as_f64()
                .ok_or_else(|| DesignReplyError::NonNumeric(e.to_string()))
        })
        .collect()
}

/// A Rust controller run in-process (no plugin boundary): for benchmarks and tests that
/// must see every allocation of the tick.
pub struct InProcess<C: poise_plugin::Controller>(pub C);

impl<C: poise_plugin::Controller> Stepper for InProcess<C> {
    fn reset(&mut self, x: &[f64; 4], r_rad: f64) -> Result<(), StepFault> {
        self.0.reset(x, r_rad);
        Ok(())
    }
    fn step(&mut self, input: &PoiseStepInput, gains: &PoiseGains) -> Result<f64, StepFault> {
        let u = self.0.step(input, gains);
        if u.is_finite() {
            Ok(u)
        } else {
            Err(StepFault::NonFinite(u))
        }
    }
    fn report(&mut self) -> PoiseStepReport {
        self.0.report()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_parse_and_errors_name_the_pair() {
        let p = parse_pairs("ts=0.6\ndiscrete=true; friction_c=0.4").unwrap();
        assert_eq!(p.len(), 3);
        assert_eq!(p[0], ("ts".into(), "0.6".into()));
        assert!(
            parse_pairs("oops")
                .unwrap_err()
                .to_string()
                .contains("oops")
        );
    }

    #[test]
    fn the_schema_says_whether_the_host_fills_in_u_max_v() {
        assert!(schema_lists(poise_plugin::STATE_FEEDBACK_SCHEMA, "u_max_v"));
        assert!(!schema_lists(r#"[{"name":"friction_b"}]"#, "u_max_v"));
        assert!(!schema_lists("not json", "u_max_v"));
    }

    #[test]
    fn design_replies_need_numeric_k() {
        assert_eq!(
            parse_design_reply(r#"{"k":[1,2.5]}"#).unwrap(),
            vec![1.0, 2.5]
        );
        assert!(parse_design_reply(r#"{"x":1}"#).is_err());
        assert!(parse_design_reply(r#"{"k":["a"]}"#).is_err());
        assert!(parse_design_reply("nope").is_err());
    }
}
