//! `poise`: the command line of the poise daemon — status, gains, controllers, arming, the
//! reference, a live view of the state stream, gain design, and benchmarks. Every command
//! that prints data takes `--json`; every rejection exits non-zero. The work is done by the
//! `poise_tools` library; this file parses, dispatches and maps errors to exit codes.

#![forbid(unsafe_code)]

use poise_client::error::{report, with_causes};
use poise_client::stage;
use poise_tools::cli;
use poise_tools::external::Mode;
use std::ffi::OsString;
use std::process::ExitCode;

fn main() -> ExitCode {
    stage("main entered");
    let args: Vec<OsString> = std::env::args_os().collect();
    let cli = match cli::parse(args.clone()) {
        Ok(cli) => cli,
        Err(cli::ParseFailure::Choice { message, json }) => {
            report(&message, json);
            return ExitCode::FAILURE;
        }
        Err(cli::ParseFailure::Clap(e)) => e.exit(),
    };
    let json = cli.global.json;
    stage("arguments parsed");
    // An external command (a bridge) runs in place of this process.
    let done = cli::run(cli, &args, Mode::Replace);
    stage("command done");
    match done {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // A refusal with --json has already been printed as JSON on stdout.
            if !(json && e.is_printed()) {
                report(&with_causes(&e), json);
            }
            ExitCode::FAILURE
        }
    }
}
