//! `poise-foxglove`: the daemon live in Foxglove (`poise foxglove` runs it), its benchmark
//! (`poise bench foxglove`), and the load of `poise bench daemon --attach foxglove`.

#![forbid(unsafe_code)]

use clap::{Parser, Subcommand};
use poise_client::Target;
use std::path::PathBuf;
use std::process::ExitCode;

/// `poise-foxglove [--instance NAME] [--listen HOST:PORT] [--allow-control] [--backlog N]`
#[derive(Parser, Debug)]
#[command(
    name = "poise-foxglove",
    version,
    about = "Live view (and with --allow-control tuning) in Foxglove: a WebSocket server"
)]
struct Cli {
    #[command(flatten)]
    global: poise_client::Global,
    #[command(flatten)]
    bridge: poise_foxglove::FoxgloveArgs,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Messages per second to each client with no loss, and the bridge's CPU per client,
    /// at each loop rate (`poise bench foxglove`).
    Bench {
        /// Measured time per run [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Loop rates [Hz].
        #[arg(long, value_delimiter = ',', default_value = "100,1000")]
        rates: Vec<f64>,
        /// Client counts (a run without clients is added as the base of the CPU per client).
        #[arg(long, value_delimiter = ',', default_value = "1,5")]
        clients: Vec<usize>,
    },
    /// The bridge and one client reading its state channel on the daemon of --instance
    /// under this iceoryx2 prefix and root, until SIGTERM; then `{"received": N}`.
    #[command(hide = true)]
    Attach {
        /// The daemon's iceoryx2 prefix.
        #[arg(long)]
        prefix: String,
        /// The daemon's iceoryx2 root.
        #[arg(long)]
        root: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let done: Result<(), Box<dyn std::error::Error>> = match cli.cmd {
        None => {
            poise_foxglove::run(&Target::new(&cli.global.instance), cli.bridge).map_err(Into::into)
        }
        Some(Cmd::Bench {
            seconds,
            rates,
            clients,
        }) => poise_foxglove::bench::run(cli.global.json, seconds, &rates, &clients)
            .map_err(Into::into),
        Some(Cmd::Attach { prefix, root }) => {
            poise_foxglove::bench::attach_until_stopped(&cli.global.instance, &prefix, &root)
                .map(|n| println!("{}", serde_json::json!({ "received": n })))
                .map_err(Into::into)
        }
    };
    match done {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            poise_client::error::report(
                &poise_client::error::with_causes(e.as_ref()),
                cli.global.json,
            );
            ExitCode::FAILURE
        }
    }
}
