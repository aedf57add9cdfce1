//! `poise sweep`: one lockstep experiment per value of a parameter (a plugin parameter such
//! as the Bessel/ITAE settling time `ts` or the LQR `cost_factor`, or the noise level
//! `noise_deg`, `process_noise_deg`, or a parameter of the simulated robot, `plant.m_p_kg`
//! or `plant-scale.m_p_kg`), on all cores, with a progress bar on stderr; the results go to a CSV that
//! `poise report` reads back (table, metric curves).

use crate::analysis::sweep_table::{Row, Table, print_table, table_json, write_csv};
use crate::error::CliError;
use crate::experiment::{ExperimentArgs, run_lockstep};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use poise_engine::plant::{PlantArg, PlantKey, PlantSetting};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `poise sweep --vary NAME=FROM:TO:COUNT --csv FILE [experiment options]`.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// NAME=FROM:TO:COUNT, e.g. ts=0.3:1.2:10 (a plugin parameter, or noise_deg,
    /// process_noise_deg, excite_v); plant.KEY=FROM:TO:COUNT varies the simulated robot's
    /// parameter KEY (as --plant KEY=VALUE), plant-scale.KEY=FROM:TO:COUNT its factor on
    /// the nominal value (as --plant-scale KEY=FACTOR), e.g. plant-scale.m_p_kg=0.8:1.2:5.
    /// The controller is designed on the nominal model throughout.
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
    /// `plant.KEY` or `plant-scale.KEY` with a KEY that is not a plant parameter.
    #[error("--vary {name}: unknown plant parameter, expected one of {names}", names = PlantKey::NAMES.join(", "))]
    PlantKey {
        /// The NAME given.
        name: String,
    },
}

/// The simulated robot's parameter a `--vary` NAME sweeps, if it names one: `plant.KEY`
/// (its value) or `plant-scale.KEY` (its factor on the nominal value, `true`).
///
/// # Errors
/// [`VaryError::PlantKey`] for a KEY that is not a parameter of the plant.
pub fn plant_vary(name: &str) -> Result<Option<(PlantKey, bool)>, VaryError> {
    let (key, scale) = match (
        name.strip_prefix("plant."),
        name.strip_prefix("plant-scale."),
    ) {
        (Some(k), _) => (k, false),
        (None, Some(k)) => (k, true),
        (None, None) => return Ok(None),
    };
    PlantKey::from_name(key)
        .map(|k| Some((k, scale)))
        .ok_or_else(|| VaryError::PlantKey {
            name: name.to_string(),
        })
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
    if let Ok(Some((key, scale))) = plant_vary(name) {
        // The swept value replaces the base's own for that key, in either form.
        a.plant
            .retain(|p| !matches!(p, PlantArg::Set(s) if s.key == key));
        a.plant_scale.retain(|s| s.key != key);
        let s = PlantSetting { key, value };
        if scale {
            a.plant_scale.push(s);
        } else {
            a.plant.push(PlantArg::Set(s));
        }
        return a;
    }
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
    plant_vary(&name).map_err(CliError::command)?;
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

    #[test]
    fn vary_takes_plant_parameters_in_either_form() {
        use crate::experiment::lockstep_config;
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            a: SweepArgs,
        }
        let base = Cli::parse_from([
            "poise",
            "--vary",
            "plant.m_p_kg=0.3:0.5:3",
            "--csv",
            "x.csv",
            "--controller",
            "lqr",
            "--plant-scale",
            "m_p_kg=2",
            "--plant",
            "l_m=0.03",
            "--plant",
            "nonlinear",
        ])
        .a;
        let (name, values) = parse_vary(&base.vary).unwrap();
        assert_eq!(plant_vary(&name).unwrap(), Some((PlantKey::MP, false)));
        // The swept value replaces the base's scale of the same key; the rest stays.
        let cfg = lockstep_config(&with_value(&base.exp, &name, values[2], 1)).unwrap();
        let p = cfg.plant_params();
        assert_eq!((p.m_p_kg, p.l_m), (0.5, 0.03));
        assert_eq!(
            cfg.sim.plant.kind,
            poise_engine::config::PlantKind::Nonlinear
        );
        let cfg = lockstep_config(&with_value(&base.exp, "plant-scale.r_m", 1.5, 1)).unwrap();
        assert_eq!(cfg.plant_params().r_m, 1.5 * 0.040);
        assert_eq!(cfg.plant_params().m_p_kg, 2.0 * 0.316);
        assert_eq!(plant_vary("ts").unwrap(), None);
        let e = plant_vary("plant.m_q_kg").unwrap_err().to_string();
        assert!(
            e.starts_with("--vary plant.m_q_kg: unknown plant parameter"),
            "{e}"
        );
        // A swept value that is not physical is named by its flag.
        let e = lockstep_config(&with_value(&base.exp, "plant.m_w_kg", 0.0, 1))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--plant m_w_kg = 0: must be a positive number");
    }
}
