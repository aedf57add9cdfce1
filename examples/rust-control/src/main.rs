//! Control a running `poised` from Rust with `poise-client`: read the gains in use, set a
//! new gain set (validated by the daemon against the running controller and the model),
//! see it take effect in the state stream at the tick the reply named, then revert to the
//! previous set and see that too. One line per step on stdout:
//!
//! ```text
//! status: gain set 1, K = [-0.3162, -5.3672, -0.1057, -0.4686]
//! set: gain set 2 applied at tick 412; first sample with it: tick 412
//! revert: gain set 3 applied at tick 415; first sample with it: tick 415, K = [-0.3162, ...]
//! ```

#![forbid(unsafe_code)]

use clap::Parser;
use poise_client::requests::set_gains_request;
use poise_client::{Control, StateFeed, Target, subscribe_state};
use poise_ipc::{ControlKind, ControlReply, ControlRequest, IpcConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Set gains on a running poised, wait for the tick that applies them, revert.
#[derive(Parser)]
struct Args {
    /// Daemon instance (service names are `poise/<instance>/<topic>`).
    #[arg(long, default_value = "default")]
    instance: String,
    /// The gain set to try, K1 K2 K3 K4 (the README's LQR at cost factor 8 by default).
    #[arg(long, num_args = 4, allow_negative_numbers = true,
          default_values_t = [-0.25, -5.25, -0.0914, -0.462])]
    k: Vec<f64>,
    /// Give up when a step takes longer than this many seconds.
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Private iceoryx2 prefix of a test daemon (needs --ipc-root too).
    #[arg(long, requires = "ipc_root")]
    ipc_prefix: Option<String>,
    /// Private iceoryx2 root directory of a test daemon (needs --ipc-prefix too).
    #[arg(long, requires = "ipc_prefix")]
    ipc_root: Option<PathBuf>,
}

type Error = Box<dyn std::error::Error>;

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("poise-example-control: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), Error> {
    let ipc = match (&args.ipc_prefix, &args.ipc_root) {
        (Some(prefix), Some(root)) => IpcConfig::isolated(&args.instance, prefix, root),
        _ => IpcConfig::deployed(&args.instance),
    };
    let daemon = Target::with_ipc(&args.instance, ipc);
    // Subscribed first, so the sample of the applying tick is not missed.
    let mut feed = subscribe_state(&daemon, "example-control", args.timeout_s)?;
    let control = Control::connect(&daemon)?;

    let status = control.request(&ControlRequest::new(ControlKind::Status))?;
    let before = status.status.k()?.to_vec();
    println!(
        "status: gain set {}, K = {}",
        status.status.gain_id,
        show(&before)
    );

    let reply = accepted(control.request(&set_gains_request(&args.k, false, None)?)?)?;
    let seen = first_sample_with(&mut feed, reply.gain_id, args.timeout_s)?;
    println!(
        "set: gain set {} applied at tick {}; first sample with it: tick {seen}",
        reply.gain_id, reply.applied_tick
    );

    // Gain set 0: the previous one.
    let reply = accepted(control.request(&ControlRequest::revert_gains(0))?)?;
    let seen = first_sample_with(&mut feed, reply.gain_id, args.timeout_s)?;
    let after = control.request(&ControlRequest::new(ControlKind::Status))?;
    println!(
        "revert: gain set {} applied at tick {}; first sample with it: tick {seen}, K = {}",
        reply.gain_id,
        reply.applied_tick,
        show(after.status.k()?)
    );
    Ok(())
}

/// The reply, or the daemon's reason for refusing.
fn accepted(reply: ControlReply) -> Result<ControlReply, Error> {
    if reply.is_ok() {
        Ok(reply)
    } else {
        Err(poise_client::reply::error_of(&reply).into())
    }
}

/// The tick of the first state sample computed with gain set `gain_id`.
fn first_sample_with(feed: &mut StateFeed, gain_id: u64, timeout_s: f64) -> Result<u64, Error> {
    let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
    while Instant::now() < deadline {
        feed.sub.wait(Duration::from_millis(100))?;
        while let Some(s) = feed.sub.receive()? {
            if s.gain_id == gain_id {
                return Ok(s.tick);
            }
        }
    }
    Err(format!("no sample with gain set {gain_id} within {timeout_s} s").into())
}

fn show(k: &[f64]) -> String {
    let v: Vec<String> = k.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", v.join(", "))
}
