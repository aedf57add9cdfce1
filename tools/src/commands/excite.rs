//! `poise excite`: add an identification signal to the running loop's u for a while,
//! holding the tuning lease (renewed by a thread of its own) so the excitation ends
//! within a second if this process dies; `poise excite stop` ends one early.

use crate::error::CliError;
use poise_client::lease::LeaseKeeper;
use poise_client::reply::{error_of, status_json};
use poise_client::{Control, Target};
use poise_ipc::{ControlKind, ControlRequest};
use serde_json::json;
use std::time::{Duration, Instant};

/// `poise excite --signal SIGNAL --for SECONDS` | `poise excite stop`
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct ExciteArgs {
    /// `stop`: end the excitation running.
    #[command(subcommand)]
    pub action: Option<ExciteAction>,
    /// gauss:SIGMA_V, prbs:AMP_V[:BAND_HZ] or chirp:AMP_V:F0_HZ:F1_HZ (at most
    /// [safety] excite_max_v).
    #[arg(long, value_name = "SIGNAL", required = true)]
    pub signal: Option<String>,
    /// How long [s].
    #[arg(long = "for", value_name = "SECONDS", required = true)]
    pub for_s: Option<f64>,
}

/// What else `poise excite` does.
#[derive(clap::Subcommand, Debug)]
pub enum ExciteAction {
    /// End the excitation running (anyone's).
    Stop,
}

/// Run `poise excite`.
///
/// # Errors
/// No daemon, a refusal (signal, cap, disarmed, lease held by another process).
pub fn run(t: &Target, json_out: bool, a: ExciteArgs) -> Result<(), CliError> {
    let c = Control::connect(t)?;
    if let Some(ExciteAction::Stop) = a.action {
        let r = c.request(&ControlRequest::new(ControlKind::ExciteStop))?;
        if !r.is_ok() {
            return Err(CliError::Message(error_of(&r)));
        }
        if json_out {
            println!(
                "{}",
                json!({"accepted": true, "applied_tick": r.applied_tick})
            );
        } else {
            println!("excitation stopped at tick {}", r.applied_tick);
        }
        return Ok(());
    }
    let (Some(signal), Some(for_s)) = (a.signal, a.for_s) else {
        return Err("poise excite: --signal and --for, or `stop`".into());
    };
    let lease = LeaseKeeper::take(t).map_err(|e| CliError::Message(e.to_string()))?;
    poise_record::recorder::install_signal_handlers();
    let r = c.request(&ControlRequest::excite(&signal, for_s)?)?;
    if !r.is_ok() {
        return Err(CliError::Message(error_of(&r)));
    }
    let started = r.applied_tick;
    if json_out {
        println!(
            "{}",
            json!({"accepted": true, "signal": signal, "for_s": for_s, "applied_tick": started})
        );
    } else {
        eprintln!("excitation {signal} from tick {started} for {for_s} s (Ctrl-C stops it)");
    }
    // Until the daemon reports it over (its time, a disarm, a switch) or we are stopped.
    let t0 = Instant::now();
    let ended_by = loop {
        std::thread::sleep(Duration::from_millis(100));
        if poise_record::recorder::stopped() {
            let _ = c.request(&ControlRequest::new(ControlKind::ExciteStop));
            break "interrupted";
        }
        if lease.lost() {
            break "lease lost";
        }
        let st = c.request(&ControlRequest::new(ControlKind::Status))?;
        let x = status_json(&st)["excitation"].clone();
        if x.is_null() || x["holder_pid"] != std::process::id() {
            break if t0.elapsed().as_secs_f64() + 0.05 >= for_s {
                "time"
            } else {
                "daemon"
            };
        }
    };
    drop(lease);
    let st = c.request(&ControlRequest::new(ControlKind::Status))?;
    if json_out {
        println!(
            "{}",
            json!({"ended": ended_by, "started_tick": started, "ended_tick": st.status.tick})
        );
    } else {
        println!(
            "excitation ended ({ended_by}) at tick {}, after {:.1} s",
            st.status.tick,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
