//! `poise tune`: model-based gain design (LQR, Bessel, ITAE), printing K and its closed-loop
//! poles, and optionally applying K to the running daemon; `--integral` designs the five
//! gains of integral action (LQI with `--q-int`, or the 5-pole sets) on the model augmented
//! with ∫(φ − r) dt. `poise tune dd` ([`dd`]) designs from data.

pub mod dd;
pub mod model;

use crate::error::CliError;
use clap::{Args, Subcommand};
use model::Model;
use poise_client::{Control, Target};
use poise_control::design::{Method, Spec, design, design_integral};
use poise_control::poles::PoleTable;
use poise_ipc::ControlRequest;
use serde_json::json;

/// The options every model-based design takes.
#[derive(Args, Debug, Clone)]
pub struct Common {
    /// Design on the ZOH-discretized model (placing exp(Δt·p)) and report discrete poles.
    #[arg(long)]
    pub discrete: bool,
    /// Send K to the running daemon (validated there like `gains set`).
    #[arg(long)]
    pub apply: bool,
    /// Model: `reference` (the reference work's rounded A, B) or `physical`.
    #[arg(long, value_enum, default_value_t = Model::Physical)]
    pub model: Model,
    /// Sample time of the discrete design [s].
    #[arg(long, default_value_t = poise_control::DT_S)]
    pub dt: f64,
    /// Integral action: five gains, K5 on ∫(φ − r) dt, designed on the augmented model
    /// (for a controller run with `integral=true`).
    #[arg(long)]
    pub integral: bool,
}

/// `poise tune …`
#[derive(Subcommand, Debug)]
pub enum TuneCmd {
    /// LQR with Q = diag(1,0,0,0), R = (cost factor)²; LQI with Q = diag(1,0,0,0,Q_INT) with --integral.
    Lqr {
        /// The cost factor R.
        #[arg(long = "r")]
        r: f64,
        /// With --integral: the weight of the integral state (default 1, the lqr plugin's).
        #[arg(long = "q-int", value_name = "Q")]
        q_int: Option<f64>,
        /// Model, discretization, apply.
        #[command(flatten)]
        common: Common,
    },
    /// Bessel poles for settling time TS [s].
    Bessel {
        /// Settling time [s].
        #[arg(long)]
        ts: f64,
        /// Model, discretization, apply.
        #[command(flatten)]
        common: Common,
    },
    /// ITAE poles for settling time TS [s].
    Itae {
        /// Settling time [s].
        #[arg(long)]
        ts: f64,
        /// Model, discretization, apply.
        #[command(flatten)]
        common: Common,
    },
    /// Data-driven design from a recording (ours or the reference firmware's log).
    Dd(dd::DdArgs),
}

/// Design, print K and its poles, and apply K if asked.
///
/// # Errors
/// A design that fails, or a daemon that is absent or refuses.
pub fn run(t: &Target, json_out: bool, cmd: TuneCmd) -> Result<(), CliError> {
    let mut q_int = poise_control::Q_INT_DEFAULT;
    let (method, common) = match cmd {
        TuneCmd::Lqr {
            r,
            q_int: q,
            common,
        } => {
            if let Some(q) = q {
                if !common.integral {
                    return Err(CliError::Message(
                        "--q-int weighs the integral state: it needs --integral".into(),
                    ));
                }
                if !(q.is_finite() && q > 0.0) {
                    return Err(CliError::Message(format!(
                        "--q-int {q}: must be a positive finite number"
                    )));
                }
                q_int = q;
            }
            (Method::Lqr { cost_factor: r }, common)
        }
        TuneCmd::Bessel { ts, common } => (
            Method::Poles {
                table: PoleTable::Bessel,
                ts_s: ts,
            },
            common,
        ),
        TuneCmd::Itae { ts, common } => (
            Method::Poles {
                table: PoleTable::Itae,
                ts_s: ts,
            },
            common,
        ),
        TuneCmd::Dd(a) => return dd::run(t, json_out, a),
    };
    let sys = common.model.state_space();
    let spec = Spec {
        method,
        discrete: common.discrete,
        dt_s: common.dt,
    };
    let d = if common.integral {
        design_integral(&sys, &spec, q_int)
    } else {
        design(&sys, &spec)
    }
    .map_err(|e| format!("design failed: {e}"))?;
    let k: Vec<f64> = d.k.iter().copied().collect();
    let poles: Vec<[f64; 2]> = d.poles.iter().map(|p| [p.re, p.im]).collect();
    if json_out {
        let mut v = json!({"k": k, "poles": poles});
        if common.apply {
            v["applied"] = apply(t, &k)?;
        }
        println!("{v}");
    } else {
        println!(
            "K = [{}]",
            k.iter()
                .map(|v| format!("{v:.6}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        println!(
            "{} closed-loop poles: {}",
            if common.discrete {
                "discrete"
            } else {
                "continuous"
            },
            poles
                .iter()
                .map(|p| format!("{:.4}{:+.4}i", p[0], p[1]))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if common.apply {
            let a = apply(t, &k)?;
            println!(
                "applied: gain set {} at tick {}",
                a["gain_id"], a["applied_tick"]
            );
        }
    }
    Ok(())
}

fn apply(t: &Target, k: &[f64]) -> Result<serde_json::Value, CliError> {
    let c = Control::connect(t)?;
    let reply = c.request(&ControlRequest::set_gains(k, 0, false)?)?;
    if !reply.is_ok() {
        return Err(CliError::Message(format!(
            "the daemon refused the gains: {}",
            reply.error().unwrap_or("?")
        )));
    }
    Ok(json!({"gain_id": reply.gain_id, "applied_tick": reply.applied_tick}))
}
