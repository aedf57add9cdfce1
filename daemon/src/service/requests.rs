//! Request dispatch: one function per request kind. Each returns the reply or the reason
//! it was refused; `handle` turns a refusal into a failure reply with the status block.

use super::{Applied, RequestError, Service};
use poise_control::Reference;
use poise_engine::engine::{Command, TrialSpec};
use poise_engine::validate::{GainCheck, check_gains};
use poise_ipc::{ControlKind, ControlReply, ControlRequest, GainSource, ReferenceMode};
use std::fmt::Write as _;

impl Service {
    /// Answer one control request from an unnamed sender.
    #[cfg(test)]
    pub fn handle(&mut self, req: &ControlRequest) -> ControlReply {
        self.handle_from(req, None)
    }

    /// Answer one control request from process `pid` (the kernel's or iceoryx2's word for
    /// the sender; the tuning lease is held by pid, 0 when unnamed).
    pub fn handle_from(&mut self, req: &ControlRequest, pid: Option<u32>) -> ControlReply {
        let pid = pid.unwrap_or(0);
        let received_ns = poise_engine::rt::now_ns();
        self.queued_ns = 0;
        // A gain set goes to the mailbox before the tick's events are processed (their log
        // lines and history take tens of µs, which a request near a tick boundary has not
        // got); `set_gains` processes them after. Gain sets may queue for successive ticks;
        // anything else sees them applied.
        let parsed = req.kind();
        let set_gains = matches!(parsed, Ok(ControlKind::SetGains));
        if !set_gains {
            self.drain_events();
            self.settle();
        }
        let kind = req.kind;
        let result = match parsed {
            Err(e) => Err(RequestError::Malformed(e)),
            Ok(ControlKind::Status) => Ok(self.status()),
            Ok(ControlKind::SetGains) => self.set_gains(req, pid),
            Ok(ControlKind::RevertGains) => self.revert_gains(req.gain_id),
            Ok(ControlKind::GainHistory) => Ok(self.gain_history()),
            Ok(ControlKind::ListPlugins) => self.list_plugins(),
            Ok(ControlKind::SwitchController) => self.switch_controller(req),
            Ok(ControlKind::Arm) => self.arm(),
            Ok(ControlKind::Disarm) => self.disarm(),
            Ok(ControlKind::SetReference) => self.set_reference_from(req),
            Ok(ControlKind::Lease) => self.lease_request(req, pid),
            Ok(ControlKind::Excite) => self.excite(req, pid),
            Ok(ControlKind::ExciteStop) => self.excite_stop(),
            Ok(ControlKind::KeepTrial) => self.keep_trial(req, pid),
        };
        let mut reply = result.unwrap_or_else(|e| {
            if set_gains {
                // Refused before the mailbox: its reply's status block is as fresh as
                // any other's.
                self.drain_events();
            }
            self.reply_err(kind, &e)
        });
        reply.received_ns = received_ns;
        reply.queued_ns = self.queued_ns;
        reply
    }

    /// A success reply for a command the tick applied (`applied_tick` set).
    fn reply_applied(&self, kind: ControlKind, a: &Applied) -> ControlReply {
        let mut r = self.reply_ok(kind as u32);
        r.applied_tick = a.tick;
        r
    }

    /// A success reply for a gain set the tick applied, with its poles on the model.
    pub(super) fn reply_gains(
        &self,
        kind: ControlKind,
        a: &Applied,
        check: &GainCheck,
    ) -> ControlReply {
        let mut r = self.reply_applied(kind, a);
        r.gain_id = a.gain_id;
        let poles: Vec<[f64; 2]> = check.poles.iter().map(|p| [p.re, p.im]).collect();
        let _ = r.set_poles(&poles);
        r
    }

    fn status(&self) -> ControlReply {
        let mut r = self.reply_ok(ControlKind::Status as u32);
        let mut text = self.runs_with();
        // A serial daemon adds its link counters, as one JSON object on a line.
        if let Some(link) = &self.serial {
            let _ = writeln!(text, "serial={}", link.stats_json());
        }
        text.push_str(&self.tuning_status());
        // The wheel-angle reference of the newest tick (what `cmd_vel` and `reference` move).
        let _ = writeln!(
            text,
            "reference_rad={}",
            self.mailbox.latest.snapshot().r_rad
        );
        r.set_text(&text);
        r
    }

    fn set_gains(&mut self, req: &ControlRequest, pid: u32) -> Result<ControlReply, RequestError> {
        use poise_ipc::control::request_flags::{AUTOTUNE, CONFIRM};
        let values = req.values()?.to_vec();
        let confirm = req.has_flag(CONFIRM);
        if confirm {
            if req.trial_ms == 0 {
                return Err(RequestError::ConfirmNeedsTrial);
            }
            match self.live_lease() {
                Some(l) if l.holder_pid == pid => {}
                Some(_) => self.check_lease_free(pid)?,
                None => return Err(RequestError::LeaseNeeded),
            }
        }
        let check = check_gains(
            &values,
            self.layout,
            &self.models,
            &self.cfg.safety,
            req.force(),
        )
        .map_err(RequestError::GainsRejected)?;
        let trial = (req.trial_ms > 0).then(|| TrialSpec {
            ticks: ((req.trial_ms as f64 / 1000.0) * self.cfg.loop_.rate_hz).ceil() as u64,
            theta_max_rad: self.cfg.trial.theta_max_deg.to_radians(),
            u_max_v: self.cfg.trial.u_max_v,
            confirm,
        });
        let source = if req.has_flag(AUTOTUNE) {
            GainSource::AutotuneTrial
        } else {
            GainSource::Cli
        };
        let a = self.apply_gains(values, source, trial)?;
        self.trial = trial.map(|t| super::tuning::TrialView {
            gain_id: a.gain_id,
            confirm: t.confirm,
        });
        // In the mailbox now: the events may be processed (the reply's status block).
        self.drain_events();
        Ok(self.reply_gains(ControlKind::SetGains, &a, &check))
    }

    /// Back to gain set `gain_id`, or with 0 to the one before the active set.
    fn revert_gains(&mut self, gain_id: u64) -> Result<ControlReply, RequestError> {
        let target = if gain_id == 0 {
            self.history.previous().ok_or(RequestError::NoPrevious)?
        } else {
            self.history
                .find(gain_id)
                .ok_or(RequestError::NoSuchGainSet(gain_id))?
        }
        .clone();
        // It was accepted once; still report its poles on the current model.
        let check = check_gains(
            &target.values,
            self.layout,
            &self.models,
            &self.cfg.safety,
            true,
        )
        .map_err(RequestError::RevertCheck)?;
        let a = self.apply_gains(target.values, GainSource::Revert, None)?;
        Ok(self.reply_gains(ControlKind::RevertGains, &a, &check))
    }

    fn gain_history(&self) -> ControlReply {
        let mut r = self.reply_ok(ControlKind::GainHistory as u32);
        // Newest first, whole lines only, as many as the reply's text field holds.
        r.set_text(&self.history.listing(poise_ipc::control::REPLY_TEXT_LEN - 8));
        r
    }

    fn list_plugins(&self) -> Result<ControlReply, RequestError> {
        let names = poise_plugin::available_plugins(&self.plugin_dir).map_err(|e| {
            RequestError::ListPlugins {
                dir: self.plugin_dir.clone(),
                message: e.to_string(),
            }
        })?;
        let mut text = String::new();
        for n in names {
            let desc = poise_plugin::resolve_plugin(&self.plugin_dir, &n)
                .and_then(poise_plugin::Plugin::load)
                .map(|p| p.description().to_string())
                .unwrap_or_else(|e| format!("(broken: {e})"));
            let _ = writeln!(text, "{n}\t{desc}");
        }
        let mut r = self.reply_ok(ControlKind::ListPlugins as u32);
        r.set_text(&text);
        Ok(r)
    }

    fn arm(&mut self) -> Result<ControlReply, RequestError> {
        let a = self.apply(|request| Command::Arm { request })?;
        if !self.armed {
            // The supervisor's reason, from the event of the tick that applied the request
            // (drained before wait_applied returns).
            let why = match self.last_arm_refusal.take() {
                Some((tick, text)) if tick == a.tick => text,
                _ => "the supervisor did not arm".into(),
            };
            return Err(RequestError::ArmRefused { tick: a.tick, why });
        }
        Ok(self.reply_applied(ControlKind::Arm, &a))
    }

    fn disarm(&mut self) -> Result<ControlReply, RequestError> {
        let a = self.apply(|request| Command::Disarm { request })?;
        Ok(self.reply_applied(ControlKind::Disarm, &a))
    }

    fn set_reference_from(&mut self, req: &ControlRequest) -> Result<ControlReply, RequestError> {
        let reference = self.reference_of(req)?;
        let a = self.apply(|request| Command::SetReference { request, reference })?;
        if req.flags & poise_ipc::request_flags::STREAM != 0 {
            tracing::debug!("reference {reference:?} from tick {} (a stream)", a.tick);
        } else {
            tracing::info!("reference {reference:?} from tick {}", a.tick);
        }
        Ok(self.reply_applied(ControlKind::SetReference, &a))
    }

    /// The reference a request asks for; a ramp starts from the current reference.
    fn reference_of(&self, req: &ControlRequest) -> Result<Reference, RequestError> {
        let c = req.reference()?;
        let current = self.mailbox.latest.snapshot().r_rad;
        let r = match c.mode {
            ReferenceMode::Hold => Reference::Hold {
                value_rad: c.value_rad,
            },
            ReferenceMode::Ramp => Reference::Ramp {
                from_rad: current,
                to_rad: c.value_rad,
                rate_radps: c.rate_rad_s,
            },
            ReferenceMode::Sine => Reference::Sine {
                offset_rad: c.value_rad,
                amplitude_rad: c.amplitude_rad,
                period_s: c.period_s,
            },
            ReferenceMode::Square => Reference::Square {
                offset_rad: c.value_rad,
                amplitude_rad: c.amplitude_rad,
                period_s: c.period_s,
            },
            ReferenceMode::Scenario => match req.name()? {
                "thesis-tracking" => Reference::ThesisTracking,
                other => return Err(RequestError::UnknownScenario(other.to_string())),
            },
        };
        r.validate().map_err(RequestError::Reference)?;
        Ok(r)
    }
}
