//! The tuning requests: the lease one process holds while it tunes, excitation, and the
//! confirm-trial's keep. What the lease holds ends by itself in the tick when the holder
//! stops renewing (a killed `poise autotune` or `poise excite`), so nothing here needs the
//! client to be alive to be safe.

use super::{RequestError, Service};
use poise_engine::engine::{Command, Lease};
use poise_engine::excite::{Excitation, Generator, Signal};
use poise_ipc::{ControlKind, ControlReply, ControlRequest, GainSource};

/// The longest lease a request may take \[ms\]: a holder must renew at least this often.
pub const LEASE_MAX_MS: u32 = 10_000;
/// The longest excitation a request may ask for \[s\].
pub const EXCITE_MAX_S: f64 = 3600.0;

/// The excitation running, as `status` reports it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct ExcitationView {
    pub signal: Signal,
    pub holder_pid: u32,
    /// The last tick it runs, if it has an end.
    pub end_tick: u64,
}

/// The trial running, as the service knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TrialView {
    pub gain_id: u64,
    pub confirm: bool,
}

impl Service {
    fn ticks_of_s(&self, s: f64) -> u64 {
        (s * self.cfg.loop_.rate_hz).ceil().max(1.0) as u64
    }

    fn last_tick(&self) -> u64 {
        self.mailbox
            .last_tick
            .load(std::sync::atomic::Ordering::Acquire)
    }

    /// The lease in force, if any (one that covers no more ticks is not).
    pub(super) fn live_lease(&self) -> Option<Lease> {
        self.lease.filter(|l| l.expires_tick >= self.last_tick())
    }

    /// Refuse when another process holds the lease.
    pub(super) fn check_lease_free(&self, pid: u32) -> Result<(), RequestError> {
        match self.live_lease() {
            Some(l) if l.holder_pid != pid => Err(RequestError::LeaseHeld {
                holder_pid: l.holder_pid,
                ends_in_s: self.seconds_until(l.expires_tick),
            }),
            _ => Ok(()),
        }
    }

    fn seconds_until(&self, tick: u64) -> f64 {
        tick.saturating_sub(self.last_tick()) as f64 / self.cfg.loop_.rate_hz
    }

    /// `Lease`: take, renew or (0 ms) give up the tuning lease.
    pub(super) fn lease_request(
        &mut self,
        req: &ControlRequest,
        pid: u32,
    ) -> Result<ControlReply, RequestError> {
        let ms = req.trial_ms;
        if ms > LEASE_MAX_MS {
            return Err(RequestError::LeaseTooLong {
                ms,
                max_ms: LEASE_MAX_MS,
            });
        }
        self.check_lease_free(pid)?;
        let ticks = if ms == 0 {
            0
        } else {
            self.ticks_of_s(ms as f64 / 1000.0)
        };
        let fresh = self.live_lease().is_none();
        let a = self.apply(|request| Command::Lease {
            request,
            holder_pid: pid,
            ticks,
        })?;
        self.lease = (ticks > 0).then_some(Lease {
            holder_pid: pid,
            expires_tick: a.tick + ticks,
        });
        if ticks == 0 {
            tracing::info!("tuning lease given up by pid {pid} at tick {}", a.tick);
        } else if fresh {
            tracing::info!(
                "tuning lease taken by pid {pid} at tick {} ({ms} ms)",
                a.tick
            );
        }
        let mut r = self.reply_ok(ControlKind::Lease as u32);
        r.applied_tick = a.tick;
        Ok(r)
    }

    /// `Excite`: a checked signal, capped, for a bounded time, armed only.
    pub(super) fn excite(
        &mut self,
        req: &ControlRequest,
        pid: u32,
    ) -> Result<ControlReply, RequestError> {
        let signal: Signal = req.name()?.parse().map_err(RequestError::Signal)?;
        let for_s = req.excite_for_s();
        if !(for_s.is_finite() && for_s > 0.0 && for_s <= EXCITE_MAX_S) {
            return Err(RequestError::ExciteDuration { for_s });
        }
        let cap_v = self.cfg.safety.excite_max_v;
        if signal.amplitude_v() > cap_v {
            return Err(RequestError::ExciteAboveCap {
                signal: signal.to_string(),
                amplitude_v: signal.amplitude_v(),
                cap_v,
            });
        }
        if !self.armed {
            return Err(RequestError::NotArmed("excitation"));
        }
        self.check_lease_free(pid)?;
        if let Some(x) = &self.excitation
            && x.holder_pid != pid
        {
            return Err(RequestError::ExcitationHeld {
                holder_pid: x.holder_pid,
                ends_in_s: self.seconds_until(x.end_tick),
            });
        }
        let leased = self.live_lease().is_some_and(|l| l.holder_pid == pid);
        let for_ticks = self.ticks_of_s(for_s);
        let dt_s = 1.0 / self.cfg.loop_.rate_hz;
        let excitation = Box::new(Excitation::requested(
            Generator::new(signal, poise_engine::rt::now_ns(), dt_s, for_s),
            for_ticks,
            cap_v,
            leased,
            pid,
        ));
        let a = self.apply(|request| Command::Excite {
            request,
            excitation,
        })?;
        self.excitation = Some(ExcitationView {
            signal,
            holder_pid: pid,
            end_tick: a.tick + for_ticks - 1,
        });
        tracing::info!(
            "excitation {signal} for {for_s} s from tick {} (pid {pid}{})",
            a.tick,
            if leased { ", leased" } else { "" }
        );
        let mut r = self.reply_ok(ControlKind::Excite as u32);
        r.applied_tick = a.tick;
        Ok(r)
    }

    /// `ExciteStop`: anyone permitted to change the loop may stop an excitation.
    pub(super) fn excite_stop(&mut self) -> Result<ControlReply, RequestError> {
        let a = self.apply(|request| Command::StopExcite { request })?;
        let mut r = self.reply_ok(ControlKind::ExciteStop as u32);
        r.applied_tick = a.tick;
        Ok(r)
    }

    /// `KeepTrial`: the confirm-trial's set stays; with AUTOTUNE the history names it so.
    pub(super) fn keep_trial(
        &mut self,
        req: &ControlRequest,
        pid: u32,
    ) -> Result<ControlReply, RequestError> {
        let Some(trial) = self.trial else {
            return Err(RequestError::NoTrial);
        };
        self.check_lease_free(pid)?;
        let a = self.apply(|request| Command::KeepTrial { request })?;
        if a.gain_id != trial.gain_id {
            return Err(RequestError::TrialOver {
                gain_id: trial.gain_id,
                running: a.gain_id,
            });
        }
        if req.has_flag(poise_ipc::control::request_flags::AUTOTUNE)
            && let Some(rec) = self.history.find(trial.gain_id).cloned()
        {
            self.history.record(super::GainRecord {
                applied_tick: a.tick,
                source: GainSource::Autotune,
                ..rec
            });
        }
        let mut r = self.reply_ok(ControlKind::KeepTrial as u32);
        r.applied_tick = a.tick;
        r.gain_id = trial.gain_id;
        Ok(r)
    }

    /// The `excitation=` and `lease=` lines of `status`: JSON, or `null`.
    pub(super) fn tuning_status(&self) -> String {
        let excitation = match &self.excitation {
            Some(x) => serde_json::json!({
                "signal": x.signal.to_string(),
                "amplitude_v": x.signal.amplitude_v(),
                "holder_pid": x.holder_pid,
                "ends_in_s": self.seconds_until(x.end_tick),
            }),
            None => serde_json::Value::Null,
        };
        let lease = match self.live_lease() {
            Some(l) => serde_json::json!({
                "holder_pid": l.holder_pid,
                "ends_in_s": self.seconds_until(l.expires_tick),
            }),
            None => serde_json::Value::Null,
        };
        // What a tuner needs to stay within the daemon's bounds.
        let limits = serde_json::json!({
            "fall_deg": self.cfg.safety.fall_deg,
            "u_max_v": self.cfg.safety.u_max_v,
            "excite_max_v": self.cfg.safety.excite_max_v,
            "trial_theta_max_deg": self.cfg.trial.theta_max_deg,
        });
        format!("excitation={excitation}\nlease={lease}\nlimits={limits}\n")
    }
}
