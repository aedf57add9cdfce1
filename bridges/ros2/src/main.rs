//! `poise-ros2`: the daemon as a ROS 2 node (`poise ros2` runs it), its benchmark
//! (`poise bench ros2`), and the load of `poise bench daemon --attach ros2`.

#![forbid(unsafe_code)]

use clap::{Parser, Subcommand};
use poise_client::Target;
use std::path::PathBuf;
use std::process::ExitCode;

/// `poise-ros2 [--instance NAME] [--namespace NS] [--domain-id N] [--allow-control] …`
#[derive(Parser, Debug)]
#[command(
    name = "poise-ros2",
    version,
    about = "The daemon as a ROS 2 node on DDS: standard and poise_msgs topics, and with --allow-control cmd_vel and parameters"
)]
struct Cli {
    #[command(flatten)]
    global: poise_client::Global,
    #[command(flatten)]
    bridge: poise_ros2::Ros2Args,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Rate and tick → reader latency at a Cyclone DDS reader, and the bridge's CPU
    /// (`poise bench ros2`).
    Bench {
        /// Measured time per round [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Rounds.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
    },
    /// A ROS 2 parameter of the node (`--namespace`, on `--domain-id`), as `ros2 param`
    /// sets it, for a machine without ROS: `param set gains "[-0.3, -5.3, -0.09, -0.46]"`.
    Param {
        #[command(subcommand)]
        cmd: ParamCmd,
    },
    /// The bridge and two Cyclone DDS readers on the daemon of --instance under this
    /// iceoryx2 prefix and root, until SIGTERM; then `{"received": N}`.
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

#[derive(Subcommand, Debug)]
enum ParamCmd {
    /// Set NAME to VALUE (true/false, a number, [a, b, …], else a string); prints the
    /// node's answer, and exits 1 when it refused.
    Set {
        /// gains, controller or armed.
        name: String,
        /// The value.
        value: String,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let done: Result<(), Box<dyn std::error::Error>> = match cli.cmd {
        None => match poise_ros2::run(&Target::new(&cli.global.instance), &cli.bridge) {
            Ok(()) => Ok(()),
            Err(e) => {
                // A bad option, variable or port: the user's to fix, as clap's own.
                poise_client::error::report(&poise_client::error::with_causes(&e), cli.global.json);
                return ExitCode::from(2);
            }
        },
        Some(Cmd::Param {
            cmd: ParamCmd::Set { name, value },
        }) => {
            let t = Target::new(&cli.global.instance);
            let answer = cli
                .bridge
                .settings(&t.instance, |k| std::env::var(k).ok())
                .and_then(|s| {
                    poise_ros2::param::set(&s, &name, poise_ros2::param::parse_value(&value))
                });
            match answer {
                Ok(a) => {
                    if cli.global.json {
                        println!(
                            "{}",
                            serde_json::json!({"parameter": name, "successful": a.successful, "reason": a.reason})
                        );
                    } else if a.successful {
                        println!("Set parameter successful");
                    } else {
                        println!("Setting parameter failed: {}", a.reason);
                    }
                    return if a.successful {
                        ExitCode::SUCCESS
                    } else {
                        ExitCode::FAILURE
                    };
                }
                Err(e) => {
                    poise_client::error::report(
                        &poise_client::error::with_causes(&e),
                        cli.global.json,
                    );
                    return ExitCode::from(2);
                }
            }
        }
        Some(Cmd::Bench { seconds, rounds }) => {
            poise_ros2::bench::run(cli.global.json, seconds, rounds).map_err(Into::into)
        }
        Some(Cmd::Attach { prefix, root }) => {
            poise_ros2::bench::attach_until_stopped(&cli.global.instance, &prefix, &root)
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
