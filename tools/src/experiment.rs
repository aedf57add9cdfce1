//! `poise experiment`: run a scenario on the simulated robot, record it, and print the
//! reference work's metrics (ū, |ε_φ|, σ_φ, σ_θ) and whether the robot fell.
//!
//! With `--lockstep` the daemon is embedded: `poise_daemon::daemon::run` on a virtual clock
//! with a private iceoryx2 configuration, so runs are deterministic per seed and several
//! can run side by side (`poise sweep`). Without it the experiment talks to a running
//! daemon: switches its controller, starts the scenario and records it in real time; the
//! daemon's own config then decides noise, excitation and seed.

use crate::client::{Control, Target};
use crate::recording::{Format, Recording};
use crate::report::{metrics_json, print_metrics, recording_metrics};
use clap::Args;
use poise_control::Window;
use poise_engine::config::{Config, EstimateKind, ParamValue, PlantKind};
use poise_ipc::{
    ControlRequest, GainSet, GainSource, ReferenceCommand, ReferenceMode, StateSample,
};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

#[derive(Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// Controller plugin: lqr, bessel, itae, dd, …
    #[arg(long)]
    pub controller: String,
    /// A plugin parameter KEY=VALUE (repeatable), e.g. ts=0.6 or cost_factor=4.
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// `thesis-tracking` (40 s) or `hold` (r = 0).
    #[arg(long, default_value = "thesis-tracking")]
    pub scenario: String,
    /// Length of the run [s] (default 40, the thesis-tracking scenario).
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
    /// Plant: `linear` (x⁺ = A_d x + B_d u + w) or `nonlinear`. Default: linear.
    #[arg(long)]
    pub plant: Option<String>,
    /// The controller's state estimate: `sensors` (encoders and gyro, as on the robot) or
    /// `ideal` (the true state, as a model simulation with full state measurement).
    /// Default: sensors.
    #[arg(long)]
    pub estimate: Option<String>,
    /// σ of white Gaussian measurement noise on the state the controller reads [deg on
    /// angles, deg/s on rates] (default: the config's 0). The noise of the sweeps.
    #[arg(long)]
    pub noise_deg: Option<f64>,
    /// Zero error of the measured pitch [deg] (default: the config's 0); the reference
    /// run's robot shows 8.5°.
    #[arg(long)]
    pub pitch_offset_deg: Option<f64>,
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

/// What an experiment gives.
pub struct Outcome {
    pub metrics: poise_control::Metrics,
    pub fell: bool,
    pub samples: Vec<StateSample>,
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

/// `KEY=VALUE` strings into pairs; the error names the bad one.
pub fn parse_params(params: &[String]) -> Result<Vec<(String, String)>, String> {
    params
        .iter()
        .map(|p| match p.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() && !v.trim().is_empty() => {
                Ok((k.trim().to_string(), v.trim().to_string()))
            }
            _ => Err(format!("--param {p:?}: expected KEY=VALUE, e.g. ts=0.6")),
        })
        .collect()
}

/// The embedded daemon's configuration for these arguments.
pub fn lockstep_config(a: &ExperimentArgs, scratch: &Path) -> Result<Config, String> {
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let mut cfg = Config::default();
    let pid = std::process::id();
    cfg.instance = format!("exp-{pid}-{n}");
    cfg.ipc.prefix = format!("pe{pid}x{n}_");
    cfg.ipc.root = scratch.join("iox2").display().to_string();
    cfg.loop_.status_line = false;
    cfg.sim.plant = match a.plant.as_deref().unwrap_or("linear") {
        "linear" => PlantKind::Linear,
        "nonlinear" => PlantKind::Nonlinear,
        other => return Err(format!("--plant {other}: expected linear or nonlinear")),
    };
    cfg.sim.estimate = match a.estimate.as_deref().unwrap_or("sensors") {
        "sensors" => EstimateKind::Sensors,
        "ideal" => EstimateKind::Ideal,
        other => return Err(format!("--estimate {other}: expected sensors or ideal")),
    };
    if let Some(s) = a.noise_deg {
        cfg.sim.measurement_noise_deg = s;
    }
    if let Some(s) = a.pitch_offset_deg {
        cfg.sim.pitch_offset_deg = s;
    }
    if let Some(s) = a.process_noise_deg {
        if cfg.sim.plant != PlantKind::Linear {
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
    cfg.reference.mode = match a.scenario.as_str() {
        "thesis-tracking" => poise_engine::config::ReferenceKind::ThesisTracking,
        "hold" => poise_engine::config::ReferenceKind::Hold,
        other => {
            return Err(format!(
                "--scenario {other}: expected thesis-tracking or hold"
            ));
        }
    };
    cfg.reference.value_rad = 0.0;
    cfg.safety.arm_at_start = true;
    cfg.validate().map_err(|e| {
        e.replace("sim.measurement_noise_deg", "--noise-deg")
            .replace("sim.process_noise_deg", "--process-noise-deg")
            .replace("sim.pitch_offset_deg", "--pitch-offset-deg")
            .replace("sim.excitation_v", "--excite-v")
    })?;
    // The supervisor judges "near upright" on θ̂, which the offset moves: arm within the
    // usual band around the offset, as a robot held at its balance point reads. (After
    // validation, so a bad offset is named as such.)
    cfg.safety.arm_max_deg += cfg.sim.pitch_offset_deg.abs();
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 3600.0) {
        return Err(format!("--duration {}: must be in (0, 3600] s", a.duration));
    }
    Ok(cfg)
}

/// Run the experiment on an embedded lockstep daemon.
pub fn run_lockstep(a: &ExperimentArgs) -> Result<Outcome, String> {
    let scratch = tempfile::Builder::new()
        .prefix("poise-exp-")
        .tempdir()
        .map_err(|e| format!("cannot make a scratch directory: {e}"))?;
    let cfg = lockstep_config(a, scratch.path())?;
    // Load the controller first, so a bad name or parameter is an error here rather than
    // a daemon that runs disarmed with no controller.
    let models = poise_engine::model::Models::from_config(&cfg);
    let pairs = poise_engine::controllers::parse_pairs(&cfg.controller.params_text())?;
    let loaded = poise_engine::controllers::load(
        &cfg.plugin_dir(),
        &cfg.controller.plugin,
        &pairs,
        None,
        &models,
        1,
    )
    .map_err(|e| format!("--controller {}: {e}", a.controller))?;
    let k = loaded.k.clone();
    drop(loaded);
    let samples_path = scratch.path().join("samples.bin");
    let ipc = poise_daemon::daemon::ipc_config(&cfg);
    let result = poise_daemon::daemon::run(
        cfg,
        poise_daemon::daemon::RunOptions {
            lockstep: true,
            duration_s: Some(a.duration),
            samples_out: Some(samples_path.clone()),
            ..Default::default()
        },
    );
    let _ = ipc.remove_private_shm();
    result.map_err(|e| e.to_string())?;
    let samples = read_samples(&samples_path)?;
    finish(a, samples, k)
}

/// Raw samples as `poised --samples-out` writes them.
pub fn read_samples(path: &Path) -> Result<Vec<StateSample>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let size = std::mem::size_of::<StateSample>();
    if bytes.len() % size != 0 {
        return Err(format!(
            "{}: {} bytes is not a whole number of samples",
            path.display(),
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(size)
        // SAFETY: StateSample is #[repr(C)] plain data (integers and floats, explicit
        // padding): every bit pattern is a valid value; read_unaligned copes with alignment.
        .map(|c| unsafe { std::ptr::read_unaligned(c.as_ptr().cast::<StateSample>()) })
        .collect())
}

fn finish(a: &ExperimentArgs, samples: Vec<StateSample>, k: Vec<f64>) -> Result<Outcome, String> {
    if samples.is_empty() {
        return Err("the run produced no samples".into());
    }
    let fell = samples
        .iter()
        .any(|s| s.has(poise_ipc::state_flags::FELL) || !s.x.iter().all(|v| v.is_finite()));
    let gains = vec![crate::mcaprec::GainInfo {
        gain_id: samples[0].gain_id,
        applied_tick: samples[0].tick,
        source: "config".into(),
        controller: a.controller.clone(),
        values: k.clone(),
    }];
    let rec = Recording::from_samples("experiment".into(), Format::Csv, samples, gains);
    let w = Window::new(0.0, a.duration).map_err(|e| e.to_string())?;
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
) -> Result<(), String> {
    use std::io::Write;
    let file = std::fs::File::create(path)
        .map_err(|e| format!("--out {}: cannot create: {e}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut k4 = [f64::NAN; 4];
    for (d, v) in k4.iter_mut().zip(k) {
        *d = *v;
    }
    if path.extension().is_some_and(|e| e == "mcap") {
        let mut m = crate::mcaprec::McapOut::new(w)?;
        let g = GainSet::new(
            samples.first().map_or(1, |s| s.gain_id),
            0,
            GainSource::Config,
            controller,
            k,
        )
        .map_err(|e| e.to_string())?;
        if let Some(s) = samples.first() {
            m.gains(&g, s.time_ns)?;
        }
        for s in samples {
            m.state(s)?;
        }
        w = m.finish()?;
    } else {
        writeln!(w, "{}", crate::csvrec::header()).map_err(|e| e.to_string())?;
        for s in samples {
            crate::csvrec::write_row(&mut w, s, &k4).map_err(|e| e.to_string())?;
        }
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))
}

/// Run against the daemon of `t`: switch the controller, start the scenario, record.
fn run_live(t: &Target, a: &ExperimentArgs) -> Result<Outcome, String> {
    for (given, flag) in [
        (a.noise_deg.is_some(), "--noise-deg"),
        (a.process_noise_deg.is_some(), "--process-noise-deg"),
        (a.estimate.is_some(), "--estimate"),
        (a.plant.is_some(), "--plant"),
        (a.pitch_offset_deg.is_some(), "--pitch-offset-deg"),
        (a.excite_v.is_some(), "--excite-v"),
        (a.seed.is_some(), "--seed"),
    ] {
        if given {
            return Err(format!(
                "{flag} needs --lockstep: a running daemon's simulation is set by its config"
            ));
        }
    }
    let scenario = match a.scenario.as_str() {
        "thesis-tracking" | "hold" => a.scenario.as_str(),
        other => {
            return Err(format!(
                "--scenario {other}: expected thesis-tracking or hold"
            ));
        }
    };
    let pairs = parse_params(&a.params)?;
    let params: String = pairs.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
    let (_node, sub) =
        crate::watch::subscribe_state(t, &format!("poise-exp-{}", std::process::id()), 5.0)?;
    let c = Control::connect(t)?;
    let reply = c.request(
        &ControlRequest::switch_controller(&a.controller, &params).map_err(|e| e.to_string())?,
    )?;
    if !reply.is_ok() {
        return Err(format!(
            "the daemon refused controller {}: {}",
            a.controller,
            reply.error().unwrap_or("?")
        ));
    }
    let k = reply.status.k().map(<[f64]>::to_vec).unwrap_or_default();
    let cmd = ReferenceCommand {
        mode: if scenario == "hold" {
            ReferenceMode::Hold
        } else {
            ReferenceMode::Scenario
        },
        value_rad: 0.0,
        rate_rad_s: 0.0,
        amplitude_rad: 0.0,
        period_s: 0.0,
    };
    let reply = c.request(
        &ControlRequest::set_reference(cmd, if scenario == "hold" { "" } else { scenario })
            .map_err(|e| e.to_string())?,
    )?;
    if !reply.is_ok() {
        return Err(format!(
            "the daemon refused the reference: {}",
            reply.error().unwrap_or("?")
        ));
    }
    let start_tick = reply.applied_tick;
    let mut samples: Vec<StateSample> = Vec::new();
    let t0 = Instant::now();
    let wall_limit = a.duration * 2.0 + 10.0;
    loop {
        sub.wait(Duration::from_millis(100))
            .map_err(|e| e.to_string())?;
        while let Some(s) = sub.receive().map_err(|e| e.to_string())? {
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
            ));
        }
    }
    finish(a, samples, k)
}

pub fn run(t: &Target, json_out: bool, a: ExperimentArgs) -> Result<(), String> {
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
            a.plant.as_deref().unwrap_or("linear")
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
    print_metrics(&o.metrics);
    println!("  fell: {}", if o.fell { "yes" } else { "no" });
    if let Some(out) = &a.out {
        println!("recorded to {}", out.display());
    }
    Ok(())
}
