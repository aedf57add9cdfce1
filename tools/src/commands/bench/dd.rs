//! `poise bench dd`: data-driven design on what the robot measures, seed after seed and
//! window after window. Each seed is one excited lockstep run (Bessel t_s = 0.6 on
//! thesis-tracking, Gaussian excitation, measurement noise, the loop's own estimator);
//! every 10 s window of it is designed for Bessel t_s = 1.0 by each method of
//! `poise tune dd` (the same code, on the written recording), and the MRE against the
//! model's gain is taken. The simulated robot is the model here, so the model's gain is
//! the right answer and the MRE is the data's error alone.
//!
//! What one 10 s record can be trusted with is the *worst* window's median over the seeds:
//! a lab cannot choose the window after seeing the answer.

use super::median::median;
use crate::commands::tune::dd::{DdArgs, DdMethodArg, StateSource, compute_on};
use crate::commands::tune::model::Model;
use crate::error::CliError;
use crate::experiment::{ExperimentArgs, run_lockstep, write_recording};
use poise_control::EstimatorKind;
use serde_json::{Value, json};

/// The methods compared, in the table's order.
const METHODS: [DdMethodArg; 3] = [DdMethodArg::Sysid, DdMethodArg::Place, DdMethodArg::Graybox];

/// `poise bench dd`'s options.
#[derive(clap::Args, Debug, Clone)]
pub struct DdBenchArgs {
    /// Seeds 1..=N, one run each.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Robot time per run [s].
    #[arg(long, default_value_t = 32.0)]
    pub seconds: f64,
    /// Length of each design window [s].
    #[arg(long, default_value_t = 10.0)]
    pub window_s: f64,
    /// Start of one window to the next [s]; the first starts at 2 s (after the start-up).
    #[arg(long, default_value_t = 2.0)]
    pub step_s: f64,
    /// σ of the Gaussian excitation added to u [V].
    #[arg(long, default_value_t = 0.5)]
    pub excite_v: f64,
    /// Measurement noise [deg].
    #[arg(long, default_value_t = 0.05)]
    pub noise_deg: f64,
    /// The loop's estimator (default: the daemon's, kalman).
    #[arg(long)]
    pub estimator: Option<EstimatorKind>,
}

/// Run the bench.
///
/// # Errors
/// Bad options, a run that falls or fails, a design that fails.
pub fn run(json_out: bool, a: &DdBenchArgs) -> Result<(), CliError> {
    let first_s = 2.0;
    if a.seeds == 0 {
        return Err("--seeds 0: at least one seed".into());
    }
    for (name, v) in [("--window-s", a.window_s), ("--step-s", a.step_s)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(CliError::Message(format!(
                "{name} {v}: must be a positive number of seconds"
            )));
        }
    }
    if !(a.seconds.is_finite() && a.seconds >= first_s + a.window_s) {
        return Err(CliError::Message(format!(
            "--seconds {}: the runs must hold one window of {} s after the first {first_s} s",
            a.seconds, a.window_s
        )));
    }
    let starts: Vec<f64> = (0..)
        .map(|i| first_s + i as f64 * a.step_s)
        .take_while(|s| s + a.window_s <= a.seconds + 1e-9)
        .collect();
    let dir = tempfile::tempdir().map_err(|e| CliError::io_at("a temporary directory", e))?;
    // mre[window][method][seed]
    let mut mre = vec![vec![Vec::new(); METHODS.len()]; starts.len()];
    for seed in 1..=a.seeds {
        let run = ExperimentArgs {
            estimator: a.estimator,
            noise_deg: Some(a.noise_deg),
            excite_v: Some(a.excite_v),
            seed: Some(seed),
            ..ExperimentArgs::lockstep("bessel", &["ts=0.6"], a.seconds)
        };
        let o = run_lockstep(&run)?;
        if o.fell {
            return Err(CliError::Message(format!(
                "seed {seed}: the robot fell; lower --excite-v"
            )));
        }
        let path = dir.path().join(format!("seed{seed}.csv"));
        write_recording(&path, &o.samples, &run.controller, &o.k)?;
        // Read back once: every window and method designs on the file as written.
        let rec = poise_record::recording::Recording::load_all(std::slice::from_ref(&path))?;
        for (w, &start) in starts.iter().enumerate() {
            for (m, &method) in METHODS.iter().enumerate() {
                let d = DdArgs {
                    data: vec![path.clone()],
                    method,
                    poles: "bessel:1.0".into(),
                    window: Some(format!("{start}:{}", start + a.window_s)),
                    prefilter: None,
                    model: Model::Physical,
                    state: StateSource::Estimate,
                    reestimate: None,
                    kalman_model_error: None,
                    smooth: None,
                    integral: false,
                    dt: poise_control::DT_S,
                    apply: false,
                    trial: None,
                    force: false,
                };
                let out = compute_on(&d, &rec).map_err(|e| {
                    CliError::Message(format!(
                        "seed {seed}, window {start} s, {}: {e}",
                        method.name()
                    ))
                })?;
                mre[w][m].push(out.report.mre);
            }
        }
    }
    let medians: Vec<Vec<f64>> = mre
        .iter()
        .map(|w| w.iter().map(|m| median(m.clone())).collect())
        .collect();
    let worst: Vec<f64> = (0..METHODS.len())
        .map(|m| medians.iter().map(|w| w[m]).fold(f64::NAN, f64::max))
        .collect();
    let overall: Vec<f64> = (0..METHODS.len())
        .map(|m| median(mre.iter().flat_map(|w| w[m].clone()).collect()))
        .collect();
    let by_method = |v: &[f64]| -> Value {
        METHODS
            .iter()
            .zip(v)
            .map(|(m, x)| (m.name().to_string(), json!(x)))
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    let estimator = a.estimator.unwrap_or_default();
    if json_out {
        let windows: Vec<Value> = starts
            .iter()
            .enumerate()
            .map(|(w, s)| {
                json!({
                    "start_s": s, "end_s": s + a.window_s,
                    "mre_median": by_method(&medians[w]),
                    "mre": METHODS.iter().zip(&mre[w])
                        .map(|(m, v)| (m.name().to_string(), json!(v)))
                        .collect::<serde_json::Map<_, _>>(),
                })
            })
            .collect();
        println!(
            "{}",
            json!({
                "seeds": a.seeds, "seconds": a.seconds, "window_s": a.window_s,
                "excite_v": a.excite_v, "noise_deg": a.noise_deg, "estimator": estimator.name(),
                "windows": windows,
                "worst_window_median": by_method(&worst),
                "median": by_method(&overall),
            })
        );
        return Ok(());
    }
    println!(
        "DD on {} s windows of measured data: Bessel t_s = 0.6 on thesis-tracking, σ = {} V \
         excitation, {}° noise, the {} estimate; designed for Bessel t_s = 1.0; MRE against \
         the model's gain, median over seeds 1–{}",
        a.window_s,
        a.excite_v,
        a.noise_deg,
        estimator.name(),
        a.seeds
    );
    print!("{:<14}", "window");
    for m in METHODS {
        print!("{:>9}", m.name());
    }
    println!();
    for (w, s) in starts.iter().enumerate() {
        print!("{:<14}", format!("{s}–{} s", s + a.window_s));
        for v in &medians[w] {
            print!("{v:>9.3}");
        }
        println!();
    }
    for (label, v) in [("worst window", &worst), ("all windows", &overall)] {
        print!("{label:<14}");
        for x in v {
            print!("{x:>9.3}");
        }
        println!();
    }
    Ok(())
}
