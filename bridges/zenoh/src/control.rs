//! The `…/control` queryable: a query's payload is one JSON object naming a command with
//! the CLI's words and arguments, checked as the CLI checks them; the reply is what
//! `poise --json` prints for that command.
//!
//! | `command` | other keys | as |
//! |---|---|---|
//! | `"status"` | | `poise status` |
//! | `"gains set"` | `k` (array), `force` (bool), `trial_s` (number) | `poise gains set` |
//! | `"gains revert"` | `gain_id` (integer, optional) | `poise gains revert` |
//! | `"arm"`, `"disarm"` | | `poise arm`, `poise disarm` |
//! | `"reference"` | `mode` (`hold`, `step`, `ramp`, `sine`), `value_rad`, `rate_rad_s`, `offset_rad`, `amplitude_rad`, `period_s` | `poise reference …` |
//! | `"controller switch"` | `name`, `params` (array of `KEY=VALUE`), `force` | `poise controller switch` |
//!
//! A request the daemon refuses is answered (`{"accepted": false, "error": …}` with the
//! daemon's reason); a malformed query gets a Zenoh error reply of the same shape.

use poise_client::RequestError;
use poise_client::reply::{error_of, reply_json, status_json};
use poise_client::requests::{ReferenceCmd, reference_request, set_gains_request, switch_request};
use poise_ipc::{ControlKind, ControlReply, ControlRequest};
use serde_json::{Value, json};

/// Why a control query was not forwarded.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// The payload is not a JSON object.
    #[error("the payload is not a JSON object: {0}")]
    NotJson(String),
    /// `command` is missing or unknown.
    #[error(
        "unknown command {0:?}: expected status, gains set, gains revert, arm, disarm, reference or controller switch"
    )]
    Command(String),
    /// A key is missing or has the wrong type.
    #[error("{command}: {problem}")]
    Field {
        /// The command.
        command: String,
        /// Which key and what is wrong.
        problem: String,
    },
    /// The CLI's own check refused it (a `--trial` out of range, a bad parameter…).
    #[error("{0}")]
    Refused(#[from] RequestError),
}

/// A parsed control query: the request, and how its reply is printed.
#[derive(Debug)]
pub struct Parsed {
    /// The request for the daemon.
    pub request: ControlRequest,
    /// The command, as the reply names it.
    pub command: &'static str,
}

fn num(v: &Value, command: &str, key: &str, default: Option<f64>) -> Result<f64, QueryError> {
    match (v.get(key), default) {
        (None | Some(Value::Null), Some(d)) => Ok(d),
        (Some(x), _) if x.is_number() => Ok(x.as_f64().expect("a number")),
        (x, _) => Err(QueryError::Field {
            command: command.to_string(),
            problem: match x {
                None => format!("{key:?} is missing"),
                Some(x) => format!("{key:?} must be a number, not {x}"),
            },
        }),
    }
}

fn flag(v: &Value, command: &str, key: &str) -> Result<bool, QueryError> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(false),
        Some(Value::Bool(b)) => Ok(*b),
        Some(x) => Err(QueryError::Field {
            command: command.to_string(),
            problem: format!("{key:?} must be true or false, not {x}"),
        }),
    }
}

/// Parse a query's payload.
///
/// # Errors
/// A [`QueryError`] saying what is wrong with it.
pub fn parse(payload: &[u8]) -> Result<Parsed, QueryError> {
    let v: Value = serde_json::from_slice(payload)
        .map_err(|e| QueryError::NotJson(e.to_string()))
        .and_then(|v: Value| {
            if v.is_object() {
                Ok(v)
            } else {
                Err(QueryError::NotJson(format!("got {v}")))
            }
        })?;
    let command = v.get("command").and_then(Value::as_str).unwrap_or("");
    let field = |problem: String| QueryError::Field {
        command: command.to_string(),
        problem,
    };
    let (request, command) = match command {
        "status" => (ControlRequest::new(ControlKind::Status), "status"),
        "gains set" => {
            let k = v
                .get("k")
                .and_then(Value::as_array)
                .ok_or_else(|| field("\"k\" must be an array of numbers".into()))?
                .iter()
                .map(|x| {
                    x.as_f64()
                        .ok_or_else(|| field(format!("a gain is not a number: {x}")))
                })
                .collect::<Result<Vec<f64>, _>>()?;
            let trial = match v.get("trial_s") {
                None | Some(Value::Null) => None,
                Some(_) => Some(num(&v, command, "trial_s", None)?),
            };
            (
                set_gains_request(&k, flag(&v, command, "force")?, trial)?,
                "gains set",
            )
        }
        "gains revert" => {
            let id = match v.get("gain_id") {
                None | Some(Value::Null) => 0,
                Some(x) => x
                    .as_u64()
                    .ok_or_else(|| field(format!("\"gain_id\" must be an integer, not {x}")))?,
            };
            (ControlRequest::revert_gains(id), "gains revert")
        }
        "arm" => (ControlRequest::new(ControlKind::Arm), "arm"),
        "disarm" => (ControlRequest::new(ControlKind::Disarm), "disarm"),
        "reference" => {
            let mode = v.get("mode").and_then(Value::as_str).unwrap_or("");
            let cmd = match mode {
                "hold" => ReferenceCmd::Hold {
                    value: num(&v, command, "value_rad", None)?,
                },
                "step" => ReferenceCmd::Step {
                    value: num(&v, command, "value_rad", None)?,
                },
                "ramp" => ReferenceCmd::Ramp {
                    to: num(&v, command, "value_rad", None)?,
                    rate: num(&v, command, "rate_rad_s", None)?,
                },
                "sine" => ReferenceCmd::Sine {
                    offset: num(&v, command, "offset_rad", Some(0.0))?,
                    amplitude: num(&v, command, "amplitude_rad", None)?,
                    period: num(&v, command, "period_s", None)?,
                },
                other => {
                    return Err(field(format!(
                        "mode {other:?}: expected hold, step, ramp or sine"
                    )));
                }
            };
            (reference_request(cmd)?, "reference")
        }
        "controller switch" => {
            let name = v
                .get("name")
                .and_then(Value::as_str)
                .ok_or_else(|| field("\"name\" must be a string".into()))?;
            let params = match v.get("params") {
                None | Some(Value::Null) => Vec::new(),
                Some(Value::Array(a)) => a
                    .iter()
                    .map(|p| {
                        p.as_str()
                            .map(str::to_string)
                            .ok_or_else(|| field(format!("a parameter is not a string: {p}")))
                    })
                    .collect::<Result<_, _>>()?,
                Some(x) => return Err(field(format!("\"params\" must be an array, not {x}"))),
            };
            (
                switch_request(name, &params, flag(&v, command, "force")?)?,
                "controller switch",
            )
        }
        other => return Err(QueryError::Command(other.to_string())),
    };
    Ok(Parsed { request, command })
}

/// The reply to a forwarded request, as `poise --json COMMAND` prints it.
pub fn reply_value(command: &str, reply: &ControlReply) -> Value {
    if !reply.is_ok() {
        return json!({"accepted": false, "error": error_of(reply)});
    }
    match command {
        "status" => status_json(reply),
        "arm" | "disarm" => {
            json!({"accepted": true, "armed": reply.status.armed(), "applied_tick": reply.applied_tick})
        }
        "reference" => json!({"accepted": true, "applied_tick": reply.applied_tick}),
        _ => reply_json(reply),
    }
}

/// A refusal as a reply payload.
pub fn refusal(message: &str) -> Value {
    json!({"accepted": false, "error": message})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_queries_say_what_is_wrong() {
        for (payload, want) in [
            (&b"not json"[..], "not a JSON object"),
            (b"[1, 2]", "not a JSON object"),
            (b"{}", "unknown command \"\""),
            (b"{\"command\": \"explode\"}", "unknown command \"explode\""),
            (b"{\"command\": \"gains set\"}", "\"k\" must be an array"),
            (
                b"{\"command\": \"gains set\", \"k\": [1, \"x\"]}",
                "not a number",
            ),
            (
                b"{\"command\": \"gains set\", \"k\": [1,2,3,4], \"trial_s\": -1}",
                "--trial -1",
            ),
            (
                b"{\"command\": \"gains set\", \"k\": [1,2,3,4], \"force\": 1}",
                "\"force\" must be true or false",
            ),
            (
                b"{\"command\": \"reference\", \"mode\": \"jump\"}",
                "expected hold, step",
            ),
            (
                b"{\"command\": \"reference\", \"mode\": \"hold\"}",
                "\"value_rad\" is missing",
            ),
            (
                b"{\"command\": \"controller switch\", \"name\": \"lqr\", \"params\": [\"ts\"]}",
                "expected KEY=VALUE",
            ),
        ] {
            let e = parse(payload).unwrap_err().to_string();
            assert!(
                e.contains(want),
                "{}: {e}",
                String::from_utf8_lossy(payload)
            );
        }
    }

    #[test]
    fn well_formed_queries_build_the_cli_request() {
        let p = parse(br#"{"command": "gains set", "k": [-1, -30, -0.7, -2.5], "force": true}"#)
            .unwrap();
        assert_eq!(p.request.kind().unwrap(), ControlKind::SetGains);
        assert_eq!(p.request.values().unwrap(), &[-1.0, -30.0, -0.7, -2.5]);
        assert!(p.request.force());
        let p = parse(
            br#"{"command": "reference", "mode": "sine", "amplitude_rad": 1, "period_s": 4}"#,
        )
        .unwrap();
        assert_eq!(p.request.kind().unwrap(), ControlKind::SetReference);
        assert_eq!(parse(br#"{"command": "arm"}"#).unwrap().command, "arm");
    }
}
