//! The offline-design side of the plugin ABI, shared by the four state-feedback plugins:
//! the JSON request the daemon and the tools send to a plugin's `design`, the JSON reply,
//! and [`state_feedback_plugin!`], which makes a complete plugin from a design function.
//!
//! Request: `{"model": {"a": [[…]…], "b": [[…]…]}, "dt_s": 0.01, "params": {"key": value…}}`
//! (the continuous model the gains are designed on, the loop period, and the plugin's
//! parameters; values may be JSON strings, numbers or booleans).
//! Reply: `{"k": [k1, k2, k3, k4], "poles": [[re, im]…], "discrete": bool, "note": "…"}`,
//! with five gains and five poles for `integral = true` (K₅ on ∫(φ − r) dt).
//!
//! [`state_feedback_plugin!`]: crate::state_feedback_plugin

use crate::params::Params;
use serde_json::{Value, json};

/// A parsed design request.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignRequest {
    /// Rows of the continuous A (n×n) and B (n×m).
    pub a: Vec<Vec<f64>>,
    /// Rows of the continuous B (n×m).
    pub b: Vec<Vec<f64>>,
    /// The loop period \[s\] (0.01 when the request has none).
    pub dt_s: f64,
    /// The plugin's parameters, as `key=value` pairs.
    pub params: Params,
}

/// What is wrong with a design request; each names the field or parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignRequestError {
    /// The text does not parse (the parser's message).
    #[error("design request is not JSON: {0}")]
    NotJson(String),
    /// A required field is absent (`"model"`, `model.a`, `model.b`).
    #[error("design request: no {0}")]
    Missing(&'static str),
    /// `model.a` or `model.b` is not an array of rows.
    #[error("design request: model.{0} must be an array of rows")]
    NotRows(&'static str),
    /// A row is not an array.
    #[error("design request: model.{matrix}[{row}] must be an array")]
    NotARow {
        /// `a` or `b`.
        matrix: &'static str,
        /// The row.
        row: usize,
    },
    /// An entry is not a finite number (the entry as JSON).
    #[error("design request: model.{matrix}[{row}] has a non-finite or non-numeric entry {entry}")]
    BadEntry {
        /// `a` or `b`.
        matrix: &'static str,
        /// The row.
        row: usize,
        /// The entry, as JSON.
        entry: String,
    },
    /// `dt_s` is not positive.
    #[error("design request: dt_s = {0} must be positive")]
    Period(f64),
    /// `"params"` is not an object.
    #[error("design request: \"params\" must be an object")]
    ParamsNotAnObject,
    /// A parameter's value is an array or object (as JSON).
    #[error("design request: parameter `{key}` = {value} is not a scalar")]
    NotAScalar {
        /// The parameter.
        key: String,
        /// Its value, as JSON.
        value: String,
    },
}

fn rows(v: &Value, matrix: &'static str) -> Result<Vec<Vec<f64>>, DesignRequestError> {
    let arr = v.as_array().ok_or(DesignRequestError::NotRows(matrix))?;
    arr.iter()
        .enumerate()
        .map(|(row, r)| {
            r.as_array()
                .ok_or(DesignRequestError::NotARow { matrix, row })?
                .iter()
                .map(|e| {
                    e.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                        DesignRequestError::BadEntry {
                            matrix,
                            row,
                            entry: e.to_string(),
                        }
                    })
                })
                .collect()
        })
        .collect()
}

impl DesignRequest {
    /// Parse the JSON request described in the module docs.
    ///
    /// # Errors
    /// A [`DesignRequestError`] naming what is missing or malformed (`model.a`, `dt_s`, a
    /// parameter).
    pub fn parse(text: &str) -> Result<DesignRequest, DesignRequestError> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| DesignRequestError::NotJson(e.to_string()))?;
        let model = v
            .get("model")
            .ok_or(DesignRequestError::Missing("\"model\""))?;
        let field = |name: &'static str, missing: &'static str| {
            model.get(name).ok_or(DesignRequestError::Missing(missing))
        };
        let a = rows(field("a", "model.a")?, "a")?;
        let b = rows(field("b", "model.b")?, "b")?;
        let dt_s = v.get("dt_s").and_then(Value::as_f64).unwrap_or(0.01);
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(DesignRequestError::Period(dt_s));
        }
        let mut pairs = Vec::new();
        if let Some(p) = v.get("params") {
            let obj = p.as_object().ok_or(DesignRequestError::ParamsNotAnObject)?;
            for (k, val) in obj {
                let s = match val {
                    Value::String(s) => s.clone(),
                    Value::Number(n) => n.to_string(),
                    Value::Bool(b) => b.to_string(),
                    other => {
                        return Err(DesignRequestError::NotAScalar {
                            key: k.clone(),
                            value: other.to_string(),
                        });
                    }
                };
                pairs.push((k.clone(), s));
            }
        }
        Ok(DesignRequest {
            a,
            b,
            dt_s,
            params: Params::from_pairs(pairs),
        })
    }

    /// The parameters without the keys only the state-feedback law reads (friction
    /// compensation, `u_max_v`: those are for `create`). `integral` stays: it decides
    /// how many gains the design makes.
    pub fn design_params(&self) -> Params {
        Params::from_pairs(
            self.params
                .iter()
                .filter(|(k, _)| !crate::state_feedback::is_law_only_key(k)),
        )
    }

    /// The `integral` parameter (default false) and, for LQR, `q_int` (default 1): `None`
    /// without integral action, `Some(q_int)` with it.
    ///
    /// # Errors
    /// A [`ParamError`](crate::ParamError) naming `integral` or `q_int` for a value that
    /// is not a boolean, or a `q_int` that is not a positive finite number.
    pub fn integral(&self) -> Result<Option<f64>, crate::ParamError> {
        self.integral_or(1.0)
    }

    /// As [`DesignRequest::integral`] with `q_int` defaulting to `q_int_default`.
    ///
    /// # Errors
    /// As [`DesignRequest::integral`].
    pub fn integral_or(&self, q_int_default: f64) -> Result<Option<f64>, crate::ParamError> {
        let integral = self.params.bool_or("integral", false)?;
        let raw = self.params.get("q_int").map(str::to_owned);
        let q_int = match self.params.f64_or("q_int", q_int_default) {
            Ok(q) if q > 0.0 => q,
            Ok(_) | Err(_) => {
                return Err(crate::ParamError::Invalid {
                    key: "q_int".to_owned(),
                    value: raw.unwrap_or_default(),
                    expected: "a positive finite number",
                });
            }
        };
        Ok(integral.then_some(q_int))
    }
}

/// The reply of a successful design.
pub fn design_reply(k: &[f64], poles: &[[f64; 2]], discrete: bool, note: &str) -> String {
    json!({"k": k, "poles": poles, "discrete": discrete, "note": note}).to_string()
}

/// Defines a complete state-feedback plugin: a controller running [`StateFeedback`]
/// (whose create parameters it takes), accepting the design's own parameter keys at create
/// too (the daemon passes one parameter set to both), and exporting `design`.
///
/// ```ignore
/// poise_plugin::state_feedback_plugin!(
///     name = "lqr",
///     description = "…",
///     design_keys = ["cost_factor", "discrete"],
///     design_schema = r#"{"name":"cost_factor", …},"#,
///     design = design,
/// );
/// ```
///
/// [`StateFeedback`]: crate::StateFeedback
#[macro_export]
macro_rules! state_feedback_plugin {
    (name = $name:literal, description = $desc:literal, design_keys = [$($key:literal),* $(,)?],
     design_schema = $schema:literal, design = $design:expr $(,)?) => {
        /// The plugin's controller: the shared state-feedback law.
        pub struct Plugin($crate::StateFeedback);

        /// The keys `design` reads; `create` accepts and ignores them.
        pub const DESIGN_KEYS: &[&str] = &[$($key),*];

        impl $crate::Controller for Plugin {
            fn create(params: &$crate::Params) -> Result<Self, $crate::BoxError> {
                // A key both read (`integral`) goes to the law too.
                let law = $crate::Params::from_pairs(params.iter().filter(|(k, _)| {
                    !DESIGN_KEYS.contains(k) || $crate::state_feedback::KEYS.contains(k)
                }));
                <$crate::StateFeedback as $crate::Controller>::create(&law).map(Plugin)
            }
            fn reset(&mut self, x: &[f64; 4], r_rad: f64) {
                <$crate::StateFeedback as $crate::Controller>::reset(&mut self.0, x, r_rad)
            }
            fn step(&mut self, input: &$crate::StepInput, gains: &$crate::Gains) -> f64 {
                <$crate::StateFeedback as $crate::Controller>::step(&mut self.0, input, gains)
            }
            fn accepts_gains(&self, gains: &$crate::Gains) -> bool {
                <$crate::StateFeedback as $crate::Controller>::accepts_gains(&self.0, gains)
            }
            fn report(&self) -> $crate::StepReport {
                <$crate::StateFeedback as $crate::Controller>::report(&self.0)
            }
        }

        $crate::export_controller!(
            Plugin,
            $name,
            $desc,
            concat!("[", $schema, $crate::state_feedback_schema_entries!(), "]"),
            design = $design
        );
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_with_any_scalar_params() {
        let r = DesignRequest::parse(
            r#"{"model":{"a":[[0,1],[2,0]],"b":[[0],[1]]},"dt_s":0.02,"params":{"ts":"0.6","discrete":true,"n":3,"friction_c":0.3}}"#,
        )
        .unwrap();
        assert_eq!(r.a, vec![vec![0.0, 1.0], vec![2.0, 0.0]]);
        assert_eq!(r.dt_s, 0.02);
        assert_eq!(r.params.get("discrete"), Some("true"));
        assert_eq!(r.params.get("n"), Some("3"));
        assert_eq!(r.design_params().get("friction_c"), None);
    }

    #[test]
    fn integral_and_q_int_are_read_and_checked() {
        let req = |params: &str| {
            DesignRequest::parse(&format!(
                r#"{{"model":{{"a":[[0]],"b":[[1]]}},"params":{{{params}}}}}"#
            ))
            .unwrap()
        };
        assert_eq!(req("").integral().unwrap(), None);
        assert_eq!(req(r#""integral":true"#).integral().unwrap(), Some(1.0));
        assert_eq!(
            req(r#""integral":"on","q_int":"25""#).integral().unwrap(),
            Some(25.0)
        );
        let r = req(r#""integral":true,"u_max_v":6,"friction_c":0.3"#);
        assert_eq!(r.design_params().keys().collect::<Vec<_>>(), ["integral"]);
        for (bad, key) in [
            (r#""integral":"x""#, "`integral`"),
            (r#""integral":true,"q_int":0"#, "`q_int`"),
            (r#""integral":true,"q_int":-2"#, "`q_int`"),
            (r#""integral":true,"q_int":"nan""#, "`q_int`"),
        ] {
            let e = req(bad).integral().unwrap_err().to_string();
            assert!(e.contains(key), "{bad}: {e}");
        }
    }

    #[test]
    fn bad_requests_say_what_is_wrong() {
        for (text, why) in [
            ("nope", "not JSON"),
            (r#"{"dt_s":1}"#, "no \"model\""),
            (r#"{"model":{"a":[[0]]}}"#, "model.b"),
            (r#"{"model":{"a":[["x"]],"b":[[1]]}}"#, "non-numeric"),
            (r#"{"model":{"a":[[0]],"b":[[1]]},"dt_s":-1}"#, "dt_s"),
            (
                r#"{"model":{"a":[[0]],"b":[[1]]},"params":{"k":[1]}}"#,
                "not a scalar",
            ),
        ] {
            let e = DesignRequest::parse(text).unwrap_err().to_string();
            assert!(e.contains(why), "{text}: {e}");
        }
    }

    #[test]
    fn the_reply_carries_k_and_poles() {
        let v: Value =
            serde_json::from_str(&design_reply(&[-1.0, -2.0], &[[-1.0, 0.5]], true, "x")).unwrap();
        assert_eq!(v["k"][1], -2.0);
        assert_eq!(v["poles"][0][1], 0.5);
        assert_eq!(v["discrete"], true);
    }
}
