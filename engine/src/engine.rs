//! The tick. `Engine::tick` is everything one period does, in DESIGN.md's order: read the
//! driver, take what the mailbox holds, step the controller under the supervisor, write the
//! command, publish the sample. It allocates nothing, takes no lock and blocks only in the
//! driver: new objects arrive boxed through a lock-free queue and old ones leave the same
//! way, to be dropped on the service thread. A controller switch is bumpless by transfer:
//! the new law starts from the old one's u at the switch tick and the gap fades out. The
//! controller is `reset` when switched in and on every tick while disarmed, so a
//! controller with state (an integrator) holds it at its start while the motors are off
//! and starts from there on the tick that arms.

use crate::driver::Driver;
use crate::excite::{EndCause, Excitation};
use crate::supervisor::{ControllerOutput, Limits, Supervisor, Transition};
use crossbeam_queue::ArrayQueue;
use poise_control::Reference;
use poise_ipc::{GainSource, StateSample, state_flags as flags};
use poise_plugin::{PoiseGains, PoiseStepInput, PoiseStepReport, StepFault};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Per-tick factor of the bumpless-transfer offset after a controller switch: e^(−1/10),
/// a time constant of 10 ticks (0.1 s at 100 Hz), under 1 % after 50.
pub const TRANSFER_FADE: f64 = 0.904_837_418_035_959_6;

/// A controller instance as the tick sees it (a loaded plugin, or an in-process law).
pub trait Stepper: Send {
    /// Bumpless start from the current state.
    fn reset(&mut self, x: &[f64; 4], r_rad: f64) -> Result<(), StepFault>;
    /// One tick: the command u \[V\] for `input` under `gains`.
    fn step(&mut self, input: &PoiseStepInput, gains: &PoiseGains) -> Result<f64, StepFault>;
    /// What the last `step` computed (its output before its own compensation, the integral
    /// state it used); unknown (NaN) unless the controller reports it.
    fn report(&mut self) -> PoiseStepReport {
        PoiseStepReport::UNKNOWN
    }
}

/// A controller instance with the identity published in every sample.
pub struct ControllerSlot {
    /// The controller itself.
    pub stepper: Box<dyn Stepper>,
    /// Its id, published in every sample.
    pub id: u32,
    /// Its name (the plugin's).
    pub name: String,
}

/// A gain set on its way to (or from) the tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainSlot {
    /// The gain values and their id.
    pub gains: PoiseGains,
    /// Where the set came from.
    pub source: GainSource,
}

/// Trial-swap bounds: revert when |θ| or |u| passes them before `ticks` have elapsed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    /// Ticks the trial runs before it concludes.
    pub ticks: u64,
    /// Revert when |θ| passes this \[rad\].
    pub theta_max_rad: f64,
    /// Revert when |u| passes this \[V\].
    pub u_max_v: f64,
    /// Kept only when confirmed (`Command::KeepTrial`) within `ticks`; otherwise, and
    /// when the lease lapses, reverted. A plain trial is kept when its ticks are up.
    pub confirm: bool,
}

/// The tuning lease: one process at a time may excite and run confirm-trials, and what it
/// started ends by itself when it stops renewing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lease {
    /// The holder's pid (0 when the sender could not be named).
    pub holder_pid: u32,
    /// The last tick the lease covers.
    pub expires_tick: u64,
}

/// What the service thread sends to the tick.
pub enum Command {
    /// Run a new gain set from this tick on, on trial if `trial` is set.
    SetGains {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// The new set.
        gains: Box<GainSlot>,
        /// Trial bounds: revert to the running set when passed.
        trial: Option<TrialSpec>,
    },
    /// Switch to a new controller and its gains (bumpless).
    SwitchController {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// The new controller, created and reset off the real-time thread.
        controller: Box<ControllerSlot>,
        /// Its gains.
        gains: Box<GainSlot>,
    },
    /// Ask the supervisor to arm.
    Arm {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
    },
    /// Ask the supervisor to disarm.
    Disarm {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
    },
    /// A new reference r(t), its time starting at this tick.
    SetReference {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// The new reference.
        reference: Reference,
    },
    /// New supervisor limits.
    SetLimits {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// The new limits.
        limits: Limits,
    },
    /// Start an excitation (ending the one running, if any), built off the real-time
    /// thread.
    Excite {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// The excitation.
        excitation: Box<Excitation>,
    },
    /// End the excitation running, if any.
    StopExcite {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
    },
    /// Take or renew the tuning lease for `ticks` from this tick on; 0 gives it up.
    Lease {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
        /// Who holds it.
        holder_pid: u32,
        /// How long it lasts unless renewed.
        ticks: u64,
    },
    /// Keep the gain set on trial (a confirm-trial ends only this way, or reverted).
    KeepTrial {
        /// The service's request number, echoed in `Event::Applied`.
        request: u64,
    },
}

/// Something retired by the tick, to be dropped off the real-time thread.
pub enum Retired {
    /// A gain set no longer in use.
    Gains(Box<GainSlot>),
    /// A controller no longer in use.
    Controller(Box<ControllerSlot>),
    /// An excitation that ended.
    Excitation(Box<Excitation>),
}

/// Why a trial ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrialOutcome {
    /// The trial ran its ticks within bounds: the set stays.
    Kept,
    /// |θ| passed the trial's bound: reverted.
    RevertedTheta {
        /// θ at the revert \[deg\].
        theta_deg: f64,
    },
    /// |u| passed the trial's bound: reverted.
    RevertedU {
        /// u at the revert \[V\].
        u_v: f64,
    },
    /// A confirm-trial's ticks ran out unconfirmed: reverted.
    Unconfirmed,
    /// The lease a confirm-trial ran under lapsed: reverted.
    LeaseLapsed,
}

/// What the tick reports back.
// Boxing the large statistics variant would allocate on the tick; the queue is sized once.
#[allow(clippy::large_enum_variant)]
pub enum Event {
    /// A command took effect at `tick`.
    Applied {
        /// The command's request number.
        request: u64,
        /// The tick it took effect at.
        tick: u64,
        /// The gain set running after it.
        gain_id: u64,
        /// The controller running after it.
        controller_id: u32,
        /// Controller switch: the applied u minus what the old controller would have
        /// applied at this tick \[V\] (0 for other commands).
        u_step_v: f64,
        /// Controller switch: the gap between the old and the new law at this tick, carried
        /// as an offset on u that fades out (bumpless transfer) \[V\].
        transfer_v: f64,
    },
    /// The supervisor armed, disarmed or refused to arm.
    Supervisor(Transition),
    /// A trial ended, kept or reverted.
    TrialEnded {
        /// The set on trial.
        gain_id: u64,
        /// The set running from the next tick on (the tried one if kept).
        restored_gain_id: u64,
        /// The tick the trial ended.
        tick: u64,
        /// Kept or why reverted.
        outcome: TrialOutcome,
    },
    /// An object to drop off the real-time thread.
    Retired(Retired),
    /// Loop statistics, about once a second.
    Stats(poise_ipc::LoopStats),
    /// The excitation ended (not for a new one replacing it).
    ExcitationEnded {
        /// The last tick it ran.
        tick: u64,
        /// Why.
        cause: EndCause,
    },
    /// The tuning lease lapsed unrenewed, or was given up.
    LeaseLapsed {
        /// The tick it lapsed.
        tick: u64,
        /// Its holder.
        holder_pid: u32,
    },
    /// The controller faulted (first tick of a run of faults), with why.
    Fault {
        /// The first faulting tick.
        tick: u64,
        /// What the plugin reported.
        fault: StepFault,
    },
}

/// Where the samples go (shared memory in the daemon, memory in tests and experiments).
pub trait SampleSink {
    /// Take one tick's sample (called on the real-time thread: no blocking).
    fn publish(&mut self, sample: &StateSample);
}

/// Queues between the tick and the service thread, and the flags both read.
pub struct Mailbox {
    /// Service thread → tick.
    pub commands: ArrayQueue<Command>,
    /// Tick → service thread.
    pub events: ArrayQueue<Event>,
    /// Set to stop the runners after the current tick.
    pub shutdown: AtomicBool,
    /// CLOCK_MONOTONIC of the last completed tick \[ns\]; the watchdog reads it.
    pub heartbeat_ns: AtomicU64,
    /// The last completed tick number.
    pub last_tick: AtomicU64,
    /// The last sample's state, reference, command and flags, for status displays.
    pub latest: Latest,
    /// The thread waiting for commands to be acknowledged (the service thread registers
    /// itself): the tick unparks it after a tick that applied one, so a reply leaves as
    /// soon as that tick ends rather than at the waiter's next poll.
    pub acknowledged: std::sync::OnceLock<std::thread::Thread>,
    /// Where the tick is in taking commands: 2·t + 1 while tick t pops them, 2·t + 2 once
    /// it has (0 before the first tick). [`Mailbox::push_for_next_tick`] reads it on both
    /// sides of a push to know, without waiting, which tick will take the command.
    taking: AtomicU64,
}

/// The last tick's figures, each in its own atomic (f64 as bits), written by the tick
/// and read by status displays. Fields are read one by one, so a snapshot may mix two
/// adjacent ticks: good enough for a display, not for control.
#[derive(Debug, Default)]
pub struct Latest {
    phi: AtomicU64,
    theta: AtomicU64,
    phi_dot: AtomicU64,
    theta_dot: AtomicU64,
    r: AtomicU64,
    u: AtomicU64,
    flags: AtomicU32,
}

/// A copy of [`Latest`] as plain values.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LatestSnapshot {
    /// State estimate \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub x: [f64; 4],
    /// Reference r \[rad\].
    pub r_rad: f64,
    /// Applied motor command u \[V\].
    pub u_v: f64,
    /// Supervisor flags (`poise_ipc::state_flags`).
    pub flags: u32,
}

impl Latest {
    /// Store one tick's figures.
    pub fn store(&self, s: &LatestSnapshot) {
        let put = |slot: &AtomicU64, v: f64| slot.store(v.to_bits(), Ordering::Relaxed);
        put(&self.phi, s.x[0]);
        put(&self.theta, s.x[1]);
        put(&self.phi_dot, s.x[2]);
        put(&self.theta_dot, s.x[3]);
        put(&self.r, s.r_rad);
        put(&self.u, s.u_v);
        self.flags.store(s.flags, Ordering::Relaxed);
    }

    /// The figures last stored.
    pub fn snapshot(&self) -> LatestSnapshot {
        let get = |slot: &AtomicU64| f64::from_bits(slot.load(Ordering::Acquire));
        LatestSnapshot {
            x: [
                get(&self.phi),
                get(&self.theta),
                get(&self.phi_dot),
                get(&self.theta_dot),
            ],
            r_rad: get(&self.r),
            u_v: get(&self.u),
            flags: self.flags.load(Ordering::Acquire),
        }
    }
}

impl Mailbox {
    /// An empty mailbox with its queues allocated.
    pub fn new() -> Arc<Self> {
        Arc::new(Self {
            commands: ArrayQueue::new(64),
            // Deep enough for a burst of swaps plus a second of statistics.
            events: ArrayQueue::new(1024),
            shutdown: AtomicBool::new(false),
            heartbeat_ns: AtomicU64::new(0),
            last_tick: AtomicU64::new(0),
            latest: Default::default(),
            acknowledged: std::sync::OnceLock::new(),
            taking: AtomicU64::new(0),
        })
    }

    /// Push `cmd`, and return the tick that will take it when that is certain: `None`
    /// when the push raced with a tick taking its commands (a window of a few µs per
    /// period; the caller then waits for the acknowledgement instead).
    ///
    /// Certain because the reads before and after the push see the same finished tick
    /// t − 1: that tick's pops all ended before the push, and tick t's pops start after
    /// its fence, which the SeqCst order puts after this push's.
    pub fn push_for_next_tick(&self, cmd: Command) -> Result<Option<u64>, Command> {
        let before = self.taking.load(Ordering::SeqCst);
        self.commands.push(cmd)?;
        std::sync::atomic::fence(Ordering::SeqCst);
        let after = self.taking.load(Ordering::SeqCst);
        Ok((before == after && before.is_multiple_of(2)).then_some(before / 2))
    }
}

struct Trial {
    spec: TrialSpec,
    started_tick: u64,
    previous: Box<GainSlot>,
}

/// Everything the tick owns.
pub struct Engine {
    mailbox: Arc<Mailbox>,
    driver: Box<dyn Driver>,
    controller: Box<ControllerSlot>,
    gains: Box<GainSlot>,
    trial: Option<Trial>,
    supervisor: Supervisor,
    reference: Reference,
    reference_t0_tick: u64,
    dt_s: f64,
    tick: u64,
    excitation: Option<Box<Excitation>>,
    lease: Option<Lease>,
    stats: crate::stats::LoopStatsAcc,
    /// A switch applied at this tick: its request and the old controller's u at this tick.
    pending_switch: Option<(u64, f64)>,
    /// Bumpless transfer: offset on the controller's u \[V\], fading by `TRANSFER_FADE`.
    transfer_v: f64,
    /// Flags that belong to the next tick's sample (a trial reverted at this tick runs the
    /// previous set from the next one on: that is where GAINS_CHANGED goes).
    next_flags: u32,
    faulting: bool,
    /// Lockstep: virtual time, and no wall-clock figures in the samples (so runs with the
    /// same seed are byte-identical).
    virtual_clock: bool,
    /// Events that found the queue full, counted so the loss is visible.
    pub events_dropped: u64,
    /// This tick acknowledged a command: wake its waiter when the tick ends.
    wake_waiter: bool,
    /// A gain set taken from the queue behind another at the same tick: the next tick's.
    deferred: Option<Command>,
}

/// How the tick was woken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wake {
    /// Time of this tick \[ns\]: the real wake-up, or virtual time in lockstep.
    pub now_ns: u64,
    /// Wake-up minus deadline \[ns\] (0 in lockstep).
    pub latency_ns: i64,
    /// Deadlines missed since the previous tick.
    pub missed: u64,
}

/// What an engine is made of (see `build::build` for the usual way to make one).
pub struct EngineParts {
    /// The plant.
    pub driver: Box<dyn Driver>,
    /// The first controller.
    pub controller: Box<ControllerSlot>,
    /// Its gains.
    pub gains: GainSlot,
    /// Supervisor limits.
    pub limits: Limits,
    /// Ask to arm at the first tick.
    pub arm_at_start: bool,
    /// The period Δt \[s\].
    pub dt_s: f64,
    /// An excitation running from tick 0 (the lockstep `[sim] excitation_v`).
    pub excitation: Option<Excitation>,
    /// Lockstep: virtual time, no wall-clock figures in the samples.
    pub virtual_clock: bool,
    /// The reference r(t) in force from tick 0.
    pub reference: Reference,
}

impl Engine {
    /// An engine at tick 0, reading and reporting through `mailbox`.
    pub fn new(mailbox: Arc<Mailbox>, parts: EngineParts) -> Self {
        let mut supervisor = Supervisor::new(parts.limits);
        if parts.arm_at_start {
            supervisor.request_arm();
        }
        let excitation = parts.excitation.map(Box::new);
        Self {
            mailbox,
            driver: parts.driver,
            controller: parts.controller,
            gains: Box::new(parts.gains),
            trial: None,
            supervisor,
            reference: parts.reference,
            reference_t0_tick: 0,
            dt_s: parts.dt_s,
            tick: 0,
            excitation,
            lease: None,
            stats: crate::stats::LoopStatsAcc::new((parts.dt_s * 1e9).round() as u64),
            pending_switch: None,
            transfer_v: 0.0,
            next_flags: 0,
            faulting: false,
            virtual_clock: parts.virtual_clock,
            events_dropped: 0,
            wake_waiter: false,
            deferred: None,
        }
    }

    /// Ticks run so far.
    pub fn tick_count(&self) -> u64 {
        self.tick
    }

    /// Motors off, before the loop ends: the last command a plant sees is 0 V, disarmed.
    pub fn stop_motors(&mut self) {
        self.driver.write(0.0, false);
    }

    fn emit(&mut self, e: Event) {
        self.wake_waiter |= matches!(e, Event::Applied { .. });
        if let Err(e) = self.mailbox.events.push(e) {
            self.events_dropped += 1;
            // A retired object must still not be dropped here: leak it rather than free on
            // the real-time thread. The queue is sized so this does not happen in practice.
            if let Event::Retired(r) = e {
                std::mem::forget(r);
            }
        }
    }

    fn retire_gains(&mut self, old: Box<GainSlot>) {
        self.emit(Event::Retired(Retired::Gains(old)));
    }

    /// r(t) of this tick under the reference in force now.
    fn reference_now(&self) -> f64 {
        self.reference
            .at((self.tick - self.reference_t0_tick) as f64 * self.dt_s)
    }

    /// Take what the mailbox holds and apply it now.
    fn apply_commands(&mut self, x: &[f64; 4], flags_out: &mut u32) {
        // The protocol of `Mailbox::push_for_next_tick`: mark, fence, pop, mark.
        let t = self.tick;
        self.mailbox.taking.store(2 * t + 1, Ordering::SeqCst);
        std::sync::atomic::fence(Ordering::SeqCst);
        self.apply_queued(x, flags_out);
        self.mailbox.taking.store(2 * t + 2, Ordering::Release);
    }

    /// One gain set per tick: a second one waits in `deferred` for the next tick (and the
    /// queue behind it too), so every set runs at least one tick and is seen in the
    /// stream. The service counts on this when it replies ahead of the tick.
    fn apply_queued(&mut self, x: &[f64; 4], flags_out: &mut u32) {
        let mut set_applied = false;
        loop {
            let Some(cmd) = self.deferred.take().or_else(|| self.mailbox.commands.pop()) else {
                break;
            };
            if matches!(cmd, Command::SetGains { .. }) {
                if set_applied {
                    self.deferred = Some(cmd);
                    break;
                }
                set_applied = true;
            }
            match cmd {
                Command::SetGains {
                    request,
                    gains,
                    trial,
                } => {
                    let old = std::mem::replace(&mut self.gains, gains);
                    *flags_out |= flags::GAINS_CHANGED;
                    // A new set ends any trial in progress: the trial's fallback is retired;
                    // but a confirm-trial after a confirm-trial (a tuner's next round)
                    // keeps the first one's fallback, the set before the tuner began, and
                    // retires the set tried in between.
                    let mut old = Some(old);
                    let mut fallback = None;
                    if let Some(t) = self.trial.take() {
                        if t.spec.confirm && trial.is_some_and(|s| s.confirm) {
                            fallback = Some(t.previous);
                        } else {
                            self.retire_gains(t.previous);
                        }
                    }
                    match trial {
                        Some(spec) => {
                            let previous = match fallback {
                                Some(f) => {
                                    let tried = old.take().expect("set above");
                                    self.retire_gains(tried);
                                    f
                                }
                                None => old.take().expect("set above"),
                            };
                            self.trial = Some(Trial {
                                spec,
                                started_tick: self.tick,
                                previous,
                            })
                        }
                        None => {
                            if let Some(o) = old.take() {
                                self.retire_gains(o);
                            }
                        }
                    }
                    let (gain_id, controller_id) = (self.gains.gains.id, self.controller.id);
                    self.emit(Event::Applied {
                        request,
                        tick: self.tick,
                        gain_id,
                        controller_id,
                        u_step_v: 0.0,
                        transfer_v: 0.0,
                    });
                }
                Command::SwitchController {
                    request,
                    mut controller,
                    gains,
                } => {
                    // A reference set earlier in this batch already counts.
                    let r = self.reference_now();
                    // The old controller's last word: what it would command now, for the
                    // bumpless transfer (its state no longer matters, it retires).
                    let input = PoiseStepInput {
                        tick: self.tick,
                        dt_s: self.dt_s,
                        x: *x,
                        r_rad: r,
                    };
                    let u_old = self
                        .controller
                        .stepper
                        .step(&input, &self.gains.gains)
                        .unwrap_or(f64::NAN);
                    let fault = controller.stepper.reset(x, r).is_err();
                    let old_c = std::mem::replace(&mut self.controller, controller);
                    let old_g = std::mem::replace(&mut self.gains, gains);
                    if let Some(t) = self.trial.take() {
                        self.retire_gains(t.previous);
                    }
                    *flags_out |= flags::CONTROLLER_CHANGED | flags::GAINS_CHANGED;
                    if fault {
                        *flags_out |= flags::PLUGIN_FAULT;
                    }
                    self.emit(Event::Retired(Retired::Controller(old_c)));
                    self.retire_gains(old_g);
                    self.end_excitation(EndCause::ControllerSwitch);
                    // Acknowledged after this tick's step, with the step in u it caused.
                    self.pending_switch = Some((request, u_old));
                }
                Command::Arm { request } => {
                    self.supervisor.request_arm();
                    self.applied_plain(request);
                }
                Command::Disarm { request } => {
                    self.supervisor.request_disarm();
                    self.applied_plain(request);
                }
                Command::SetReference { request, reference } => {
                    self.reference = reference;
                    self.reference_t0_tick = self.tick;
                    self.applied_plain(request);
                }
                Command::SetLimits { request, limits } => {
                    self.supervisor.set_limits(limits);
                    self.applied_plain(request);
                }
                Command::Excite {
                    request,
                    excitation,
                } => {
                    if let Some(old) = self.excitation.replace(excitation) {
                        self.emit(Event::Retired(Retired::Excitation(old)));
                    }
                    self.applied_plain(request);
                }
                Command::StopExcite { request } => {
                    self.end_excitation(EndCause::Stopped);
                    self.applied_plain(request);
                }
                Command::Lease {
                    request,
                    holder_pid,
                    ticks,
                } => {
                    if ticks == 0 {
                        // Given up: what it held ends now, as if it had lapsed.
                        self.lease = None;
                        self.lease_ended(holder_pid, flags_out);
                    } else {
                        self.lease = Some(Lease {
                            holder_pid,
                            expires_tick: self.tick + ticks,
                        });
                    }
                    self.applied_plain(request);
                }
                Command::KeepTrial { request } => {
                    if self.trial.is_some() {
                        self.end_trial(TrialOutcome::Kept, flags_out);
                    }
                    self.applied_plain(request);
                }
            }
        }
    }

    /// End the excitation running, if any, and say why.
    fn end_excitation(&mut self, cause: EndCause) {
        if let Some(old) = self.excitation.take() {
            let tick = self.tick;
            self.emit(Event::ExcitationEnded { tick, cause });
            self.emit(Event::Retired(Retired::Excitation(old)));
        }
    }

    /// A lease that covers no more ticks lapses: what it held ends.
    fn check_lease(&mut self, flags_out: &mut u32) {
        let Some(lease) = self.lease else { return };
        if self.tick <= lease.expires_tick {
            return;
        }
        self.lease = None;
        self.lease_ended(lease.holder_pid, flags_out);
    }

    /// The lease of `holder_pid` lapsed or was given up: what it held ends.
    fn lease_ended(&mut self, holder_pid: u32, flags_out: &mut u32) {
        let tick = self.tick;
        self.emit(Event::LeaseLapsed { tick, holder_pid });
        if self.excitation.as_ref().is_some_and(|e| e.leased) {
            self.end_excitation(EndCause::LeaseLapsed);
        }
        if self.trial.as_ref().is_some_and(|t| t.spec.confirm) {
            self.end_trial(TrialOutcome::LeaseLapsed, flags_out);
        }
    }

    /// This tick's excitation \[V\], 0 when none runs; ends one whose time is up, or a
    /// request's at a disarm.
    fn excitation_now(&mut self) -> f64 {
        let armed = self.supervisor.armed();
        let Some(x) = &self.excitation else {
            return 0.0;
        };
        let end = if x.done() {
            Some(EndCause::Elapsed)
        } else if !armed && x.ends_at_disarm {
            Some(EndCause::Disarmed)
        } else {
            None
        };
        if let Some(cause) = end {
            self.end_excitation(cause);
            return 0.0;
        }
        match (&mut self.excitation, armed) {
            (Some(x), true) => x.next_v(),
            _ => 0.0,
        }
    }

    fn applied_plain(&mut self, request: u64) {
        let (gain_id, controller_id) = (self.gains.gains.id, self.controller.id);
        self.emit(Event::Applied {
            request,
            tick: self.tick,
            gain_id,
            controller_id,
            u_step_v: 0.0,
            transfer_v: 0.0,
        });
    }

    /// Check a running trial against its bounds; revert or conclude it.
    fn supervise_trial(&mut self, x: &[f64; 4], u_v: f64, flags_out: &mut u32) {
        let Some(t) = &self.trial else { return };
        let outcome = if x[1].abs() > t.spec.theta_max_rad {
            Some(TrialOutcome::RevertedTheta {
                theta_deg: x[1].to_degrees(),
            })
        } else if u_v.abs() > t.spec.u_max_v {
            Some(TrialOutcome::RevertedU { u_v })
        } else if self.tick >= t.started_tick + t.spec.ticks {
            Some(if t.spec.confirm {
                TrialOutcome::Unconfirmed
            } else {
                TrialOutcome::Kept
            })
        } else {
            None
        };
        match outcome {
            None => *flags_out |= flags::TRIAL_ACTIVE,
            Some(outcome) => self.end_trial(outcome, flags_out),
        }
    }

    /// End the trial running: keep its set, or revert to the one before.
    fn end_trial(&mut self, outcome: TrialOutcome, flags_out: &mut u32) {
        let Some(t) = self.trial.take() else { return };
        let tried_id = self.gains.gains.id;
        let restored_gain_id = if outcome == TrialOutcome::Kept {
            self.retire_gains(t.previous);
            tried_id
        } else {
            // Revert now: the next tick runs on the previous set again.
            let tried = std::mem::replace(&mut self.gains, t.previous);
            self.gains.source = GainSource::TrialRevert;
            self.retire_gains(tried);
            *flags_out |= flags::TRIAL_REVERTED;
            self.next_flags |= flags::GAINS_CHANGED;
            self.gains.gains.id
        };
        let tick = self.tick;
        self.emit(Event::TrialEnded {
            gain_id: tried_id,
            restored_gain_id,
            tick,
            outcome,
        });
    }

    /// One period. `wake` says when and how late we woke.
    pub fn tick(&mut self, wake: Wake, sink: &mut dyn SampleSink) {
        let reading = self.driver.read(self.tick);
        let x = reading.x;
        let mut f = std::mem::take(&mut self.next_flags);
        self.apply_commands(&x, &mut f);
        self.check_lease(&mut f);
        // After the commands: a reference applied at this tick shapes this tick's r.
        let r = self.reference_now();

        let input = PoiseStepInput {
            tick: self.tick,
            dt_s: self.dt_s,
            x,
            r_rad: r,
        };
        let t_compute = crate::rt::now_ns();
        // Disarmed (as of the last verdict), the controller is held at its bumpless start:
        // an integrator stays at 0 instead of winding up while the motors are off, and the
        // tick that arms steps it fresh from reset. A failing reset shows in the step.
        if !self.supervisor.armed() {
            let _ = self.controller.stepper.reset(&x, r);
        }
        let out = match self.controller.stepper.step(&input, &self.gains.gains) {
            Ok(u) => {
                self.faulting = false;
                ControllerOutput::Voltage(u)
            }
            // A NaN from the controller is the supervisor's "non-finite output" case.
            Err(StepFault::NonFinite(u)) => ControllerOutput::Voltage(u),
            Err(fault) => {
                if !self.faulting {
                    self.faulting = true;
                    let tick = self.tick;
                    self.emit(Event::Fault { tick, fault });
                }
                ControllerOutput::Fault
            }
        };
        let u_raw = match out {
            ControllerOutput::Voltage(u) => u,
            ControllerOutput::Fault => f64::NAN,
        };
        let e = self.excitation_now();
        if self.excitation.is_some() && self.supervisor.armed() {
            f |= flags::EXCITING;
        }
        // Bumpless transfer: at a switch the new law starts from the old one's u and the
        // gap fades out, so the switch itself puts no step on the motors.
        let mut u_old_v = f64::NAN;
        if let Some((_, u_old)) = self.pending_switch {
            u_old_v = u_old;
            self.transfer_v = if u_old.is_finite() && u_raw.is_finite() {
                u_old - u_raw
            } else {
                0.0
            };
        }
        let transfer_now = self.transfer_v;
        self.transfer_v *= TRANSFER_FADE;
        if self.transfer_v.abs() < 1e-6 || !u_raw.is_finite() {
            self.transfer_v = 0.0;
        }
        let with_e = match out {
            ControllerOutput::Voltage(u) => ControllerOutput::Voltage(u + transfer_now + e),
            fault => fault,
        };
        let v = self
            .supervisor
            .check(self.tick, &x, reading.age_ticks, with_e);
        if let Some(tr) = v.transition {
            self.emit(Event::Supervisor(tr));
        }
        let gain_id_used = self.gains.gains.id;
        self.supervise_trial(&x, v.u_v, &mut f);
        self.driver.write(v.u_v, v.armed);
        let compute_ns = if self.virtual_clock {
            0
        } else {
            crate::rt::now_ns().saturating_sub(t_compute)
        };

        if let Some((request, _)) = self.pending_switch.take() {
            // The step the switch put on the motors: u now against what the old controller
            // would have had the supervisor apply.
            let u_max = self.supervisor.limits().u_max_v;
            let old_applied = if v.armed {
                (u_old_v + e).clamp(-u_max, u_max)
            } else {
                0.0
            };
            let (tick, gain_id, controller_id) =
                (self.tick, self.gains.gains.id, self.controller.id);
            self.emit(Event::Applied {
                request,
                tick,
                gain_id,
                controller_id,
                u_step_v: v.u_v - old_applied,
                transfer_v: transfer_now,
            });
        }

        for (cond, bit) in [
            (v.armed, flags::ARMED),
            (v.saturated, flags::SATURATED),
            (v.fell, flags::FELL),
            (v.nonfinite, flags::NONFINITE_OUTPUT),
            (v.plugin_fault, flags::PLUGIN_FAULT),
            (v.stale, flags::STALE_SENSOR),
            (wake.missed > 0, flags::OVERRUN),
        ] {
            if cond {
                f |= bit;
            }
        }
        // A faulted step reports nothing of this tick.
        let report = if u_raw.is_finite() {
            self.controller.stepper.report()
        } else {
            PoiseStepReport::UNKNOWN
        };
        let sample = StateSample {
            tick: self.tick,
            time_ns: wake.now_ns,
            x,
            x_true: reading.x_true,
            r_rad: r,
            u_v: v.u_v,
            u_raw_v: u_raw,
            gain_id: gain_id_used,
            controller_id: self.controller.id,
            flags: f,
            wake_latency_ns: wake.latency_ns,
            compute_ns: compute_ns.min(u32::MAX as u64) as u32,
            excitation_v: e,
            _pad0: 0,
            enc_counts: reading.raw.encoder_counts,
            gyro_radps: reading.raw.gyro_radps,
            accel_lsb: reading.raw.accel_lsb,
            board_time_us: reading.raw.time_us,
            u_fb_v: report.u_fb_v,
            x_int: report.x_int,
        };
        sink.publish(&sample);

        if let Some(snap) = self.stats.record(
            self.tick,
            wake.now_ns,
            wake.latency_ns,
            compute_ns,
            wake.missed,
        ) {
            self.emit(Event::Stats(snap));
        }
        self.mailbox.latest.store(&LatestSnapshot {
            x,
            r_rad: r,
            u_v: v.u_v,
            flags: f,
        });
        self.mailbox.last_tick.store(self.tick, Ordering::Release);
        self.mailbox
            .heartbeat_ns
            .store(wake.now_ns, Ordering::Release);
        self.tick += 1;
        if std::mem::take(&mut self.wake_waiter)
            && let Some(waiter) = self.mailbox.acknowledged.get()
        {
            // A futex wake: no allocation, no lock.
            waiter.unpark();
        }
    }
}

#[cfg(test)]
mod tests {
    //! The tick against a fake plant whose state the test sets, and laws whose output it
    //! knows, so every figure below is computed by hand.

    use super::*;
    use crate::driver::Reading;
    use crate::supervisor::{ArmRefusal, DisarmCause};
    use std::sync::Mutex;

    /// What the fake plant shows the tick, and what the tick last wrote to it.
    #[derive(Debug, Clone, Copy)]
    struct Plant {
        x: [f64; 4],
        age_ticks: u32,
        u_v: f64,
        armed: bool,
    }

    struct FakeDriver(Arc<Mutex<Plant>>);

    impl Driver for FakeDriver {
        fn read(&mut self, _tick: u64) -> Reading {
            let p = self.0.lock().unwrap();
            Reading {
                x: p.x,
                x_true: p.x,
                age_ticks: p.age_ticks,
                raw: Default::default(),
            }
        }
        fn write(&mut self, u_v: f64, armed: bool) {
            let mut p = self.0.lock().unwrap();
            p.u_v = u_v;
            p.armed = armed;
        }
    }

    /// u = −K·(x − \[r, 0, 0, 0\]) with the gains the tick passes.
    struct Law;

    impl Stepper for Law {
        fn reset(&mut self, _x: &[f64; 4], _r: f64) -> Result<(), StepFault> {
            Ok(())
        }
        fn step(&mut self, i: &PoiseStepInput, g: &PoiseGains) -> Result<f64, StepFault> {
            let e = [i.x[0] - i.r_rad, i.x[1], i.x[2], i.x[3]];
            Ok(-(0..4).map(|j| g.values[j] * e[j]).sum::<f64>())
        }
    }

    /// A constant output, faulting on the ticks in `faults`.
    struct Constant {
        u_v: f64,
        faults: std::ops::Range<u64>,
    }

    impl Stepper for Constant {
        fn reset(&mut self, _x: &[f64; 4], _r: f64) -> Result<(), StepFault> {
            Ok(())
        }
        fn step(&mut self, i: &PoiseStepInput, _g: &PoiseGains) -> Result<f64, StepFault> {
            if self.faults.contains(&i.tick) {
                Err(StepFault::Status(poise_plugin::abi::POISE_STATUS_FAULT))
            } else {
                Ok(self.u_v)
            }
        }
    }

    const LIMITS: Limits = Limits {
        arm_max_rad: 0.087, // 5°
        fall_rad: 0.785,    // 45°
        u_max_v: 6.0,
        stale_ticks: 5,
    };

    struct Rig {
        engine: Engine,
        mailbox: Arc<Mailbox>,
        plant: Arc<Mutex<Plant>>,
        samples: Vec<StateSample>,
    }

    fn slot(stepper: Box<dyn Stepper>, id: u32) -> Box<ControllerSlot> {
        Box::new(ControllerSlot {
            stepper,
            id,
            name: format!("c{id}"),
        })
    }

    fn gains(id: u64, k: &[f64]) -> GainSlot {
        GainSlot {
            gains: PoiseGains::new(id, k).unwrap(),
            source: GainSource::Config,
        }
    }

    fn rig(stepper: Box<dyn Stepper>, k: &[f64], age_ticks: u32) -> Rig {
        let plant = Arc::new(Mutex::new(Plant {
            x: [0.0; 4],
            age_ticks,
            u_v: f64::NAN,
            armed: false,
        }));
        let mailbox = Mailbox::new();
        let engine = Engine::new(
            mailbox.clone(),
            EngineParts {
                driver: Box::new(FakeDriver(plant.clone())),
                controller: slot(stepper, 1),
                gains: gains(1, k),
                limits: LIMITS,
                arm_at_start: true,
                dt_s: 0.01,
                excitation: None,
                virtual_clock: true,
                reference: Reference::Hold { value_rad: 0.0 },
            },
        );
        Rig {
            engine,
            mailbox,
            plant,
            samples: Vec::new(),
        }
    }

    impl Rig {
        fn tick(&mut self) -> StateSample {
            let k = self.engine.tick_count();
            let wake = Wake {
                now_ns: k * 10_000_000,
                latency_ns: 0,
                missed: 0,
            };
            self.engine.tick(wake, &mut self.samples);
            *self.samples.last().unwrap()
        }
        fn set_x(&self, x: [f64; 4]) {
            self.plant.lock().unwrap().x = x;
        }
        fn events(&self) -> Vec<Event> {
            std::iter::from_fn(|| self.mailbox.events.pop()).collect()
        }
        fn send(&self, c: Command) {
            assert!(self.mailbox.commands.push(c).is_ok());
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn a_trial_swap_that_exceeds_its_u_bound_reverts_at_once() {
        // K₁ = −1 on φ: with φ = 0.5 rad the running set commands u = 0.5 V.
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.set_x([0.5, 0.0, 0.0, 0.0]);
        let s = r.tick();
        assert!(s.has(flags::ARMED));
        assert!(close(s.u_v, 0.5), "{}", s.u_v);
        r.events();

        // The trial set K₁ = −4 gives 2 V, past the trial's 1 V bound.
        r.send(Command::SetGains {
            request: 7,
            gains: Box::new(gains(2, &[-4.0, 0.0, 0.0, 0.0])),
            trial: Some(TrialSpec {
                ticks: 100,
                theta_max_rad: 0.2,
                u_max_v: 1.0,
                confirm: false,
            }),
        });
        let s = r.tick();
        assert_eq!(s.tick, 1);
        assert_eq!(s.gain_id, 2, "the tried set ran this tick");
        assert!(close(s.u_v, 2.0), "{}", s.u_v);
        assert!(s.has(flags::GAINS_CHANGED | flags::TRIAL_REVERTED));
        let ev = r.events();
        assert!(ev.iter().any(|e| matches!(
            e,
            Event::Applied {
                request: 7,
                tick: 1,
                gain_id: 2,
                ..
            }
        )));
        let ended: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                Event::TrialEnded {
                    gain_id,
                    restored_gain_id,
                    tick,
                    outcome,
                } => Some((*gain_id, *restored_gain_id, *tick, *outcome)),
                _ => None,
            })
            .collect();
        assert_eq!(ended, vec![(2, 1, 1, TrialOutcome::RevertedU { u_v: 2.0 })]);

        // From the next tick on the previous set runs again, marked as changed once.
        let s = r.tick();
        assert_eq!(s.gain_id, 1);
        assert!(close(s.u_v, 0.5), "{}", s.u_v);
        assert!(s.has(flags::GAINS_CHANGED));
        assert!(!s.has(flags::TRIAL_ACTIVE | flags::TRIAL_REVERTED));
        let s = r.tick();
        assert_eq!(s.flags & flags::GAINS_CHANGED, 0);
    }

    #[test]
    fn a_set_is_taken_by_the_tick_promised_at_its_push_and_a_second_by_the_next_tick() {
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.set_x([0.5, 0.0, 0.0, 0.0]);
        let set = |request, id, k1| Command::SetGains {
            request,
            gains: Box::new(gains(id, &[k1, 0.0, 0.0, 0.0])),
            trial: None,
        };
        let push = |r: &Rig, c| r.mailbox.push_for_next_tick(c).ok().flatten();
        // Before the first tick: tick 0 takes it.
        assert_eq!(push(&r, set(1, 2, -2.0)), Some(0));
        let s = r.tick();
        assert_eq!((s.tick, s.gain_id), (0, 2));
        assert!(close(s.u_v, 1.0), "{}", s.u_v);
        // Two sets before tick 1: both pushes name tick 1 as the first to see them, but a
        // tick takes one set; the second runs from tick 2 (the service adds the one).
        assert_eq!(push(&r, set(2, 3, -3.0)), Some(1));
        assert_eq!(push(&r, set(3, 4, -4.0)), Some(1));
        r.events();
        let s1 = r.tick();
        let s2 = r.tick();
        let s3 = r.tick();
        assert_eq!((s1.gain_id, s2.gain_id, s3.gain_id), (3, 4, 4));
        assert!(
            close(s1.u_v, 1.5) && close(s2.u_v, 2.0),
            "{} {}",
            s1.u_v,
            s2.u_v
        );
        assert!(s1.has(flags::GAINS_CHANGED) && s2.has(flags::GAINS_CHANGED));
        assert!(!s3.has(flags::GAINS_CHANGED));
        let applied: Vec<(u64, u64)> = r
            .events()
            .iter()
            .filter_map(|e| match e {
                Event::Applied { request, tick, .. } => Some((*request, *tick)),
                _ => None,
            })
            .collect();
        assert_eq!(applied, [(2, 1), (3, 2)]);
        // Between ticks the next push names the next tick again.
        assert_eq!(push(&r, set(4, 5, -1.0)), Some(4));
    }

    #[test]
    fn a_trial_within_its_bounds_is_kept_after_its_ticks() {
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.set_x([0.5, 0.0, 0.0, 0.0]);
        r.tick();
        r.send(Command::SetGains {
            request: 1,
            gains: Box::new(gains(2, &[-1.5, 0.0, 0.0, 0.0])),
            trial: Some(TrialSpec {
                ticks: 3,
                theta_max_rad: 0.2,
                u_max_v: 1.0,
                confirm: false,
            }),
        });
        for k in 1..4 {
            let s = r.tick();
            assert!(s.has(flags::TRIAL_ACTIVE), "tick {k}");
            assert!(close(s.u_v, 0.75));
        }
        let s = r.tick();
        assert_eq!(s.tick, 4);
        assert!(!s.has(flags::TRIAL_ACTIVE));
        assert!(r.events().iter().any(|e| matches!(
            e,
            Event::TrialEnded {
                gain_id: 2,
                restored_gain_id: 2,
                tick: 4,
                outcome: TrialOutcome::Kept
            }
        )));
        assert_eq!(r.tick().gain_id, 2);
    }

    #[test]
    fn a_controller_switch_is_bumpless_and_the_gap_fades_out() {
        let mut r = rig(
            Box::new(Constant {
                u_v: 2.0,
                faults: 0..0,
            }),
            &[0.0; 4],
            0,
        );
        assert!(close(r.tick().u_v, 2.0));
        r.send(Command::SwitchController {
            request: 3,
            controller: slot(
                Box::new(Constant {
                    u_v: -1.0,
                    faults: 0..0,
                }),
                2,
            ),
            gains: Box::new(gains(5, &[0.0; 4])),
        });
        // At the switch the new law's −1 V plus the 3 V gap: the motors still see 2 V.
        let s = r.tick();
        assert_eq!((s.controller_id, s.gain_id), (2, 5));
        assert!(s.has(flags::CONTROLLER_CHANGED | flags::GAINS_CHANGED));
        assert!(close(s.u_raw_v, -1.0));
        assert!(close(s.u_v, 2.0), "{}", s.u_v);
        let applied: Vec<_> = r
            .events()
            .into_iter()
            .filter_map(|e| match e {
                Event::Applied {
                    request: 3,
                    tick,
                    u_step_v,
                    transfer_v,
                    ..
                } => Some((tick, u_step_v, transfer_v)),
                _ => None,
            })
            .collect();
        assert_eq!(applied.len(), 1);
        let (tick, step, transfer) = applied[0];
        assert_eq!(tick, 1);
        assert!(step.abs() < 1e-12, "a {step} V step");
        assert!(close(transfer, 3.0));
        // Then the gap decays by e^(−1/10) per tick.
        let mut gap = 3.0;
        for _ in 0..50 {
            gap *= TRANSFER_FADE;
            let s = r.tick();
            assert!(
                (s.u_v - (-1.0 + gap)).abs() < 1e-9,
                "{} vs {}",
                s.u_v,
                -1.0 + gap
            );
        }
        assert!(
            gap < 0.03 * 1.0,
            "under 1 % of the 3 V gap after 50 ticks: {gap}"
        );
        // The offset is dropped once below 1 µV: the new law alone.
        for _ in 0..150 {
            r.tick();
        }
        assert_eq!(r.tick().u_v, -1.0);
    }

    /// A controller with state: u = ticks stepped since its last reset, × 0.1 V.
    struct Counter(u32);

    impl Stepper for Counter {
        fn reset(&mut self, _x: &[f64; 4], _r: f64) -> Result<(), StepFault> {
            self.0 = 0;
            Ok(())
        }
        fn step(&mut self, _i: &PoiseStepInput, _g: &PoiseGains) -> Result<f64, StepFault> {
            self.0 += 1;
            Ok(0.1 * (self.0 - 1) as f64)
        }
    }

    #[test]
    fn a_controller_is_reset_while_disarmed_and_runs_on_from_the_tick_that_arms() {
        let mut r = rig(Box::new(Counter(7)), &[0.0; 4], 0);
        // Tick 0 arms (requested at start): stepped fresh from reset.
        let s = r.tick();
        assert!(s.has(flags::ARMED));
        assert!(close(s.u_raw_v, 0.0), "{}", s.u_raw_v);
        for k in 1..5 {
            let s = r.tick();
            assert!(close(s.u_raw_v, 0.1 * k as f64), "tick {k}: {}", s.u_raw_v);
        }
        r.send(Command::Disarm { request: 1 });
        let s = r.tick();
        assert!(!s.has(flags::ARMED));
        assert!(close(s.u_raw_v, 0.5), "the disarm tick still runs on");
        // Disarmed: held at its start, tick after tick.
        for _ in 0..5 {
            let s = r.tick();
            assert!(!s.has(flags::ARMED));
            assert!(close(s.u_raw_v, 0.0), "{}", s.u_raw_v);
        }
        r.send(Command::Arm { request: 2 });
        let s = r.tick();
        assert!(s.has(flags::ARMED));
        assert!(
            close(s.u_raw_v, 0.0),
            "arming starts from reset: {}",
            s.u_raw_v
        );
        assert!(close(r.tick().u_raw_v, 0.1));
    }

    #[test]
    fn a_plugin_fault_disarms_and_stays_latched_until_armed_again() {
        let mut r = rig(
            Box::new(Constant {
                u_v: 1.5,
                faults: 5..8,
            }),
            &[0.0; 4],
            0,
        );
        for _ in 0..5 {
            let s = r.tick();
            assert!(s.has(flags::ARMED) && close(s.u_v, 1.5));
        }
        r.events();
        for k in 5..8 {
            let s = r.tick();
            assert_eq!(s.tick, k);
            assert!(s.has(flags::PLUGIN_FAULT), "tick {k}");
            assert!(!s.has(flags::ARMED));
            assert_eq!(s.u_v, 0.0);
            assert!(r.plant.lock().unwrap().u_v == 0.0 && !r.plant.lock().unwrap().armed);
        }
        let ev = r.events();
        let faults = ev
            .iter()
            .filter(|e| matches!(e, Event::Fault { .. }))
            .count();
        assert_eq!(faults, 1, "one report per run of faults");
        assert!(ev.iter().any(|e| matches!(e, Event::Fault { tick: 5, .. })));
        assert!(ev.iter().any(|e| matches!(
            e,
            Event::Supervisor(Transition::Disarmed {
                tick: 5,
                cause: DisarmCause::PluginFault
            })
        )));
        // The plugin works again, but the motors stay off: nobody asked to arm.
        for _ in 8..30 {
            let s = r.tick();
            assert!(!s.has(flags::ARMED) && !s.has(flags::PLUGIN_FAULT));
            assert!(close(s.u_raw_v, 1.5));
            assert_eq!(s.u_v, 0.0);
        }
        r.send(Command::Arm { request: 9 });
        let s = r.tick();
        assert!(s.has(flags::ARMED));
        assert!(close(s.u_v, 1.5));
    }

    #[test]
    fn a_stale_sensor_refuses_arming_and_disarms_an_armed_loop() {
        // Stale from the start: the arm at start is refused, naming the sensor's age.
        let mut r = rig(
            Box::new(Constant {
                u_v: 1.0,
                faults: 0..0,
            }),
            &[0.0; 4],
            7,
        );
        let s = r.tick();
        assert!(s.has(flags::STALE_SENSOR) && !s.has(flags::ARMED));
        assert_eq!(s.u_v, 0.0);
        assert!(r.events().iter().any(|e| matches!(
            e,
            Event::Supervisor(Transition::ArmRefused {
                tick: 0,
                why: ArmRefusal::StaleSensor { age_ticks: 7 }
            })
        )));

        // Fresh again and armed on request; then the frames stop arriving.
        r.plant.lock().unwrap().age_ticks = 0;
        r.send(Command::Arm { request: 1 });
        let s = r.tick();
        assert!(s.has(flags::ARMED) && close(s.u_v, 1.0));
        for age in 1..5 {
            r.plant.lock().unwrap().age_ticks = age;
            let s = r.tick();
            assert!(s.has(flags::ARMED), "age {age} is under the limit of 5");
        }
        r.events();
        r.plant.lock().unwrap().age_ticks = 5;
        let s = r.tick();
        assert!(s.has(flags::STALE_SENSOR) && !s.has(flags::ARMED));
        assert_eq!(s.u_v, 0.0);
        assert!(!r.plant.lock().unwrap().armed);
        assert!(r.events().iter().any(|e| matches!(
            e,
            Event::Supervisor(Transition::Disarmed {
                cause: DisarmCause::StaleSensor,
                ..
            })
        )));
    }

    fn request_excitation(signal: &str, for_ticks: Option<u64>, leased: bool) -> Box<Excitation> {
        Box::new(Excitation {
            generator: crate::excite::Generator::new(signal.parse().unwrap(), 5, 0.01, 1.0),
            cap_v: 1.0,
            for_ticks,
            ran_ticks: 0,
            ends_at_disarm: true,
            leased,
            holder_pid: 42,
        })
    }

    fn ended(ev: &[Event]) -> Vec<EndCause> {
        ev.iter()
            .filter_map(|e| match e {
                Event::ExcitationEnded { cause, .. } => Some(*cause),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn an_excitation_adds_to_u_within_the_cap_and_ends_when_its_time_is_up() {
        // K = 0: u is the excitation alone.
        let mut r = rig(Box::new(Law), &[0.0; 4], 0);
        r.tick();
        r.send(Command::Excite {
            request: 1,
            excitation: request_excitation("prbs:2:50", Some(3), false),
        });
        for k in 1..=3 {
            let s = r.tick();
            assert!(s.has(flags::EXCITING), "tick {k}");
            assert_eq!(s.excitation_v.abs(), 1.0, "clamped to the cap");
            assert_eq!(s.u_v, s.excitation_v);
            assert_eq!(s.u_raw_v, 0.0, "u_raw is the controller's alone");
        }
        let s = r.tick();
        assert!(!s.has(flags::EXCITING));
        assert_eq!((s.excitation_v, s.u_v), (0.0, 0.0));
        assert_eq!(ended(&r.events()), vec![EndCause::Elapsed]);
    }

    #[test]
    fn an_excitation_ends_at_a_disarm_a_switch_and_a_stop() {
        let mut r = rig(Box::new(Law), &[0.0; 4], 0);
        r.tick();
        r.send(Command::Excite {
            request: 1,
            excitation: request_excitation("gauss:0.3", None, false),
        });
        assert!(r.tick().has(flags::EXCITING));
        r.send(Command::Disarm { request: 2 });
        r.tick();
        let s = r.tick();
        assert!(!s.has(flags::EXCITING) && s.excitation_v == 0.0);
        assert_eq!(ended(&r.events()), vec![EndCause::Disarmed]);
        r.send(Command::Arm { request: 3 });
        r.tick();
        assert!(!r.tick().has(flags::EXCITING), "it does not come back");

        r.send(Command::Excite {
            request: 4,
            excitation: request_excitation("gauss:0.3", None, false),
        });
        assert!(r.tick().has(flags::EXCITING));
        r.send(Command::SwitchController {
            request: 5,
            controller: slot(Box::new(Law), 2),
            gains: Box::new(gains(3, &[0.0; 4])),
        });
        assert!(!r.tick().has(flags::EXCITING));
        assert_eq!(ended(&r.events()), vec![EndCause::ControllerSwitch]);

        r.send(Command::Excite {
            request: 6,
            excitation: request_excitation("gauss:0.3", None, false),
        });
        r.tick();
        r.send(Command::StopExcite { request: 7 });
        assert!(!r.tick().has(flags::EXCITING));
        assert_eq!(ended(&r.events()), vec![EndCause::Stopped]);
    }

    #[test]
    fn a_lapsed_lease_ends_its_excitation_and_reverts_its_confirm_trial() {
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.set_x([0.1, 0.0, 0.0, 0.0]);
        r.tick();
        r.send(Command::Lease {
            request: 1,
            holder_pid: 42,
            ticks: 3,
        });
        r.send(Command::Excite {
            request: 2,
            excitation: request_excitation("gauss:0.1", None, true),
        });
        r.send(Command::SetGains {
            request: 3,
            gains: Box::new(gains(2, &[-2.0, 0.0, 0.0, 0.0])),
            trial: Some(TrialSpec {
                ticks: 1000,
                theta_max_rad: 1.0,
                u_max_v: 5.0,
                confirm: true,
            }),
        });
        // Ticks 1..=4 are covered (taken at tick 1, three more); a renewal at tick 3.
        for _ in 1..=2 {
            assert!(r.tick().has(flags::EXCITING | flags::TRIAL_ACTIVE));
        }
        r.send(Command::Lease {
            request: 4,
            holder_pid: 42,
            ticks: 3,
        });
        for _ in 3..=6 {
            assert!(r.tick().has(flags::EXCITING | flags::TRIAL_ACTIVE));
        }
        r.events();
        let s = r.tick();
        assert!(!s.has(flags::EXCITING));
        assert!(s.has(flags::TRIAL_REVERTED));
        let ev = r.events();
        assert_eq!(ended(&ev), vec![EndCause::LeaseLapsed]);
        assert!(ev.iter().any(|e| matches!(
            e,
            Event::TrialEnded {
                outcome: TrialOutcome::LeaseLapsed,
                restored_gain_id: 1,
                ..
            }
        )));
        assert!(
            ev.iter()
                .any(|e| matches!(e, Event::LeaseLapsed { holder_pid: 42, .. }))
        );
        assert_eq!(r.tick().gain_id, 1);
    }

    #[test]
    fn a_confirm_trial_reverts_unconfirmed_and_stays_when_kept() {
        let spec = TrialSpec {
            ticks: 3,
            theta_max_rad: 1.0,
            u_max_v: 5.0,
            confirm: true,
        };
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.tick();
        r.send(Command::SetGains {
            request: 1,
            gains: Box::new(gains(2, &[-2.0, 0.0, 0.0, 0.0])),
            trial: Some(spec),
        });
        for _ in 0..4 {
            r.tick();
        }
        assert!(r.events().iter().any(|e| matches!(
            e,
            Event::TrialEnded {
                outcome: TrialOutcome::Unconfirmed,
                ..
            }
        )));
        assert_eq!(r.tick().gain_id, 1);

        r.send(Command::SetGains {
            request: 2,
            gains: Box::new(gains(3, &[-2.0, 0.0, 0.0, 0.0])),
            trial: Some(spec),
        });
        r.tick();
        r.send(Command::KeepTrial { request: 3 });
        let s = r.tick();
        assert!(!s.has(flags::TRIAL_ACTIVE));
        for _ in 0..5 {
            assert_eq!(r.tick().gain_id, 3);
        }
        assert!(r.events().iter().any(|e| matches!(
            e,
            Event::TrialEnded {
                outcome: TrialOutcome::Kept,
                gain_id: 3,
                ..
            }
        )));
    }

    #[test]
    fn a_confirm_trial_after_another_keeps_the_first_fallback() {
        let spec = TrialSpec {
            ticks: 1000,
            theta_max_rad: 1.0,
            u_max_v: 5.0,
            confirm: true,
        };
        let mut r = rig(Box::new(Law), &[-1.0, 0.0, 0.0, 0.0], 0);
        r.tick();
        for (request, id) in [(1, 2), (2, 3)] {
            r.send(Command::SetGains {
                request,
                gains: Box::new(gains(id, &[-1.5, 0.0, 0.0, 0.0])),
                trial: Some(spec),
            });
            assert_eq!(r.tick().gain_id, id);
        }
        r.send(Command::Lease {
            request: 3,
            holder_pid: 1,
            ticks: 0,
        });
        r.tick();
        assert_eq!(
            r.tick().gain_id,
            1,
            "back on the set before the first trial"
        );
    }
}
