//! The service thread: everything that may block or allocate. It serves the `control`
//! request-response service, validates and builds what goes to the tick, turns the tick's
//! events into replies, published gain sets, statistics and log lines, and drops what the
//! tick retired.
//!
//! Its parts: `requests` (one function per request kind), `switch` (controller switching),
//! `events` (what the tick reports), `history` (the gain history); the reload (`reload.rs`)
//! goes through the methods at the end of this file.

mod error;
mod events;
mod history;
mod requests;
mod switch;
#[cfg(test)]
mod tests;
mod tuning;

pub use error::RequestError;
pub use history::{GainHistory, GainRecord};

use events::Applied;
use poise_control::Reference;
use poise_engine::config::{Config, ControlSection, ReferenceSection, SafetyConfig, TrialConfig};
use poise_engine::driver::serial::SerialHandle;
use poise_engine::engine::{Command, GainSlot, Mailbox, TrialSpec};
use poise_engine::model::Models;
use poise_engine::supervisor::Limits;
use poise_engine::validate::GainLayout;
use poise_ipc::{ControlReply, ControlStatus, GainSource, LoopStats};
use poise_plugin::PoiseGains;
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// How long a request waits for the tick to apply it.
pub const APPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// Gain sets replied to ahead of their tick at most; the next waits for the oldest, so a
/// client swapping faster than the loop is paced by it rather than refused.
const SCHEDULED_MAX: usize = 8;

/// What the service knows of the loop, from the tick's events, and what it serves.
pub struct Service {
    cfg: Config,
    mailbox: Arc<Mailbox>,
    models: Models,
    plugin_dir: PathBuf,
    next_request: u64,
    next_controller_id: u32,
    history: GainHistory,
    controller: String,
    /// The gains the running controller takes (4, or 5 with integral action).
    layout: GainLayout,
    armed: bool,
    /// The newest refused arm request: its tick and the supervisor's reason.
    last_arm_refusal: Option<(u64, String)>,
    /// Acknowledgements not yet collected by `wait_applied`, by request id.
    applied: HashMap<u64, Applied>,
    /// Gain sets sent but not yet acknowledged, by request id.
    pending: HashMap<u64, GainRecord>,
    /// Gain sets replied to before their tick ran, oldest first, with that tick: the
    /// tick that takes each is certain (`Mailbox::push_for_next_tick`, and one set per
    /// tick). Any other request first waits for them (`settle`), so its reply sees them.
    scheduled: VecDeque<(u64, u64)>,
    last_stats: Option<LoopStats>,
    /// When the request being handled sent its command to the mailbox (its reply's
    /// `queued_ns`; 0 before it does).
    queued_ns: u64,
    /// Statistics to publish on `stats` (taken by the caller, which owns the publisher).
    stats_to_publish: Vec<LoopStats>,
    /// Where the configuration came from (a file path, or the embedded default).
    config_source: String,
    /// Config reloads applied since start.
    reloads: u32,
    /// The serial link's counters, reported by `status` (serial driver only).
    serial: Option<SerialHandle>,
    /// The CPU the loop thread has to itself (`realtime.isolate_loop`), if any.
    loop_cpu: Option<usize>,
    /// The tuning lease, as last granted (the tick ends it when it lapses).
    lease: Option<poise_engine::engine::Lease>,
    /// The excitation running, if any.
    excitation: Option<tuning::ExcitationView>,
    /// The trial running, if any.
    trial: Option<tuning::TrialView>,
}

impl Service {
    /// `initial` is the gain set the engine starts with (id 1, applied at tick 0), run by
    /// `controller`, which takes gains as `layout` says.
    pub fn new(
        cfg: Config,
        mailbox: Arc<Mailbox>,
        models: Models,
        controller: &str,
        layout: GainLayout,
        initial: &[f64],
    ) -> Self {
        let plugin_dir = cfg.plugin_dir();
        let history_len = cfg.service.history_len;
        Service {
            cfg,
            mailbox,
            models,
            plugin_dir,
            next_request: 1,
            next_controller_id: 2,
            history: GainHistory::new(
                GainRecord {
                    gain_id: 1,
                    applied_tick: 0,
                    source: GainSource::Config,
                    controller: controller.to_string(),
                    values: initial.to_vec(),
                },
                history_len,
            ),
            controller: controller.to_string(),
            layout,
            armed: false,
            last_arm_refusal: None,
            applied: HashMap::new(),
            pending: HashMap::new(),
            scheduled: VecDeque::new(),
            last_stats: None,
            queued_ns: 0,
            stats_to_publish: Vec::new(),
            config_source: "embedded default".into(),
            reloads: 0,
            serial: None,
            loop_cpu: None,
            lease: None,
            excitation: None,
            trial: None,
        }
    }

    /// Say where the configuration came from (the `config=` line of `status`).
    pub fn set_config_source(&mut self, source: String) {
        self.config_source = source;
    }

    /// The CPU the loop has to itself: `status` says it as `loop_cpu`, and the tools that
    /// run beside the daemon for long (bridges, recorder, watch) keep off it.
    pub fn set_loop_cpu(&mut self, cpu: Option<usize>) {
        self.loop_cpu = cpu;
    }

    /// The serial link whose counters `status` reports.
    pub fn set_serial(&mut self, serial: Option<SerialHandle>) {
        self.serial = serial;
    }

    /// The active gain set.
    pub fn active(&self) -> &GainRecord {
        self.history.active()
    }

    /// The gain history.
    #[cfg(test)]
    pub fn history(&self) -> &GainHistory {
        &self.history
    }

    /// Whether the supervisor is armed (as of the last event drained).
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The configuration the service checks with (the start's, with the reloads applied).
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The models gains are validated on.
    pub fn models(&self) -> &Models {
        &self.models
    }

    /// The gains the running controller takes.
    pub fn layout(&self) -> GainLayout {
        self.layout
    }

    /// The newest loop statistics.
    pub fn last_stats(&self) -> Option<LoopStats> {
        self.last_stats
    }

    /// Gain sets to publish on `gains`, since the last call.
    pub fn take_gain_sets(&mut self) -> Vec<poise_ipc::GainSet> {
        self.history.take_unpublished()
    }

    /// Statistics to publish on `stats`, since the last call.
    pub fn take_stats(&mut self) -> Vec<LoopStats> {
        std::mem::take(&mut self.stats_to_publish)
    }

    fn send(&mut self, cmd: impl FnOnce(u64) -> Command) -> Result<u64, RequestError> {
        self.settle();
        self.send_for_next_tick(cmd).map(|(request, _)| request)
    }

    /// Send `cmd`; also the first tick whose pops will see it, when that is certain.
    fn send_for_next_tick(
        &mut self,
        cmd: impl FnOnce(u64) -> Command,
    ) -> Result<(u64, Option<u64>), RequestError> {
        let request = self.next_request;
        self.next_request += 1;
        let at = self
            .mailbox
            .push_for_next_tick(cmd(request))
            .map_err(|_| RequestError::MailboxFull)?;
        self.queued_ns = poise_engine::rt::now_ns();
        Ok((request, at))
    }

    /// Whether the tick ran within the last three periods: a promise of "the next tick"
    /// needs a loop that ticks (not one before its first tick, stalled, stopped, or on a
    /// virtual clock, whose heartbeat is not wall time).
    fn loop_is_live(&self) -> bool {
        let beat_ns = self.mailbox.heartbeat_ns.load(Ordering::Acquire);
        beat_ns != 0
            && poise_engine::rt::now_ns().saturating_sub(beat_ns) < 3 * self.cfg.period_ns()
    }

    /// Wait for the gain sets replied to ahead of their tick.
    pub(super) fn settle(&mut self) {
        while !self.scheduled.is_empty() {
            self.settle_oldest();
        }
    }

    fn settle_oldest(&mut self) {
        if let Some((request, tick)) = self.scheduled.pop_front()
            && let Err(e) = self.wait_applied(request)
        {
            tracing::error!("gain set promised to tick {tick} was not applied: {e}");
        }
    }

    /// Wait until the tick applied `request` and finished that tick.
    fn wait_applied(&mut self, request: u64) -> Result<Applied, RequestError> {
        let t0 = Instant::now();
        // The tick unparks this thread after a tick that acknowledged a command (the
        // first thread to wait registers; any other polls at the park's timeout).
        let _ = self.mailbox.acknowledged.set(std::thread::current());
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
                return Err(RequestError::NotApplied {
                    timeout_ms: APPLY_TIMEOUT.as_millis(),
                });
            }
            std::thread::park_timeout(Duration::from_micros(200));
        }
    }

    /// Send `cmd` and wait for the tick to apply it.
    fn apply(&mut self, cmd: impl FnOnce(u64) -> Command) -> Result<Applied, RequestError> {
        let request = self.send(cmd)?;
        self.wait_applied(request)
    }

    fn status_block(&self) -> ControlStatus {
        // A set replied to ahead of its tick is the one in force by the time this arrives.
        let a = self
            .scheduled
            .back()
            .and_then(|(r, _)| self.pending.get(r))
            .unwrap_or_else(|| self.active());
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

    fn reply_err(&self, kind: u32, e: &RequestError) -> ControlReply {
        let msg = e.to_string();
        tracing::warn!("request rejected: {msg}");
        let mut r = ControlReply::failure(kind, &msg);
        // `error` holds 159 bytes, too few for messages with paths: the whole message
        // rides in `text`, which a failure does not otherwise use.
        if msg.len() >= poise_ipc::control::REPLY_ERROR_LEN {
            r.set_text(&msg);
        }
        r.status = self.status_block();
        r
    }

    /// Send a new gain set (already validated) to the tick. Wait until it applied it,
    /// unless the tick that will is certain: then reply at once (a gain set's reply holds
    /// nothing the tick computes), and let the next request wait (`settle`).
    fn apply_gains(
        &mut self,
        values: Vec<f64>,
        source: GainSource,
        trial: Option<TrialSpec>,
    ) -> Result<Applied, RequestError> {
        let gain_id = self.history.next_id();
        let gains = PoiseGains::new(gain_id, &values).map_err(RequestError::Gains)?;
        self.history.take_id();
        let rec = GainRecord {
            gain_id,
            applied_tick: 0,
            source,
            controller: self.controller.clone(),
            values,
        };
        let slot = Box::new(GainSlot { gains, source });
        if self.scheduled.len() >= SCHEDULED_MAX {
            self.settle_oldest();
        }
        let live = self.loop_is_live();
        let (request, at) = self.send_for_next_tick(|request| Command::SetGains {
            request,
            gains: slot,
            trial,
        })?;
        self.pending.insert(request, rec);
        match at.filter(|_| live) {
            Some(first) => {
                // Behind a set still queued for a later tick, one tick after it.
                let tick = self
                    .scheduled
                    .back()
                    .map_or(first, |&(_, t)| first.max(t + 1));
                self.scheduled.push_back((request, tick));
                Ok(Applied {
                    tick,
                    gain_id,
                    u_step_v: 0.0,
                    transfer_v: 0.0,
                })
            }
            None => self.wait_applied(request),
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
        ) + &self
            .loop_cpu
            .map_or(String::new(), |c| format!("loop_cpu={c}\n"))
    }

    // ---- What a configuration reload changes (reload.rs) ----

    /// Apply gains read from a reloaded configuration, already validated: a new gain id,
    /// taken by the tick at its next boundary; then keep them as the configured gains.
    /// Returns (gain id, tick applied).
    pub fn apply_reloaded_gains(&mut self, values: Vec<f64>) -> Result<(u64, u64), RequestError> {
        let a = self.apply_gains(values.clone(), GainSource::Reload, None)?;
        self.cfg.controller.gains = Some(values);
        Ok((a.gain_id, a.tick))
    }

    /// A new reference from the next tick on; waits until the tick took it, then keeps
    /// `section` as the configured reference. The tick applied.
    pub fn set_reference(
        &mut self,
        reference: Reference,
        section: &ReferenceSection,
    ) -> Result<u64, RequestError> {
        let a = self.apply(|request| Command::SetReference { request, reference })?;
        self.cfg.reference = section.clone();
        Ok(a.tick)
    }

    /// Apply new supervisor limits; the tick applied.
    pub fn set_limits(&mut self, limits: Limits) -> Result<u64, RequestError> {
        self.apply(|request| Command::SetLimits { request, limits })
            .map(|a| a.tick)
    }

    /// Check later requests against these bounds: safety (except `arm_at_start`, which only
    /// matters at start), the stale-sensor limit, trial bounds and `controller.force`.
    pub fn adopt_checks(
        &mut self,
        safety: &SafetyConfig,
        stale_ticks: u32,
        trial: &TrialConfig,
        force: bool,
    ) {
        let arm_at_start = self.cfg.safety.arm_at_start;
        self.cfg.safety = safety.clone();
        self.cfg.safety.arm_at_start = arm_at_start;
        self.cfg.driver.stale_ticks = stale_ticks;
        self.cfg.trial = trial.clone();
        self.cfg.controller.force = force;
    }

    /// Keep the `[control]` section the new access policy came from.
    pub fn adopt_control(&mut self, control: &ControlSection) {
        self.cfg.control = control.clone();
    }

    /// Count one applied reload.
    pub fn count_reload(&mut self) {
        self.reloads += 1;
    }
}

pub use poise_engine::build::limits_of;
