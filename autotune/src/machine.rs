//! The state machine: preflight, then rounds of baseline, amplitude ramp, excite and
//! record, identify, design, gates, trial, verdict; it ends on the best set it measured,
//! kept in the daemon only once at the end and only after a trial, or back on K0.
//!
//! Every phase is bounded in time and every gain it tries runs as a confirm-trial under
//! the tuning lease: if this process dies, the daemon reverts to K0 and stops the
//! excitation by itself within the lease (1 s).

use crate::identify::{self, Fit, IdentifyError};
use crate::measure::{Figures, StateOf, figures};
use crate::rig::{Rig, RigError, Watch};
use crate::target::Target;
use poise_control::{DiscreteStateSpace, Reference};
use poise_engine::excite::Signal;
use poise_ipc::{StateSample, state_flags as flags};
use serde_json::{Value, json};

/// Settled: |θ − θ̄| within this for a second \[deg\] (ArduPilot's level check, about the
/// angle the robot balances at: a pitch sensor's zero error is not a tilt), as a mean over
/// [`SETTLED_RATE_MEAN_S`] like the rate.
pub const SETTLED_THETA_DEG: f64 = 2.5;
/// Settled: |θ̇| within this for a second \[deg/s\], as a mean over
/// [`SETTLED_RATE_MEAN_S`].
pub const SETTLED_RATE_DPS: f64 = 5.0;
/// The window the settled rate is a mean over \[s\].
pub const SETTLED_RATE_MEAN_S: f64 = 0.5;
/// A trial ignores its first half second (the swap's own transient).
pub const TRIAL_GRACE_S: f64 = 0.5;
/// A round must lower J by this share to keep its set, and to go on.
pub const MIN_IMPROVEMENT: f64 = 0.02;
/// The share of the input the running law does not explain that ends the ramp.
pub const RAMP_MIN_FIT_RESIDUAL: f64 = 0.5;
/// The ramp and the record stop after this many saturated ticks in a row.
pub const RAMP_SATURATED_TICKS: u32 = 3;
/// The ramp stops when |θ| passes this many times the baseline's maximum.
pub const RAMP_SWING_FACTOR: f64 = 2.0;
/// The ramp and the record look this far ahead on the pitch \[s\]: besides their own bound
/// on |θ̂|, they stop when |θ̂ + θ̂̇·t| reaches half the fall limit. A robot swinging at
/// 140°/s is 28° further 0.2 s later; one that reached half the limit at that speed fell
/// after the excitation had stopped (`bench autotune --target bessel:0.6 --seed 2`, robot
/// 40: 0 falls on seeds 1–3 of both targets with 0.2 s, one with 0.1 s).
pub const SWING_LOOKAHEAD_S: f64 = 0.2;

/// The pitch [`SWING_LOOKAHEAD_S`] ahead, as far as the rate says.
fn swing(x: &StateSample) -> f64 {
    (x.x[1] + x.x[3] * SWING_LOOKAHEAD_S).abs()
}

/// The designed loop's largest |z| on the identified model.
pub const MAX_POLE_RADIUS: f64 = 0.99;
/// A record shorter than this would not identify: no second one is taken, and a first
/// one is not cut below it for the budget \[s\].
pub const MIN_RECORD_S: f64 = 4.0;

/// How autotune runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// What it designs for.
    pub target: Target,
    /// Most rounds (≥ 1).
    pub rounds: u32,
    /// Largest ‖K − K0‖/‖K0‖ a round may try.
    pub max_step: f64,
    /// Baseline and trial windows \[s\] (whole periods of the test reference).
    pub window_s: f64,
    /// Excite-and-record window \[s\].
    pub record_s: f64,
    /// One step of the amplitude ramp \[s\].
    pub ramp_step_s: f64,
    /// First amplitude of the ramp \[V\].
    pub amplitude_start_v: f64,
    /// A fixed amplitude instead of the ramp \[V\].
    pub amplitude_v: Option<f64>,
    /// Ramp factor per step.
    pub amplitude_factor: f64,
    /// The regressor's condition below which the data identify the model.
    pub condition_max: f64,
    /// The excitation: its kind and band (its amplitude is the ramp's).
    pub signal: Signal,
    /// The test reference of the baseline and trial windows: r₀ ± this \[rad\]
    /// (0: hold r₀).
    pub test_amplitude_rad: f64,
    /// Its period \[s\].
    pub test_period_s: f64,
    /// The preflight's bound on |θ̇| (0.5 s mean) \[deg/s\]: [`SETTLED_RATE_DPS`] unless a
    /// user accepts a robot that sways (a wrong model's slow oscillation is one).
    pub settled_rate_dps: f64,
    /// The nominal model (`[model]`) an identified one is compared with.
    pub nominal: DiscreteStateSpace,
    /// Blocks of the robustness gate's resampling.
    pub jackknife_parts: usize,
    /// Robot time a round may take, its trial included \[s\]: the ramp stops, and a
    /// second record is shortened or left out, so that the round ends within it.
    pub round_budget_s: f64,
}

impl Options {
    /// The defaults for `target`, around the nominal model `nominal`.
    pub fn new(target: Target, nominal: DiscreteStateSpace) -> Self {
        Self {
            target,
            rounds: 3,
            max_step: 0.5,
            window_s: 6.0,
            record_s: 10.0,
            ramp_step_s: 1.0,
            amplitude_start_v: 0.1,
            amplitude_v: None,
            amplitude_factor: 1.6,
            condition_max: 60.0,
            signal: Signal::Prbs {
                amp_v: 0.1,
                band_hz: 4.0,
            },
            test_amplitude_rad: 0.5,
            test_period_s: 3.0,
            nominal,
            settled_rate_dps: SETTLED_RATE_DPS,
            jackknife_parts: 5,
            round_budget_s: 30.0,
        }
    }
}

/// How a round ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Its set lowered J by at least 2 %: it runs on.
    Kept,
    /// Tried and rolled back (J not lower, or a revert rule).
    Reverted,
    /// Not tried: a gate, the preflight or the identification said no.
    Refused,
}

impl Verdict {
    /// As the JSON says it.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Kept => "kept",
            Verdict::Reverted => "reverted",
            Verdict::Refused => "refused",
        }
    }
}

/// The window a round identified on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdentifiedOn {
    /// The excited record (or none: the round ended before).
    Record,
    /// The baseline, the record too short to identify.
    Baseline,
}

impl IdentifiedOn {
    /// As the JSON says it.
    pub fn as_str(self) -> &'static str {
        match self {
            IdentifiedOn::Record => "record",
            IdentifiedOn::Baseline => "baseline",
        }
    }
}

/// One round, as the report tables it.
#[derive(Debug, Clone, PartialEq)]
pub struct Round {
    /// Kept, reverted or refused.
    pub verdict: Verdict,
    /// Why.
    pub reason: String,
    /// J of the set running at the round's start.
    pub j0: f64,
    /// J of the tried set (NaN when not tried).
    pub j1: f64,
    /// Predicted J of K0 and K on the identified model (NaN when none).
    pub j0_predicted: f64,
    /// Predicted J of K.
    pub j1_predicted: f64,
    /// The excitation amplitude used \[V\].
    pub amplitude_v: f64,
    /// The designed K (empty when none).
    pub k: Vec<f64>,
    /// Seconds of robot time per phase: baseline, ramp, record, trial.
    pub phase_s: [f64; 4],
    /// Samples identified from.
    pub samples: usize,
    /// The window they are from.
    pub identified_on: IdentifiedOn,
    /// The identification's fit residual, condition and distance from `[model]`.
    pub fit_residual: f64,
    /// Condition number of the regressor.
    pub condition: f64,
    /// ‖[Â B̂] − [A B]‖/‖[A B]‖ against the nominal model.
    pub model_distance: f64,
    /// Closed-loop poles of K on the identified model, [re, im].
    pub poles: Vec<[f64; 2]>,
}

impl Round {
    fn new(j0: f64) -> Self {
        Self {
            verdict: Verdict::Refused,
            reason: String::new(),
            j0,
            j1: f64::NAN,
            j0_predicted: f64::NAN,
            j1_predicted: f64::NAN,
            amplitude_v: f64::NAN,
            k: Vec::new(),
            phase_s: [0.0; 4],
            samples: 0,
            identified_on: IdentifiedOn::Record,
            fit_residual: f64::NAN,
            condition: f64::NAN,
            model_distance: f64::NAN,
            poles: Vec::new(),
        }
    }

    /// Robot time of the round \[s\].
    pub fn robot_s(&self) -> f64 {
        self.phase_s.iter().sum()
    }
}

/// What autotune did.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// A round's set was kept and runs now.
    pub kept: bool,
    /// Supervisor trips during the run.
    pub falls: u32,
    /// The gains before.
    pub k0: Vec<f64>,
    /// The gains after (K0 when nothing was kept).
    pub final_k: Vec<f64>,
    /// J of K0 (first baseline).
    pub j_start: f64,
    /// J of the final set.
    pub j_end: f64,
    /// The rounds.
    pub rounds: Vec<Round>,
    /// Refused before any round (preflight), with why.
    pub refused: Option<String>,
}

impl Report {
    /// `poise autotune --json`.
    pub fn json(&self) -> Value {
        let num = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
        json!({
            "kept": self.kept,
            "falls": self.falls,
            "k0": self.k0,
            "final_k": self.final_k,
            "j_start": num(self.j_start),
            "j_end": num(self.j_end),
            "refused": self.refused,
            "rounds": self.rounds.iter().map(|r| json!({
                "verdict": r.verdict.as_str(),
                "reason": r.reason,
                "j0": num(r.j0),
                "j1": num(r.j1),
                "j0_predicted": num(r.j0_predicted),
                "j1_predicted": num(r.j1_predicted),
                "amplitude_v": num(r.amplitude_v),
                "k": r.k,
                "phase_s": {"baseline": r.phase_s[0], "ramp": r.phase_s[1], "record": r.phase_s[2], "trial": r.phase_s[3]},
                "robot_s": r.robot_s(),
                "samples": r.samples,
                "identified_on": r.identified_on.as_str(),
                "fit_residual": num(r.fit_residual),
                "condition": num(r.condition),
                "model_distance": num(r.model_distance),
                "poles": r.poles,
            })).collect::<Vec<_>>(),
        })
    }
}

/// Why autotune could not finish (a refusal is a report, not an error).
#[derive(Debug, thiserror::Error)]
pub enum AutotuneError {
    /// The options are not usable.
    #[error("{0}")]
    Options(String),
    /// The rig failed (daemon gone, stopped by the user) after it had begun; what it held
    /// was handed back (K0, no excitation) as far as the daemon could still be reached.
    #[error("{0}")]
    Rig(#[from] RigError),
}

/// Check the options a user gives.
///
/// # Errors
/// [`AutotuneError::Options`] naming the flag.
pub fn check(o: &Options) -> Result<(), AutotuneError> {
    if o.rounds == 0 || o.rounds > 20 {
        return Err(AutotuneError::Options(format!(
            "--rounds {}: must be 1 to 20",
            o.rounds
        )));
    }
    if !(o.max_step.is_finite() && o.max_step > 0.0) {
        return Err(AutotuneError::Options(format!(
            "--max-step {}: must be a positive number",
            o.max_step
        )));
    }
    Ok(())
}

/// ‖K − K0‖ / ‖K0‖, the step `--max-step` bounds.
pub fn relative_step(k: &[f64], k0: &[f64]) -> f64 {
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    norm(&mut k.iter().zip(k0).map(|(a, b)| a - b)) / norm(&mut k0.iter().copied())
}

fn ticks(s: f64, dt_s: f64) -> u64 {
    (s / dt_s).round().max(1.0) as u64
}

/// The robot runs `rig`; `progress` gets a line per phase.
pub struct Autotune<'a> {
    rig: &'a mut dyn Rig,
    o: Options,
    progress: &'a mut dyn FnMut(&str),
    dt_s: f64,
    r0: f64,
}

impl<'a> Autotune<'a> {
    /// A tuner for `rig` with options `o`.
    pub fn new(rig: &'a mut dyn Rig, o: Options, progress: &'a mut dyn FnMut(&str)) -> Self {
        let dt_s = o.nominal.dt_s;
        Self {
            rig,
            o,
            progress,
            dt_s,
            r0: 0.0,
        }
    }

    fn say(&mut self, line: String) {
        (self.progress)(&line);
    }

    fn test_reference(&self) -> Reference {
        if self.o.test_amplitude_rad > 0.0 {
            Reference::Square {
                offset_rad: self.r0,
                amplitude_rad: self.o.test_amplitude_rad,
                period_s: self.o.test_period_s,
            }
        } else {
            Reference::Hold { value_rad: self.r0 }
        }
    }

    /// Preflight: armed, a controller, settled. `Ok(Err(why))` is a refusal.
    fn preflight(&mut self) -> Result<Result<(Vec<f64>, u64), String>, RigError> {
        let st = self.rig.status()?;
        if !st.armed {
            return Ok(Err("the loop is disarmed (poise arm first)".into()));
        }
        if st.controller == "none" {
            return Ok(Err("no controller runs".into()));
        }
        if st.k.len() != self.o.target.gain_count() {
            return Ok(Err(format!(
                "the controller takes {} gains and the target {} (use --integral with integral=true)",
                st.k.len(),
                self.o.target.gain_count()
            )));
        }
        // Up to 5 s for one settled second.
        let need = ticks(1.0, self.dt_s) as usize;
        let mut last_why = String::new();
        for _ in 0..5 {
            let s = self.rig.run(need as u64, &mut |_| Watch::Continue)?;
            if let Some(x) = s.iter().find(|x| !x.has(flags::ARMED)) {
                return Ok(Err(format!("disarmed at tick {}", x.tick)));
            }
            // θ as a 0.5 s mean too, about the second's mean: a loop that limit-cycles
            // about its balance point (what a wrong model does) is settled, a robot
            // being leaned, pushed or set down is not.
            let w = ticks(SETTLED_RATE_MEAN_S, self.dt_s) as usize;
            let mean = s.iter().map(|x| x.x[1]).sum::<f64>() / s.len().max(1) as f64;
            let dev = s
                .windows(w.min(s.len()).max(1))
                .map(|win| {
                    (win.iter().map(|x| x.x[1]).sum::<f64>() / win.len() as f64 - mean).abs()
                })
                .fold(0.0, f64::max)
                .to_degrees();
            // The rate as a mean over half a second: a balancing loop jitters (a friction
            // limit cycle of ±30°/s RMS in simulation) and that is not a motion.
            let rate = s
                .windows(w.min(s.len()).max(1))
                .map(|win| (win.iter().map(|x| x.x[3]).sum::<f64>() / win.len() as f64).abs())
                .fold(0.0, f64::max)
                .to_degrees();
            if let Some(last) = s.last() {
                self.r0 = last.r_rad;
            }
            if dev <= SETTLED_THETA_DEG && rate <= self.o.settled_rate_dps {
                return Ok(Ok((st.k, st.gain_id)));
            }
            last_why = format!(
                "not settled: |θ − θ̄| (0.5 s mean) up to {dev:.1}° (limit {SETTLED_THETA_DEG}°), |θ̇| (0.5 s mean) up to {rate:.1}°/s (limit {}°/s) over the last second",
                self.o.settled_rate_dps
            );
        }
        Ok(Err(last_why))
    }

    /// Run until the robot is back near its balance (|θ − θ̄| within the settled bound
    /// over half a second), at most `max_s` (and 3 s); the robot time it took \[s\].
    fn settle(&mut self, max_s: f64) -> Result<f64, RigError> {
        if max_s < self.dt_s {
            return Ok(0.0);
        }
        let half = ticks(0.5, self.dt_s);
        let most = ticks(max_s.min(3.0), self.dt_s);
        let mut t = 0.0;
        let mut ran = 0;
        while ran < most {
            let s = self
                .rig
                .run(half.min(most - ran), &mut |_| Watch::Continue)?;
            ran += s.len() as u64;
            if s.is_empty() {
                break;
            }
            t += s.len() as f64 * self.dt_s;
            let mean = s.iter().map(|x| x.x[1]).sum::<f64>() / s.len().max(1) as f64;
            let dev = s.iter().map(|x| (x.x[1] - mean).abs()).fold(0.0, f64::max);
            if dev.to_degrees() <= SETTLED_THETA_DEG {
                break;
            }
        }
        Ok(t)
    }

    /// A measurement window on the test reference under the gains running.
    fn window(
        &mut self,
        watch: &mut dyn FnMut(&StateSample) -> Watch,
    ) -> Result<Vec<StateSample>, RigError> {
        let r = self.test_reference();
        self.rig.reference(r)?;
        self.rig.run(ticks(self.o.window_s, self.dt_s), watch)
    }

    fn figures(&self, s: &[StateSample]) -> Figures {
        figures(s, self.o.target.weights(), self.dt_s, StateOf::Estimate)
    }

    /// Run autotune to its end.
    ///
    /// # Errors
    /// The rig failed mid-run (after handing back what it held, where it could).
    pub fn run(mut self) -> Result<Report, AutotuneError> {
        check(&self.o)?;
        let (k0, k0_id) = match self.preflight()? {
            Ok(v) => v,
            Err(why) => {
                let st = self.rig.status().ok();
                let k = st.map(|s| s.k).unwrap_or_default();
                return Ok(Report {
                    kept: false,
                    falls: self.rig.falls(),
                    k0: k.clone(),
                    final_k: k,
                    j_start: f64::NAN,
                    j_end: f64::NAN,
                    rounds: Vec::new(),
                    refused: Some(why),
                });
            }
        };
        let st = self.rig.status()?;
        let result = self.rounds(&k0, &st);
        // Whatever happened: no excitation, the test reference off.
        let _ = self.rig.stop_excite();
        let _ = self.rig.reference(Reference::Hold { value_rad: self.r0 });
        let (rounds, best) = match result {
            Ok(v) => v,
            Err(e) => {
                let _ = self.rig.revert(k0_id);
                return Err(e.into());
            }
        };
        let j_start = rounds.first().map_or(f64::NAN, |r| r.j0);
        let (kept, final_k, j_end) = match best {
            Some((k, j)) => match self.rig.keep() {
                Ok(()) => (true, k, j),
                Err(e) => {
                    self.say(format!("keeping the final set failed ({e}): back on K0"));
                    let _ = self.rig.revert(k0_id);
                    (false, k0.clone(), j_start)
                }
            },
            None => {
                // Back to K0 if a trial left anything else running.
                if self.rig.status()?.gain_id != k0_id {
                    self.rig.revert(k0_id)?;
                }
                (false, k0.clone(), j_start)
            }
        };
        Ok(Report {
            kept,
            falls: self.rig.falls(),
            k0,
            final_k,
            j_start,
            j_end,
            rounds,
            refused: None,
        })
    }

    /// The rounds; the best set found with its J (None: K0 stays).
    #[allow(clippy::type_complexity)]
    fn rounds(
        &mut self,
        k0: &[f64],
        st: &crate::rig::RigStatus,
    ) -> Result<(Vec<Round>, Option<(Vec<f64>, f64)>), RigError> {
        let mut rounds = Vec::new();
        let mut best: Option<(Vec<f64>, f64)> = None;
        let mut running = k0.to_vec();
        for n in 1..=self.o.rounds {
            let falls_before = self.rig.falls();
            let round = match self.round(n, k0, &running, st) {
                Ok(r) => r,
                // The daemon said no to a step (a disarm, its own checks): a refusal with
                // its reason, and the end of the run.
                Err(RigError::Refused { what, why }) => {
                    let mut r = Round::new(f64::NAN);
                    r.reason = if self.rig.falls() > falls_before {
                        format!("the robot fell in round {n}: {what} refused: {why}")
                    } else {
                        format!("{what} refused: {why}")
                    };
                    rounds.push(r);
                    break;
                }
                Err(e) => return Err(e),
            };
            let go_on = round.verdict == Verdict::Kept;
            if go_on {
                best = Some((round.k.clone(), round.j1));
                running = round.k.clone();
            } else if let Some((k, _)) = &best {
                // A failed round after a kept one: back to the best set, still on trial.
                if round.verdict == Verdict::Reverted {
                    let k = k.clone();
                    self.rig.trial(&k)?;
                }
            }
            rounds.push(round);
            if !go_on || self.rig.falls() > 0 {
                break;
            }
        }
        Ok((rounds, best))
    }

    fn round(
        &mut self,
        n: u32,
        k0: &[f64],
        running: &[f64],
        st: &crate::rig::RigStatus,
    ) -> Result<Round, RigError> {
        let dt = self.dt_s;
        // Baseline.
        self.say(format!("round {n}: baseline, {} s", self.o.window_s));
        let falls_before = self.rig.falls();
        let base = self.window(&mut |_| Watch::Continue)?;
        let b = self.figures(&base);
        let mut round = Round::new(b.j);
        round.phase_s[0] = base.len() as f64 * dt;
        // A trip on the baseline's last tick shows only in the supervisor's count.
        if self.rig.falls() > falls_before {
            round.reason =
                "the robot fell during the baseline, on the running gains, before any excitation"
                    .into();
            return Ok(round);
        }
        if base.iter().any(|x| !x.has(flags::ARMED)) {
            round.reason = "disarmed during the baseline".into();
            return Ok(round);
        }
        self.rig.reference(Reference::Hold { value_rad: self.r0 })?;

        // Amplitude ramp.
        // The ramp's bound: half the fall limit (the issue's), or sooner, a swing grown to
        // RAMP_SWING_FACTOR × the baseline's: by the time |θ| is at half the limit a
        // marginal robot has the speed to fall after the excitation stops.
        let half_fall =
            (0.5 * st.fall_rad).min(RAMP_SWING_FACTOR * b.theta_max_rad.max(1f64.to_radians()));
        let cap = st.excite_max_v;
        let mut a = self.o.amplitude_start_v.min(cap);
        let mut previous: Option<f64> = None;
        let mut ramp_s = 0.0;
        let chosen;
        let mut ramp_window: Vec<StateSample> = Vec::new();
        // What the round needs after the ramp: one record and the trial.
        let after_ramp = self.o.record_s + self.o.window_s;
        loop {
            if let Some(fixed) = self.o.amplitude_v {
                chosen = fixed.min(cap);
                break;
            }
            if round.phase_s[0] + ramp_s + self.o.ramp_step_s + after_ramp > self.o.round_budget_s {
                // Out of time: the last amplitude that did not hit a bound.
                chosen = previous.unwrap_or(a);
                self.say(format!(
                    "round {n}: the round's {} s leave no time for another ramp step: {chosen:.2} V",
                    self.o.round_budget_s
                ));
                break;
            }
            self.say(format!("round {n}: amplitude ramp, {a:.2} V"));
            self.rig
                .excite(self.o.signal.with_amplitude(a), self.o.ramp_step_s)?;
            let theta_hit = std::cell::Cell::new(false);
            let mut saturated = 0u32;
            let s = self.rig.run(ticks(self.o.ramp_step_s, dt), &mut |x| {
                // Saturated for a few ticks in a row: the loop has no authority left to
                // catch a larger swing (a robot at its voltage limit falls after the
                // excitation stops, not during it).
                saturated = if x.has(flags::SATURATED) {
                    saturated + 1
                } else {
                    0
                };
                if x.x[1].abs() >= half_fall
                    || swing(x) >= 0.5 * st.fall_rad
                    || saturated >= RAMP_SATURATED_TICKS
                {
                    theta_hit.set(true);
                    Watch::Stop
                } else {
                    Watch::Continue
                }
            })?;
            ramp_s += s.len() as f64 * dt;
            if theta_hit.get() {
                self.rig.stop_excite()?;
                ramp_s += self.settle(3.0)?;
                if self.rig.falls() > falls_before {
                    round.phase_s[1] = ramp_s;
                    round.amplitude_v = a;
                    round.reason = format!(
                        "the robot fell after the amplitude ramp stopped at {a:.2} V (|θ| at its bound or u saturated)"
                    );
                    return Ok(round);
                }
                // One step back, from the first step too: below the start.
                chosen = previous.unwrap_or(a / self.o.amplitude_factor);
                self.say(format!(
                    "round {n}: |θ| reached its bound or u saturated at {a:.2} V: backing off to {chosen:.2} V"
                ));
                break;
            }
            // The sliding window: this step and the one before.
            let keep_from = ramp_window
                .len()
                .saturating_sub(ticks(self.o.ramp_step_s, dt) as usize);
            ramp_window.drain(..keep_from);
            ramp_window.extend_from_slice(&s);
            // Identifiable: well conditioned, and the input mostly the excitation rather
            // than the running law (the balance jitter alone makes a well-conditioned
            // regressor, from data that say little: friction dominates them).
            let identifies = identify::identify(&ramp_window, dt, st.friction_b, &self.o.nominal)
                .map(|f| f.identified)
                .is_ok_and(|m| {
                    m.condition <= self.o.condition_max && m.fit_residual >= RAMP_MIN_FIT_RESIDUAL
                });
            if identifies {
                chosen = previous.map_or(a, |p| p.max(self.o.amplitude_start_v));
                break;
            }
            if a >= cap {
                chosen = a;
                break;
            }
            previous = Some(a);
            a = (a * self.o.amplitude_factor).min(cap);
        }
        let amp = chosen;
        round.phase_s[1] = ramp_s;

        // Excite and record; a record cut short by |θ| at half the fall limit is taken
        // again once, at a lower amplitude, after the robot settled, for what the round's
        // budget leaves after the trial.
        let mut amp = amp;
        let mut record = Vec::new();
        // A ramp that ended in a settle may have eaten into the first record's time.
        let spent = round.phase_s[0] + round.phase_s[1];
        let mut record_s = (self.o.round_budget_s - spent - self.o.window_s)
            .min(self.o.record_s)
            .max(MIN_RECORD_S.min(self.o.record_s));
        for attempt in 0..2 {
            self.say(format!(
                "round {n}: excite and record, {amp:.2} V for {record_s:.1} s"
            ));
            self.rig
                .excite(self.o.signal.with_amplitude(amp), record_s)?;
            let mut saturated = 0u32;
            record = self.rig.run(ticks(record_s, dt), &mut |x| {
                saturated = if x.has(flags::SATURATED) {
                    saturated + 1
                } else {
                    0
                };
                if x.x[1].abs() >= half_fall
                    || swing(x) >= 0.5 * st.fall_rad
                    || saturated >= RAMP_SATURATED_TICKS
                {
                    Watch::Stop
                } else {
                    Watch::Continue
                }
            })?;
            self.rig.stop_excite()?;
            round.phase_s[2] += record.len() as f64 * dt;
            let whole = record.len() as u64 >= ticks(record_s, dt);
            if whole || attempt == 1 || self.rig.falls() > 0 {
                break;
            }
            // The settle too keeps within the budget: what it leaves is the second record's.
            let spent: f64 = round.phase_s[..3].iter().sum();
            round.phase_s[2] += self.settle(self.o.round_budget_s - spent - self.o.window_s)?;
            let spent: f64 = round.phase_s[..3].iter().sum();
            let left = self.o.round_budget_s - spent - self.o.window_s;
            if left < MIN_RECORD_S {
                self.say(format!(
                    "round {n}: the record was cut short and the round's {} s leave {left:.1} s: no second record",
                    self.o.round_budget_s
                ));
                break;
            }
            record_s = left.min(self.o.record_s);
            amp /= self.o.amplitude_factor;
        }
        round.amplitude_v = amp;
        if self.rig.falls() > 0 {
            round.reason = "the robot fell during the excitation".into();
            return Ok(round);
        }

        // Identify and design.
        // A record too short to identify (cut at the swing bound: a robot the running gain
        // leaves swinging) falls back on the baseline: its test reference's steps excite
        // the plant through r, which the law does not compute from x (`bench autotune`
        // seeds 1–3: 3 robots of 126 more kept on lqr:4, none on bessel:0.6 changed).
        let fit = match identify::identify(&record, dt, st.friction_b, &self.o.nominal) {
            Err(e @ IdentifyError::TooShort { .. }) => {
                match identify::identify(&base, dt, st.friction_b, &self.o.nominal) {
                    Ok(f) => {
                        self.say(format!(
                            "round {n}: the record does not identify ({e}): identifying on the baseline"
                        ));
                        record = base;
                        round.identified_on = IdentifiedOn::Baseline;
                        Ok(f)
                    }
                    Err(_) => Err(e),
                }
            }
            other => other,
        };
        let fit = match fit {
            Ok(f) => f,
            Err(e) => {
                round.reason = format!("identification: {e}");
                return Ok(round);
            }
        };
        let id = &fit.identified;
        round.samples = id.samples;
        round.fit_residual = id.fit_residual;
        round.condition = id.condition;
        round.model_distance = identify::distance(&id.model, &self.o.nominal);
        let k = match self.o.target.design(&id.model) {
            Ok(k) => k,
            Err(e) => {
                round.reason = format!("design on the identified model: {e}");
                return Ok(round);
            }
        };
        round.k = k.clone();
        if let Ok(p) = closed_loop(&self.o.target, &id.model, &k) {
            round.poles = p;
        }
        round.j0_predicted = predicted_j(&self.o, &id.model, running, dt);
        round.j1_predicted = predicted_j(&self.o, &id.model, &k, dt);

        // Gates.
        let predicted = (round.j0_predicted, round.j1_predicted);
        if let Some(why) = self.gates(&fit, &record, k0, predicted, &k) {
            self.say(format!("round {n}: refused: {why}"));
            round.reason = why;
            return Ok(round);
        }

        // Trial.
        self.say(format!("round {n}: trial of K = {}", fmt_k(&k)));
        match self.rig.trial(&k) {
            Ok(_) => {}
            // The daemon's own checks (on `[model]`) have the last word.
            Err(RigError::Refused { why, .. }) => {
                round.reason = format!("the daemon refused the trial: {why}");
                self.say(format!("round {n}: refused: {}", round.reason));
                return Ok(round);
            }
            Err(e) => return Err(e),
        }
        let grace = ticks(TRIAL_GRACE_S, dt) as usize;
        let (th_bound, u_bound) = (2.0 * b.theta_max_rad, 2.0 * b.u_rms_v);
        let why = std::cell::RefCell::new(None::<String>);
        let (mut seen, mut u_sq, mut sat) = (0usize, 0.0, 0usize);
        let trial = self.window(&mut |x| {
            seen += 1;
            u_sq += x.u_v * x.u_v;
            sat += x.has(flags::SATURATED) as usize;
            if seen <= grace {
                return Watch::Continue;
            }
            let rms = (u_sq / seen as f64).sqrt();
            let reason = if x.has(flags::TRIAL_REVERTED) || !x.has(flags::ARMED) {
                Some("the daemon ended the trial (its trial bounds or the supervisor)".into())
            } else if x.x[1].abs() > th_bound {
                Some(format!(
                    "|θ| = {:.1}° passed 2× the baseline's {:.1}°",
                    x.x[1].abs().to_degrees(),
                    b.theta_max_rad.to_degrees()
                ))
            } else if rms > u_bound {
                Some(format!(
                    "u RMS {rms:.2} V passed 2× the baseline's {:.2} V",
                    b.u_rms_v
                ))
            } else if sat as f64 / seen as f64 > 0.05 {
                Some(format!(
                    "saturated {:.0} % of the trial",
                    100.0 * sat as f64 / seen as f64
                ))
            } else {
                None
            };
            match reason {
                Some(r) => {
                    *why.borrow_mut() = Some(r);
                    Watch::Stop
                }
                None => Watch::Continue,
            }
        })?;
        round.phase_s[3] = trial.len() as f64 * dt;
        let t = self.figures(&trial);
        if let Some(r) = why.into_inner() {
            round.j1 = t.j;
            round.verdict = Verdict::Reverted;
            round.reason = r;
            return Ok(round);
        }
        round.j1 = t.j;
        if t.j <= b.j * (1.0 - MIN_IMPROVEMENT) {
            round.verdict = Verdict::Kept;
            round.reason = format!("J {:.4} → {:.4} ({:+.1} %)", b.j, t.j, pct(t.j, b.j));
        } else {
            round.verdict = Verdict::Reverted;
            round.reason = format!(
                "J {:.4} → {:.4} ({:+.1} %): not 2 % lower",
                b.j,
                t.j,
                pct(t.j, b.j)
            );
        }
        self.say(format!(
            "round {n}: {} ({})",
            round.verdict.as_str(),
            round.reason
        ));
        Ok(round)
    }

    /// The gates before a trial: a reason to refuse, or none.
    /// `predicted` is J of the running set and of K on the identified model.
    fn gates(
        &self,
        fit: &Fit,
        record: &[StateSample],
        k0: &[f64],
        (j0p, j1p): (f64, f64),
        k: &[f64],
    ) -> Option<String> {
        let id = &fit.identified;
        if id.fit_residual < poise_control::dd::RUNNING_FIT_MAX_RESIDUAL {
            return Some(format!(
                "the data show only the running controller (fit residual {:.3})",
                id.fit_residual
            ));
        }
        if id.condition > 10.0 * self.o.condition_max {
            return Some(format!(
                "the data do not identify the model (condition {:.0})",
                id.condition
            ));
        }
        match self.o.target.spectral_radius(&id.model, k) {
            Ok(r) if r <= MAX_POLE_RADIUS => {}
            Ok(r) => {
                return Some(format!(
                    "closed-loop |z| = {r:.4} on the identified model (at most {MAX_POLE_RADIUS})"
                ));
            }
            Err(e) => return Some(format!("closed loop: {e}")),
        }
        let step = relative_step(k, k0);
        if step > self.o.max_step {
            return Some(format!(
                "‖K − K0‖/‖K0‖ = {step:.2} is above --max-step {}",
                self.o.max_step
            ));
        }
        match fit.jackknife(record, self.o.jackknife_parts) {
            Ok(models) => {
                for (i, m) in models.iter().enumerate() {
                    match self.o.target.spectral_radius(&m.model, k) {
                        Ok(r) if r < 1.0 => {}
                        Ok(r) => {
                            return Some(format!(
                                "not robust: unstable (|z| = {r:.4}) on the model identified without part {} of {}",
                                i + 1,
                                models.len()
                            ));
                        }
                        Err(e) => return Some(format!("robustness: {e}")),
                    }
                }
            }
            Err(e) => return Some(format!("robustness: {e}")),
        }
        if j1p.is_finite() && j0p.is_finite() && j1p > j0p * (1.0 - 0.5 * MIN_IMPROVEMENT) {
            return Some(format!(
                "the identified model predicts no gain (J {j0p:.4} → {j1p:.4})"
            ));
        }
        None
    }
}

/// J of gains `k` on the model `m`, over one window of the test reference from rest.
pub fn predicted_j(o: &Options, m: &DiscreteStateSpace, k: &[f64], dt_s: f64) -> f64 {
    let w = o.target.weights();
    let r = if o.test_amplitude_rad > 0.0 {
        Reference::Square {
            offset_rad: 0.0,
            amplitude_rad: o.test_amplitude_rad,
            period_s: o.test_period_s,
        }
    } else {
        return f64::NAN;
    };
    let n = ticks(o.window_s, dt_s);
    let mut x = [0.0f64; 4];
    let mut x_int = 0.0;
    let mut j = 0.0;
    for i in 0..n {
        let rr = r.at(i as f64 * dt_s);
        let e = [x[0] - rr, x[1], x[2], x[3]];
        let mut u = -(0..4).map(|c| k[c] * e[c]).sum::<f64>();
        if k.len() > 4 {
            u -= k[4] * x_int;
        }
        j += w.q_phi * e[0] * e[0] + w.q_int * x_int * x_int + w.r * u * u;
        x_int += dt_s * e[0];
        let mut nx = [0.0; 4];
        for (row, v) in nx.iter_mut().enumerate() {
            *v = (0..4).map(|c| m.a[(row, c)] * x[c]).sum::<f64>() + m.b[(row, 0)] * u;
        }
        x = nx;
        if !x.iter().all(|v| v.is_finite() && v.abs() < 1e6) {
            return f64::INFINITY;
        }
    }
    j / n as f64
}

fn closed_loop(
    t: &Target,
    m: &DiscreteStateSpace,
    k: &[f64],
) -> poise_control::Result<Vec<[f64; 2]>> {
    let model = if t.integral {
        poise_control::integral::augment_integral_discrete(m)?
    } else {
        m.clone()
    };
    let kk = nalgebra::DMatrix::from_row_slice(1, k.len(), k);
    Ok(model
        .closed_loop_poles(&kk)?
        .iter()
        .map(|p| [p.re, p.im])
        .collect())
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (a - b) / b
}

/// Gains as the progress line prints them.
pub fn fmt_k(k: &[f64]) -> String {
    let v: Vec<String> = k.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", v.join(", "))
}
