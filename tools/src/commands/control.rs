//! Commands that talk to the daemon's `control` service: status, gains, controller, arm and
//! disarm, reference.

use crate::error::CliError;
use poise_client::reply::{error_of, format_k, format_poles, reply_json, runs_with, status_json};
pub use poise_client::requests::{
    ControllerCmd, GainsCmd, ReferenceCmd, reference_request, set_gains_request, switch_request,
};
use poise_client::{Control, Target};
use poise_ipc::{ControlKind, ControlReply, ControlRequest};
use serde_json::{Value, json};

fn print_reply(
    json_out: bool,
    reply: &ControlReply,
    human: impl FnOnce(&ControlReply) -> String,
) -> Result<(), CliError> {
    let ok = reply.is_ok();
    if json_out {
        let v = if ok {
            reply_json(reply)
        } else {
            json!({"accepted": false, "error": error_of(reply)})
        };
        println!("{v}");
    } else if ok {
        println!("{}", human(reply));
    }
    match (ok, json_out) {
        (true, _) => Ok(()),
        // The JSON already carries the error; exit non-zero without repeating it.
        (false, true) => Err(CliError::Printed(error_of(reply))),
        (false, false) => Err(CliError::Message(error_of(reply))),
    }
}

/// `poise status`.
///
/// # Errors
/// No daemon answers.
pub fn status(t: &Target, json_out: bool) -> Result<(), CliError> {
    let c = Control::connect(t)?;
    let reply = c.request(&ControlRequest::new(ControlKind::Status))?;
    let s = &reply.status;
    if json_out {
        println!("{}", status_json(&reply));
    } else {
        let w: std::collections::HashMap<String, String> = runs_with(&reply).into_iter().collect();
        println!(
            "instance {}: {} at tick {}, controller {}, gain set {}: K = [{}], r = {} rad",
            t.instance,
            if s.armed() { "armed" } else { "disarmed" },
            s.tick,
            s.controller().unwrap_or("?"),
            s.gain_id,
            format_k(s.k().unwrap_or(&[])),
            w.get("reference_rad")
                .and_then(|r| r.parse::<f64>().ok())
                .map_or("?".to_string(), |r| format!("{r:.3}"))
        );
        if let (Some(cfg), Some(driver), Some(rate), Some(dir)) = (
            w.get("config"),
            w.get("driver"),
            w.get("rate_hz"),
            w.get("plugin_dir"),
        ) {
            println!(
                "runs with: config {cfg} ({} reloads), driver {driver} at {rate} Hz, plugins from {dir}, control access {}, pid {}",
                w.get("reloads").map_or("0", String::as_str),
                w.get("control_access").map_or("?", String::as_str),
                w.get("pid").map_or("?", String::as_str),
            );
        }
        if let Some(l) = status_json(&reply).get("serial") {
            println!(
                "serial: {} frames ok, {} CRC errors, {} framing errors, {} sequence gaps, {} replays, {} late, {}",
                l["frames_ok"],
                l["crc_errors"],
                l["framing_errors"],
                l["seq_gaps"],
                l["replays"],
                l["late_frames"],
                if l["stale"] == true { "STALE" } else { "fresh" }
            );
        }
        let v = status_json(&reply);
        if let Some(x) = v.get("excitation").filter(|x| x.is_object()) {
            println!(
                "excitation: {} ({} V) by pid {}, {:.1} s left",
                x["signal"].as_str().unwrap_or("?"),
                x["amplitude_v"],
                x["holder_pid"],
                x["ends_in_s"].as_f64().unwrap_or(f64::NAN)
            );
        }
        if let Some(l) = v.get("lease").filter(|l| l.is_object()) {
            println!("tuning lease: held by pid {}", l["holder_pid"]);
        }
    }
    Ok(())
}

/// `poise gains …`.
///
/// # Errors
/// No daemon answers, or it refuses.
pub fn gains(t: &Target, json_out: bool, cmd: GainsCmd) -> Result<(), CliError> {
    let c = Control::connect(t)?;
    match cmd {
        GainsCmd::Show => {
            let reply = c.request(&ControlRequest::new(ControlKind::Status))?;
            let s = &reply.status;
            if json_out {
                println!(
                    "{}",
                    json!({"gain_id": s.gain_id, "k": s.k().unwrap_or(&[]), "controller": s.controller().unwrap_or("?")})
                );
            } else {
                println!(
                    "gain set {} ({}): K = [{}]",
                    s.gain_id,
                    s.controller().unwrap_or("?"),
                    format_k(s.k().unwrap_or(&[]))
                );
            }
            Ok(())
        }
        GainsCmd::Set { k, force, trial } => {
            let req = set_gains_request(&k, force, trial)?;
            let reply = c.request(&req)?;
            print_reply(json_out, &reply, |r| {
                format!(
                    "gain set {} applied at tick {}; closed-loop poles on the model: {}",
                    r.gain_id,
                    r.applied_tick,
                    format_poles(r)
                )
            })
        }
        GainsCmd::Revert { id } => {
            let reply = c.request(&ControlRequest::revert_gains(id.unwrap_or(0)))?;
            print_reply(json_out, &reply, |r| {
                format!(
                    "reverted: gain set {} applied at tick {}",
                    r.gain_id, r.applied_tick
                )
            })
        }
        GainsCmd::History => {
            let reply = c.request(&ControlRequest::new(ControlKind::GainHistory))?;
            let text = reply.text().unwrap_or("").to_string();
            if json_out {
                let rows: Vec<Value> = text
                    .lines()
                    .filter_map(|l| {
                        let f: Vec<&str> = l.split_whitespace().collect();
                        (f.len() >= 4).then(|| {
                            json!({
                                "gain_id": f[0].parse::<u64>().unwrap_or(0),
                                "applied_tick": f[1].parse::<u64>().unwrap_or(0),
                                "source": f[2],
                                "controller": f[3],
                                "k": f[4..].iter().filter_map(|v| v.parse::<f64>().ok()).collect::<Vec<_>>(),
                            })
                        })
                    })
                    .collect();
                println!("{}", Value::Array(rows));
                Ok(())
            } else {
                // The daemon's first line says how many of the oldest sets it dropped.
                let (dropped, sets) = match text.split_once('\n') {
                    Some((first, rest)) if first.starts_with("dropped ") => (Some(first), rest),
                    _ => (None, text.as_str()),
                };
                print_reply(false, &reply, |_| {
                    let mut out = format!("id tick source controller K\n{}", sets.trim_end());
                    if let Some(d) = dropped {
                        let n = d.trim_start_matches("dropped ");
                        out.push_str(&format!(
                            "\n({n} older gain set(s) dropped: the daemon keeps [service] history_len)"
                        ));
                    }
                    out
                })
            }
        }
    }
}

/// `poise controller …`.
///
/// # Errors
/// No daemon answers, a `--param` is not `KEY=VALUE`, or the daemon refuses.
pub fn controller(t: &Target, json_out: bool, cmd: ControllerCmd) -> Result<(), CliError> {
    let c = Control::connect(t)?;
    match cmd {
        ControllerCmd::List => {
            let reply = c.request(&ControlRequest::new(ControlKind::ListPlugins))?;
            let text = reply.text().unwrap_or("").to_string();
            if json_out && reply.is_ok() {
                let rows: Vec<Value> = text
                    .lines()
                    .map(|l| {
                        let (n, d) = l.split_once('\t').unwrap_or((l, ""));
                        json!({"name": n, "description": d})
                    })
                    .collect();
                println!("{}", Value::Array(rows));
                return Ok(());
            }
            print_reply(json_out, &reply, |_| text.trim_end().to_string())
        }
        ControllerCmd::Switch {
            name,
            params,
            force,
        } => {
            let req = switch_request(&name, &params, force)?;
            let reply = c.request(&req)?;
            if json_out && reply.is_ok() {
                let mut v = reply_json(&reply);
                // The reply's text: "u_step_v=… transfer_v=… bumpless_v=…".
                let text = reply.text().unwrap_or("");
                let field = |key: &str| {
                    text.split_whitespace()
                        .filter_map(|p| p.split_once('='))
                        .find(|(k, _)| *k == key)
                        .and_then(|(_, v)| v.parse::<f64>().ok())
                };
                let (step, bound) = (field("u_step_v"), field("bumpless_v"));
                v["u_step_v"] = json!(step);
                v["bumpless_v"] = json!(bound);
                v["transfer_v"] = json!(field("transfer_v"));
                v["bumpless"] = json!(matches!((step, bound), (Some(s), Some(b)) if s.abs() <= b));
                v["controller"] = json!(name);
                println!("{v}");
                return Ok(());
            }
            print_reply(json_out, &reply, |r| {
                format!(
                    "controller {name} took over at tick {} with gain set {} (K = [{}]); poles: {}",
                    r.applied_tick,
                    r.gain_id,
                    format_k(r.status.k().unwrap_or(&[])),
                    format_poles(r)
                )
            })
        }
    }
}

/// `poise arm` (`arm`) or `poise disarm`.
///
/// # Errors
/// No daemon answers, or it refuses (not near upright).
pub fn arm(t: &Target, json_out: bool, arm: bool) -> Result<(), CliError> {
    let c = Control::connect(t)?;
    let kind = if arm {
        ControlKind::Arm
    } else {
        ControlKind::Disarm
    };
    let reply = c.request(&ControlRequest::new(kind))?;
    if json_out && reply.is_ok() {
        println!(
            "{}",
            json!({"accepted": true, "armed": reply.status.armed(), "applied_tick": reply.applied_tick})
        );
        return Ok(());
    }
    print_reply(json_out, &reply, |r| {
        format!(
            "{} at tick {}",
            if arm { "armed" } else { "disarmed" },
            r.applied_tick
        )
    })
}

/// `poise reference …`.
///
/// # Errors
/// No daemon answers, or it refuses the reference.
pub fn reference(t: &Target, json_out: bool, cmd: ReferenceCmd) -> Result<(), CliError> {
    let req = reference_request(cmd)?;
    let c = Control::connect(t)?;
    let reply = c.request(&req)?;
    if json_out && reply.is_ok() {
        println!(
            "{}",
            json!({"accepted": true, "applied_tick": reply.applied_tick})
        );
        return Ok(());
    }
    print_reply(json_out, &reply, |r| {
        format!("reference set at tick {}", r.applied_tick)
    })
}
