//! `poise tune dd`: data-driven gain design from a recording — ours (CSV, MCAP) or the
//! reference firmware's log. Builds X0, X1, U0 from a time window, runs the direct
//! pole-placement (`place`) or identify-then-place (`sysid`) method, and prints K, its MRE
//! against the model-based gain for the same poles, the closed-loop poles on the model and
//! the excitation diagnostic. `--apply`/`--trial` send K to the daemon, but never a gain
//! the model calls unstable, and not a gain from data that only show the running
//! controller unless `--force` is given.

use super::model::Model;
use crate::analysis::metrics::window_of;
use crate::error::CliError;
use clap::{Args, ValueEnum};
use nalgebra::DMatrix;
use num_complex::Complex64;
use poise_client::{Control, Target};
use poise_control::dd::{DataSet, Prefilter};
use poise_control::design::{DdMethod, DdReport, dd_design, dd_design_as_run, dd_design_seen};
use poise_control::smooth::SavitzkyGolay;
use poise_control::{
    BalboaParams, EstimatorConfig, EstimatorKind, PoleSpec, Window, c2d, c2d_integral, to_discrete,
};
use poise_ipc::ControlRequest;
use poise_record::recording::{Format, Recording};
use serde_json::{Value, json};
use std::path::PathBuf;

/// `poise tune dd --data FILE --method place|sysid --poles SPEC …`
#[derive(Args, Debug)]
pub struct DdArgs {
    /// Recording: poise CSV or MCAP, or a reference firmware log; or a directory or
    /// several files of one recording (`poise record --out DIR/`), read in tick order.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// `place` (null-space columns per pole), `sysid` (least-squares model, then place) or
    /// `graybox` (the Balboa's six physical numbers through c2d, then place: the steadiest
    /// on 10 s of estimated data).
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
    /// Default: coulomb for a firmware log (its firmware folded b into K₃); motor for our
    /// recordings (the estimators' own model input; with the raw or complementary
    /// estimate and `--smooth`, compensated does better: their φ̂̇ is too poor for sgn φ̇).
    #[arg(long)]
    pub prefilter: Option<String>,
    /// Model the result is judged on: `physical` or `reference`.
    #[arg(long, value_enum, default_value_t = Model::Physical)]
    pub model: Model,
    /// Our simulated recordings: design from the `estimate` the controller saw, or the
    /// plant's `true` state.
    #[arg(long, value_enum, default_value_t = StateSource::Estimate)]
    pub state: StateSource,
    /// Re-run an estimator (`raw`, `complementary`, `kalman`) over the recording's raw
    /// measurements (encoder counts, gyro, accelerometer) and design from its x̂ instead of
    /// the recorded one. The excitation diagnostic stays on the recorded x̂.
    #[arg(long, value_name = "KIND", value_parser = parse_estimator_kind, conflicts_with = "state")]
    pub reestimate: Option<EstimatorKind>,
    /// With `--reestimate kalman`: give the filter a deliberately wrong model, B and A's
    /// pendulum entries (the θ column: A₃₂, A₄₂) scaled by 1 + FRAC, to show how much of
    /// the result the filter's model supplies.
    #[arg(long, value_name = "FRAC", requires = "reestimate")]
    pub kalman_model_error: Option<f64>,
    /// Zero-phase smoothing before the design (offline, non-causal: the study's
    /// "non-model-based filtering"), a Savitzky–Golay fit of degree ORDER (default 3) over
    /// WINDOW samples (odd, ≥ 3), applied alike to the states and the model input so that
    /// x⁺ = A x + B u still holds between the smoothed signals:
    /// `sg:WINDOW[:ORDER]` smooths φ and θ and takes φ̇, θ̇ as the derivatives of the same
    /// fit (central: no half-tick lag of a backward difference); `sg-all:WINDOW[:ORDER]`
    /// smooths the recorded rates too (for an estimator whose rates are good, e.g. kalman).
    /// Samples up to half a window outside `--window` are used when the recording has them.
    #[arg(long, value_name = "SPEC")]
    pub smooth: Option<String>,
    /// Design the 5-state gain of integral action: the states extended by
    /// x₅ = ∫(φ − r) dt (trapezoidal, from the recording's φ and r), 5 poles
    /// (`bessel:T`/`itae:T` give the 5-pole sets), judged on the ZOH of the augmented model.
    #[arg(long)]
    pub integral: bool,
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
    /// The Balboa's six physical numbers (gravity terms, input gains, the back-EMF and
    /// Coulomb friction the prefilter missed) by least squares through c2d, then place.
    Graybox,
}

impl DdMethodArg {
    /// The method of `poise-control`.
    pub fn method(self) -> DdMethod {
        match self {
            DdMethodArg::Place => DdMethod::Place,
            DdMethodArg::Sysid => DdMethod::Sysid,
            DdMethodArg::Graybox => DdMethod::Graybox,
        }
    }

    /// The name as given on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DdMethodArg::Place => "place",
            DdMethodArg::Sysid => "sysid",
            DdMethodArg::Graybox => "graybox",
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

/// The desired discrete poles for `n_states` (4, or 5 with `--integral`), and how the spec
/// was read.
///
/// # Errors
/// A `--poles` that does not parse, or a list neither all continuous nor all discrete.
pub fn desired_poles(
    spec: &str,
    dt_s: f64,
    n_states: usize,
) -> Result<(Vec<Complex64>, &'static str), CliError> {
    let spec: PoleSpec = spec.parse().map_err(|e| format!("--poles: {e}"))?;
    let p = spec
        .resolve(n_states)
        .map_err(|e| format!("--poles: {e}"))?;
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
    /// With `--kalman-model-error`: the MRE of K against the gain the same poles give on
    /// the filter's wrong model (near 0 would mean the filter's model supplied K).
    pub mre_filter_model: Option<f64>,
    /// The excitation diagnostic regressed the controller's recorded own output on what
    /// it acted on (`u_fb_v`, `x_int`), rather than an input rebuilt from K.
    pub exact_diagnostic: bool,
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
            // The controller said what its law computed: u − u_raw + u_fb is exact,
            // integral term included.
            if s.u_fb_v.is_finite() && s.u_raw_v.is_finite() {
                return Ok(s.u_v - s.u_raw_v + s.u_fb_v);
            }
            if g.values.len() > 4 {
                // u_raw holds −K₅·x_I of the controller's own integrator, which the
                // recording does not carry: the linear part cannot be rebuilt.
                return Err(CliError::Message(format!(
                    "{}: gain set {} (tick {}) has {} gains (integral action), and the controller's integrator state is not recorded: use --prefilter motor",
                    rec.name,
                    s.gain_id,
                    s.tick,
                    g.values.len()
                )));
            }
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

/// The exact as-run data of `range` (its first `range.len() − 1` samples, the design's
/// X0 columns): z = [x̂ − x_ref; x₅] (x₅ with integral action) and the design input as
/// run u_c = u_fb + (u − u_raw), the controller's law plus what was added after it
/// (excitation, switch transfer, clipping), its friction compensation exactly out.
/// `None` when the recording does not carry the controller's report for every sample
/// (recordings of before it, firmware logs, a plugin that does not report), or when the
/// loop's integral action (x₅ recorded) differs from the design's (`integral`): then the
/// law cannot be written in the design's states and the rebuilt diagnostic is used.
fn as_run_exact(
    rec: &Recording,
    range: std::ops::Range<usize>,
    integral: bool,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let s = &rec.samples.as_ref()?[range.start..range.end.checked_sub(1)?];
    let reported = |s: &poise_ipc::StateSample| {
        s.u_fb_v.is_finite()
            && s.u_v.is_finite()
            && s.u_raw_v.is_finite()
            && s.x_int.is_finite() == integral
    };
    if s.is_empty() || !s.iter().all(reported) {
        return None;
    }
    let nz = if integral { 5 } else { 4 };
    let z = DMatrix::from_fn(nz, s.len(), |i, k| match i {
        0 => s[k].x[0] - s[k].r_rad,
        4 => s[k].x_int,
        _ => s[k].x[i],
    });
    let u_c = DMatrix::from_fn(1, s.len(), |_, k| s[k].u_fb_v + (s[k].u_v - s[k].u_raw_v));
    Some((z, u_c))
}

/// `--reestimate`'s value: an estimator kind as config and CLI name it.
fn parse_estimator_kind(text: &str) -> Result<EstimatorKind, String> {
    text.parse::<EstimatorKind>().map_err(|e| e.to_string())
}

/// What `--smooth` asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothSpec {
    /// The filter.
    pub filter: SavitzkyGolay,
    /// `sg`: φ̇, θ̇ are the derivatives of the fits to φ and θ; `sg-all`: the recorded
    /// rates are smoothed like every other signal.
    pub rates_from_fit: bool,
    /// The text as given, for the output.
    pub text: String,
}

/// Parse `--smooth sg:WINDOW[:ORDER]` or `sg-all:WINDOW[:ORDER]` (ORDER default 3).
///
/// # Errors
/// Another method, a window that is not an odd number ≥ 3, an order outside 1..WINDOW;
/// the message names `--smooth` and the text.
pub fn parse_smooth(text: &str) -> Result<SmoothSpec, CliError> {
    let bad = |why: String| CliError::Message(format!("--smooth {text:?}: {why}"));
    let parts: Vec<&str> = text.split(':').map(str::trim).collect();
    let (rates_from_fit, window, order) = match parts.as_slice() {
        [m @ ("sg" | "sg-all"), w] => (*m == "sg", *w, "3"),
        [m @ ("sg" | "sg-all"), w, o] => (*m == "sg", *w, *o),
        _ => {
            return Err(bad(
                "expected sg:WINDOW[:ORDER] or sg-all:WINDOW[:ORDER] (Savitzky–Golay over WINDOW samples, degree ORDER, default 3)"
                    .into(),
            ));
        }
    };
    let window: usize = window
        .parse()
        .map_err(|_| bad(format!("WINDOW {window:?} is not a number of samples")))?;
    let order: usize = order
        .parse()
        .map_err(|_| bad(format!("ORDER {order:?} is not a polynomial degree")))?;
    let filter = SavitzkyGolay::new(window, order).map_err(|e| bad(e.to_string()))?;
    Ok(SmoothSpec {
        filter,
        rates_from_fit,
        text: text.to_string(),
    })
}

/// The recording's raw measurements re-run through an estimator of `kind` on `model`
/// (`Recording::reestimate`: from the recording's first sample, with the commands it
/// applied, as a loop running that estimator would have had it), cut to `range`.
///
/// # Errors
/// A recording without raw measurements (firmware logs, recordings from before the raw
/// columns); an estimator that refuses its configuration.
pub fn reestimate(
    rec: &Recording,
    range: std::ops::Range<usize>,
    kind: EstimatorKind,
    model: &poise_control::StateSpace,
) -> Result<Vec<[f64; 4]>, CliError> {
    match rec.reestimate(kind, &EstimatorConfig::default(), model) {
        None => Err(CliError::Message(format!(
            "{}: --reestimate {kind} needs the raw measurements (encoder counts, gyro, accelerometer), which this {} does not carry",
            rec.name,
            rec.format.name()
        ))),
        Some(Err(e)) => Err(CliError::Message(format!("--reestimate {kind}: {e}"))),
        Some(Ok(x)) => Ok(x[range].to_vec()),
    }
}

/// A as the physical model has it, with B and the θ column's pendulum entries A₃₂, A₄₂
/// scaled by 1 + `frac`: the deliberately wrong model of `--kalman-model-error`.
pub fn wrong_model(sys: &poise_control::StateSpace, frac: f64) -> poise_control::StateSpace {
    let mut a = sys.a.clone();
    let b = sys.b.clone() * (1.0 + frac);
    for row in 2..4 {
        a[(row, 1)] *= 1.0 + frac;
    }
    poise_control::StateSpace::new(a, b).expect("the same shapes as a valid model")
}

/// The samples of `range` widened by up to `extra` on each side, as far as the recording
/// has contiguous ticks without a fall: the context a centred filter needs at the ends.
fn widened(rec: &Recording, range: std::ops::Range<usize>, extra: usize) -> std::ops::Range<usize> {
    let n = rec.t_s.len();
    let ok = |i: usize, j: usize| match &rec.samples {
        Some(s) => s[j].tick == s[i].tick + 1 && !s[j].has(poise_ipc::state_flags::FELL),
        None => true,
    };
    let (mut a, mut b) = (range.start, range.end);
    while range.start - a < extra && a > 0 && ok(a - 1, a) {
        a -= 1;
    }
    while b - range.end < extra && b < n && ok(b - 1, b) {
        b += 1;
    }
    a..b
}

/// X0, X1 (n×T) and U0 from states x_0..x_T and inputs, with the integral state
/// x₅ = ∫(φ − r) dt appended when `r` is given: trapezoidal, from 0 at the first sample.
/// Its row of X1 is taken without the reference's part, x₅,k + Δt/2·(φ_k + φ_{k+1}), so
/// the data obey the augmented model x_a⁺ = A_I x_a + B_I u of `c2d_integral` (where r
/// enters only as the known −Δt·r, taken out here).
fn data_set(
    x: &[[f64; 4]],
    u: &[f64],
    r: Option<&[f64]>,
    dt_s: f64,
) -> Result<DataSet, poise_control::ControlError> {
    let Some(r) = r else {
        return DataSet::from_trajectory(x, &u[..x.len() - 1]);
    };
    let t = x.len() - 1;
    let n = 5;
    let mut xi = vec![0.0; x.len()];
    for k in 0..t {
        xi[k + 1] = xi[k] + 0.5 * dt_s * ((x[k][0] - r[k]) + (x[k + 1][0] - r[k + 1]));
    }
    let x0 = DMatrix::from_fn(n, t, |i, k| if i < 4 { x[k][i] } else { xi[k] });
    let x1 = DMatrix::from_fn(n, t, |i, k| {
        if i < 4 {
            x[k + 1][i]
        } else {
            xi[k] + 0.5 * dt_s * (x[k][0] + x[k + 1][0])
        }
    });
    let u0 = DMatrix::from_fn(1, t, |_, k| u[k]);
    DataSet::new(x0, x1, u0)
}

/// Load the recording and make the design.
///
/// # Errors
/// A bad option, an unreadable recording, a window that cannot be used, or a design that
/// fails.
pub fn compute(a: &DdArgs) -> Result<DdOutcome, CliError> {
    design(a, None)
}

/// [`compute`] on `rec`, already loaded (`a.data` then only names it): what a caller that
/// designs on many windows of one recording uses.
///
/// # Errors
/// As [`compute`], but for the loading.
pub fn compute_on(a: &DdArgs, rec: &Recording) -> Result<DdOutcome, CliError> {
    design(a, Some(rec))
}

fn design(a: &DdArgs, loaded: Option<&Recording>) -> Result<DdOutcome, CliError> {
    let method = a.method.method();
    if !(a.dt.is_finite() && a.dt > 0.0) {
        return Err(CliError::Message(format!(
            "--dt {}: must be a positive number of seconds",
            a.dt
        )));
    }
    let smooth = a.smooth.as_deref().map(parse_smooth).transpose()?;
    if a.integral && a.method == DdMethodArg::Graybox {
        return Err(
            "--method graybox: identifies the Balboa's 4 states; design the integral gain with place or sysid"
                .into(),
        );
    }
    if let Some(f) = a.kalman_model_error {
        if a.reestimate != Some(EstimatorKind::Kalman) {
            return Err("--kalman-model-error: only with --reestimate kalman".into());
        }
        if !(f.is_finite() && f > -1.0) {
            return Err(CliError::Message(format!(
                "--kalman-model-error {f}: must be a fraction above −1 (0.1 = 10 % too large)"
            )));
        }
    }
    if a.reestimate.is_some() && a.state == StateSource::True {
        return Err(
            "--reestimate: re-estimates the recorded measurements; not with --state true".into(),
        );
    }
    let n_states = if a.integral { 5 } else { 4 };
    let (poles_d, _) = desired_poles(&a.poles, a.dt, n_states)?;
    let read;
    let rec = match loaded {
        Some(r) => r,
        None => {
            read = Recording::load_all(&a.data)?;
            &read
        }
    };
    let window = window_of(rec, a.window.as_deref())?;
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
    if a.integral {
        if rec.samples.is_none() {
            return Err(CliError::Message(format!(
                "{}: --integral needs the reference r(t) of one of our recordings; a {}'s ref column is not one (the excitation, or a profile the firmware logged)",
                rec.name,
                rec.format.name()
            )));
        }
        if let Some(i) = range.clone().find(|&i| !rec.r_rad[i].is_finite()) {
            return Err(CliError::Message(format!(
                "{}: --integral needs the reference r(t), which is missing at {:.2} s",
                rec.name, rec.t_s[i]
            )));
        }
    }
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
    // The span the signals are built on: the window, plus a filter's context around it.
    let span = match &smooth {
        Some(sm) => widened(rec, range.clone(), sm.filter.half_window()),
        None => range.clone(),
    };
    let inner = range.start - span.start..range.end - span.start;
    if let Some(sm) = &smooth
        && range.len() < sm.filter.window()
    {
        return Err(CliError::Message(format!(
            "--smooth {:?}: the window of {} samples is longer than the data ({} samples in [{}, {}) s)",
            sm.text,
            sm.filter.window(),
            range.len(),
            window.start_s,
            window.end_s
        )));
    }
    // The states the controller acted on (or the plant truth, if asked for).
    let x_seen: Vec<[f64; 4]> = match (a.state, &rec.samples) {
        (StateSource::Estimate, _) => rec.x[span.clone()].to_vec(),
        (StateSource::True, Some(s)) => {
            let x: Vec<[f64; 4]> = s[span.clone()].iter().map(|s| s.x_true).collect();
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
    let choice = match a.prefilter.as_deref() {
        Some(t) => match parse_prefilter(t)? {
            PrefilterChoice::Filter(f) => Some(f),
            PrefilterChoice::Compensated => None,
        },
        None if rec.format == Format::Firmware => {
            Some(Prefilter::coulomb_on_input(&BalboaParams::default()))
        }
        // The plant obeys the motor model, and the estimators' own model input is
        // u − b·φ̂̇ − c·sgn φ̂̇: with the Kalman filter's φ̂̇ this beats taking out what the
        // controller added (which compensated with the command's sign, not the wheel's).
        None => Some(Prefilter::motor_model(&BalboaParams::default())),
    };
    let sys = a.model.state_space();
    let model_d = if a.integral {
        c2d_integral(&sys, a.dt)?
    } else {
        c2d(&sys, a.dt)?
    };
    let r_span = a.integral.then(|| &rec.r_rad[span.clone()]);
    let named = |e: poise_control::ControlError| CliError::Message(format!("{}: {e}", rec.name));
    let mut exact = false;
    // Our recordings always go the as-run way: the diagnostic on the controller's own law.
    let plain = smooth.is_none() && a.reestimate.is_none() && !a.integral && rec.samples.is_none();
    let (report, prefilter_label, transitions) = if plain {
        // The design as it always was: the prefilter on the data set.
        let (u, prefilter, label) = match choice {
            Some(p) => (rec.u_v[range.clone()].to_vec(), p, prefilter_name(&p)),
            None => (
                compensated_input(rec, range.clone())?,
                Prefilter::None,
                COMPENSATED.to_string(),
            ),
        };
        let data = DataSet::from_trajectory(&x_seen, &u)
            .and_then(|d| d.with_prefilter(prefilter))
            .map_err(named)?;
        let report = dd_design(&data, method, &poles_d, &model_d)
            .map_err(|e| format!("design failed: {e}"))?;
        (report, label, data.samples())
    } else {
        // The model input per sample, before any (linear) smoothing.
        let (u_model, label) = match choice {
            Some(p) => (
                span.clone()
                    .zip(&x_seen)
                    .map(|(i, x)| p.model_input(x, rec.u_v[i]))
                    .collect::<Vec<f64>>(),
                prefilter_name(&p),
            ),
            None => (
                compensated_input(rec, span.clone())?,
                COMPENSATED.to_string(),
            ),
        };
        let x_est: Vec<[f64; 4]> = match a.reestimate {
            Some(kind) => {
                let model = match a.kalman_model_error {
                    Some(f) => wrong_model(&sys, f),
                    None => sys.clone(),
                };
                reestimate(rec, span.clone(), kind, &model)?
            }
            None => x_seen.clone(),
        };
        let (x_design, u_design) = match &smooth {
            Some(sm) => {
                let f = &sm.filter;
                let col = |i: usize| x_est.iter().map(|x| x[i]).collect::<Vec<f64>>();
                let fail = |e: poise_control::smooth::SmoothError| {
                    CliError::Message(format!("--smooth {:?}: {e}", sm.text))
                };
                let (phi, theta) = (col(0), col(1));
                let phi_s = f.smooth(&phi).map_err(fail)?;
                let theta_s = f.smooth(&theta).map_err(fail)?;
                let (phi_dot, theta_dot) = if sm.rates_from_fit {
                    (
                        f.derivative(&phi, a.dt).map_err(fail)?,
                        f.derivative(&theta, a.dt).map_err(fail)?,
                    )
                } else {
                    (
                        f.smooth(&col(2)).map_err(fail)?,
                        f.smooth(&col(3)).map_err(fail)?,
                    )
                };
                let x: Vec<[f64; 4]> = (0..phi.len())
                    .map(|k| [phi_s[k], theta_s[k], phi_dot[k], theta_dot[k]])
                    .collect();
                (x, f.smooth(&u_model).map_err(fail)?)
            }
            None => (x_est, u_model.clone()),
        };
        let cut = |v: &[[f64; 4]]| v[inner.clone()].to_vec();
        let r_in = r_span.map(|r| &r[inner.clone()]);
        let design =
            data_set(&cut(&x_design), &u_design[inner.clone()], r_in, a.dt).map_err(named)?;
        // The excitation diagnostic on what the controller acted on: its recorded x̂ and
        // its output less its own compensation (−K·(x̂ − x_ref) + excitation), whatever the
        // design's states and prefilter. The motor prefilter's sgn φ̂̇ where the controller
        // compensated with sgn u would otherwise make unexcited data look excited.
        // When the controller reported its own output, exactly: its law's output
        // regressed on [x̂ − x_ref; x₅]. Else rebuilt from x̂ and K, which leaves the
        // reference's K₁·r (and an x₅ the recording lacks) in the residual.
        let report = match as_run_exact(rec, range.clone(), a.integral) {
            Some((z, u_c)) => {
                exact = true;
                let seen = poise_control::excitation_as_run(&z, &u_c).map_err(named)?;
                dd_design_seen(&design, seen, method, &poles_d, &model_d)
            }
            None => {
                let x_acted: Vec<[f64; 4]> = rec.x[span.clone()].to_vec();
                let u_acted = match compensated_input(rec, span.clone()) {
                    Ok(u) if rec.samples.is_some() => u,
                    _ => u_model.clone(),
                };
                let as_run =
                    data_set(&cut(&x_acted), &u_acted[inner.clone()], r_in, a.dt).map_err(named)?;
                dd_design_as_run(&design, &as_run, method, &poles_d, &model_d)
            }
        }
        .map_err(|e| format!("design failed: {e}"))?;
        (report, label, design.samples())
    };
    let mre_filter_model = match a.kalman_model_error {
        Some(f) if !a.integral => {
            let wrong = c2d(&wrong_model(&sys, f), a.dt)?;
            let k_wrong = poise_control::place(&wrong.a, &wrong.b, &poles_d)
                .map_err(|e| format!("design on the filter's model failed: {e}"))?;
            Some(poise_control::mre(&report.k, &k_wrong))
        }
        _ => None,
    };
    Ok(DdOutcome {
        mre_filter_model,
        exact_diagnostic: exact,
        prefilter: prefilter_label,
        transitions,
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
            "exact": o.exact_diagnostic,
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
        "integral": a.integral,
        "smooth": a.smooth,
        "states": states_name(a),
        "mre_filter_model": o.mre_filter_model,
    })
}

/// Which states the design used, as the output names them.
fn states_name(a: &DdArgs) -> String {
    match (a.reestimate, a.kalman_model_error, a.state) {
        (Some(k), Some(f), _) => format!("re-estimated by {k} on a model off by {:+} %", 100.0 * f),
        (Some(k), None, _) => format!("re-estimated by {k}"),
        (None, _, StateSource::Estimate) => "recorded estimate".into(),
        (None, _, StateSource::True) => "plant truth".into(),
    }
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
    let (_, poles_how) = desired_poles(&a.poles, a.dt, if a.integral { 5 } else { 4 })?;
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
            "poise tune dd: warning: the data only show the running controller (fit residual {:.2} % < {:.0} %, rank {} of {}): every method returns the running gain K_x, smoothed or re-estimated or not",
            100.0 * ex.fit_residual,
            100.0 * poise_control::dd::RUNNING_FIT_MAX_RESIDUAL,
            ex.rank,
            r.k.len() + 1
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
        println!(
            "states      : {}{}{}",
            states_name(&a),
            a.smooth
                .as_ref()
                .map_or(String::new(), |s| format!(", smoothed {s} (zero phase)")),
            if a.integral {
                ", with x₅ = ∫(φ − r) dt (integral action, 5 gains)"
            } else {
                ""
            }
        );
        println!("K           = [{}]", fmt_k(r.k.iter().copied()));
        println!(
            "K (model)   = [{}]   ({} model, same poles)",
            fmt_k(r.k_model.iter().copied()),
            a.model.name()
        );
        println!("MRE         = {:.6}", r.mre);
        if let Some(m) = o.mre_filter_model {
            println!(
                "MRE (filter's model) = {m:.6}   (against the gain the same poles give on the Kalman filter's wrong model)"
            );
        }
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
            "excitation  : rank {} of {}, condition {:.4e}, running-controller fit residual {:.4} ({}, {})",
            ex.rank,
            r.k.len() + 1,
            ex.condition,
            ex.fit_residual,
            if ex.running_controller_only {
                "only the running controller"
            } else {
                "excited"
            },
            if o.exact_diagnostic {
                "the controller's own output on [x − x_ref; x₅] it acted on"
            } else {
                "on the states the controller acted on, its law rebuilt from K"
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
    fn smoothing_specs_parse_and_the_wrong_model_is_off_where_it_says() {
        let s = parse_smooth("sg:21").unwrap();
        assert_eq!(
            (s.filter.window(), s.filter.order(), s.rates_from_fit),
            (21, 3, true)
        );
        let s = parse_smooth("sg-all:31:2").unwrap();
        assert_eq!(
            (s.filter.window(), s.filter.order(), s.rates_from_fit),
            (31, 2, false)
        );
        for (bad, want) in [
            ("sg", "expected sg:WINDOW"),
            ("sg:x", "WINDOW \"x\" is not a number"),
            ("sg:5:y", "ORDER \"y\" is not a polynomial degree"),
            ("sg:4", "window 4: must be an odd number"),
            ("sg:5:0", "order 0: must be between 1 and 4"),
        ] {
            let e = parse_smooth(bad).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("--smooth {bad:?}: ")) && e.contains(want),
                "{e}"
            );
        }
        let sys = BalboaParams::default().model();
        let w = wrong_model(&sys, 0.1);
        for i in 0..4 {
            assert!((w.b[i] - 1.1 * sys.b[i]).abs() < 1e-12);
            for j in 0..4 {
                let f = if j == 1 && i >= 2 { 1.1 } else { 1.0 };
                assert!(
                    (w.a[(i, j)] - f * sys.a[(i, j)]).abs() < 1e-12,
                    "A[{i}][{j}]"
                );
            }
        }
        assert!(sys.a[(2, 1)] != 0.0 && sys.a[(3, 1)] != 0.0);
    }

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
