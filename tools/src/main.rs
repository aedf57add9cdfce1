//! `poise`: the command line of the poise daemon — status, gains, controllers, arming, the
//! reference, a live view of the state stream, gain design, and benchmarks. Every command
//! that prints data takes `--json`; every rejection exits non-zero. The work is done by the
//! `poise_tools` library; this file parses, dispatches and maps errors to exit codes.

#![forbid(unsafe_code)]

use poise_tools::{cli, client};
use std::process::ExitCode;

fn main() -> ExitCode {
    client::stage("main entered");
    let cli = match cli::parse(std::env::args_os()) {
        Ok(cli) => cli,
        Err(cli::ParseFailure::Choice { message, json }) => {
            report(&message, json);
            return ExitCode::FAILURE;
        }
        Err(cli::ParseFailure::Clap(e)) => e.exit(),
    };
    let json = cli.global.json;
    client::stage("arguments parsed");
    let done = cli::run(cli);
    client::stage("command done");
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

/// The error and each cause its message does not already say (`MCAP: I/O error …: No
/// space left on device`), so the user reads what was wrong, not only where.
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut message = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !message.contains(&text) {
            message = format!("{message}: {text}");
        }
        cause = c.source();
    }
    message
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
