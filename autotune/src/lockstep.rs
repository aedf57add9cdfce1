//! The rig of the in-process lockstep engine: the simulated robot a configuration
//! describes, ticked on a virtual clock as fast as the CPU allows, with every request
//! applied as the daemon's service would (gain checks, the excitation cap), as commands
//! at a tick boundary.

use crate::rig::{Rig, RigError, RigStatus, Watch};
use poise_engine::build::{BuildOptions, Built, OnLoadFailure, build};
use poise_engine::config::Config;
use poise_engine::engine::{Command, Engine, Event, GainSlot, Mailbox, TrialSpec, Wake};
use poise_engine::excite::{Excitation, Generator, Signal};
use poise_engine::model::Models;
use poise_engine::supervisor::{DisarmCause, Transition};
use poise_engine::validate::{GainLayout, check_gains};
use poise_ipc::{GainSource, StateSample, state_flags as flags};
use poise_plugin::state_feedback::FRICTION_B_DEFAULT;
use poise_plugin::{Params, PoiseGains, StateFeedback};
use std::sync::Arc;

/// A lockstep robot.
pub struct LockstepRig {
    engine: Engine,
    mailbox: Arc<Mailbox>,
    cfg: Config,
    models: Models,
    layout: GainLayout,
    controller: String,
    period_ns: u64,
    next_gain_id: u64,
    gain_id: u64,
    k: Vec<f64>,
    /// The gains before the current trial, and their id.
    trial_fallback: Option<(u64, Vec<f64>)>,
    armed: bool,
    falls: u32,
    excitations: u64,
    request: u64,
    /// Every sample, when kept (the bench's evaluation does not need them).
    pub log: Option<Vec<StateSample>>,
}

/// Why a lockstep rig could not be built.
pub type BuildError = poise_engine::BuildError;

impl LockstepRig {
    /// The robot of `cfg` at tick 0 (it arms at its first tick if `safety.arm_at_start`).
    ///
    /// # Errors
    /// The engine cannot be built (controller, gains, driver, reference).
    pub fn new(cfg: &Config) -> Result<Self, BuildError> {
        let Built {
            engine,
            mailbox,
            controller,
            models,
            ..
        } = build(
            cfg,
            BuildOptions {
                virtual_clock: true,
                on_load_failure: OnLoadFailure::Fail,
            },
        )?;
        Ok(Self {
            engine,
            mailbox,
            cfg: cfg.clone(),
            models,
            layout: controller.layout,
            controller: controller.name,
            period_ns: cfg.period_ns(),
            next_gain_id: 2,
            gain_id: 1,
            k: controller.k,
            trial_fallback: None,
            armed: false,
            falls: 0,
            excitations: 0,
            request: 1,
            log: None,
        })
    }

    fn send(&mut self, make: impl FnOnce(u64) -> Command) {
        self.request += 1;
        let cmd = make(self.request);
        if self.mailbox.commands.push(cmd).is_err() {
            // 64 deep, and every run drains it at the next tick.
            unreachable!("lockstep mailbox full");
        }
    }

    fn set(
        &mut self,
        k: &[f64],
        trial: Option<TrialSpec>,
        source: GainSource,
    ) -> Result<u64, RigError> {
        // As the live rig asks: forced past the `[model]` check (see `LiveRig::trial`).
        check_gains(k, self.layout, &self.models, &self.cfg.safety, true).map_err(|e| {
            RigError::Refused {
                what: "gain set",
                why: e.to_string(),
            }
        })?;
        let id = self.next_gain_id;
        self.next_gain_id += 1;
        let gains = PoiseGains::new(id, k).map_err(|e| RigError::Refused {
            what: "gain set",
            why: e.to_string(),
        })?;
        self.send(|request| Command::SetGains {
            request,
            gains: Box::new(GainSlot { gains, source }),
            trial,
        });
        self.gain_id = id;
        self.k = k.to_vec();
        Ok(id)
    }

    fn drain(&mut self) {
        while let Some(e) = self.mailbox.events.pop() {
            match e {
                Event::Supervisor(Transition::Armed { .. }) => self.armed = true,
                Event::Supervisor(Transition::Disarmed { cause, .. }) => {
                    self.armed = false;
                    if cause == DisarmCause::Fall {
                        self.falls += 1;
                    }
                }
                Event::TrialEnded {
                    restored_gain_id, ..
                } => {
                    if restored_gain_id != self.gain_id
                        && let Some((id, k)) = self.trial_fallback.take()
                    {
                        self.gain_id = id;
                        self.k = k;
                    }
                }
                _ => {}
            }
        }
    }
}

impl Rig for LockstepRig {
    fn status(&mut self) -> Result<RigStatus, RigError> {
        self.drain();
        // The law's own reading of its parameters (`friction = false` gives b = 0).
        let friction_b = Params::parse(&self.cfg.controller.params_text())
            .ok()
            .and_then(|p| StateFeedback::from_params(&p).ok())
            .map_or(FRICTION_B_DEFAULT, |law| law.friction_b);
        Ok(RigStatus {
            armed: self.armed,
            controller: self.controller.clone(),
            gain_id: self.gain_id,
            k: self.k.clone(),
            dt_s: self.period_ns as f64 * 1e-9,
            fall_rad: self.cfg.safety.fall_deg.to_radians(),
            excite_max_v: self.cfg.safety.excite_max_v,
            friction_b,
        })
    }

    fn run(
        &mut self,
        ticks: u64,
        watch: &mut dyn FnMut(&StateSample) -> Watch,
    ) -> Result<Vec<StateSample>, RigError> {
        let mut out: Vec<StateSample> = Vec::with_capacity(ticks as usize);
        for _ in 0..ticks {
            let k = self.engine.tick_count();
            let before = out.len();
            self.engine.tick(
                Wake {
                    now_ns: k * self.period_ns,
                    latency_ns: 0,
                    missed: 0,
                },
                &mut out,
            );
            self.drain();
            let Some(s) = out.get(before).copied() else {
                continue;
            };
            if let Some(log) = &mut self.log {
                log.push(s);
            }
            if s.has(flags::ARMED) {
                self.armed = true;
            }
            if watch(&s) == Watch::Stop {
                break;
            }
        }
        Ok(out)
    }

    fn excite(&mut self, signal: Signal, for_s: f64) -> Result<(), RigError> {
        let cap_v = self.cfg.safety.excite_max_v;
        if signal.amplitude_v() > cap_v {
            return Err(RigError::Refused {
                what: "excitation",
                why: format!(
                    "amplitude {} V is above safety.excite_max_v = {cap_v} V",
                    signal.amplitude_v()
                ),
            });
        }
        if !self.armed {
            return Err(RigError::Refused {
                what: "excitation",
                why: "the loop is disarmed".into(),
            });
        }
        let dt_s = self.period_ns as f64 * 1e-9;
        self.excitations += 1;
        let seed = self.cfg.sim.seed ^ (self.excitations << 32);
        let excitation = Box::new(Excitation::requested(
            Generator::new(signal, seed, dt_s, for_s),
            (for_s / dt_s).round().max(1.0) as u64,
            cap_v,
            false,
            0,
        ));
        self.send(|request| Command::Excite {
            request,
            excitation,
        });
        Ok(())
    }

    fn stop_excite(&mut self) -> Result<(), RigError> {
        self.send(|request| Command::StopExcite { request });
        Ok(())
    }

    fn trial(&mut self, k: &[f64]) -> Result<u64, RigError> {
        let spec = TrialSpec {
            // The whole autotune run at most; it ends by a keep or a revert.
            ticks: (3600.0 / (self.period_ns as f64 * 1e-9)) as u64,
            theta_max_rad: self.cfg.trial.theta_max_deg.to_radians(),
            u_max_v: self.cfg.trial.u_max_v,
            confirm: true,
        };
        if self.trial_fallback.is_none() {
            self.trial_fallback = Some((self.gain_id, self.k.clone()));
        }
        self.set(k, Some(spec), GainSource::AutotuneTrial)
    }

    fn keep(&mut self) -> Result<(), RigError> {
        self.send(|request| Command::KeepTrial { request });
        self.trial_fallback = None;
        Ok(())
    }

    fn revert(&mut self, gain_id: u64) -> Result<(), RigError> {
        let values = match &self.trial_fallback {
            Some((id, k)) if *id == gain_id => k.clone(),
            _ if gain_id == self.gain_id => return Ok(()),
            _ => {
                return Err(RigError::Refused {
                    what: "revert",
                    why: format!("no gain set {gain_id} to go back to"),
                });
            }
        };
        self.trial_fallback = None;
        self.set(&values, None, GainSource::Revert).map(|_| ())
    }

    fn reference(&mut self, r: poise_control::Reference) -> Result<(), RigError> {
        self.send(|request| Command::SetReference {
            request,
            reference: r,
        });
        Ok(())
    }

    fn falls(&self) -> u32 {
        self.falls
    }
}
