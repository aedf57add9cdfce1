//! `poise-zenoh`: the Zenoh bridge (`poise zenoh`), the remote readers (`poise watch|record|
//! status --remote`), its benchmark (`poise bench zenoh`), and the load of
//! `poise bench daemon --attach zenoh`.

#![forbid(unsafe_code)]

use clap::{Parser, Subcommand};
use poise_client::Target;
use poise_client::watch::WatchArgs;
use poise_record::RecordArgs;
use poise_zenoh::Error;
use std::process::ExitCode;

/// `poise-zenoh [--instance NAME] [--json] [bridge options] | watch | record | status | bench`
#[derive(Parser, Debug)]
#[command(
    name = "poise-zenoh",
    version,
    about = "Bridge one daemon instance to Zenoh: poise/<robot>/<instance>/state|gains|stats, the status queryable, and with --allow-control the control queryable"
)]
struct Cli {
    #[command(flatten)]
    global: poise_client::Global,
    #[command(flatten)]
    bridge: poise_zenoh::bridge::ZenohArgs,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Live view of a robot's state stream through a bridge (`poise watch --remote`).
    Watch(WatchArgs),
    /// Record a robot, or every robot, through a bridge (`poise record --remote`).
    Record(RecordArgs),
    /// The status of a robot, or of every robot, through its bridge (`poise status
    /// --remote`).
    Status(poise_client::RemoteArgs),
    /// shm -> bridge -> remote Zenoh subscriber latency on loopback, per encoding, next to
    /// a direct shared-memory subscriber (`poise bench zenoh`); starts its own daemon.
    Bench {
        /// Length of each encoding's run per round [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Rounds (json then raw, raw then json, …).
        #[arg(long, default_value_t = 3)]
        rounds: u32,
        /// Loop rate [Hz].
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
    },
    /// The bridge and three remote watchers on the daemon of --instance under this
    /// iceoryx2 prefix and root, until SIGTERM.
    #[command(hide = true)]
    Attach {
        /// The daemon's iceoryx2 prefix.
        #[arg(long)]
        prefix: String,
        /// The daemon's iceoryx2 root.
        #[arg(long)]
        root: String,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let t = Target::new(&cli.global.instance);
    let json = cli.global.json;
    let done: Result<(), Error> = match cli.cmd {
        None => poise_zenoh::bridge::run(&t, json, cli.bridge),
        Some(Cmd::Watch(a)) if a.remote.remote.is_some() => {
            poise_zenoh::remote::watch(&t, json, &a)
        }
        Some(Cmd::Record(a)) if a.remote.remote.is_some() => {
            poise_zenoh::remote::record(&t, json, &a)
        }
        Some(Cmd::Status(r)) if r.remote.is_some() => poise_zenoh::remote::status(&t, json, &r),
        Some(Cmd::Watch(_) | Cmd::Record(_) | Cmd::Status(_)) => {
            eprintln!(
                "poise-zenoh: watch, record and status read through a bridge: give --remote ENDPOINT (poise itself reads shared memory)"
            );
            return ExitCode::FAILURE;
        }
        Some(Cmd::Bench {
            seconds,
            rounds,
            rate,
        }) => poise_zenoh::bench::run(json, seconds, rounds, rate),
        Some(Cmd::Attach { prefix, root }) => {
            poise_zenoh::attach::attach_until_stopped(&cli.global.instance, &prefix, &root)
        }
    };
    match done {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            poise_client::error::report(&poise_client::error::with_causes(&e), json);
            ExitCode::FAILURE
        }
    }
}
