//! What the tick reports, turned into the service's view of the loop: acknowledgements
//! (which complete pending gain sets), supervisor transitions, trial verdicts, faults,
//! statistics, and retired objects (dropped here, off the real-time thread).

use super::{GainRecord, Service};
use poise_engine::engine::{Event, TrialOutcome};
use poise_engine::supervisor::Transition;
use poise_ipc::GainSource;

/// The tick's acknowledgement of one command.
#[derive(Debug, Clone, Copy)]
pub(super) struct Applied {
    pub tick: u64,
    pub gain_id: u64,
    pub u_step_v: f64,
    pub transfer_v: f64,
}

impl Service {
    /// Process what the tick reported.
    pub fn drain_events(&mut self) {
        while let Some(ev) = self.mailbox.events.pop() {
            match ev {
                Event::Applied {
                    request,
                    tick,
                    gain_id,
                    u_step_v,
                    transfer_v,
                    ..
                } => self.on_applied(
                    request,
                    Applied {
                        tick,
                        gain_id,
                        u_step_v,
                        transfer_v,
                    },
                ),
                Event::Supervisor(t) => self.on_transition(t),
                Event::TrialEnded {
                    gain_id,
                    restored_gain_id,
                    tick,
                    outcome,
                } => self.on_trial_ended(gain_id, restored_gain_id, tick, outcome),
                Event::ExcitationEnded { tick, cause } => {
                    tracing::info!("excitation ended at tick {tick}: {}", cause.as_str());
                    self.excitation = None;
                }
                Event::LeaseLapsed { tick, holder_pid } => {
                    if self.lease.is_some_and(|l| l.holder_pid == holder_pid) {
                        self.lease = None;
                    }
                    tracing::info!("tuning lease of pid {holder_pid} ended at tick {tick}");
                }
                Event::Fault { tick, fault } => tracing::error!(
                    "controller {} faulted at tick {tick}: {fault}",
                    self.controller
                ),
                Event::Stats(s) => {
                    self.last_stats = Some(s);
                    self.stats_to_publish.push(s);
                }
                // Dropped here, off the real-time thread.
                Event::Retired(r) => drop(r),
            }
        }
    }

    fn on_applied(&mut self, request: u64, a: Applied) {
        if let Some(mut rec) = self.pending.remove(&request) {
            rec.applied_tick = a.tick;
            self.controller = rec.controller.clone();
            tracing::info!(
                "gain set {} ({:?}, {}) applied at tick {}: K = {:?}",
                rec.gain_id,
                rec.source,
                rec.controller,
                a.tick,
                rec.values
            );
            self.history.record(rec);
        }
        self.applied.insert(request, a);
    }

    fn on_transition(&mut self, t: Transition) {
        match t {
            Transition::Armed { tick } => {
                self.armed = true;
                tracing::info!("armed at tick {tick}");
            }
            Transition::Disarmed { tick, cause } => {
                self.armed = false;
                tracing::warn!("disarmed at tick {tick}: {}", cause.as_str());
            }
            Transition::ArmRefused { tick, why } => {
                let text = why.describe(self.cfg.safety.arm_max_deg);
                tracing::warn!("arm refused at tick {tick}: {text}");
                self.last_arm_refusal = Some((tick, text));
            }
        }
    }

    fn on_trial_ended(
        &mut self,
        gain_id: u64,
        restored_gain_id: u64,
        tick: u64,
        outcome: TrialOutcome,
    ) {
        if self.trial.is_some_and(|t| t.gain_id == gain_id) {
            self.trial = None;
        }
        let why = match outcome {
            TrialOutcome::Kept => {
                tracing::info!("trial of gain set {gain_id} passed at tick {tick}: kept");
                return;
            }
            TrialOutcome::Unconfirmed => "not kept within the trial".to_string(),
            TrialOutcome::LeaseLapsed => "its tuning lease ended".to_string(),
            TrialOutcome::RevertedTheta { theta_deg } => {
                format!("|theta| = {:.1} deg", theta_deg.abs())
            }
            TrialOutcome::RevertedU { u_v } => format!("|u| = {:.2} V", u_v.abs()),
        };
        match outcome {
            // A tuner's verdict, or its absence: the revert is the plan, not a fault.
            TrialOutcome::Unconfirmed | TrialOutcome::LeaseLapsed => tracing::info!(
                "trial of gain set {gain_id} reverted at tick {tick} ({why}): back to gain set {restored_gain_id}"
            ),
            _ => tracing::warn!(
                "trial of gain set {gain_id} reverted at tick {tick} ({why} out of bounds): back to gain set {restored_gain_id}"
            ),
        }
        if let Some(prev) = self.history.find(restored_gain_id).cloned() {
            self.history.record(GainRecord {
                applied_tick: tick + 1,
                source: GainSource::TrialRevert,
                ..prev
            });
        }
    }
}
