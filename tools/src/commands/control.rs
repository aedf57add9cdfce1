//! Commands that talk to the daemon's `control` service: status, gains, controller, arm and
//! disarm, reference.

use crate::client::{Control, Target};
use crate::error::CliError;
use clap::Subcommand;
use poise_ipc::{ControlKind, ControlReply, ControlRequest, ReferenceCommand, ReferenceMode};
use serde_json::{Value, json};

/// `poise gains …`
#[derive(Subcommand, Debug)]
pub enum GainsCmd {
    /// The active gain set.
    Show,
    /// Apply a new gain set K1 K2 K3 K4, or K1..K5 for a controller with integral=true
    /// (validated against the running controller and the model unless --force).
    Set {
        /// Gains. `NaN` and `inf` parse too (the daemon refuses them, by name); put `--`
        /// before the values for `-inf`, which would otherwise read as an option.
        #[arg(allow_negative_numbers = true, num_args = 1..)]
        k: Vec<f64>,
        /// Apply even if the bound or the model's closed-loop poles object.
        #[arg(long)]
        force: bool,
        /// Revert by itself if |θ| or |u| leave the trial bounds within SECS.
        #[arg(long, value_name = "SECS")]
        trial: Option<f64>,
    },
    /// Back to the previous gain set, or to gain set ID.
    Revert {
        /// The gain set to go back to (default: the previous one).
        id: Option<u64>,
    },
    /// Every gain set applied since start, newest first.
    History,
}

/// `poise controller …`
#[derive(Subcommand, Debug)]
pub enum ControllerCmd {
    /// The plugins in the daemon's plugin directory.
    List,
    /// Load plugin NAME, design its gains, and hand it to the loop (bumpless).
    Switch {
        /// The plugin's name.
        name: String,
        /// Plugin parameters.
        #[arg(long = "param", value_name = "KEY=VALUE")]
        params: Vec<String>,
        /// Take over even if the model's closed-loop poles object.
        #[arg(long)]
        force: bool,
    },
}

/// `poise reference …`
#[derive(Subcommand, Debug)]
pub enum ReferenceCmd {
    /// Hold r at VALUE [rad].
    Hold {
        /// r [rad].
        #[arg(allow_negative_numbers = true)]
        value: f64,
    },
    /// Step r to VALUE [rad] now.
    Step {
        /// r [rad].
        #[arg(allow_negative_numbers = true)]
        value: f64,
    },
    /// Ramp r from where it is to TO [rad] at RATE [rad/s].
    Ramp {
        /// The end value [rad].
        #[arg(allow_negative_numbers = true)]
        to: f64,
        /// The slope [rad/s].
        #[arg(long)]
        rate: f64,
    },
    /// r = OFFSET + AMPLITUDE·sin(2πt/PERIOD).
    Sine {
        /// OFFSET [rad].
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        offset: f64,
        /// AMPLITUDE [rad].
        #[arg(long)]
        amplitude: f64,
        /// PERIOD [s].
        #[arg(long)]
        period: f64,
    },
    /// The reference work's 40 s tracking scenario, started now.
    ThesisTracking,
}

/// Why a request was refused: the whole message, which a long one carries in `text`.
pub fn error_of(reply: &ControlReply) -> String {
    match reply.text() {
        Ok(t) if !t.is_empty() => t.to_string(),
        _ => reply.error().unwrap_or("request rejected").to_string(),
    }
}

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

fn poles_json(reply: &ControlReply) -> Value {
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
            "rate_hz" => value.parse::<f64>().map_or(json!(value), |x| json!(x)),
            "reloads" | "pid" | "loop_cpu" => {
                value.parse::<u64>().map_or(json!(value), |x| json!(x))
            }
            // The serial link's counters come as one JSON object.
            "serial" => serde_json::from_str::<Value>(&value).unwrap_or(json!(value)),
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
fn runs_with(reply: &ControlReply) -> Vec<(String, String)> {
    reply
        .text()
        .unwrap_or("")
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

fn format_k(k: &[f64]) -> String {
    k.iter()
        .map(|v| format!("{v:.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn format_poles(reply: &ControlReply) -> String {
    reply
        .poles()
        .unwrap_or(&[])
        .iter()
        .map(|p| format!("{:.4}{:+.4}i (|z| {:.4})", p[0], p[1], p[0].hypot(p[1])))
        .collect::<Vec<_>>()
        .join(", ")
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
        println!(
            "instance {}: {} at tick {}, controller {}, gain set {}: K = [{}]",
            t.instance,
            if s.armed() { "armed" } else { "disarmed" },
            s.tick,
            s.controller().unwrap_or("?"),
            s.gain_id,
            format_k(s.k().unwrap_or(&[]))
        );
        let w: std::collections::HashMap<String, String> = runs_with(&reply).into_iter().collect();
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
    }
    Ok(())
}

/// The request of `poise gains set K… [--force] [--trial SECS]`, checked as the CLI does.
///
/// # Errors
/// A `--trial` outside (0, 3600] s, or gains the message cannot carry.
pub fn set_gains_request(
    k: &[f64],
    force: bool,
    trial: Option<f64>,
) -> Result<ControlRequest, CliError> {
    let trial_ms = match trial {
        Some(s) if !(s.is_finite() && s > 0.0 && s <= 3600.0) => {
            return Err(CliError::Message(format!(
                "--trial {s}: must be a duration in (0, 3600] s"
            )));
        }
        Some(s) => (s * 1000.0).round() as u32,
        None => 0,
    };
    Ok(ControlRequest::set_gains(k, trial_ms, force)?)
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

/// The request of `poise controller switch NAME [--param K=V]… [--force]`, checked as the
/// CLI does.
///
/// # Errors
/// A `--param` that is not `KEY=VALUE`, or a name or parameters too long for the message.
pub fn switch_request(
    name: &str,
    params: &[String],
    force: bool,
) -> Result<ControlRequest, CliError> {
    for p in params {
        poise_plugin::split_pair(p).map_err(|source| CliError::Param {
            item: p.clone(),
            source,
        })?;
    }
    let mut req = ControlRequest::switch_controller(name, &params.join(";"))?;
    if force {
        req.flags |= poise_ipc::request_flags::FORCE;
    }
    Ok(req)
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

/// The request of `poise reference …`.
///
/// # Errors
/// A scenario name the message cannot carry.
pub fn reference_request(cmd: ReferenceCmd) -> Result<ControlRequest, CliError> {
    let base = ReferenceCommand {
        mode: ReferenceMode::Hold,
        value_rad: 0.0,
        rate_rad_s: 0.0,
        amplitude_rad: 0.0,
        period_s: 0.0,
    };
    let (cmd, scenario) = match cmd {
        ReferenceCmd::Hold { value } | ReferenceCmd::Step { value } => (
            ReferenceCommand {
                value_rad: value,
                ..base
            },
            "",
        ),
        ReferenceCmd::Ramp { to, rate } => (
            ReferenceCommand {
                mode: ReferenceMode::Ramp,
                value_rad: to,
                rate_rad_s: rate,
                ..base
            },
            "",
        ),
        ReferenceCmd::Sine {
            offset,
            amplitude,
            period,
        } => (
            ReferenceCommand {
                mode: ReferenceMode::Sine,
                value_rad: offset,
                amplitude_rad: amplitude,
                period_s: period,
                ..base
            },
            "",
        ),
        ReferenceCmd::ThesisTracking => (
            ReferenceCommand {
                mode: ReferenceMode::Scenario,
                ..base
            },
            "thesis-tracking",
        ),
    };
    Ok(ControlRequest::set_reference(cmd, scenario)?)
}
