//! The service thread: everything that may block or allocate. It serves the `control`
//! request-response service, validates and builds what goes to the tick, turns the tick's
//! events into replies, published gain sets, statistics and log lines, and drops what the
//! tick retired.

use poise_control::Reference;
use poise_engine::config::Config;
use poise_engine::controllers::{self, parse_pairs};
use poise_engine::engine::{Command, Event, GainSlot, Mailbox, TrialOutcome, TrialSpec};
use poise_engine::model::Models;
use poise_engine::supervisor::{Limits, Transition};
use poise_engine::validate::{GainCheck, check_gains};
use poise_ipc::{
    ControlKind, ControlReply, ControlRequest, ControlStatus, GainSet, GainSource, LoopStats,
    ReferenceMode,
};
use poise_plugin::PoiseGains;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// How long a request waits for the tick to apply it.
pub const APPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// One entry of the gain history.
#[derive(Debug, Clone, PartialEq)]
pub struct GainRecord {
    pub gain_id: u64,
    pub applied_tick: u64,
    pub source: GainSource,
    pub controller: String,
    pub values: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Applied {
    tick: u64,
    gain_id: u64,
    u_step_v: f64,
    transfer_v: f64,
}

/// What the service knows of the loop, from the tick's events.
pub struct Service {
    pub cfg: Config,
    mailbox: Arc<Mailbox>,
    models: Models,
    plugin_dir: PathBuf,
    next_request: u64,
    next_gain_id: u64,
    next_controller_id: u32,
    pub history: Vec<GainRecord>,
    controller: String,
    armed: bool,
    /// The newest refused arm request: its tick and the supervisor's reason.
    last_arm_refusal: Option<(u64, String)>,
    applied: HashMap<u64, Applied>,
    /// Gain sets sent but not yet acknowledged, by request id.
    pending: HashMap<u64, GainRecord>,
    pub last_stats: Option<LoopStats>,
    /// Gain sets to publish on `gains` (drained by the caller, which owns the publisher).
    pub to_publish: Vec<GainSet>,
    pub stats_to_publish: Vec<LoopStats>,
    /// The last switch's step in u [V] (bumpless check).
    pub last_switch_u_step_v: Option<f64>,
    /// Where the configuration came from (a file path, or the embedded default).
    pub config_source: String,
    /// Config reloads applied since start.
    pub reloads: u32,
    /// The serial link's counters, reported by `status` (serial driver only).
    pub serial: Option<poise_engine::driver::serial::SerialHandle>,
}

impl Service {
    /// `initial` is the gain set the engine starts with (id 1, applied at tick 0).
    pub fn new(
        cfg: Config,
        mailbox: Arc<Mailbox>,
        models: Models,
        controller: &str,
        initial: &[f64],
    ) -> Self {
        let plugin_dir = cfg.plugin_dir();
        let mut s = Service {
            cfg,
            mailbox,
            models,
            plugin_dir,
            next_request: 1,
            next_gain_id: 2,
            next_controller_id: 2,
            history: Vec::new(),
            controller: controller.to_string(),
            armed: false,
            last_arm_refusal: None,
            applied: HashMap::new(),
            pending: HashMap::new(),
            last_stats: None,
            to_publish: Vec::new(),
            stats_to_publish: Vec::new(),
            last_switch_u_step_v: None,
            config_source: "embedded default".into(),
            reloads: 0,
            serial: None,
        };
        s.record(GainRecord {
            gain_id: 1,
            applied_tick: 0,
            source: GainSource::Config,
            controller: controller.to_string(),
            values: initial.to_vec(),
        });
        s
    }

    fn record(&mut self, r: GainRecord) {
        if let Ok(g) = GainSet::new(
            r.gain_id,
            r.applied_tick,
            r.source,
            &r.controller,
            &r.values,
        ) {
            self.to_publish.push(g);
        }
        self.history.push(r);
    }

    pub fn active(&self) -> &GainRecord {
        self.history
            .last()
            .expect("history starts with the initial set")
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn plugin_dir(&self) -> &PathBuf {
        &self.plugin_dir
    }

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
                } => {
                    if let Some(mut rec) = self.pending.remove(&request) {
                        rec.applied_tick = tick;
                        self.controller = rec.controller.clone();
                        if u_step_v.is_finite() && u_step_v != 0.0 {
                            self.last_switch_u_step_v = Some(u_step_v);
                        }
                        tracing::info!(
                            "gain set {} ({:?}, {}) applied at tick {tick}: K = {:?}",
                            rec.gain_id,
                            rec.source,
                            rec.controller,
                            rec.values
                        );
                        self.record(rec);
                    }
                    self.applied.insert(
                        request,
                        Applied {
                            tick,
                            gain_id,
                            u_step_v,
                            transfer_v,
                        },
                    );
                }
                Event::Supervisor(t) => match t {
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
                },
                Event::TrialEnded {
                    gain_id,
                    restored_gain_id,
                    tick,
                    outcome,
                } => match outcome {
                    TrialOutcome::Kept => {
                        tracing::info!("trial of gain set {gain_id} passed at tick {tick}: kept")
                    }
                    reverted => {
                        let why = match reverted {
                            TrialOutcome::RevertedTheta { theta_deg } => {
                                format!("|theta| = {:.1} deg", theta_deg.abs())
                            }
                            TrialOutcome::RevertedU { u_v } => format!("|u| = {:.2} V", u_v.abs()),
                            TrialOutcome::Kept => unreachable!(),
                        };
                        tracing::warn!(
                            "trial of gain set {gain_id} reverted at tick {tick} ({why} out of bounds): back to gain set {restored_gain_id}"
                        );
                        if let Some(prev) = self
                            .history
                            .iter()
                            .rev()
                            .find(|r| r.gain_id == restored_gain_id)
                            .cloned()
                        {
                            self.record(GainRecord {
                                applied_tick: tick + 1,
                                source: GainSource::TrialRevert,
                                ..prev
                            });
                        }
                    }
                },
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

    fn send(&mut self, cmd: impl FnOnce(u64) -> Command) -> Result<u64, String> {
        let request = self.next_request;
        self.next_request += 1;
        self.mailbox
            .commands
            .push(cmd(request))
            .map_err(|_| "the loop's mailbox is full; try again".to_string())?;
        Ok(request)
    }

    /// Wait until the tick applied `request` and finished that tick.
    fn wait_applied(&mut self, request: u64) -> Result<Applied, String> {
        let t0 = Instant::now();
        loop {
            self.drain_events();
            if let Some(a) = self.applied.get(&request).copied()
                && self.mailbox.last_tick.load(Ordering::Acquire) >= a.tick
            {
                self.applied.remove(&request);
                // The supervisor's verdict for that tick is in the queue now.
                self.drain_events();
                return Ok(a);
            }
            if t0.elapsed() > APPLY_TIMEOUT {
                return Err(format!(
                    "the loop did not apply the request within {} ms (is it running?)",
                    APPLY_TIMEOUT.as_millis()
                ));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    fn status_block(&self) -> ControlStatus {
        let a = self.active();
        ControlStatus::new(
            self.mailbox.last_tick.load(Ordering::Acquire),
            a.gain_id,
            self.armed,
            &self.controller,
            &a.values,
        )
        .unwrap_or_default()
    }

    fn reply_ok(&self, kind: u32) -> ControlReply {
        let mut r = ControlReply::success(kind);
        r.status = self.status_block();
        r
    }

    fn reply_err(&self, kind: u32, msg: &str) -> ControlReply {
        tracing::warn!("request rejected: {msg}");
        let mut r = ControlReply::failure(kind, msg);
        // `error` holds 159 bytes, too few for messages with paths: the whole message
        // rides in `text`, which a failure does not otherwise use.
        if msg.len() >= poise_ipc::control::REPLY_ERROR_LEN {
            r.set_text(msg);
        }
        r.status = self.status_block();
        r
    }

    fn apply_gains(
        &mut self,
        kind: u32,
        values: Vec<f64>,
        source: GainSource,
        trial: Option<TrialSpec>,
        check: GainCheck,
    ) -> ControlReply {
        let gain_id = self.next_gain_id;
        let gains = match PoiseGains::new(gain_id, &values) {
            Ok(g) => g,
            Err(e) => return self.reply_err(kind, &e),
        };
        self.next_gain_id += 1;
        let rec = GainRecord {
            gain_id,
            applied_tick: 0,
            source,
            controller: self.controller.clone(),
            values,
        };
        let slot = Box::new(GainSlot { gains, source });
        let request = match self.send(|request| Command::SetGains {
            request,
            gains: slot,
            trial,
        }) {
            Ok(r) => r,
            Err(e) => return self.reply_err(kind, &e),
        };
        self.pending.insert(request, rec);
        match self.wait_applied(request) {
            Ok(a) => {
                let mut r = self.reply_ok(kind);
                r.gain_id = a.gain_id;
                r.applied_tick = a.tick;
                let poles: Vec<[f64; 2]> = check.poles.iter().map(|p| [p.re, p.im]).collect();
                let _ = r.set_poles(&poles);
                r
            }
            Err(e) => self.reply_err(kind, &e),
        }
    }

    /// Answer one control request.
    pub fn handle(&mut self, req: &ControlRequest) -> ControlReply {
        self.drain_events();
        let kind_raw = req.kind;
        let kind = match req.kind() {
            Ok(k) => k,
            Err(e) => return self.reply_err(kind_raw, &format!("malformed request: {e}")),
        };
        match kind {
            ControlKind::Status => {
                let mut r = self.reply_ok(kind_raw);
                let mut text = self.runs_with();
                // A serial daemon adds its link counters, as one JSON object on a line.
                if let Some(link) = &self.serial {
                    text.push_str(&format!("serial={}\n", link.stats_json()));
                }
                r.set_text(&text);
                r
            }
            ControlKind::SetGains => {
                let values = match req.values() {
                    Ok(v) => v.to_vec(),
                    Err(e) => return self.reply_err(kind_raw, &format!("malformed request: {e}")),
                };
                let check = match check_gains(&values, &self.models, &self.cfg.safety, req.force())
                {
                    Ok(c) => c,
                    Err(e) => return self.reply_err(kind_raw, &format!("gains rejected: {e}")),
                };
                let trial = (req.trial_ms > 0).then(|| TrialSpec {
                    ticks: ((req.trial_ms as f64 / 1000.0) * self.cfg.loop_.rate_hz).ceil() as u64,
                    theta_max_rad: self.cfg.trial.theta_max_deg.to_radians(),
                    u_max_v: self.cfg.trial.u_max_v,
                });
                self.apply_gains(kind_raw, values, GainSource::Cli, trial, check)
            }
            ControlKind::RevertGains => {
                let target = if req.gain_id == 0 {
                    // The set before the active one.
                    let n = self.history.len();
                    if n < 2 {
                        return self.reply_err(kind_raw, "no previous gain set to revert to");
                    }
                    self.history[n - 2].clone()
                } else {
                    match self.history.iter().rev().find(|r| r.gain_id == req.gain_id) {
                        Some(r) => r.clone(),
                        None => {
                            return self.reply_err(
                                kind_raw,
                                &format!("no gain set {} in the history", req.gain_id),
                            );
                        }
                    }
                };
                // It was accepted once; still report its poles on the current model.
                let check = match check_gains(&target.values, &self.models, &self.cfg.safety, true)
                {
                    Ok(c) => c,
                    Err(e) => return self.reply_err(kind_raw, &e),
                };
                self.apply_gains(kind_raw, target.values, GainSource::Revert, None, check)
            }
            ControlKind::GainHistory => {
                let mut r = self.reply_ok(kind_raw);
                // Newest first, whole lines only, as many as the reply's text field holds.
                let mut text = String::new();
                for h in self.history.iter().rev() {
                    let k: Vec<String> = h.values.iter().map(|v| format!("{v:.6}")).collect();
                    let line = format!(
                        "{} {} {:?} {} {}\n",
                        h.gain_id,
                        h.applied_tick,
                        h.source,
                        h.controller,
                        k.join(" ")
                    );
                    if text.len() + line.len() > poise_ipc::control::REPLY_TEXT_LEN - 8 {
                        text.push_str("…\n");
                        break;
                    }
                    text.push_str(&line);
                }
                r.set_text(&text);
                r
            }
            ControlKind::ListPlugins => {
                let names = match poise_plugin::available_plugins(&self.plugin_dir) {
                    Ok(n) => n,
                    Err(e) => {
                        return self.reply_err(
                            kind_raw,
                            &format!("cannot list {}: {e}", self.plugin_dir.display()),
                        );
                    }
                };
                let mut text = String::new();
                for n in names {
                    let desc = poise_plugin::resolve_plugin(&self.plugin_dir, &n)
                        .map_err(|e| e.to_string())
                        .and_then(|p| poise_plugin::Plugin::load(p).map_err(|e| e.to_string()))
                        .map(|p| p.description().to_string())
                        .unwrap_or_else(|e| format!("(broken: {e})"));
                    text.push_str(&format!("{n}\t{desc}\n"));
                }
                let mut r = self.reply_ok(kind_raw);
                r.set_text(&text);
                r
            }
            ControlKind::SwitchController => self.switch_controller(req),
            ControlKind::Arm | ControlKind::Disarm => {
                let arm = kind == ControlKind::Arm;
                let sent = self.send(|request| {
                    if arm {
                        Command::Arm { request }
                    } else {
                        Command::Disarm { request }
                    }
                });
                let result = sent.and_then(|request| self.wait_applied(request));
                match result {
                    Ok(a) if arm && !self.armed => {
                        // The supervisor's reason, from the event of the tick that applied
                        // the request (drained before wait_applied returns).
                        let why = match self.last_arm_refusal.take() {
                            Some((tick, text)) if tick == a.tick => text,
                            _ => "the supervisor did not arm".into(),
                        };
                        self.reply_err(kind_raw, &format!("arm refused at tick {}: {why}", a.tick))
                    }
                    Ok(a) => {
                        let mut r = self.reply_ok(kind_raw);
                        r.applied_tick = a.tick;
                        r
                    }
                    Err(e) => self.reply_err(kind_raw, &e),
                }
            }
            ControlKind::SetReference => {
                let reference = match self.reference_of(req) {
                    Ok(r) => r,
                    Err(e) => return self.reply_err(kind_raw, &e),
                };
                match self
                    .send(|request| Command::SetReference { request, reference })
                    .and_then(|r| self.wait_applied(r))
                {
                    Ok(a) => {
                        tracing::info!("reference {reference:?} from tick {}", a.tick);
                        let mut r = self.reply_ok(kind_raw);
                        r.applied_tick = a.tick;
                        r
                    }
                    Err(e) => self.reply_err(kind_raw, &e),
                }
            }
        }
    }

    fn reference_of(&self, req: &ControlRequest) -> Result<Reference, String> {
        let c = req
            .reference()
            .map_err(|e| format!("malformed request: {e}"))?;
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
            ReferenceMode::Scenario => {
                match req.name().map_err(|e| format!("malformed request: {e}"))? {
                    "thesis-tracking" => Reference::ThesisTracking,
                    other => {
                        return Err(format!(
                            "unknown scenario `{other}` (known: thesis-tracking)"
                        ));
                    }
                }
            }
        };
        r.validate()?;
        Ok(r)
    }

    fn switch_controller(&mut self, req: &ControlRequest) -> ControlReply {
        let kind_raw = req.kind;
        let (name, params) = match (req.name(), req.params()) {
            (Ok(n), Ok(p)) => (n.to_string(), p.to_string()),
            (Err(e), _) | (_, Err(e)) => {
                return self.reply_err(kind_raw, &format!("malformed request: {e}"));
            }
        };
        let pairs = match parse_pairs(&params) {
            Ok(p) => p,
            Err(e) => return self.reply_err(kind_raw, &e),
        };
        let id = self.next_controller_id;
        let loaded =
            match controllers::load(&self.plugin_dir, &name, &pairs, None, &self.models, id) {
                Ok(l) => l,
                Err(e) => {
                    return self.reply_err(kind_raw, &format!("controller switch refused: {e}"));
                }
            };
        let check = match check_gains(&loaded.k, &self.models, &self.cfg.safety, req.force()) {
            Ok(c) => c,
            Err(e) => {
                return self.reply_err(
                    kind_raw,
                    &format!("controller switch refused: {name} designed gains rejected: {e}"),
                );
            }
        };
        self.next_controller_id += 1;
        let gain_id = self.next_gain_id;
        self.next_gain_id += 1;
        let gains = match PoiseGains::new(gain_id, &loaded.k) {
            Ok(g) => g,
            Err(e) => return self.reply_err(kind_raw, &e),
        };
        let rec = GainRecord {
            gain_id,
            applied_tick: 0,
            source: GainSource::Cli,
            controller: loaded.slot.name.clone(),
            values: loaded.k.clone(),
        };
        let slot = Box::new(GainSlot {
            gains,
            source: GainSource::Cli,
        });
        let controller = loaded.slot;
        let request = match self.send(|request| Command::SwitchController {
            request,
            controller,
            gains: slot,
        }) {
            Ok(r) => r,
            Err(e) => return self.reply_err(kind_raw, &e),
        };
        self.pending.insert(request, rec);
        match self.wait_applied(request) {
            Ok(a) => {
                let bound = self.cfg.safety.bumpless_v;
                if a.u_step_v.abs() > bound {
                    tracing::warn!(
                        "controller {name} (instance {id}) took over at tick {} with a step in u of {:+.3} V, beyond safety.bumpless_v = {bound} V",
                        a.tick,
                        a.u_step_v
                    );
                } else {
                    tracing::info!(
                        "controller {name} (instance {id}) took over at tick {}, step in u {:+.3} V ({:+.3} V between the laws, faded out)",
                        a.tick,
                        a.u_step_v,
                        a.transfer_v
                    );
                }
                let mut r = self.reply_ok(kind_raw);
                r.gain_id = a.gain_id;
                r.applied_tick = a.tick;
                let poles: Vec<[f64; 2]> = check.poles.iter().map(|p| [p.re, p.im]).collect();
                let _ = r.set_poles(&poles);
                r.set_text(&format!(
                    "u_step_v={} transfer_v={} bumpless_v={bound}",
                    a.u_step_v, a.transfer_v
                ));
                r
            }
            Err(e) => self.reply_err(kind_raw, &e),
        }
    }

    /// What the daemon runs with, as `key=value` lines (the text of a status reply).
    pub fn runs_with(&self) -> String {
        let driver = match self.cfg.driver.kind {
            poise_engine::config::DriverKind::Sim => "sim".to_string(),
            poise_engine::config::DriverKind::Serial => format!("serial {}", self.cfg.driver.path),
        };
        format!(
            "instance={}\nconfig={}\nreloads={}\ndriver={driver}\nrate_hz={}\nplugin_dir={}\ncontrol_access={:?}\npid={}\n",
            self.cfg.instance,
            self.config_source,
            self.reloads,
            self.cfg.loop_.rate_hz,
            self.plugin_dir.display(),
            self.cfg.control.allow,
            std::process::id()
        )
    }

    /// The models gains are validated on.
    pub fn models(&self) -> &Models {
        &self.models
    }

    /// Apply gains read from a reloaded configuration, already validated (`check`): a new
    /// gain id, taken by the tick at its next boundary. Returns (gain id, tick applied).
    pub fn apply_reloaded_gains(
        &mut self,
        values: Vec<f64>,
        check: GainCheck,
    ) -> Result<(u64, u64), String> {
        let kind = ControlKind::SetGains as u32;
        let r = self.apply_gains(kind, values, GainSource::Reload, None, check);
        if r.is_ok() {
            Ok((r.gain_id, r.applied_tick))
        } else {
            Err(r.error().unwrap_or("not applied").to_string())
        }
    }

    /// A new reference from the next tick on; waits until the tick took it.
    pub fn set_reference(&mut self, reference: Reference) -> Result<u64, String> {
        let request = self.send(|request| Command::SetReference { request, reference })?;
        self.wait_applied(request).map(|a| a.tick)
    }

    /// Apply new supervisor limits (config reload).
    pub fn set_limits(&mut self, limits: Limits) -> Result<u64, String> {
        let request = self.send(|request| Command::SetLimits { request, limits })?;
        self.wait_applied(request).map(|a| a.tick)
    }
}

pub use poise_engine::build::limits_of;
