//! `poise tune dd`: data-driven gain design from a recording — ours (CSV, MCAP) or the
//! reference firmware's log. Builds X0, X1, U0 from a time window, runs the direct
//! pole-placement (`place`) or identify-then-place (`sysid`) method, and prints K, its MRE
//! against the model-based gain for the same poles, the closed-loop poles on the model and
//! the excitation diagnostic. `--apply`/`--trial` send K to the daemon, but never a gain
//! the model calls unstable, and not a gain from data that only show the running
//! controller unless `--force` is given.

use super::model::Model;
use crate::analysis::metrics::window_of;
use crate::client::{Control, Target};
use crate::error::CliError;
use crate::formats::recording::{Format, Recording};
use clap::{Args, ValueEnum};
use num_complex::Complex64;
use poise_control::dd::{DataSet, Prefilter};
use poise_control::design::{DdMethod, DdReport, dd_design};
use poise_control::{BalboaParams, PoleSpec, Window, c2d, to_discrete};
use poise_ipc::ControlRequest;
use serde_json::{Value, json};
use std::path::PathBuf;

/// `poise tune dd --data FILE --method place|sysid --poles SPEC …`
#[derive(Args, Debug)]
pub struct DdArgs {
    /// Recording: poise CSV or MCAP, or a reference firmware log; or a directory or
    /// several files of one recording (`poise record --out DIR/`), read in tick order.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// `place` (null-space columns per pole) or `sysid` (least-squares model, then place).
    #[arg(long, value_enum)]
    pub method: DdMethodArg,
    /// `bessel:T`, `itae:T` (settling time T [s]) or a list `p1,p2,…` of continuous poles
    /// (all Re < 0) or of discrete poles z (otherwise; all |z| < 1).
    #[arg(long)]
    pub poles: String,
    /// Time window START:END [s] of the recording (default: all of it).
    #[arg(long)]
    pub window: Option<String>,
    /// What to take out of the logged u: `none`, `motor[:B:C]` (u − b·φ̇ − c·sgn(φ̇), the
    /// motor model), `coulomb[:C]` (u − c·sgn(u), the reference work's), `compensated`
    /// (our recordings: the controller's own compensation, u − u_raw − K·(x − x_ref)).
    /// Default: coulomb for a firmware log (its firmware folded b into K₃); for our
    /// recordings compensated with `--state estimate`, motor with `--state true`.
    #[arg(long)]
    pub prefilter: Option<String>,
    /// Model the result is judged on: `physical` or `reference`.
    #[arg(long, value_enum, default_value_t = Model::Physical)]
    pub model: Model,
    /// Our simulated recordings: design from the `estimate` the controller saw, or the
    /// plant's `true` state.
    #[arg(long, value_enum, default_value_t = StateSource::Estimate)]
    pub state: StateSource,
    /// Sample time of the data [s].
    #[arg(long, default_value_t = poise_control::DT_S)]
    pub dt: f64,
    /// Send K to the running daemon.
    #[arg(long, conflicts_with = "trial")]
    pub apply: bool,
    /// Send K as a trial of SECS seconds (reverted unless it stays within bounds).
    #[arg(long, value_name = "SECS")]
    pub trial: Option<f64>,
    /// Apply even data that only show the running controller (never an unstable gain).
    #[arg(long)]
    pub force: bool,
}

/// `--method`: the data-driven design method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DdMethodArg {
    /// Null-space columns per pole.
    Place,
    /// Least-squares model, then place.
    Sysid,
}

impl DdMethodArg {
    /// The method of `poise-control`.
    pub fn method(self) -> DdMethod {
        match self {
            DdMethodArg::Place => DdMethod::Place,
            DdMethodArg::Sysid => DdMethod::Sysid,
        }
    }

    /// The name as given on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DdMethodArg::Place => "place",
            DdMethodArg::Sysid => "sysid",
        }
    }
}

/// `--state`: which state of our simulated recordings the design uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StateSource {
    /// The estimate the controller saw.
    Estimate,
    /// The plant's true state.
    True,
}

/// The kind of a `--prefilter`, the word before any `:` constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PrefilterKind {
    /// u as logged.
    None,
    /// u − b·φ̇ − c·sgn(φ̇), `motor[:B:C]`.
    Motor,
    /// u − c·sgn(u), `coulomb[:C]`.
    Coulomb,
    /// u − u_raw − K·(x − x_ref), from our recordings.
    Compensated,
}

/// What `--prefilter` asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PrefilterChoice {
    /// A prefilter of `poise-control`.
    Filter(Prefilter),
    /// The controller's own compensation, taken out sample by sample.
    Compensated,
}

/// Parse `--prefilter`: a [`PrefilterKind`], with its constants after a colon for `motor`
/// and `coulomb` (so not a plain `ValueEnum` argument).
///
/// # Errors
/// An unknown kind, the wrong number of constants, or a constant that is not a
/// non-negative number; the message names the text.
pub fn parse_prefilter(text: &str) -> Result<PrefilterChoice, CliError> {
    let p = BalboaParams::default();
    let parts: Vec<&str> = text.split(':').map(str::trim).collect();
    let num = |s: &str, what: &str| -> Result<f64, CliError> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| {
                CliError::Message(format!(
                    "--prefilter {text:?}: {what} {s:?} is not a non-negative number"
                ))
            })
    };
    let kind = PrefilterKind::from_str(parts[0], false).ok();
    let filter = match (kind, &parts[1..]) {
        (Some(PrefilterKind::Compensated), []) => return Ok(PrefilterChoice::Compensated),
        (Some(PrefilterKind::None), []) => Prefilter::None,
        (Some(PrefilterKind::Motor), []) => Prefilter::motor_model(&p),
        (Some(PrefilterKind::Motor), [b, c]) => Prefilter::MotorModel {
            b_v_per_radps: num(b, "b")?,
            c_v: num(c, "c")?,
        },
        (Some(PrefilterKind::Coulomb), []) => Prefilter::coulomb_on_input(&p),
        (Some(PrefilterKind::Coulomb), [c]) => Prefilter::CoulombOnInput { c_v: num(c, "c")? },
        _ => {
            return Err(CliError::Message(format!(
                "--prefilter {text:?}: expected none, motor, motor:B:C, coulomb or coulomb:C"
            )));
        }
    };
    Ok(PrefilterChoice::Filter(filter))
}

/// How a prefilter is named in the output.
pub fn prefilter_name(p: &Prefilter) -> String {
    match p {
        Prefilter::None => "none".into(),
        Prefilter::MotorModel { b_v_per_radps, c_v } => {
            format!("motor (u − {b_v_per_radps}·φ̇ − {c_v}·sgn φ̇)")
        }
        Prefilter::CoulombOnInput { c_v } => format!("coulomb (u − {c_v}·sgn u)"),
    }
}

/// The desired discrete poles, and how the spec was read.
///
/// # Errors
/// A `--poles` that does not parse, or a list neither all continuous nor all discrete.
pub fn desired_poles(spec: &str, dt_s: f64) -> Result<(Vec<Complex64>, &'static str), CliError> {
    let spec: PoleSpec = spec.parse().map_err(|e| format!("--poles: {e}"))?;
    let p = spec.resolve(4).map_err(|e| format!("--poles: {e}"))?;
    match spec {
        PoleSpec::Table { .. } => Ok((to_discrete(&p, dt_s), "table poles, mapped by z = exp(Δt·s)")),
        PoleSpec::Explicit(_) if p.iter().all(|s| s.re < 0.0) => Ok((
            to_discrete(&p, dt_s),
            "continuous poles (all Re < 0), mapped by z = exp(Δt·s)",
        )),
        PoleSpec::Explicit(_) if p.iter().all(|z| z.norm() < 1.0) => {
            Ok((p, "discrete poles z (not all Re < 0, all |z| < 1)"))
        }
        PoleSpec::Explicit(_) => Err(
            "--poles: a list must be all continuous (Re < 0) or all discrete inside the unit circle (|z| < 1)"
                .into(),
        ),
    }
}

/// Everything `poise tune dd` computes.
pub struct DdOutcome {
    /// The design and its diagnostics.
    pub report: DdReport,
    /// The desired discrete poles.
    pub poles_desired: Vec<Complex64>,
    /// Transitions (x_k, u_k) → x_{k+1} used.
    pub transitions: usize,
    /// The window of the recording used.
    pub window: Window,
    /// The recording's format.
    pub format: Format,
    /// How u was turned into the model input.
    pub prefilter: String,
}

const COMPENSATED: &str =
    "compensated (u − u_raw − K·(x − x_ref): the controller's own friction compensation taken out)";

/// Our recordings: the applied u less what the controller added beyond −K·(x − x_ref)
/// (its friction compensation), i.e. −K·(x − x_ref) + excitation, clipped like u. This
/// takes the compensation out exactly, where the `motor` prefilter can only estimate the
/// plant's friction from a quantised wheel speed.
fn compensated_input(rec: &Recording, range: std::ops::Range<usize>) -> Result<Vec<f64>, CliError> {
    let Some(samples) = &rec.samples else {
        return Err(CliError::Message(format!(
            "{}: --prefilter compensated needs one of our recordings (u_raw and K), not a {}",
            rec.name,
            rec.format.name()
        )));
    };
    samples[range]
        .iter()
        .map(|s| {
            let g = rec.gain(s.gain_id).ok_or_else(|| {
                CliError::Message(format!(
                    "{}: the gains of gain set {} (tick {}) are not in the recording: use --prefilter motor",
                    rec.name, s.gain_id, s.tick
                ))
            })?;
            if g.values.len() < 4 || !s.u_raw_v.is_finite() {
                return Err(CliError::Message(format!(
                    "{}: tick {} has no controller output or no K: use --prefilter motor",
                    rec.name, s.tick
                )));
            }
            let e = [s.x[0] - s.r_rad, s.x[1], s.x[2], s.x[3]];
            let linear: f64 = -(0..4).map(|i| g.values[i] * e[i]).sum::<f64>();
            Ok(s.u_v - s.u_raw_v + linear)
        })
        .collect()
}

/// Load the recording and make the design.
///
/// # Errors
/// A bad option, an unreadable recording, a window that cannot be used, or a design that
/// fails.
pub fn compute(a: &DdArgs) -> Result<DdOutcome, CliError> {
    let method = a.method.method();
    if !(a.dt.is_finite() && a.dt > 0.0) {
        return Err(CliError::Message(format!(
            "--dt {}: must be a positive number of seconds",
            a.dt
        )));
    }
    let (poles_d, _) = desired_poles(&a.poles, a.dt)?;
    let rec = Recording::load_all(&a.data)?;
    let window = window_of(&rec, a.window.as_deref())?;
    let range = window.range(&rec.t_s);
    if range.len() < 6 {
        return Err(CliError::Message(format!(
            "{}: {} samples in [{}, {}) s; the design needs at least 6",
            rec.name,
            range.len(),
            window.start_s,
            window.end_s
        )));
    }
    let x: Vec<[f64; 4]> = match (a.state, &rec.samples) {
        (StateSource::Estimate, _) => rec.x[range.clone()].to_vec(),
        (StateSource::True, Some(s)) => {
            let x: Vec<[f64; 4]> = s[range.clone()].iter().map(|s| s.x_true).collect();
            if x.iter().flatten().any(|v| !v.is_finite()) {
                return Err(CliError::Message(format!(
                    "{}: --state true needs the plant truth, which this recording does not have (hardware?)",
                    rec.name
                )));
            }
            x
        }
        (StateSource::True, None) => {
            return Err(CliError::Message(format!(
                "{}: --state true needs one of our simulated recordings, not a {}",
                rec.name,
                rec.format.name()
            )));
        }
    };
    if let Some(s) = &rec.samples {
        let s = &s[range.clone()];
        if let Some(w) = s.windows(2).find(|w| w[1].tick != w[0].tick + 1) {
            return Err(CliError::Message(format!(
                "{}: the window has a gap (tick {} is followed by {}): X1 would not follow X0",
                rec.name, w[0].tick, w[1].tick
            )));
        }
        if let Some(f) = s.iter().find(|s| s.has(poise_ipc::state_flags::FELL)) {
            return Err(CliError::Message(format!(
                "{}: the robot fell at tick {} inside the window: choose a window before it",
                rec.name, f.tick
            )));
        }
    }
    let choice = match a.prefilter.as_deref() {
        Some(t) => match parse_prefilter(t)? {
            PrefilterChoice::Filter(f) => Some(f),
            PrefilterChoice::Compensated => None,
        },
        None if rec.format == Format::Firmware => {
            Some(Prefilter::coulomb_on_input(&BalboaParams::default()))
        }
        // The plant truth obeys the motor model; the estimate is what the controller's
        // own law acted on.
        None if a.state == StateSource::True => {
            Some(Prefilter::motor_model(&BalboaParams::default()))
        }
        None => None,
    };
    let (u, prefilter, prefilter_label) = match choice {
        Some(p) => (rec.u_v[range.clone()].to_vec(), p, prefilter_name(&p)),
        None => (
            compensated_input(&rec, range.clone())?,
            Prefilter::None,
            COMPENSATED.to_string(),
        ),
    };
    let data = DataSet::from_trajectory(&x, &u)
        .and_then(|d| d.with_prefilter(prefilter))
        .map_err(|e| format!("{}: {e}", rec.name))?;
    let sys = a.model.state_space();
    let model_d = c2d(&sys, a.dt)?;
    let report =
        dd_design(&data, method, &poles_d, &model_d).map_err(|e| format!("design failed: {e}"))?;
    Ok(DdOutcome {
        prefilter: prefilter_label,
        transitions: data.samples(),
        report,
        poles_desired: poles_d,
        window,
        format: rec.format,
    })
}

fn pole_pairs(p: &[Complex64]) -> Vec<[f64; 2]> {
    p.iter().map(|z| [z.re, z.im]).collect()
}

fn finite_or_null(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// The result as `poise tune dd --json` prints it (and `poise report` reads it back).
pub fn outcome_json(o: &DdOutcome, a: &DdArgs) -> Value {
    let r = &o.report;
    let ex = &r.excitation;
    json!({
        "k": r.k.iter().collect::<Vec<_>>(),
        "mre": finite_or_null(r.mre),
        "poles": pole_pairs(&r.poles_model),
        "excitation": {
            "rank": ex.rank,
            "condition": finite_or_null(ex.condition),
            "running_controller_only": ex.running_controller_only,
            "fit_residual": ex.fit_residual,
            "running_gain": ex.running_gain.iter().collect::<Vec<_>>(),
        },
        "poles_desired": pole_pairs(&o.poles_desired),
        "k_model": r.k_model.iter().collect::<Vec<_>>(),
        "spectral_radius": r.spectral_radius,
        "stable_on_model": r.spectral_radius < 1.0,
        "method": a.method.name(),
        "prefilter": o.prefilter,
        "model": a.model.name(),
        "transitions": o.transitions,
        "window_s": [o.window.start_s, o.window.end_s],
        "data": data_name(a),
    })
}

/// `--data` as given: the path, or the paths space-separated.
fn data_name(a: &DdArgs) -> String {
    let names: Vec<String> = a.data.iter().map(|p| p.display().to_string()).collect();
    names.join(" ")
}

fn fmt_k(k: impl Iterator<Item = f64>) -> String {
    k.map(|v| format!("{v:.6}")).collect::<Vec<_>>().join(" ")
}

fn fmt_poles(p: &[Complex64]) -> String {
    p.iter()
        .map(|z| format!("{:.5}{:+.5}i", z.re, z.im))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Why K may not be applied, if it may not.
pub fn refusal(o: &DdOutcome, force: bool) -> Option<String> {
    let r = &o.report;
    if r.spectral_radius >= 1.0 {
        return Some(format!(
            "refused: the model calls K unstable (largest closed-loop |z| = {:.4} ≥ 1); not applied, --force does not override this",
            r.spectral_radius
        ));
    }
    if r.excitation.running_controller_only && !force {
        return Some(format!(
            "refused: the data only show the running controller (u ≈ −K_x x explains all but {:.1} % of u, rank {}), so K is the running gain, not a design for the requested poles; excite the plant (poise experiment --excite-v) or pass --force",
            100.0 * r.excitation.fit_residual,
            r.excitation.rank
        ));
    }
    None
}

/// Design, print, and apply if asked and allowed.
///
/// # Errors
/// Whatever [`compute`] refuses, a refused apply (see [`refusal`]), or a daemon that is
/// absent or refuses.
pub fn run(t: &Target, json_out: bool, a: DdArgs) -> Result<(), CliError> {
    let (_, poles_how) = desired_poles(&a.poles, a.dt)?;
    if let Some(s) = a.trial
        && !(s.is_finite() && s > 0.0 && s * 1000.0 <= u32::MAX as f64)
    {
        return Err(CliError::Message(format!(
            "--trial {s}: must be a positive number of seconds"
        )));
    }
    let o = compute(&a)?;
    let r = &o.report;
    let ex = &r.excitation;
    if ex.running_controller_only {
        eprintln!(
            "poise tune dd: warning: the data only show the running controller (fit residual {:.2} % < {:.0} %, rank {} of 5): every method returns the running gain K_x",
            100.0 * ex.fit_residual,
            100.0 * poise_control::dd::RUNNING_FIT_MAX_RESIDUAL,
            ex.rank
        );
    }
    let mut v = outcome_json(&o, &a);
    let wants_apply = a.apply || a.trial.is_some();
    let refused = if wants_apply {
        refusal(&o, a.force)
    } else {
        None
    };
    if !json_out {
        println!(
            "{} ({}), window {}–{} s: T = {} transitions, method {}, prefilter {}",
            data_name(&a),
            o.format.name(),
            o.window.start_s,
            o.window.end_s,
            o.transitions,
            a.method.name(),
            o.prefilter
        );
        println!("K           = [{}]", fmt_k(r.k.iter().copied()));
        println!(
            "K (model)   = [{}]   ({} model, same poles)",
            fmt_k(r.k_model.iter().copied()),
            a.model.name()
        );
        println!("MRE         = {:.6}", r.mre);
        println!(
            "desired z   = {}   ({poles_how})",
            fmt_poles(&o.poles_desired)
        );
        println!(
            "obtained z  = {}   (K on the model)",
            fmt_poles(&r.poles_model)
        );
        println!(
            "stability   : largest |z| = {:.6}: the model calls K {}",
            r.spectral_radius,
            if r.spectral_radius < 1.0 {
                "stable"
            } else {
                "UNSTABLE"
            }
        );
        println!(
            "excitation  : rank {} of 5, condition {:.4e}, running-controller fit residual {:.4} ({})",
            ex.rank,
            ex.condition,
            ex.fit_residual,
            if ex.running_controller_only {
                "only the running controller"
            } else {
                "excited"
            }
        );
        println!("running K_x = [{}]", fmt_k(ex.running_gain.iter().copied()));
    }
    if let Some(why) = refused {
        if json_out {
            v["applied"] = Value::Null;
            v["refused"] = json!(why);
            println!("{v}");
        }
        return Err(CliError::Message(why));
    }
    if wants_apply {
        let k: Vec<f64> = r.k.iter().copied().collect();
        let trial_ms = a.trial.map_or(0, |s| (s * 1000.0).round() as u32);
        let c = Control::connect(t)?;
        let req = ControlRequest::set_gains(&k, trial_ms, false)?;
        let reply = c.request(&req)?;
        if !reply.is_ok() {
            return Err(CliError::Message(format!(
                "the daemon refused the gains: {}",
                reply.error().unwrap_or("?")
            )));
        }
        v["applied"] = json!({"gain_id": reply.gain_id, "applied_tick": reply.applied_tick, "trial_s": a.trial});
        if !json_out {
            println!(
                "applied: gain set {} at tick {}{}",
                reply.gain_id,
                reply.applied_tick,
                a.trial
                    .map_or(String::new(), |s| format!(" (trial of {s} s)"))
            );
        }
    }
    if json_out {
        println!("{v}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefilters_parse_with_their_constants_and_bad_ones_are_named() {
        assert_eq!(
            parse_prefilter("compensated").unwrap(),
            PrefilterChoice::Compensated
        );
        assert_eq!(
            parse_prefilter("none").unwrap(),
            PrefilterChoice::Filter(Prefilter::None)
        );
        assert_eq!(
            parse_prefilter("motor:0.2:0.5").unwrap(),
            PrefilterChoice::Filter(Prefilter::MotorModel {
                b_v_per_radps: 0.2,
                c_v: 0.5
            })
        );
        assert_eq!(
            parse_prefilter("coulomb:0.4").unwrap(),
            PrefilterChoice::Filter(Prefilter::CoulombOnInput { c_v: 0.4 })
        );
        for bad in ["magic", "motor:1", "coulomb:1:2", "compensated:1", "none:"] {
            let e = parse_prefilter(bad).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("--prefilter {bad:?}: expected none")),
                "{e}"
            );
        }
        let e = parse_prefilter("coulomb:-1").unwrap_err().to_string();
        assert!(e.contains("c \"-1\" is not a non-negative number"), "{e}");
    }
}
