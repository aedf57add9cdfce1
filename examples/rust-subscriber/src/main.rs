//! Subscribe to `poise/<instance>/state` and print `--count` samples, one line each, then
//! exit. The smallest reader of a running `poised`, on `poise-client`: subscribe to the
//! state stream (waiting for the daemon to offer it), sleep on its per-tick event, drain
//! the buffer.
//!
//! Without `--ipc-prefix`/`--ipc-root` it uses iceoryx2's global configuration, as a
//! deployed daemon does; a test daemon runs on a private prefix and root, passed here.

#![forbid(unsafe_code)]

use clap::Parser;
use poise_client::{Target, subscribe_state};
use poise_ipc::{IpcConfig, state_flags};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Print samples of a running poised's `state` topic.
#[derive(Parser)]
struct Args {
    /// Daemon instance (service names are `poise/<instance>/<topic>`).
    #[arg(long, default_value = "default")]
    instance: String,
    /// Samples to print before exiting.
    #[arg(long, default_value_t = 10)]
    count: u64,
    /// Give up after this many seconds without the requested samples.
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Private iceoryx2 prefix of a test daemon (needs --ipc-root too).
    #[arg(long, requires = "ipc_root")]
    ipc_prefix: Option<String>,
    /// Private iceoryx2 root directory of a test daemon (needs --ipc-prefix too).
    #[arg(long, requires = "ipc_prefix")]
    ipc_root: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("poise-example-subscriber: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    let config = match (&args.ipc_prefix, &args.ipc_root) {
        (Some(prefix), Some(root)) => IpcConfig::isolated(&args.instance, prefix, root),
        _ => IpcConfig::deployed(&args.instance),
    };
    let daemon = Target::with_ipc(&args.instance, config);
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout_s);
    // The daemon creates the service; until it has, this waits (up to the timeout).
    let feed = subscribe_state(&daemon, "example-subscriber", args.timeout_s)?;
    let state = &feed.sub;
    println!("tick,time_ns,phi_rad,theta_rad,u_v,gain_id,armed");
    let mut printed = 0;
    while printed < args.count {
        if Instant::now() >= deadline {
            return Err(format!(
                "only {printed} of {} samples in {} s",
                args.count, args.timeout_s
            )
            .into());
        }
        state.wait(Duration::from_millis(100))?;
        while let Some(s) = state.receive()? {
            println!(
                "{},{},{:.6},{:.6},{:.4},{},{}",
                s.tick,
                s.time_ns,
                s.x[0],
                s.x[1],
                s.u_v,
                s.gain_id,
                s.flags & state_flags::ARMED != 0
            );
            printed += 1;
            if printed == args.count {
                break;
            }
        }
    }
    Ok(())
}
