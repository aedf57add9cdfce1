//! `poise bench autotune`: N simulated robots, each a random draw around the model, tuned
//! in lockstep on all cores. Each starts on the nominal-model design for the target; the
//! bench measures J_MB (that design on this robot), J* (the target designed on this
//! robot's exact model: the oracle) and J_AT (after autotune), all three on one fixed
//! evaluation run of the thesis-tracking scenario on the plant's true state.

use super::median::median;
use crate::commands::autotune::{AutotuneArgs, lockstep_robot, options};
use crate::error::CliError;
use crate::experiment::{Scenario, lockstep_config};
use poise_autotune::lockstep::LockstepRig;
use poise_autotune::machine::{Autotune, Verdict, relative_step};
use poise_autotune::measure::{StateOf, figures};
use poise_autotune::rig::{Rig, Watch};
use poise_autotune::target::Target as TuneTarget;
use poise_control::{BalboaParams, DiscreteStateSpace, c2d};
use poise_engine::plant::params::{PlantKey, PlantSetting};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `poise bench autotune …`
#[derive(clap::Args, Debug, Clone)]
pub struct BenchAutotuneArgs {
    /// Robots to draw.
    #[arg(long, default_value_t = 50)]
    pub plants: usize,
    /// Seed of the draws (robot i uses seed + i).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Every physical parameter is scaled by a factor from U(1 − spread, 1 + spread).
    #[arg(long, default_value_t = 0.3)]
    pub spread: f64,
    /// What to design for: lqr:R[:Q_INT], bessel:TS or itae:TS.
    #[arg(long, default_value = "lqr:4")]
    pub target: String,
    /// Integral action.
    #[arg(long)]
    pub integral: bool,
    /// Most rounds per robot.
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
    /// The design every robot starts on, designed on the nominal model (default: the
    /// target's): `--start lqr:4 --target bessel:0.2` asks for a target too fast for the
    /// robots. J_MB is then the start's J.
    #[arg(long, value_name = "TARGET")]
    pub start: Option<String>,
    /// σ of measurement noise [deg, deg/s] (thesis-tracking's sweeps: 0.05).
    #[arg(long, default_value_t = 0.05)]
    pub noise_deg: f64,
    /// [safety] excite_max_v of the simulated daemon [V].
    #[arg(long, value_name = "V")]
    pub excite_max_v: Option<f64>,
    /// The preflight's bound on |θ̇| [deg/s] (autotune's --settle-rate-dps).
    #[arg(long, default_value_t = poise_autotune::machine::SETTLED_RATE_DPS)]
    pub settle_rate_dps: f64,
    /// A physical parameter every robot keeps at the model's value (repeatable), e.g.
    /// `--keep motor_c_v --keep motor_b_v_per_radps`: which parameter's spread autotune
    /// cannot make up for. The draws of the others do not change.
    #[arg(long, value_name = "KEY")]
    pub keep: Vec<String>,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
}

/// One robot of the bench.
#[derive(Debug, Clone)]
struct Robot {
    scale: Vec<PlantSetting>,
    pitch_offset_deg: f64,
    seed: u64,
}

#[derive(Debug, Clone)]
struct Outcome {
    j_mb: f64,
    j_star: f64,
    j_at: f64,
    /// ‖K* − K0‖/‖K0‖: the step the oracle's gain is from the start (what `--max-step`
    /// allows a round is measured the same way).
    step_star: f64,
    nominal_unstable: bool,
    falls: u32,
    rounds: usize,
    refusals: Vec<String>,
    robot_s_per_round: Vec<f64>,
    kept: bool,
}

/// The parameters a robot draws: every physical one but gravity.
fn drawn_keys() -> impl Iterator<Item = PlantKey> {
    PlantKey::ALL
        .iter()
        .copied()
        .filter(|&key| key != PlantKey::G)
}

fn draw(seed: u64, i: usize, spread: f64, keep: &[PlantKey]) -> Robot {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9).wrapping_add(i as u64));
    // A kept parameter is drawn too, so that the others' draws are the same robot's with
    // and without `--keep`.
    let scale = drawn_keys()
        .map(|key| {
            let f: f64 = rng.random_range(1.0 - spread..=1.0 + spread);
            PlantSetting {
                key,
                value: if keep.contains(&key) { 1.0 } else { f },
            }
        })
        .collect();
    Robot {
        scale,
        pitch_offset_deg: rng.random_range(-5.0..=5.0),
        seed: seed + i as u64,
    }
}

/// The parameters `--keep` names, refusing one that is not drawn.
fn kept_keys(names: &[String]) -> Result<Vec<PlantKey>, CliError> {
    names
        .iter()
        .map(|k| {
            PlantKey::from_name(k)
                .filter(|&key| drawn_keys().any(|d| d == key))
                .ok_or_else(|| {
                    let all: Vec<&str> = drawn_keys().map(PlantKey::name).collect();
                    CliError::Message(format!(
                        "--keep {k}: not a drawn parameter (one of {})",
                        all.join(", ")
                    ))
                })
        })
        .collect()
}

/// The robot's exact model as the law sees it (its compensation's b·φ̇ against the
/// plant's own), discretized at the loop's period.
fn exact_model(r: &Robot, dt_s: f64, b_law: f64) -> Result<DiscreteStateSpace, CliError> {
    let nominal = BalboaParams::default();
    let mut o = poise_engine::plant::params::PlantOverrides::default();
    for s in &r.scale {
        o.set(s.key, s.key.of(&nominal) * s.value);
    }
    let p = o.apply(&nominal);
    let mut d =
        c2d(&p.model(), dt_s).map_err(|e| CliError::Message(format!("exact model: {e}")))?;
    // The bench's robot is the linear plant, which takes the model voltage
    // u − b·φ̇ − c·sgn(φ̇) held over each tick: the law adds b_law·φ̇ of the same tick.
    for i in 0..4 {
        d.a[(i, 2)] += d.b[(i, 0)] * (b_law - p.motor_b_v_per_radps);
    }
    Ok(d)
}

/// J of gains `k` on the fixed evaluation run of robot `r` (∞ if it falls).
fn evaluate(
    r: &Robot,
    a: &BenchAutotuneArgs,
    target: &TuneTarget,
    k: &[f64],
) -> Result<f64, CliError> {
    let e = crate::commands::autotune::robot_args(
        target,
        Scenario::ThesisTracking,
        Vec::new(),
        r.scale.clone(),
        None,
        Some(a.noise_deg),
        Some(r.pitch_offset_deg),
        Some(r.seed),
    );
    let mut cfg = lockstep_config(&e)?;
    cfg.controller.gains = Some(k.to_vec());
    // The oracle's gains may be outside what the nominal model calls stable.
    cfg.controller.force = true;
    let s = poise_engine::simulate(&cfg, 40.0).map_err(|e| CliError::Message(e.to_string()))?;
    if s.iter().any(|x| x.has(poise_ipc::state_flags::FELL)) {
        return Ok(f64::INFINITY);
    }
    let dt = cfg.period_ns() as f64 * 1e-9;
    Ok(figures(&s, target.weights(), dt, StateOf::Truth).j)
}

fn one(r: &Robot, a: &BenchAutotuneArgs, target: &TuneTarget) -> Result<Outcome, CliError> {
    let at = AutotuneArgs {
        target: a.target.clone(),
        integral: a.integral,
        rounds: a.rounds,
        max_step: 0.5,
        settle_rate_dps: a.settle_rate_dps,
        amplitude: None,
        plot: None,
        lockstep: true,
        plant: Vec::new(),
        plant_scale: r.scale.clone(),
        noise_deg: Some(a.noise_deg),
        pitch_offset_deg: Some(r.pitch_offset_deg),
        estimator: None,
        seed: Some(r.seed),
        excite_max_v: a.excite_max_v,
        start: a.start.clone(),
        out: None,
    };
    let cfg = lockstep_robot(&at, target)?;
    let o = options(&at, &cfg)?;
    let dt = o.nominal.dt_s;
    let k_mb = cfg.controller.gains.clone().unwrap_or_default();
    let exact = exact_model(r, dt, poise_plugin::state_feedback::FRICTION_B_DEFAULT)?;
    let k_star = target
        .design(&exact)
        .map_err(|e| CliError::Message(format!("oracle design: {e}")))?;
    let j_mb = evaluate(r, a, target, &k_mb)?;
    let j_star = evaluate(r, a, target, &k_star)?;
    let step_star = relative_step(&k_star, &k_mb);
    let unstable = !j_mb.is_finite()
        || target
            .spectral_radius(&exact, &k_mb)
            .map_or(true, |rho| rho >= 1.0);
    if unstable {
        return Ok(Outcome {
            j_mb,
            j_star,
            j_at: f64::NAN,
            step_star,
            nominal_unstable: true,
            falls: 0,
            rounds: 0,
            refusals: Vec::new(),
            robot_s_per_round: Vec::new(),
            kept: false,
        });
    }
    let mut rig = LockstepRig::new(&cfg).map_err(|e| CliError::Message(e.to_string()))?;
    rig.run((2.0 / dt) as u64, &mut |_| Watch::Continue)
        .map_err(|e| CliError::Message(e.to_string()))?;
    let report = Autotune::new(&mut rig, o, &mut |_| {})
        .run()
        .map_err(|e| CliError::Message(e.to_string()))?;
    let j_at = evaluate(r, a, target, &report.final_k)?;
    let mut refusals: Vec<String> = report
        .rounds
        .iter()
        .filter(|x| x.verdict == Verdict::Refused)
        .map(|x| x.reason.clone())
        .collect();
    refusals.extend(report.refused.clone());
    Ok(Outcome {
        j_mb,
        j_star,
        j_at,
        step_star,
        nominal_unstable: false,
        falls: report.falls,
        rounds: report.rounds.len(),
        refusals,
        robot_s_per_round: report.rounds.iter().map(|x| x.robot_s()).collect(),
        kept: report.kept,
    })
}

fn finite(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn worst(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NAN, f64::max)
}

/// Run the bench.
///
/// # Errors
/// A bad flag, or a robot whose run fails outright.
pub fn run(json_out: bool, a: BenchAutotuneArgs) -> Result<(), CliError> {
    if a.plants == 0 {
        return Err("--plants: at least 1".into());
    }
    if !(a.spread.is_finite() && (0.0..0.9).contains(&a.spread)) {
        return Err(format!("--spread {}: must be in [0, 0.9)", a.spread).into());
    }
    let target =
        TuneTarget::parse(&a.target, a.integral).map_err(|e| CliError::Message(e.to_string()))?;
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let keep = kept_keys(&a.keep)?;
    let robots: Vec<Robot> = (0..a.plants)
        .map(|i| draw(a.seed, i, a.spread, &keep))
        .collect();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Outcome, String>>>> = Mutex::new(vec![None; a.plants]);
    let t0 = std::time::Instant::now();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= robots.len() {
                        break;
                    }
                    let out = one(&robots[i], &a, &target).map_err(|e| e.to_string());
                    if !json_out {
                        match &out {
                            Ok(o) => eprintln!(
                                "robot {i:>3}: J_MB/J* {:.3}  J_AT/J* {:.3}  rounds {} {}{}",
                                o.j_mb / o.j_star,
                                o.j_at / o.j_star,
                                o.rounds,
                                if o.kept { "kept" } else { "K0" },
                                if o.nominal_unstable {
                                    " (nominal unstable)"
                                } else {
                                    ""
                                }
                            ),
                            Err(e) => eprintln!("robot {i:>3}: failed: {e}"),
                        }
                    }
                    results.lock().expect("results")[i] = Some(out);
                }
            });
        }
    });
    let wall_s = t0.elapsed().as_secs_f64();
    let results: Vec<Result<Outcome, String>> = results
        .into_inner()
        .expect("results")
        .into_iter()
        .map(|r| r.expect("every robot ran"))
        .collect();
    if let Some((i, Err(e))) = results.iter().enumerate().find(|(_, r)| r.is_err()) {
        return Err(CliError::Message(format!("robot {i}: {e}")));
    }
    let outs: Vec<&Outcome> = results.iter().filter_map(|r| r.as_ref().ok()).collect();
    let tuned: Vec<&&Outcome> = outs.iter().filter(|o| !o.nominal_unstable).collect();
    let ratio_mb: Vec<f64> = tuned.iter().map(|o| o.j_mb / o.j_star).collect();
    let ratio_at: Vec<f64> = tuned.iter().map(|o| o.j_at / o.j_star).collect();
    let rounds: Vec<f64> = tuned.iter().map(|o| o.rounds as f64).collect();
    let per_round: Vec<f64> = tuned
        .iter()
        .flat_map(|o| o.robot_s_per_round.iter().copied())
        .collect();
    let falls: u32 = tuned.iter().map(|o| o.falls).sum();
    let mut reasons: std::collections::BTreeMap<String, usize> = Default::default();
    for o in &tuned {
        for r in &o.refusals {
            // The kind of reason, without its figures.
            let kind: String = r
                .split(|c: char| c.is_ascii_digit() || c == '(')
                .next()
                .unwrap_or(r)
                .trim()
                .to_string();
            *reasons.entry(kind).or_default() += 1;
        }
    }
    let refusals: usize = reasons.values().sum();
    let v = json!({
        "plants": a.plants,
        "spread": a.spread,
        "target": target.text(),
        "start": a.start.as_deref().unwrap_or(&a.target),
        "seed": a.seed,
        "keep": a.keep,
        "nominal_unstable": outs.len() - tuned.len(),
        "kept": tuned.iter().filter(|o| o.kept).count(),
        "ratio_mb": {"median": median(ratio_mb.clone()), "worst": worst(&ratio_mb)},
        "ratio_at": {"median": median(ratio_at.clone()), "worst": worst(&ratio_at)},
        "falls": falls,
        "refusals": refusals,
        "refusal_reasons": reasons,
        "rounds": {"median": median(rounds.clone()), "max": worst(&rounds)},
        "robot_s_per_round": {"median": median(per_round.clone()), "max": worst(&per_round)},
        "wall_s": wall_s,
        "jobs": jobs,
        "robots": outs.iter().zip(&robots).map(|(o, r)| json!({
            "scale": r.scale.iter().map(|s| (s.key.name().to_string(), s.value)).collect::<std::collections::BTreeMap<_, _>>(),
            "pitch_offset_deg": r.pitch_offset_deg,
            "seed": r.seed,
            "nominal_unstable": o.nominal_unstable,
            "ratio_mb": finite(o.j_mb / o.j_star),
            "ratio_at": finite(o.j_at / o.j_star),
            "step_star": finite(o.step_star),
            "kept": o.kept,
            "falls": o.falls,
            "rounds": o.rounds,
            "robot_s_per_round": o.robot_s_per_round,
            "refusals": o.refusals,
        })).collect::<Vec<_>>(),
    });
    if json_out {
        println!("{v}");
        return Ok(());
    }
    let f = |x: &Value| x.as_f64().map_or("-".to_string(), |v| format!("{v:.3}"));
    println!(
        "bench autotune: {} robots at spread {}, target {} from {}, seed {} ({} nominal-unstable, left out), {:.0} s on {jobs} threads",
        a.plants,
        a.spread,
        target.text(),
        a.start.as_deref().unwrap_or(&a.target),
        a.seed,
        v["nominal_unstable"],
        wall_s
    );
    println!(
        "J_MB/J*  median {}  worst {}",
        f(&v["ratio_mb"]["median"]),
        f(&v["ratio_mb"]["worst"])
    );
    println!(
        "J_AT/J*  median {}  worst {}",
        f(&v["ratio_at"]["median"]),
        f(&v["ratio_at"]["worst"])
    );
    println!(
        "kept {} of {}; falls {falls}; rounds median {} max {}; robot time per round median {} s, max {} s",
        v["kept"],
        tuned.len(),
        f(&v["rounds"]["median"]),
        f(&v["rounds"]["max"]),
        f(&v["robot_s_per_round"]["median"]),
        f(&v["robot_s_per_round"]["max"]),
    );
    println!("refusals {refusals}:");
    for (k, n) in &reasons {
        println!("  {n:>3}  {k}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kept_parameter_is_the_models_and_the_others_are_the_same_draw() {
        let keep = kept_keys(&["motor_c_v".into(), "motor_b_v_per_radps".into()]).unwrap();
        for i in 0..5 {
            let (all, kept) = (draw(3, i, 0.3, &[]), draw(3, i, 0.3, &keep));
            assert_eq!(all.pitch_offset_deg, kept.pitch_offset_deg);
            assert_eq!(all.scale.len(), kept.scale.len());
            for (a, k) in all.scale.iter().zip(&kept.scale) {
                assert_eq!(a.key, k.key);
                if keep.contains(&k.key) {
                    assert_eq!(k.value, 1.0, "{:?}", k.key);
                    assert_ne!(a.value, 1.0, "{:?}", a.key);
                } else {
                    assert_eq!(a.value, k.value, "{:?}", a.key);
                }
            }
        }
        let e = kept_keys(&["g_mps2".into()]).unwrap_err().to_string();
        assert!(
            e.contains("--keep g_mps2") && e.contains("motor_c_v"),
            "{e}"
        );
        let e = kept_keys(&["mass".into()]).unwrap_err().to_string();
        assert!(e.contains("--keep mass: not a drawn parameter"), "{e}");
    }
}
