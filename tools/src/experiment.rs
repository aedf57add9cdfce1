//! `poise experiment`: run a scenario on the simulated robot, record it, and print the
//! reference work's metrics (ū, |ε_φ|, σ_φ, σ_θ) and whether the robot fell.
//!
//! With `--lockstep` the engine runs in-process (`poise_engine::lockstep::simulate_into`)
//! on a virtual clock, with no shared memory and no files, so runs are deterministic per
//! seed and several can run side by side (`poise sweep`). Without it the experiment talks to a running
//! daemon: switches its controller, starts the scenario and records it in real time; the
//! daemon's own config then decides noise, excitation and seed.

use crate::analysis::metrics::{metrics_json, print_metrics, recording_metrics};
use crate::error::CliError;
use clap::{Args, ValueEnum};
use poise_client::subscribe_state;
use poise_client::{Control, Target};
use poise_control::Window;
use poise_engine::build::BuildError;
use poise_engine::config::{Config, EstimateKind, ParamValue, PlantKind};
use poise_engine::lockstep::LockstepError;
use poise_engine::plant::{PlantArg, PlantFlags, PlantSetting, PlantSettingError};
use poise_ipc::{
    ControlRequest, GainSet, GainSource, ReferenceCommand, ReferenceMode, StateSample,
};
use poise_record::csv as csvrec;
use poise_record::mcap::{GainInfo, McapOut};
use poise_record::recording::{Format, Recording};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The options of one experiment (also the base of every run of a sweep).
#[derive(Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// Controller plugin: lqr, bessel, itae, dd, …
    #[arg(long)]
    pub controller: String,
    /// A plugin parameter KEY=VALUE (repeatable), e.g. ts=0.6 or cost_factor=4.
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// `thesis-tracking` (40 s), `hold` (r = 0) or `step` (r = 1 rad from t = 0).
    #[arg(long, value_enum, default_value_t = Scenario::ThesisTracking)]
    pub scenario: Scenario,
    /// Length of the run [s] (default 40, the thesis-tracking scenario).
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
    /// Plant: `linear` (x⁺ = A_d x + B_d u + w) or `nonlinear` (default: linear); or
    /// KEY=VALUE, one physical parameter of the simulated robot, named as in
    /// poise_control::BalboaParams (m_p_kg, m_w_kg, l_m, r_m, i_p_kgm2, i_w_kgm2, g_mps2,
    /// motor_a_v_per_nm, motor_b_v_per_radps, motor_c_v, battery_v; SI units). Repeatable.
    /// Only the robot changes: the controller is designed on the nominal model.
    #[arg(long, value_name = "KIND|KEY=VALUE", value_parser = PlantArgParser)]
    pub plant: Vec<PlantArg>,
    /// KEY=FACTOR: the simulated robot's parameter KEY is FACTOR times its nominal value,
    /// e.g. m_p_kg=1.2. Repeatable; not with a --plant of the same key.
    #[arg(long, value_name = "KEY=FACTOR")]
    pub plant_scale: Vec<PlantSetting>,
    /// The controller's state estimate: `sensors` (the `--estimator` on the simulated raw
    /// measurement, as on the robot) or `ideal` (the true state, as a model simulation
    /// with full state measurement). Default: sensors.
    #[arg(long, value_enum)]
    pub estimate: Option<Estimate>,
    /// The estimator that makes x̂ from the raw measurement: raw, complementary or kalman
    /// (default: the config's, kalman). Ignored with `--estimate ideal`.
    #[arg(long, value_name = "KIND")]
    pub estimator: Option<poise_control::EstimatorKind>,
    /// σ of white Gaussian measurement noise on the state the controller reads [deg on
    /// angles, deg/s on rates] (default: the config's 0). The noise of the sweeps.
    #[arg(long)]
    pub noise_deg: Option<f64>,
    /// Zero error of the measured pitch [deg] (default: the config's 0); the reference
    /// run's robot shows 8.5°.
    #[arg(long)]
    pub pitch_offset_deg: Option<f64>,
    /// Dead time from the command to the motors [ms] (default: the config's 0): what a
    /// loop that computes u some time after its sensors were read costs.
    #[arg(long)]
    pub input_delay_ms: Option<f64>,
    /// σ of the linear plant's process noise w, added to every state each tick [deg,
    /// deg/s] (default: the config's 0.05).
    #[arg(long)]
    pub process_noise_deg: Option<f64>,
    /// σ of a Gaussian excitation added to u while armed [V].
    #[arg(long)]
    pub excite_v: Option<f64>,
    /// Seed of the simulation's random draws.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Embedded daemon on a virtual clock (otherwise: the running daemon of --instance).
    #[arg(long)]
    pub lockstep: bool,
    /// Record the run here (.csv or .mcap).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The reference scenario of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Scenario {
    /// The reference work's 40 s tracking scenario.
    ThesisTracking,
    /// r = 0 throughout.
    Hold,
    /// r = [`STEP_RAD`] throughout, from a robot at φ = 0: a step of r by 1 rad at t = 0
    /// (the steady-state error of integral action is judged on it).
    Step,
}

/// The height of the `step` scenario's step in r \[rad\].
pub const STEP_RAD: f64 = 1.0;

/// `--plant`'s parser: KEY=VALUE as [`PlantSetting`] parses it, anything else one of the
/// kinds, refused as the other choice flags are (named with its choices and `--lockstep`).
#[derive(Debug, Clone, Copy)]
pub struct PlantArgParser;

impl clap::builder::TypedValueParser for PlantArgParser {
    type Value = PlantArg;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<PlantArg, clap::Error> {
        let text = value.to_string_lossy();
        if text.contains('=') {
            return text
                .parse()
                .map(PlantArg::Set)
                .map_err(|e: PlantSettingError| {
                    let flag = arg.map_or("--plant".to_string(), ToString::to_string);
                    clap::Error::raw(
                        clap::error::ErrorKind::ValueValidation,
                        format!("invalid value '{text}' for '{flag}': {e}\n"),
                    )
                    .with_cmd(cmd)
                });
        }
        let kind = clap::builder::PossibleValuesParser::new(["linear", "nonlinear"])
            .parse_ref(cmd, arg, value)?;
        Ok(PlantArg::Kind(if kind == "linear" {
            PlantKind::Linear
        } else {
            PlantKind::Nonlinear
        }))
    }

    fn possible_values(
        &self,
    ) -> Option<Box<dyn Iterator<Item = clap::builder::PossibleValue> + '_>> {
        Some(Box::new(
            ["linear", "nonlinear"]
                .into_iter()
                .map(clap::builder::PossibleValue::new),
        ))
    }
}

impl ExperimentArgs {
    /// A lockstep run of `controller` with `params` (KEY=VALUE) for `duration_s` of the
    /// thesis-tracking scenario, everything else the config's: the base the benches and
    /// autotune's simulated robot change what they need of.
    pub fn lockstep(controller: &str, params: &[&str], duration_s: f64) -> Self {
        Self {
            controller: controller.into(),
            params: params.iter().map(|p| p.to_string()).collect(),
            scenario: Scenario::ThesisTracking,
            duration: duration_s,
            plant: Vec::new(),
            plant_scale: Vec::new(),
            estimate: None,
            estimator: None,
            noise_deg: None,
            pitch_offset_deg: None,
            input_delay_ms: None,
            process_noise_deg: None,
            excite_v: None,
            seed: None,
            lockstep: true,
            out: None,
        }
    }

    /// The plant kind: the `--plant` kind, or linear.
    pub fn plant_kind(&self) -> PlantKind {
        self.plant
            .iter()
            .find_map(|p| match p {
                PlantArg::Kind(k) => Some(*k),
                PlantArg::Set(_) => None,
            })
            .unwrap_or(PlantKind::Linear)
    }
}

/// What the controller of a lockstep experiment reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Estimate {
    /// The estimator on the sensors' raw measurement, as on the robot.
    Sensors,
    /// The true state.
    Ideal,
}

/// What an experiment gives.
pub struct Outcome {
    /// The reference work's metrics over the run.
    pub metrics: poise_control::Metrics,
    /// Whether the robot fell (or the state went non-finite).
    pub fell: bool,
    /// Every sample of the run.
    pub samples: Vec<StateSample>,
    /// The controller's gains.
    pub k: Vec<f64>,
}

fn param_value(text: &str) -> ParamValue {
    if let Ok(b) = text.parse::<bool>() {
        ParamValue::Bool(b)
    } else if let Ok(i) = text.parse::<i64>() {
        ParamValue::Int(i)
    } else if let Ok(f) = text.parse::<f64>() {
        ParamValue::Float(f)
    } else {
        ParamValue::Text(text.to_string())
    }
}

/// `KEY=VALUE` strings into pairs (the shared `key=value` reader; an empty value is
/// refused too); the error names the bad one.
pub fn parse_params(params: &[String]) -> Result<Vec<(String, String)>, CliError> {
    params
        .iter()
        .map(|p| {
            let bad = |source| CliError::Param {
                item: p.clone(),
                source,
            };
            match poise_plugin::split_pair(p) {
                Ok((_, "")) => Err(bad(poise_plugin::ParamError::NotAPair(p.clone()))),
                Ok((k, v)) => Ok((k.to_string(), v.to_string())),
                Err(e) => Err(bad(e)),
            }
        })
        .collect()
}

/// The lockstep simulation's configuration for these arguments.
pub fn lockstep_config(a: &ExperimentArgs) -> Result<Config, CliError> {
    let mut cfg = Config::default();
    cfg.loop_.status_line = false;
    let plant = PlantFlags::new(&a.plant, &a.plant_scale)?;
    cfg.sim.plant.kind = PlantKind::Linear;
    plant.apply(&mut cfg.sim.plant);
    cfg.sim.estimate = match a.estimate.unwrap_or(Estimate::Sensors) {
        Estimate::Sensors => EstimateKind::Sensors,
        Estimate::Ideal => EstimateKind::Ideal,
    };
    if let Some(k) = a.estimator {
        cfg.estimator.kind = k;
    }
    if let Some(s) = a.noise_deg {
        cfg.sim.measurement_noise_deg = s;
    }
    if let Some(s) = a.pitch_offset_deg {
        cfg.sim.pitch_offset_deg = s;
    }
    if let Some(d) = a.input_delay_ms {
        cfg.sim.input_delay_ms = d;
    }
    if let Some(s) = a.process_noise_deg {
        if cfg.sim.plant.kind != PlantKind::Linear {
            return Err(
                "--process-noise-deg is the linear plant's process noise: use it with --plant linear"
                    .into(),
            );
        }
        cfg.sim.process_noise_deg = s;
    }
    if let Some(e) = a.excite_v {
        cfg.sim.excitation_v = e;
    }
    if let Some(s) = a.seed {
        cfg.sim.seed = s;
    }
    cfg.controller.plugin = a.controller.clone();
    cfg.controller.params = parse_params(&a.params)?
        .into_iter()
        .map(|(k, v)| (k, param_value(&v)))
        .collect();
    cfg.controller.gains = None;
    cfg.reference.mode = match a.scenario {
        Scenario::ThesisTracking => poise_engine::config::ReferenceKind::ThesisTracking,
        Scenario::Hold | Scenario::Step => poise_engine::config::ReferenceKind::Hold,
    };
    cfg.reference.value_rad = if a.scenario == Scenario::Step {
        STEP_RAD
    } else {
        0.0
    };
    cfg.safety.arm_at_start = true;
    // A refused value the user gave as a flag is named by that flag.
    cfg.validate().map_err(|e| match flag_of(&e.key) {
        Some(flag) => e.renamed(flag),
        None => e,
    })?;
    // The supervisor judges "near upright" on θ̂, which the offset moves: arm within the
    // usual band around the offset, as a robot held at its balance point reads. (After
    // validation, so a bad offset is named as such.)
    cfg.safety.arm_max_deg += cfg.sim.pitch_offset_deg.abs();
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 3600.0) {
        return Err(format!("--duration {}: must be in (0, 3600] s", a.duration).into());
    }
    Ok(cfg)
}

/// The flag of [`lockstep_config`] that sets a configuration key.
fn flag_of(key: &str) -> Option<&'static str> {
    Some(match key {
        "sim.measurement_noise_deg" => "--noise-deg",
        "sim.process_noise_deg" => "--process-noise-deg",
        "sim.pitch_offset_deg" => "--pitch-offset-deg",
        "sim.input_delay_ms" => "--input-delay-ms",
        "sim.excitation_v" => "--excite-v",
        _ => return None,
    })
}

/// Run the experiment in-process in lockstep (`poise_engine::lockstep`).
pub fn run_lockstep(a: &ExperimentArgs) -> Result<Outcome, CliError> {
    let cfg = lockstep_config(a)?;
    let mut samples = Vec::with_capacity(cfg.ticks_in(a.duration) as usize);
    let finished = poise_engine::lockstep::simulate_into(&cfg, a.duration, &mut samples).map_err(
        |e| -> CliError {
            match e {
                // A bad name or parameter is the --controller argument's fault.
                LockstepError::Build(BuildError::Load { reason, .. }) => {
                    format!("--controller {}: {reason}", a.controller).into()
                }
                e => e.to_string().into(),
            }
        },
    )?;
    finish(a, samples, finished.controller.k)
}

fn finish(a: &ExperimentArgs, samples: Vec<StateSample>, k: Vec<f64>) -> Result<Outcome, CliError> {
    if samples.is_empty() {
        return Err("the run produced no samples".into());
    }
    let fell = samples
        .iter()
        .any(|s| s.has(poise_ipc::state_flags::FELL) || !s.x.iter().all(|v| v.is_finite()));
    let gains = vec![GainInfo {
        gain_id: samples[0].gain_id,
        applied_tick: samples[0].tick,
        source: "config".into(),
        controller: a.controller.clone(),
        values: k.clone(),
    }];
    let rec = Recording::from_samples("experiment".into(), Format::Csv, samples, gains);
    let w =
        Window::new(0.0, a.duration).map_err(crate::analysis::metrics::MetricsError::WholeRun)?;
    let metrics = recording_metrics(&rec, w)?;
    let samples = rec.samples.expect("from samples");
    Ok(Outcome {
        metrics,
        fell,
        samples,
        k,
    })
}

/// Write samples as a recording file (.csv or .mcap), with K in every row / one gains
/// message.
pub fn write_recording(
    path: &Path,
    samples: &[StateSample],
    controller: &str,
    k: &[f64],
) -> Result<(), CliError> {
    use std::io::Write;
    let file = std::fs::File::create(path)
        .map_err(|e| CliError::io_at(format_args!("--out {}: cannot create", path.display()), e))?;
    let mut w = std::io::BufWriter::new(file);
    let mut k4 = [f64::NAN; 4];
    for (d, v) in k4.iter_mut().zip(k) {
        *d = *v;
    }
    if path.extension().is_some_and(|e| e == "mcap") {
        let mut m = McapOut::new(w)?;
        let g = GainSet::new(
            samples.first().map_or(1, |s| s.gain_id),
            0,
            GainSource::Config,
            controller,
            k,
        )?;
        if let Some(s) = samples.first() {
            m.gains(&g, s.time_ns)?;
        }
        for s in samples {
            m.state(s)?;
        }
        w = m.finish()?;
    } else {
        writeln!(w, "{}", csvrec::header())?;
        for s in samples {
            csvrec::write_row(&mut w, s, &k4)?;
        }
    }
    w.flush().map_err(|e| CliError::io_at(path.display(), e))
}

/// Run against the daemon of `t`: switch the controller, start the scenario, record.
fn run_live(t: &Target, a: &ExperimentArgs) -> Result<Outcome, CliError> {
    for (given, flag) in [
        (a.noise_deg.is_some(), "--noise-deg"),
        (a.process_noise_deg.is_some(), "--process-noise-deg"),
        (a.estimate.is_some(), "--estimate"),
        (!a.plant.is_empty(), "--plant"),
        (!a.plant_scale.is_empty(), "--plant-scale"),
        (a.pitch_offset_deg.is_some(), "--pitch-offset-deg"),
        (a.input_delay_ms.is_some(), "--input-delay-ms"),
        (a.excite_v.is_some(), "--excite-v"),
        (a.seed.is_some(), "--seed"),
    ] {
        if given {
            return Err(format!(
                "{flag} needs --lockstep: a running daemon's simulation is set by its config"
            )
            .into());
        }
    }
    let scenario = match a.scenario {
        Scenario::ThesisTracking => "thesis-tracking",
        Scenario::Hold | Scenario::Step => "hold",
    };
    let pairs = parse_params(&a.params)?;
    let params: String = pairs.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
    let feed = subscribe_state(t, &format!("poise-exp-{}", std::process::id()), 5.0)?;
    let sub = &feed.sub;
    let c = Control::connect(t)?;
    let reply = c.request(&ControlRequest::switch_controller(&a.controller, &params)?)?;
    if !reply.is_ok() {
        return Err(format!(
            "the daemon refused controller {}: {}",
            a.controller,
            reply.error().unwrap_or("?")
        )
        .into());
    }
    let k = reply.status.k().map(<[f64]>::to_vec).unwrap_or_default();
    let cmd = ReferenceCommand {
        mode: if scenario == "hold" {
            ReferenceMode::Hold
        } else {
            ReferenceMode::Scenario
        },
        value_rad: if a.scenario == Scenario::Step {
            STEP_RAD
        } else {
            0.0
        },
        rate_rad_s: 0.0,
        amplitude_rad: 0.0,
        period_s: 0.0,
    };
    let reply = c.request(&ControlRequest::set_reference(
        cmd,
        if scenario == "hold" { "" } else { scenario },
    )?)?;
    if !reply.is_ok() {
        return Err(format!(
            "the daemon refused the reference: {}",
            reply.error().unwrap_or("?")
        )
        .into());
    }
    let start_tick = reply.applied_tick;
    let mut samples: Vec<StateSample> = Vec::new();
    let t0 = Instant::now();
    let wall_limit = a.duration * 2.0 + 10.0;
    loop {
        sub.wait(Duration::from_millis(100))?;
        while let Some(s) = sub.receive()? {
            if s.tick >= start_tick {
                samples.push(s);
            }
        }
        if let (Some(f), Some(l)) = (samples.first(), samples.last())
            && (l.time_ns - f.time_ns) as f64 * 1e-9 >= a.duration
        {
            break;
        }
        if t0.elapsed().as_secs_f64() > wall_limit {
            return Err(format!(
                "only {} samples in {wall_limit:.0} s: is the daemon running in real time?",
                samples.len()
            )
            .into());
        }
    }
    finish(a, samples, k)
}

/// Run the experiment (lockstep, or against the running daemon), record it if asked, and
/// print its metrics.
///
/// # Errors
/// Bad arguments, a controller that does not load, no daemon, or an unwritable recording.
pub fn run(t: &Target, json_out: bool, a: ExperimentArgs) -> Result<(), CliError> {
    let o = if a.lockstep {
        run_lockstep(&a)?
    } else {
        run_live(t, &a)?
    };
    if let Some(out) = &a.out {
        write_recording(out, &o.samples, &a.controller, &o.k)?;
    }
    if json_out {
        let mut v = metrics_json(&o.metrics);
        v["fell"] = json!(o.fell);
        v["k"] = json!(o.k);
        println!("{v}");
        return Ok(());
    }
    println!(
        "{} {} on the {} plant, {} s{}: K = [{}]",
        a.controller,
        a.params.join(" "),
        if a.lockstep {
            match a.plant_kind() {
                PlantKind::Linear => "linear",
                PlantKind::Nonlinear => "nonlinear",
            }
        } else {
            "daemon's"
        },
        a.duration,
        if a.lockstep { ", lockstep" } else { "" },
        o.k.iter()
            .map(|v| format!("{v:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    if a.lockstep {
        let differs = lockstep_config(&a)?.plant_differences();
        if !differs.is_empty() {
            println!(
                "  simulated robot differs from the model: {}",
                poise_engine::plant::differences_text(&differs)
            );
        }
    }
    print_metrics(&o.metrics);
    println!("  fell: {}", if o.fell { "yes" } else { "no" });
    if let Some(out) = &a.out {
        println!("recorded to {}", out.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        a: ExperimentArgs,
    }

    fn refusal(flags: &[&str]) -> String {
        let mut argv = vec!["poise", "--controller", "lqr"];
        argv.extend_from_slice(flags);
        lockstep_config(&Cli::parse_from(argv).a)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_refused_value_is_named_by_its_flag() {
        assert_eq!(
            refusal(&["--noise-deg=-1"]),
            "--noise-deg = -1: must be a number in [0, 45]"
        );
        assert_eq!(
            refusal(&["--excite-v=11"]),
            "--excite-v = 11: must be a number in [0, 10]"
        );
        assert!(refusal(&["--pitch-offset-deg=60"]).starts_with("--pitch-offset-deg = 60:"));
    }

    #[test]
    fn plant_flags_change_the_robot_and_refuse_conflicts() {
        let cfg = lockstep_config(
            &Cli::parse_from([
                "poise",
                "--controller",
                "lqr",
                "--plant",
                "m_p_kg=0.4",
                "--plant-scale",
                "battery_v=0.5",
            ])
            .a,
        )
        .unwrap();
        assert_eq!(cfg.sim.plant.kind, PlantKind::Linear);
        let p = cfg.plant_params();
        assert_eq!((p.m_p_kg, p.battery_v), (0.4, 3.6));
        let kind = |argv: &[&str]| {
            let mut v = vec!["poise", "--controller", "lqr"];
            v.extend_from_slice(argv);
            Cli::parse_from(v).a.plant_kind()
        };
        assert_eq!(kind(&[]), PlantKind::Linear);
        assert_eq!(
            kind(&["--plant", "l_m=0.03", "--plant", "nonlinear"]),
            PlantKind::Nonlinear
        );
        assert_eq!(
            refusal(&["--plant", "m_p_kg=0.4", "--plant", "m_p_kg=0.5"]),
            "--plant m_p_kg: given twice"
        );
        assert!(
            refusal(&["--plant", "r_m=0.05", "--plant-scale", "r_m=1.1"]).ends_with("not both")
        );
        assert_eq!(
            refusal(&["--plant-scale", "r_m=-1"]),
            "--plant-scale r_m=-1: a scale factor must be a positive number"
        );
        assert_eq!(
            refusal(&["--plant", "i_w_kgm2=-1"]),
            "--plant i_w_kgm2 = -1: must be a number >= 0"
        );
        // A bad kind is still refused as a choice, a bad KEY=VALUE by its key.
        let parse = |v: &str| {
            Cli::try_parse_from(["poise", "--controller", "lqr", "--plant", v])
                .map(|_| ())
                .unwrap_err()
        };
        assert_eq!(parse("1").kind(), clap::error::ErrorKind::InvalidValue);
        assert!(
            parse("m_q_kg=1")
                .to_string()
                .contains("unknown plant parameter `m_q_kg`")
        );
    }
}
