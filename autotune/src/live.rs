//! The rig of a running `poised`: requests over its control socket (iceoryx2 as the
//! fallback), its state stream over shared memory, and the tuning lease held by a thread
//! of its own. If this process dies, the lease lapses within 1 s and the daemon ends the
//! excitation and reverts the confirm-trial to K0 by itself.

use crate::rig::{Rig, RigError, RigStatus, Watch};
use poise_client::lease::LeaseKeeper;
use poise_client::reply::{error_of, status_json};
use poise_client::{Control, Feed, StateFeed, Target, subscribe_state};
use poise_control::Reference;
use poise_engine::excite::Signal;
use poise_ipc::control::request_flags::{AUTOTUNE, CONFIRM};
use poise_ipc::{
    ControlKind, ControlReply, ControlRequest, ReferenceCommand, ReferenceMode, StateSample,
    state_flags as flags,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A confirm-trial's length: it ends by a keep or a revert long before (the lease guards it).
const TRIAL_MS: u32 = 3_600_000;
/// No sample for this long: the daemon is gone.
const QUIET: Duration = Duration::from_secs(2);

/// A live daemon.
pub struct LiveRig {
    control: Control,
    feed: StateFeed,
    lease: LeaseKeeper,
    stop: &'static AtomicBool,
    /// Samples before this tick belong to before the last command.
    from_tick: u64,
    falls: u32,
    fell: bool,
}

fn refused(what: &'static str, r: &ControlReply) -> RigError {
    RigError::Refused {
        what,
        why: error_of(r),
    }
}

impl LiveRig {
    /// Take the tuning lease of the daemon of `t` and subscribe to its state; `stop` set
    /// (Ctrl-C) ends any run.
    ///
    /// # Errors
    /// No daemon, or another process holds the lease.
    pub fn new(t: &Target, stop: &'static AtomicBool) -> Result<Self, RigError> {
        let lease = LeaseKeeper::take(t).map_err(|e| match e {
            poise_client::lease::LeaseError::Refused(why) => RigError::Refused {
                what: "autotune",
                why,
            },
            e => RigError::Lost(e.to_string()),
        })?;
        let control = Control::connect(t).map_err(|e| RigError::Lost(e.to_string()))?;
        let feed = subscribe_state(t, &format!("autotune-{}", std::process::id()), 3.0)
            .map_err(|e| RigError::Lost(e.to_string()))?;
        Ok(Self {
            control,
            feed,
            lease,
            stop,
            from_tick: 0,
            falls: 0,
            fell: false,
        })
    }

    fn request(
        &mut self,
        what: &'static str,
        req: &ControlRequest,
    ) -> Result<ControlReply, RigError> {
        let r = self
            .control
            .request(req)
            .map_err(|e| RigError::Lost(e.to_string()))?;
        if !r.is_ok() {
            return Err(refused(what, &r));
        }
        if r.applied_tick > 0 {
            self.from_tick = self.from_tick.max(r.applied_tick);
        }
        Ok(r)
    }
}

impl Rig for LiveRig {
    fn status(&mut self) -> Result<RigStatus, RigError> {
        let r = self.request("status", &ControlRequest::new(ControlKind::Status))?;
        let v = status_json(&r);
        let l = &v["limits"];
        let num = |x: &serde_json::Value, d: f64| x.as_f64().unwrap_or(d);
        let rate = num(&v["rate_hz"], 100.0);
        Ok(RigStatus {
            armed: r.status.armed(),
            controller: r.status.controller().unwrap_or("none").to_string(),
            gain_id: r.status.gain_id,
            k: r.status.k().unwrap_or(&[]).to_vec(),
            dt_s: 1.0 / rate,
            fall_rad: num(&l["fall_deg"], 45.0).to_radians(),
            excite_max_v: num(&l["excite_max_v"], 1.5),
            friction_b: num(
                &l["friction_b"],
                poise_plugin::state_feedback::FRICTION_B_DEFAULT,
            ),
        })
    }

    fn run(
        &mut self,
        ticks: u64,
        watch: &mut dyn FnMut(&StateSample) -> Watch,
    ) -> Result<Vec<StateSample>, RigError> {
        let mut out = Vec::with_capacity(ticks as usize);
        let mut last = Instant::now();
        while (out.len() as u64) < ticks {
            if self.stop.load(Ordering::Acquire) {
                return Err(RigError::Stopped);
            }
            if self.lease.lost() {
                return Err(RigError::Lost(
                    "the tuning lease was lost: the daemon ended the excitation and the trial"
                        .into(),
                ));
            }
            if last.elapsed() > QUIET {
                return Err(RigError::Lost(format!(
                    "no state sample for {} s: is poised running?",
                    QUIET.as_secs()
                )));
            }
            self.feed
                .wait(Duration::from_millis(50))
                .map_err(|e| RigError::Lost(e.to_string()))?;
            while let Some(s) = self
                .feed
                .state()
                .map_err(|e| RigError::Lost(e.to_string()))?
            {
                last = Instant::now();
                let fell = s.has(flags::FELL);
                if fell && !self.fell {
                    self.falls += 1;
                }
                self.fell = fell;
                if s.tick < self.from_tick {
                    continue;
                }
                out.push(s);
                if watch(&s) == Watch::Stop {
                    return Ok(out);
                }
                if out.len() as u64 >= ticks {
                    break;
                }
            }
        }
        Ok(out)
    }

    fn excite(&mut self, signal: Signal, for_s: f64) -> Result<(), RigError> {
        let req =
            ControlRequest::excite(&signal.to_string(), for_s).map_err(|e| RigError::Refused {
                what: "excitation",
                why: e.to_string(),
            })?;
        self.request("excitation", &req).map(|_| ())
    }

    fn stop_excite(&mut self) -> Result<(), RigError> {
        self.request("excite stop", &ControlRequest::new(ControlKind::ExciteStop))
            .map(|_| ())
    }

    fn trial(&mut self, k: &[f64]) -> Result<u64, RigError> {
        let mut req =
            ControlRequest::set_gains(k, TRIAL_MS, false).map_err(|e| RigError::Refused {
                what: "trial",
                why: e.to_string(),
            })?;
        req.flags |= CONFIRM | AUTOTUNE;
        self.request("trial", &req).map(|r| r.gain_id)
    }

    fn keep(&mut self) -> Result<(), RigError> {
        let mut req = ControlRequest::new(ControlKind::KeepTrial);
        req.flags |= AUTOTUNE;
        self.request("keep", &req).map(|_| ())
    }

    fn revert(&mut self, gain_id: u64) -> Result<(), RigError> {
        self.request("revert", &ControlRequest::revert_gains(gain_id))
            .map(|_| ())
    }

    fn reference(&mut self, r: Reference) -> Result<(), RigError> {
        let cmd = match r {
            Reference::Square {
                offset_rad,
                amplitude_rad,
                period_s,
            } => ReferenceCommand {
                mode: ReferenceMode::Square,
                value_rad: offset_rad,
                rate_rad_s: 0.0,
                amplitude_rad,
                period_s,
            },
            Reference::Hold { value_rad } => ReferenceCommand {
                mode: ReferenceMode::Hold,
                value_rad,
                rate_rad_s: 0.0,
                amplitude_rad: 0.0,
                period_s: 0.0,
            },
            other => {
                return Err(RigError::Refused {
                    what: "reference",
                    why: format!("autotune sets only hold and square references, not {other:?}"),
                });
            }
        };
        let req = ControlRequest::set_reference(cmd, "").map_err(|e| RigError::Refused {
            what: "reference",
            why: e.to_string(),
        })?;
        self.request("reference", &req).map(|_| ())
    }

    fn falls(&self) -> u32 {
        self.falls
    }
}
