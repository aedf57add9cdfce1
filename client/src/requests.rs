//! The typed requests, in the CLI's words: the `gains`, `controller` and `reference`
//! subcommands, and the control requests they make, checked as `poise` checks them.

use crate::error::RequestError;
use clap::Subcommand;
use poise_ipc::{ControlRequest, ReferenceCommand, ReferenceMode};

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

/// The request of `poise gains set K… [--force] [--trial SECS]`, checked as the CLI does.
///
/// # Errors
/// A `--trial` outside (0, 3600] s, or gains the message cannot carry.
pub fn set_gains_request(
    k: &[f64],
    force: bool,
    trial: Option<f64>,
) -> Result<ControlRequest, RequestError> {
    let trial_ms = match trial {
        Some(s) if !(s.is_finite() && s > 0.0 && s <= 3600.0) => {
            return Err(RequestError::Trial(s));
        }
        Some(s) => (s * 1000.0).round() as u32,
        None => 0,
    };
    Ok(ControlRequest::set_gains(k, trial_ms, force)?)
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
) -> Result<ControlRequest, RequestError> {
    for p in params {
        poise_plugin::split_pair(p).map_err(|source| RequestError::Param {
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

/// The request of `poise reference …`.
///
/// # Errors
/// A scenario name the message cannot carry.
pub fn reference_request(cmd: ReferenceCmd) -> Result<ControlRequest, RequestError> {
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
