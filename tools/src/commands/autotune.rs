//! `poise autotune`: the running robot (or, with `--lockstep`, the simulated robot
//! in-process) retunes itself from its own data, round by round, and keeps a new gain set
//! only when a trial measured it better; the machine is `poise_autotune`'s.

use crate::error::CliError;
use crate::experiment::{ExperimentArgs, PlantArgParser, Scenario, lockstep_config};
use poise_autotune::live::LiveRig;
use poise_autotune::lockstep::LockstepRig;
use poise_autotune::machine::{Autotune, Options, Report, fmt_k};
use poise_autotune::rig::Rig;
use poise_autotune::target::Target as TuneTarget;
use poise_client::Target;
use poise_engine::config::Config;
use poise_engine::plant::PlantArg;
use poise_engine::plant::PlantSetting;
use std::path::PathBuf;

/// `poise autotune --target … [--integral] [--rounds N] [--max-step F] [--lockstep …]`
#[derive(clap::Args, Debug, Clone)]
pub struct AutotuneArgs {
    /// What to design for: lqr:R[:Q_INT], bessel:TS or itae:TS.
    #[arg(long, value_name = "TARGET")]
    pub target: String,
    /// Integral action (five gains; the controller must run integral=true).
    #[arg(long)]
    pub integral: bool,
    /// Most rounds; it stops early when a round lowers J by less than 2 %.
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
    /// Largest ‖K − K0‖/‖K0‖ a round may try.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub max_step: f64,
    /// The preflight's bound on |θ̇| (a 0.5 s mean) [deg/s]: raise it to tune a robot that
    /// sways (a wrong model's slow oscillation), at your own judgement.
    #[arg(long, value_name = "DEG_PER_S", default_value_t = poise_autotune::machine::SETTLED_RATE_DPS)]
    pub settle_rate_dps: f64,
    /// Excite at this amplitude [V] instead of ramping up to it.
    #[arg(long, value_name = "V")]
    pub amplitude: Option<f64>,
    /// Plot J per round to FILE and the poles to FILE-poles (.svg or .png).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// The simulated robot in-process, on a virtual clock, with the simulation flags below
    /// (otherwise: the running daemon of --instance).
    #[arg(long)]
    pub lockstep: bool,
    /// Lockstep: `linear` or `nonlinear`, or KEY=VALUE, a physical parameter of the robot
    /// (as `poise experiment --plant`). Repeatable.
    #[arg(long, value_name = "KIND|KEY=VALUE", value_parser = PlantArgParser, requires = "lockstep")]
    pub plant: Vec<PlantArg>,
    /// Lockstep: KEY=FACTOR, the robot's parameter KEY is FACTOR times nominal. Repeatable.
    #[arg(long, value_name = "KEY=FACTOR", requires = "lockstep")]
    pub plant_scale: Vec<PlantSetting>,
    /// Lockstep: σ of measurement noise on the state [deg, deg/s].
    #[arg(long, requires = "lockstep")]
    pub noise_deg: Option<f64>,
    /// Lockstep: zero error of the measured pitch [deg].
    #[arg(long, requires = "lockstep")]
    pub pitch_offset_deg: Option<f64>,
    /// Lockstep: the estimator (raw, complementary, kalman).
    #[arg(long, value_name = "KIND", requires = "lockstep")]
    pub estimator: Option<poise_control::EstimatorKind>,
    /// Lockstep: seed of the simulation's draws.
    #[arg(long, requires = "lockstep")]
    pub seed: Option<u64>,
    /// Lockstep: record every sample of the run to this CSV file.
    #[arg(long, value_name = "FILE", requires = "lockstep")]
    pub out: Option<PathBuf>,
    /// Lockstep: the design the robot starts on (default: the target's, on the nominal
    /// model), e.g. a sane lqr:4 when the target is one the robot cannot follow.
    #[arg(long, value_name = "TARGET", requires = "lockstep")]
    pub start: Option<String>,
    /// Lockstep: [safety] excite_max_v [V] of the simulated daemon.
    #[arg(long, value_name = "V", requires = "lockstep")]
    pub excite_max_v: Option<f64>,
}

/// The experiment flags of a lockstep robot run by the `lqr` law (integral action as
/// `target` says) on `scenario`, with the simulation flags autotune takes.
#[allow(clippy::too_many_arguments)]
pub fn robot_args(
    target: &TuneTarget,
    scenario: Scenario,
    plant: Vec<PlantArg>,
    plant_scale: Vec<PlantSetting>,
    estimator: Option<poise_control::EstimatorKind>,
    noise_deg: Option<f64>,
    pitch_offset_deg: Option<f64>,
    seed: Option<u64>,
) -> ExperimentArgs {
    ExperimentArgs {
        scenario,
        plant,
        plant_scale,
        estimator,
        noise_deg,
        pitch_offset_deg,
        seed,
        ..ExperimentArgs::lockstep(
            "lqr",
            if target.integral {
                &["integral=true"]
            } else {
                &[]
            },
            40.0,
        )
    }
}

/// The lockstep robot of these flags, on the nominal design for `target`.
///
/// # Errors
/// A refused flag, or a target the nominal model cannot be designed for.
pub fn lockstep_robot(a: &AutotuneArgs, target: &TuneTarget) -> Result<Config, CliError> {
    let e = robot_args(
        target,
        Scenario::Hold,
        a.plant.clone(),
        a.plant_scale.clone(),
        a.estimator,
        a.noise_deg,
        a.pitch_offset_deg,
        a.seed,
    );
    let mut cfg = lockstep_config(&e)?;
    if let Some(v) = a.excite_max_v {
        cfg.safety.excite_max_v = v;
        cfg.validate()
            .map_err(|e| CliError::Message(e.renamed("--excite-max-v").to_string()))?;
    }
    let nominal = poise_engine::model::Models::from_config(&cfg).d;
    let start = match &a.start {
        Some(t) => TuneTarget::parse(t, target.integral)
            .map_err(|e| CliError::Message(e.to_string().replacen("--target", "--start", 1)))?,
        None => *target,
    };
    let k = start
        .design(&nominal)
        .map_err(|e| CliError::Message(format!("--target {}: {e}", start.text())))?;
    cfg.controller.gains = Some(k);
    Ok(cfg)
}

/// The options for `a`, on the nominal model of `cfg`.
///
/// # Errors
/// A bad target or option, named.
pub fn options(a: &AutotuneArgs, cfg: &Config) -> Result<Options, CliError> {
    let target =
        TuneTarget::parse(&a.target, a.integral).map_err(|e| CliError::Message(e.to_string()))?;
    let mut o = Options::new(target, poise_engine::model::Models::from_config(cfg).d);
    o.rounds = a.rounds;
    o.max_step = a.max_step;
    o.amplitude_v = a.amplitude;
    if !(a.settle_rate_dps.is_finite() && a.settle_rate_dps > 0.0) {
        return Err(CliError::Message(format!(
            "--settle-rate-dps {}: must be a positive number",
            a.settle_rate_dps
        )));
    }
    o.settled_rate_dps = a.settle_rate_dps;
    poise_autotune::machine::check(&o).map_err(|e| CliError::Message(e.to_string()))?;
    Ok(o)
}

/// Run `poise autotune`.
///
/// # Errors
/// A bad flag; no daemon; a rig failure mid-run (after handing back K0).
pub fn run(t: &Target, json_out: bool, a: AutotuneArgs) -> Result<(), CliError> {
    let target =
        TuneTarget::parse(&a.target, a.integral).map_err(|e| CliError::Message(e.to_string()))?;
    let quiet = json_out;
    let mut progress = |line: &str| {
        if !quiet {
            eprintln!("autotune: {line}");
        }
    };
    let report = if a.lockstep {
        let cfg = lockstep_robot(&a, &target)?;
        let o = options(&a, &cfg)?;
        let mut rig = LockstepRig::new(&cfg).map_err(|e| CliError::Message(e.to_string()))?;
        if a.out.is_some() {
            rig.log = Some(Vec::new());
        }
        // Armed and settled first, as a robot put down and switched on.
        rig.run((2.0 / o.nominal.dt_s) as u64, &mut |_| {
            poise_autotune::rig::Watch::Continue
        })
        .map_err(|e| CliError::Message(e.to_string()))?;
        let report = Autotune::new(&mut rig, o, &mut progress)
            .run()
            .map_err(|e| CliError::Message(e.to_string()))?;
        if let (Some(path), Some(log)) = (&a.out, &rig.log) {
            write_csv(path, log, &report.k0)?;
        }
        report
    } else {
        // The nominal model at the daemon's own rate: a design at 100 Hz would be wrong for
        // a daemon running at 200 (its [model] section is not in the status; the default's).
        let mut cfg = Config::default();
        if let Some(rate) = poise_client::status_field(t, "rate_hz")
            .and_then(|r| r.parse::<f64>().ok())
            .filter(|r| r.is_finite() && *r > 0.0)
        {
            cfg.loop_.rate_hz = rate;
        }
        let o = options(&a, &cfg)?;
        poise_record::recorder::install_signal_handlers();
        let mut rig = LiveRig::new(t, poise_record::recorder::stop_flag())
            .map_err(|e| CliError::Message(e.to_string()))?;
        let r = Autotune::new(&mut rig, o, &mut progress).run();
        drop(rig);
        r.map_err(|e| CliError::Message(e.to_string()))?
    };
    if let Some(why) = &report.refused {
        return Err(CliError::Message(format!("autotune refused: {why}")));
    }
    if let Some(p) = &a.plot {
        crate::analysis::autotune_plot::plot(&report, p)?;
    }
    if json_out {
        println!("{}", report.json());
    } else {
        print_report(&report);
    }
    Ok(())
}

fn write_csv(
    path: &std::path::Path,
    s: &[poise_ipc::StateSample],
    k0: &[f64],
) -> Result<(), CliError> {
    use std::io::Write;
    let io = |e: std::io::Error| CliError::Message(format!("{}: {e}", path.display()));
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(w, "{}", poise_record::csv::header()).map_err(io)?;
    let k4 = [k0[0], k0[1], k0[2], k0[3]];
    for x in s {
        poise_record::csv::write_row(&mut w, x, &k4).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// The report as tables.
pub fn print_report(r: &Report) {
    if let Some(why) = &r.refused {
        println!("refused before the first round: {why}");
        return;
    }
    println!(
        "{:>5} {:>8} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6} {:>8} {:>9} {:>9} {:>9}  K / reason",
        "round",
        "verdict",
        "base s",
        "ramp s",
        "rec s",
        "trial s",
        "A [V]",
        "fit",
        "cond",
        "J pred",
        "J0",
        "J1"
    );
    for (i, x) in r.rounds.iter().enumerate() {
        println!(
            "{:>5} {:>8} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>6.2} {:>6.3} {:>8.1} {:>9.4} {:>9.4} {:>9.4}  {}",
            i + 1,
            x.verdict.as_str(),
            x.phase_s[0],
            x.phase_s[1],
            x.phase_s[2],
            x.phase_s[3],
            x.amplitude_v,
            x.fit_residual,
            x.condition,
            x.j1_predicted,
            x.j0,
            x.j1,
            if x.k.is_empty() {
                String::new()
            } else {
                fmt_k(&x.k)
            }
        );
        println!("{:>5} {}", "", x.reason);
    }
    println!(
        "{}: K0 = {} → K = {}; J {:.4} → {:.4}; {} falls",
        if r.kept {
            "kept"
        } else {
            "kept nothing (on K0)"
        },
        fmt_k(&r.k0),
        fmt_k(&r.final_k),
        r.j_start,
        r.j_end,
        r.falls
    );
}
