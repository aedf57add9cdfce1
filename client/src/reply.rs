//! Replies as the CLI prints them: the refusal's whole message, and the JSON objects of
//! `poise --json` (what the bridges answer with too).

use poise_ipc::ControlReply;
use serde_json::{Value, json};

/// Why a request was refused: the whole message, which a long one carries in `text`.
pub fn error_of(reply: &ControlReply) -> String {
    match reply.text() {
        Ok(t) if !t.is_empty() => t.to_string(),
        _ => reply.error().unwrap_or("request rejected").to_string(),
    }
}

/// The closed-loop poles of a reply as `[re, im]` pairs.
pub fn poles_json(reply: &ControlReply) -> Value {
    json!(
        reply
            .poles()
            .unwrap_or(&[])
            .iter()
            .map(|p| [p[0], p[1]])
            .collect::<Vec<_>>()
    )
}

/// An accepted reply as `poise gains set --json` (and the other setters) print it.
pub fn reply_json(reply: &ControlReply) -> Value {
    json!({
        "accepted": true,
        "gain_id": reply.gain_id,
        "applied_tick": reply.applied_tick,
        "poles": poles_json(reply),
    })
}

/// A status reply as `poise status --json` prints it.
pub fn status_json(reply: &ControlReply) -> Value {
    let s = &reply.status;
    let mut v = json!({
        "armed": s.armed(),
        "tick": s.tick,
        "controller": s.controller().unwrap_or("?"),
        "gain_id": s.gain_id,
        "k": s.k().unwrap_or(&[]),
    });
    for (key, value) in runs_with(reply) {
        let value = match key.as_str() {
            "rate_hz" | "reference_rad" => value.parse::<f64>().map_or(json!(value), |x| json!(x)),
            "reloads" | "pid" | "loop_cpu" => {
                value.parse::<u64>().map_or(json!(value), |x| json!(x))
            }
            // The serial link's counters come as one JSON object.
            "serial" | "excitation" | "lease" | "limits" => {
                serde_json::from_str::<Value>(&value).unwrap_or(json!(value))
            }
            _ => json!(value),
        };
        let key = if key == "config" {
            "config_source".to_string()
        } else {
            key
        };
        v[key] = value;
    }
    v
}

/// What the daemon runs with: the `key=value` lines of a status reply's text.
pub fn runs_with(reply: &ControlReply) -> Vec<(String, String)> {
    reply
        .text()
        .unwrap_or("")
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// Gains as the status line prints them.
pub fn format_k(k: &[f64]) -> String {
    k.iter()
        .map(|v| format!("{v:.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Poles as the setters' lines print them, with |z|.
pub fn format_poles(reply: &ControlReply) -> String {
    reply
        .poles()
        .unwrap_or(&[])
        .iter()
        .map(|p| format!("{:.4}{:+.4}i (|z| {:.4})", p[0], p[1], p[0].hypot(p[1])))
        .collect::<Vec<_>>()
        .join(", ")
}
