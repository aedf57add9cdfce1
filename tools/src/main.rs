//! `poise`: the command line of the poise daemon — status, gains, controllers, arming, the
//! reference, a live view of the state stream, gain design, and benchmarks. Every command
//! that prints data takes `--json`; every rejection exits non-zero. The work is done by the
//! `poise_tools` library; this file parses, dispatches and maps errors to exit codes.

#![forbid(unsafe_code)]

use poise_tools::cli;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = match cli::parse(std::env::args_os()) {
        Ok(cli) => cli,
        Err(cli::ParseFailure::Choice { message, json }) => {
            report(&message, json);
            return ExitCode::FAILURE;
        }
        Err(cli::ParseFailure::Clap(e)) => e.exit(),
    };
    let json = cli.json;
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // A refusal with --json has already been printed as JSON on stdout.
            if !(json && e.is_printed()) {
                report(&e.to_string(), json);
            }
            ExitCode::FAILURE
        }
    }
}

fn report(message: &str, json: bool) {
    // A script reading --json output gets the failure there too.
    if json {
        println!(
            "{}",
            serde_json::json!({"accepted": false, "error": message})
        );
    }
    eprintln!("poise: {message}");
}
