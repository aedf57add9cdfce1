//! The one trait autotune drives a robot through: a live daemon (its control socket and
//! state stream) or the in-process lockstep engine. Every step is a request the daemon
//! checks, so a rig cannot do what `poise` could not.

use poise_engine::excite::Signal;
use poise_ipc::StateSample;

/// What the rig says about the loop before a round.
#[derive(Debug, Clone, PartialEq)]
pub struct RigStatus {
    /// The supervisor drives the motors.
    pub armed: bool,
    /// The controller running (`none` without one).
    pub controller: String,
    /// Its gain set id.
    pub gain_id: u64,
    /// Its gains.
    pub k: Vec<f64>,
    /// The loop's period \[s\].
    pub dt_s: f64,
    /// The supervisor's fall limit on |θ| \[rad\].
    pub fall_rad: f64,
    /// `[safety] excite_max_v` \[V\].
    pub excite_max_v: f64,
    /// The law's viscous compensation b \[V/(rad/s)\] (what the model a design sees adds).
    pub friction_b: f64,
}

/// What `run`'s watcher says after each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watch {
    /// Go on.
    Continue,
    /// Stop here: the samples so far are the window.
    Stop,
}

/// Why a rig step failed.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The daemon refused a request, with its reason.
    #[error("{what} refused: {why}")]
    Refused {
        /// The request.
        what: &'static str,
        /// The daemon's reason.
        why: String,
    },
    /// The daemon could not be reached, or its stream stopped.
    #[error("{0}")]
    Lost(String),
    /// Stopped by the user (Ctrl-C).
    #[error("stopped")]
    Stopped,
}

/// A robot autotune can tune.
pub trait Rig {
    /// The loop as it is now.
    ///
    /// # Errors
    /// The daemon cannot be reached.
    fn status(&mut self) -> Result<RigStatus, RigError>;
    /// Let `ticks` ticks pass, returning their samples; `watch` sees each and may stop
    /// the run early.
    ///
    /// # Errors
    /// The stream stopped, or the user did.
    fn run(
        &mut self,
        ticks: u64,
        watch: &mut dyn FnMut(&StateSample) -> Watch,
    ) -> Result<Vec<StateSample>, RigError>;
    /// Add `signal` to u for `for_s` (ended by the rig's lease if this process dies).
    ///
    /// # Errors
    /// A refusal (cap, disarmed, lease held elsewhere).
    fn excite(&mut self, signal: Signal, for_s: f64) -> Result<(), RigError>;
    /// End the excitation.
    ///
    /// # Errors
    /// The daemon cannot be reached.
    fn stop_excite(&mut self) -> Result<(), RigError>;
    /// Run `k` on a confirm-trial (reverted to the set before autotune unless kept, and
    /// when the lease ends); returns its gain id.
    ///
    /// # Errors
    /// A refusal (the daemon's own gain checks).
    fn trial(&mut self, k: &[f64]) -> Result<u64, RigError>;
    /// Keep the set on trial, named as autotune's in the gain history.
    ///
    /// # Errors
    /// The trial ended already (reverted by the daemon).
    fn keep(&mut self) -> Result<(), RigError>;
    /// Back to gain set `gain_id` (the one before autotune).
    ///
    /// # Errors
    /// The daemon cannot be reached or refuses.
    fn revert(&mut self, gain_id: u64) -> Result<(), RigError>;
    /// A new reference r(t), its time starting now.
    ///
    /// # Errors
    /// The daemon cannot be reached or refuses.
    fn reference(&mut self, r: poise_control::Reference) -> Result<(), RigError>;
    /// Supervisor trips (falls) seen so far.
    fn falls(&self) -> u32;
}
