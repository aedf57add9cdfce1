//! `poise sweep`: one lockstep experiment per value of a parameter (a plugin parameter such
//! as the Bessel/ITAE settling time `ts` or the LQR `cost_factor`, or the noise level
//! `noise_deg`, `process_noise_deg`), on all cores, with a progress bar on stderr; the results go to a CSV that
//! `poise report` reads back (table, metric curves).

use crate::analysis::sweep_table::{Row, Table, print_table, table_json, write_csv};
use crate::error::CliError;
use crate::experiment::{ExperimentArgs, run_lockstep};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `poise sweep --vary NAME=FROM:TO:COUNT --csv FILE [experiment options]`.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// NAME=FROM:TO:COUNT, e.g. ts=0.3:1.2:10 (a plugin parameter, or noise_deg, process_noise_deg, excite_v).
    #[arg(long)]
    pub vary: String,
    /// Runs per value, with seeds seed, seed+1, …
    #[arg(long, default_value_t = 1)]
    pub repeats: u32,
    /// Parallel runs (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The sweep's CSV.
    #[arg(long)]
    pub csv: PathBuf,
    /// The experiment run at each value.
    #[command(flatten)]
    pub exp: ExperimentArgs,
}

/// Why a `--vary` was refused; each quotes it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VaryError {
    /// Not `NAME=FROM:TO:COUNT` with numbers.
    #[error("--vary {0:?}: expected NAME=FROM:TO:COUNT, e.g. ts=0.3:1.2:10")]
    Syntax(String),
    /// A bound that is not finite, or a COUNT that cannot span FROM..TO.
    #[error(
        "--vary {0:?}: FROM and TO must be finite and COUNT at least 1 (1 only when FROM = TO)"
    )]
    Range(String),
    /// More values than a sweep runs.
    #[error("--vary {0:?}: at most 10000 values")]
    TooMany(String),
}

/// Parse NAME=FROM:TO:COUNT into the name and the COUNT evenly spaced values.
///
/// # Errors
/// A [`VaryError`] quoting the text.
pub fn parse_vary(text: &str) -> Result<(String, Vec<f64>), VaryError> {
    let bad = || VaryError::Syntax(text.to_string());
    let (name, range) = poise_plugin::split_pair(text).map_err(|_| bad())?;
    let parts: Vec<&str> = range.split(':').collect();
    if parts.len() != 3 {
        return Err(bad());
    }
    let from: f64 = parts[0].trim().parse().map_err(|_| bad())?;
    let to: f64 = parts[1].trim().parse().map_err(|_| bad())?;
    let count: usize = parts[2].trim().parse().map_err(|_| bad())?;
    if !(from.is_finite() && to.is_finite()) || count == 0 || (count == 1 && from != to) {
        return Err(VaryError::Range(text.to_string()));
    }
    if count > 10_000 {
        return Err(VaryError::TooMany(text.to_string()));
    }
    let values = (0..count)
        .map(|i| {
            if count == 1 {
                from
            } else {
                from + (to - from) * i as f64 / (count - 1) as f64
            }
        })
        .collect();
    Ok((name.to_string(), values))
}

/// The experiment for one value of the swept parameter.
fn with_value(base: &ExperimentArgs, name: &str, value: f64, seed: u64) -> ExperimentArgs {
    let mut a = base.clone();
    a.lockstep = true;
    a.out = None;
    a.seed = Some(seed);
    match name {
        "noise_deg" => a.noise_deg = Some(value),
        "process_noise_deg" => a.process_noise_deg = Some(value),
        "pitch_offset_deg" => a.pitch_offset_deg = Some(value),
        "excite_v" => a.excite_v = Some(value),
        param => {
            a.params
                .retain(|p| p.split_once('=').is_none_or(|(k, _)| k.trim() != param));
            a.params.push(format!("{param}={value}"));
        }
    }
    a
}

/// Run the sweep, write its CSV and print its table.
///
/// # Errors
/// Bad arguments, a failed run (named by its value and seed), or an unwritable CSV.
pub fn run(json_out: bool, a: SweepArgs) -> Result<(), CliError> {
    let (name, values) = parse_vary(&a.vary).map_err(CliError::command)?;
    if name == "estimator" {
        return Err(
            "--vary estimator: a sweep varies a number; the estimator is a kind, so run one sweep per --estimator raw|complementary|kalman"
                .into(),
        );
    }
    if a.repeats == 0 {
        return Err("--repeats 0: at least one run per value".into());
    }
    let seed0 = a.exp.seed.unwrap_or(1);
    let jobs: Vec<(f64, u64)> = values
        .iter()
        .flat_map(|&v| (0..a.repeats as u64).map(move |r| (v, seed0 + r)))
        .collect();
    // Check the arguments once before fanning out, so a typo fails at once.
    crate::experiment::lockstep_config(&with_value(&a.exp, &name, values[0], seed0))?;
    let threads = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, jobs.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Row, CliError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let tty = std::io::stderr().is_terminal();
    // A bar redrawn in place on a terminal; on a pipe a line per run.
    let bar = tty.then(|| {
        ProgressBar::new(jobs.len() as u64).with_style(
            ProgressStyle::with_template(
                "poise sweep [{bar:30}] {pos}/{len} runs, {elapsed} (eta {eta})",
            )
            .expect("a valid template")
            .progress_chars("#."),
        )
    });
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(value, seed)) = jobs.get(i) else {
                        break;
                    };
                    let r = run_lockstep(&with_value(&a.exp, &name, value, seed)).map(|o| Row {
                        value,
                        seed,
                        metrics: o.metrics,
                        fell: o.fell,
                    });
                    results.lock().expect("no panics hold it")[i] = Some(r);
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    match &bar {
                        Some(b) => b.inc(1),
                        None => eprintln!("poise sweep: {n}/{} runs", jobs.len()),
                    }
                }
            });
        }
    });
    if let Some(b) = &bar {
        b.finish();
    }
    let mut rows = Vec::with_capacity(jobs.len());
    for (r, &(value, seed)) in results
        .into_inner()
        .expect("threads joined")
        .into_iter()
        .zip(&jobs)
    {
        match r.expect("every job ran") {
            Ok(row) => rows.push(row),
            Err(e) => {
                return Err(CliError::SweepRun {
                    name,
                    value,
                    seed,
                    source: Box::new(e),
                });
            }
        }
    }
    let table = Table { param: name, rows };
    write_csv(&a.csv, &table)?;
    if json_out {
        println!("{}", table_json(&table));
    } else {
        print_table(&table);
        println!("sweep written to {}", a.csv.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vary_parses_and_rejects() {
        let (n, v) = parse_vary("ts=0.3:1.2:10").unwrap();
        assert_eq!(n, "ts");
        assert_eq!(v.len(), 10);
        assert!((v[0] - 0.3).abs() < 1e-12 && (v[9] - 1.2).abs() < 1e-12);
        assert!((v[1] - 0.4).abs() < 1e-12);
        assert_eq!(parse_vary("noise_deg=0.5:0.5:1").unwrap().1, vec![0.5]);
        for bad in ["ts", "ts=1:2", "=1:2:3", "ts=a:2:3", "ts=1:2:0", "ts=1:2:1"] {
            assert!(parse_vary(bad).is_err(), "{bad}");
        }
    }
}
