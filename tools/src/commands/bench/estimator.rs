//! `poise bench estimator`: the three estimators of `[estimator] kind` against the plant's
//! truth, each in its own closed loop (lockstep, the same seed for all three). Two tables:
//!
//! 1. Bessel 0.6 on thesis-tracking with the default sensors, on the linear plant (the
//!    experiments' default) and the nonlinear one: RMS of θ̂ − θ and of φ̂̇ − φ̇ over the
//!    run, and the Kalman filter's pitch-zero estimate ẑ at the end against the true
//!    mounting offset (0 here).
//! 2. The same with the IMU pitched `--pitch-offset-deg` (8.45°, the reference robot's) and
//!    `--noise-deg` measurement noise (0.5°), no integral action: ε_φ = |mean(φ − r)|, the
//!    steady-state wheel-angle error a pitch-zero error makes (−K₂/K₁ times it), and how
//!    much of the raw estimate's the Kalman filter removes.
//!
//! ẑ is read off a replay of the run's recorded raw measurements and commands through the
//! same estimator (`LoopEstimator`), which reproduces the loop's estimate exactly.

use crate::error::CliError;
use crate::experiment::{ExperimentArgs, lockstep_config, run_lockstep};
use poise_control::EstimatorKind;
use poise_control::estimator::{Estimator, RawMeasurement};
use poise_engine::config::PlantKind;
use poise_engine::plant::PlantArg;
use poise_ipc::StateSample;
use serde_json::{Value, json};

/// One estimator's run.
struct Row {
    plant: &'static str,
    kind: EstimatorKind,
    theta_rms_deg: f64,
    phi_dot_rms_radps: f64,
    pitch_zero_deg: Option<f64>,
    eps_phi_deg: f64,
    fell: bool,
}

fn rms(it: impl Iterator<Item = f64>) -> f64 {
    let (n, s) = it.fold((0usize, 0.0), |(n, s), e| (n + 1, s + e * e));
    (s / n.max(1) as f64).sqrt()
}

/// The Kalman filter's pitch zero after the run: its samples replayed through the
/// estimator the loop ran.
fn pitch_zero_deg(a: &ExperimentArgs, samples: &[StateSample]) -> Result<Option<f64>, CliError> {
    let cfg = lockstep_config(a)?;
    let mut e = poise_engine::driver::estimator::loop_estimator(&cfg)
        .map_err(|e| CliError::Message(e.to_string()))?;
    e.reset(Some(poise_engine::driver::sim::start_pitch_rad(&cfg)));
    for s in samples {
        e.update(&RawMeasurement {
            time_us: s.board_time_us,
            encoder_counts: s.enc_counts,
            gyro_radps: s.gyro_radps,
            accel_lsb: s.accel_lsb,
        });
        e.command(s.u_v);
    }
    Ok(match e.estimator() {
        Estimator::Kalman(k) => Some(k.pitch_zero_rad().to_degrees()),
        _ => None,
    })
}

fn run_one(a: &ExperimentArgs, plant: &'static str) -> Result<Row, CliError> {
    let o = run_lockstep(a)?;
    let s = &o.samples;
    Ok(Row {
        plant,
        kind: a.estimator.expect("set"),
        theta_rms_deg: rms(s.iter().map(|s| s.x[1] - s.x_true[1])).to_degrees(),
        phi_dot_rms_radps: rms(s.iter().map(|s| s.x[2] - s.x_true[2])),
        pitch_zero_deg: pitch_zero_deg(a, s)?,
        eps_phi_deg: o.metrics.phi_err_mean_abs_deg,
        fell: o.fell,
    })
}

fn row_json(r: &Row) -> Value {
    json!({
        "plant": r.plant, "estimator": r.kind.name(), "theta_err_rms_deg": r.theta_rms_deg,
        "phi_dot_err_rms_radps": r.phi_dot_rms_radps, "pitch_zero_deg": r.pitch_zero_deg,
        "eps_phi_deg": r.eps_phi_deg, "fell": r.fell,
    })
}

/// Run both tables for `seed`, `seconds` of robot time each run.
///
/// # Errors
/// A non-positive duration or offset out of range, or a run that fails.
pub fn run(
    json_out: bool,
    seed: u64,
    seconds: f64,
    pitch_offset_deg: f64,
    noise_deg: f64,
) -> Result<(), CliError> {
    let base = ExperimentArgs {
        plant: vec![PlantArg::Kind(PlantKind::Linear)],
        seed: Some(seed),
        ..ExperimentArgs::lockstep("bessel", &["ts=0.6"], seconds)
    };
    let mut accuracy = Vec::new();
    for (plant, p) in [
        ("linear", PlantKind::Linear),
        ("nonlinear", PlantKind::Nonlinear),
    ] {
        for kind in EstimatorKind::ALL {
            let a = ExperimentArgs {
                plant: vec![PlantArg::Kind(p)],
                estimator: Some(kind),
                ..base.clone()
            };
            accuracy.push(run_one(&a, plant)?);
        }
    }
    let mut offset = Vec::new();
    for kind in EstimatorKind::ALL {
        let a = ExperimentArgs {
            estimator: Some(kind),
            pitch_offset_deg: Some(pitch_offset_deg),
            noise_deg: Some(noise_deg),
            ..base.clone()
        };
        offset.push(run_one(&a, "linear")?);
    }
    let eps_raw = offset[0].eps_phi_deg;
    let removed = |r: &Row| 100.0 * (1.0 - r.eps_phi_deg / eps_raw);
    if json_out {
        println!(
            "{}",
            json!({
                "seed": seed, "seconds": seconds,
                "accuracy": accuracy.iter().map(row_json).collect::<Vec<_>>(),
                "pitch_offset": {
                    "pitch_offset_deg": pitch_offset_deg, "noise_deg": noise_deg,
                    "rows": offset.iter().map(|r| {
                        let mut v = row_json(r);
                        v["offset_removed_percent"] = json!(removed(r));
                        v
                    }).collect::<Vec<_>>(),
                },
            })
        );
        return Ok(());
    }
    let z = |r: &Row| r.pitch_zero_deg.map_or("-".into(), |z| format!("{z:.3}"));
    println!(
        "Estimation error against the plant truth: Bessel t_s = 0.6 s, thesis-tracking \
         {seconds} s, default sensors, seed {seed}, each estimator in its own loop"
    );
    println!(
        "| plant | estimator | rms θ̂−θ [°] | rms φ̂̇−φ̇ [rad/s] | ẑ at the end [°] (true 0) | |ε_φ| [°] | fell |"
    );
    println!("|---|---|---:|---:|---:|---:|---|");
    for r in &accuracy {
        println!(
            "| {} | {} | {:.3} | {:.4} | {} | {:.2} | {} |",
            r.plant,
            r.kind,
            r.theta_rms_deg,
            r.phi_dot_rms_radps,
            z(r),
            r.eps_phi_deg,
            if r.fell { "yes" } else { "no" }
        );
    }
    println!();
    println!(
        "No integral action, IMU pitched {pitch_offset_deg}° off the balance axis, \
         {noise_deg}° measurement noise (linear plant, seed {seed}):"
    );
    println!(
        "| estimator | |ε_φ| [°] | of raw's removed | ẑ at the end [°] (true {pitch_offset_deg}) | rms θ̂−θ [°] | fell |"
    );
    println!("|---|---:|---:|---:|---:|---|");
    for r in &offset {
        println!(
            "| {} | {:.2} | {:.1} % | {} | {:.3} | {} |",
            r.kind,
            r.eps_phi_deg,
            removed(r),
            z(r),
            r.theta_rms_deg,
            if r.fell { "yes" } else { "no" }
        );
    }
    Ok(())
}
