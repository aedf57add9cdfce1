//! The argument grammar of `poise` and the dispatch of one command. Choice arguments are
//! `clap::ValueEnum`s; a value outside the choices is reported as
//! `--flag VALUE: expected a, b or c` with the ordinary failure status (1), like every other
//! refusal, rather than clap's usage error (status 2).

use crate::commands::{
    autotune, bench, control, excite, fakebot, record, report, sweep, tune, watch,
};
use crate::error::CliError;
use crate::experiment;
use crate::external::{self, Mode};
use clap::error::{ContextKind, ContextValue, ErrorKind};
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use poise_client::Target;
use std::ffi::OsString;

/// `poise [--instance NAME] [--json] COMMAND …`
#[derive(Parser, Debug)]
#[command(
    name = "poise",
    version,
    about = "Command line of the poise control daemon"
)]
pub struct Cli {
    /// The options every command takes.
    #[command(flatten)]
    pub global: Global,
    /// The command.
    #[command(subcommand)]
    pub cmd: Cmd,
}

pub use poise_client::Global;

/// `poise` with only the commands that talk to a running daemon: what [`parse`] builds
/// for them. A CLI call builds clap's whole command tree before it matches a word, and
/// for every command and flag here that is ~0.5 ms of a control call's ~3 (cold code and
/// allocations); this one is a few per cent of it.
#[derive(Parser, Debug)]
#[command(
    name = "poise",
    version,
    about = "Command line of the poise control daemon"
)]
struct ControlCli {
    #[command(flatten)]
    global: Global,
    #[command(subcommand)]
    cmd: ControlCmd,
}

/// The commands.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// The commands that talk to a running daemon.
    #[command(flatten)]
    Control(ControlCmd),
    /// Live view of the state stream.
    Watch(poise_client::watch::WatchArgs),
    /// Add an identification signal to u for a while (holding the tuning lease), or stop one.
    Excite(excite::ExciteArgs),
    /// Retune the running robot from its own data: excite, identify, design, gate, trial,
    /// keep or roll back (--lockstep: the simulated robot in-process).
    Autotune(autotune::AutotuneArgs),
    /// Design gains from the model and print K with its closed-loop poles.
    Tune {
        /// The design method.
        #[command(subcommand)]
        cmd: tune::TuneCmd,
    },
    /// The Balboa emulated on a pseudo-terminal behind the wire protocol, with fault switches.
    Fakebot(fakebot::FakebotArgs),
    /// Record the state, gains and stats topics to CSV or MCAP.
    Record(poise_record::RecordArgs),
    /// Run a scenario on the simulated robot, record it, print its metrics.
    Experiment(experiment::ExperimentArgs),
    /// Run an experiment over a parameter range on all cores; write a CSV.
    Sweep(sweep::SweepArgs),
    /// Metrics and plots of a recording, a sweep CSV or a tune dd result.
    Report(report::ReportArgs),
    /// A persistent client: one command per line on stdin (the same commands and --json
    /// replies as the command line, words split on white space), over one connection.
    Shell,
    /// Bridge one daemon instance to Zenoh: poise/<robot>/<instance>/state|gains|stats,
    /// the status queryable, and with --allow-control the control queryable (runs
    /// poise-zenoh; `poise zenoh --help` shows its options).
    #[command(disable_help_flag = true)]
    Zenoh {
        /// poise-zenoh's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
    /// Live view (and with --allow-control tuning) in Foxglove: a WebSocket server (runs
    /// poise-foxglove; `poise foxglove --help` shows its options).
    #[command(disable_help_flag = true)]
    Foxglove {
        /// poise-foxglove's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
    /// The daemon as a ROS 2 node on DDS: sensor_msgs, nav_msgs and poise_msgs topics,
    /// and with --allow-control cmd_vel and parameters (runs poise-ros2; `poise ros2
    /// --help` shows its options).
    #[command(disable_help_flag = true)]
    Ros2 {
        /// poise-ros2's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
    /// Any other `poise-NAME` beside poise or on PATH, as `poise NAME ARGS`.
    #[command(external_subcommand)]
    External(Vec<OsString>),
    /// Benchmarks.
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
}

/// The commands that talk to a running daemon (a control request each).
#[derive(Subcommand, Debug)]
pub enum ControlCmd {
    /// What the daemon runs with: armed, tick, controller, gains.
    Status(poise_client::RemoteArgs),
    /// Show, set, revert or list the gains.
    Gains {
        /// What to do with the gains.
        #[command(subcommand)]
        cmd: control::GainsCmd,
    },
    /// List controller plugins or switch to one.
    Controller {
        /// What to do with the controller.
        #[command(subcommand)]
        cmd: control::ControllerCmd,
    },
    /// Let the supervisor drive the motors (only near upright).
    Arm,
    /// Motors off.
    Disarm,
    /// Set the wheel-angle reference r(t).
    Reference {
        /// The new reference.
        #[command(subcommand)]
        cmd: control::ReferenceCmd,
    },
}

/// Why the arguments were not accepted.
#[derive(Debug)]
pub enum ParseFailure {
    /// A choice argument got a value outside its choices: a refusal like any other
    /// (exit status 1, and a JSON line with `--json`).
    Choice {
        /// `--flag VALUE: expected a, b or c`.
        message: String,
        /// `--json` was given.
        json: bool,
    },
    /// Anything else (usage, `--help`, `--version`): clap prints it and exits.
    Clap(clap::Error),
}

/// Options that only a lockstep experiment takes: a bad value names `--lockstep` too.
const LOCKSTEP_ONLY: [&str; 2] = ["--plant", "--estimate"];

/// Parse the command line.
///
/// # Errors
/// [`ParseFailure::Choice`] for a value outside a choice argument's choices, otherwise
/// clap's error.
pub fn parse<I, T>(args: I) -> Result<Cli, ParseFailure>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    use clap::Subcommand as _;
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    let parsed = match command_word(&args) {
        Some(word) if ControlCmd::has_subcommand(word) => {
            ControlCli::try_parse_from(&args).map(|c| Cli {
                global: c.global,
                cmd: Cmd::Control(c.cmd),
            })
        }
        // `poise --help` (and `poise help`) lists the external commands found: only then
        // is the search path read.
        None | Some("help")
            if args
                .iter()
                .skip(1)
                .any(|a| a == "--help" || a == "-h" || a == "help") =>
        {
            Cli::command()
                .after_help(external::help_text())
                .try_get_matches_from(&args)
                .and_then(|m| Cli::from_arg_matches(&m))
        }
        _ => Cli::try_parse_from(&args),
    };
    parsed.map_err(|e| match choice_message(&e) {
        Some(message) => ParseFailure::Choice {
            message,
            json: args.iter().any(|a| a == "--json"),
        },
        None => ParseFailure::Clap(e),
    })
}

/// The command's name: the first word after the program's that is neither a global
/// option nor `--instance`'s value.
fn command_word(args: &[OsString]) -> Option<&str> {
    let mut words = args.iter().skip(1).map(|a| a.to_str());
    while let Some(w) = words.next() {
        match w? {
            "--instance" => {
                words.next();
            }
            w if w.starts_with('-') => {}
            w => return Some(w),
        }
    }
    None
}

/// `--flag VALUE: expected a, b or c` for a value outside a `ValueEnum`'s choices.
fn choice_message(e: &clap::Error) -> Option<String> {
    if e.kind() != ErrorKind::InvalidValue {
        return None;
    }
    let flag = match e.get(ContextKind::InvalidArg)? {
        // "--format <FORMAT>": the flag alone.
        ContextValue::String(s) => s.split_whitespace().next()?.to_string(),
        _ => return None,
    };
    let value = match e.get(ContextKind::InvalidValue)? {
        ContextValue::String(s) => s.clone(),
        _ => return None,
    };
    let choices = match e.get(ContextKind::ValidValue)? {
        ContextValue::Strings(v) if !v.is_empty() => v.clone(),
        _ => return None,
    };
    let expected = match choices.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => return None,
    };
    let note = if LOCKSTEP_ONLY.contains(&flag.as_str()) {
        " (a simulation setting of --lockstep)"
    } else {
        ""
    };
    Some(format!("{flag} {value}: expected {expected}{note}"))
}

/// Run one parsed command line; `args` is the line it was parsed from (program name
/// first), handed on whole to an external command (`--remote` readers), which runs as
/// `mode` says.
///
/// # Errors
/// Whatever the command refuses, with a message that names the flag, file or value.
pub fn run(cli: Cli, args: &[OsString], mode: Mode) -> Result<(), CliError> {
    let target = Target::new(&cli.global.instance);
    let json = cli.global.json;
    // The options every command takes, for an external command given only its own words.
    let global = || external::global_args(&cli.global.instance, json);
    let all_but_program = || args.iter().skip(1).cloned().collect::<Vec<_>>();
    match cli.cmd {
        Cmd::Control(c) => match c {
            ControlCmd::Status(r) if r.remote.is_some() => {
                external::run("zenoh", &all_but_program(), mode)
            }
            ControlCmd::Status(_) => control::status(&target, json),
            ControlCmd::Gains { cmd } => control::gains(&target, json, cmd),
            ControlCmd::Controller { cmd } => control::controller(&target, json, cmd),
            ControlCmd::Arm => control::arm(&target, json, true),
            ControlCmd::Disarm => control::arm(&target, json, false),
            ControlCmd::Reference { cmd } => control::reference(&target, json, cmd),
        },
        Cmd::Watch(a) if a.remote.remote.is_some() => {
            external::run("zenoh", &all_but_program(), mode)
        }
        Cmd::Watch(a) => watch::run(&target, json, a),
        Cmd::Excite(a) => excite::run(&target, json, a),
        Cmd::Autotune(a) => autotune::run(&target, json, a),
        Cmd::Tune { cmd } => tune::run(&target, json, cmd),
        Cmd::Fakebot(a) => fakebot::run(a),
        Cmd::Record(a) if a.remote.remote.is_some() => {
            external::run("zenoh", &all_but_program(), mode)
        }
        Cmd::Record(a) => record::run(&target, json, a),
        Cmd::Experiment(a) => experiment::run(&target, json, a),
        Cmd::Sweep(a) => sweep::run(json, a),
        Cmd::Report(a) => report::run(json, a),
        Cmd::Bench { cmd } => bench::run(&target, json, cmd, mode),
        Cmd::Foxglove { args: rest } => external::run("foxglove", &[global(), rest].concat(), mode),
        Cmd::Zenoh { args: rest } => external::run("zenoh", &[global(), rest].concat(), mode),
        Cmd::Ros2 { args: rest } => external::run("ros2", &[global(), rest].concat(), mode),
        // clap hands an external subcommand's name first.
        Cmd::External(words) => match words.split_first() {
            Some((name, rest)) => external::run(
                &name.to_string_lossy(),
                &[global(), rest.to_vec()].concat(),
                mode,
            ),
            None => Ok(()),
        },
        Cmd::Shell => shell(&cli.global.instance, json),
    }
}

/// `poise shell`: each line of stdin run as `poise [--instance I] [--json] LINE`. A refused
/// line prints what `poise` would (with --json, `{"accepted": false, "error": …}`) and the
/// shell goes on; it ends at end of input, failing when any line failed.
fn shell(instance: &str, json: bool) -> Result<(), CliError> {
    use std::io::{BufRead, Write};
    poise_client::keep_connections();
    let mut failed = 0usize;
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.is_empty() || words[0].starts_with('#') {
            continue;
        }
        let mut args = vec!["poise", "--instance", instance];
        if json {
            args.push("--json");
        }
        args.extend(&words);
        let args: Vec<OsString> = args.into_iter().map(OsString::from).collect();
        let outcome = match parse(args.clone()) {
            Ok(c) if matches!(c.cmd, Cmd::Shell) => Err("shell: already in a shell".to_string()),
            Ok(c) => run(c, &args, Mode::Child).map_err(|e| {
                if json && e.is_printed() {
                    String::new()
                } else {
                    e.to_string()
                }
            }),
            Err(ParseFailure::Choice { message, .. }) => Err(message),
            Err(ParseFailure::Clap(e)) => Err(e.to_string().trim().to_string()),
        };
        if let Err(message) = outcome {
            failed += 1;
            if !message.is_empty() {
                if json {
                    println!(
                        "{}",
                        serde_json::json!({"accepted": false, "error": message})
                    );
                }
                eprintln!("poise: {message}");
            }
        }
        std::io::stdout().flush()?;
    }
    if failed > 0 {
        return Err(format!("shell: {failed} line(s) failed").into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refusal(args: &[&str]) -> String {
        let mut all = vec!["poise"];
        all.extend_from_slice(args);
        match parse(all) {
            Err(ParseFailure::Choice { message, .. }) => message,
            other => panic!("{args:?}: {other:?}"),
        }
    }

    #[test]
    fn a_control_command_parses_alike_with_the_small_grammar_and_the_whole() {
        let lines: [&[&str]; 8] = [
            &["status"],
            &["--json", "status", "--instance", "a"],
            &[
                "--instance",
                "b",
                "gains",
                "set",
                "--",
                "-1",
                "2.5",
                "3",
                "4",
            ],
            &["--instance=c", "gains", "history"],
            &["controller", "switch", "bessel", "--param", "t_s=0.9"],
            &["arm", "--json"],
            &["disarm"],
            &["reference", "step", "0.5"],
        ];
        for line in lines {
            let mut args = vec!["poise"];
            args.extend_from_slice(line);
            let small = match parse(args.clone()) {
                Ok(c) => c,
                Err(e) => panic!("{line:?}: {e:?}"),
            };
            assert!(matches!(small.cmd, Cmd::Control(_)), "{line:?}");
            let whole = Cli::try_parse_from(&args).expect("the whole grammar");
            assert_eq!(format!("{small:?}"), format!("{whole:?}"), "{line:?}");
        }
        assert_eq!(
            command_word(&["poise".into(), "--instance".into(), "status".into()]),
            None
        );
        // What the small grammar refuses, the whole one refuses alike.
        let bad = ["poise", "gains", "set", "x"];
        let small = parse(bad).map(|_| ()).unwrap_err();
        let whole = Cli::try_parse_from(bad).unwrap_err();
        match small {
            ParseFailure::Clap(e) => assert_eq!(e.kind(), whole.kind()),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_bad_choice_is_named_with_its_flag_and_the_choices() {
        assert_eq!(
            refusal(&["record", "--out", "x.csv", "--format", "xml"]),
            "--format xml: expected csv, mcap or ros2"
        );
        let m = refusal(&["experiment", "--controller", "lqr", "--plant", "1"]);
        assert!(
            m.starts_with("--plant 1: expected linear or nonlinear") && m.contains("--lockstep"),
            "{m}"
        );
        assert!(matches!(
            parse(["poise", "experiment", "--duration", "x"]),
            Err(ParseFailure::Clap(_))
        ));
    }
}
