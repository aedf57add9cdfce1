//! Why a control request (or a reload step) was not carried out. The text is the reply's
//! error message, so each names the value or id at fault.

use poise_engine::controllers::LoadError;
use poise_engine::validate::GainError;
use poise_ipc::IpcError;
use std::path::PathBuf;

/// A refused or failed request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// The request's fields do not decode.
    #[error("malformed request: {0}")]
    Malformed(#[from] IpcError),
    /// `set-gains`: the gains failed validation.
    #[error("gains rejected: {0}")]
    GainsRejected(GainError),
    /// A gain set of the history no longer passes the check (a revert).
    #[error(transparent)]
    RevertCheck(GainError),
    /// The gain set could not be built.
    #[error("{0}")]
    Gains(poise_plugin::GainSetError),
    /// The command queue to the tick is full.
    #[error("the loop's mailbox is full; try again")]
    MailboxFull,
    /// The tick did not acknowledge the command in time.
    #[error("the loop did not apply the request within {timeout_ms} ms (is it running?)")]
    NotApplied {
        /// How long the service waited.
        timeout_ms: u128,
    },
    /// `revert` with no earlier set.
    #[error("no previous gain set to revert to")]
    NoPrevious,
    /// `revert` to an id the history does not hold.
    #[error("no gain set {0} in the history")]
    NoSuchGainSet(u64),
    /// The plugin directory could not be read.
    #[error("cannot list {}: {message}", dir.display())]
    ListPlugins {
        /// The plugin directory.
        dir: PathBuf,
        /// Why.
        message: String,
    },
    /// Controller parameters that are not `key=value`.
    #[error("{0}")]
    Params(poise_plugin::ParamError),
    /// The new controller could not be loaded.
    #[error("controller switch refused: {0}")]
    SwitchLoad(LoadError),
    /// The new controller's gains failed validation.
    #[error("controller switch refused: {name} designed gains rejected: {source}")]
    SwitchGains {
        /// The plugin.
        name: String,
        /// Why the check refused them.
        source: GainError,
    },
    /// The supervisor did not arm.
    #[error("arm refused at tick {tick}: {why}")]
    ArmRefused {
        /// The tick that applied the request.
        tick: u64,
        /// The supervisor's reason.
        why: String,
    },
    /// An invalid reference.
    #[error("{0}")]
    Reference(poise_control::ReferenceError),
    /// A scenario name the daemon does not know.
    #[error("unknown scenario `{0}` (known: thesis-tracking)")]
    UnknownScenario(String),
    /// Another process holds the tuning lease.
    #[error(
        "the tuning lease is held by pid {holder_pid} (for {ends_in_s:.1} s more unless renewed)"
    )]
    LeaseHeld {
        /// Its holder.
        holder_pid: u32,
        /// Until it lapses unrenewed \[s\].
        ends_in_s: f64,
    },
    /// A lease longer than a holder may go without renewing.
    #[error("lease of {ms} ms: at most {max_ms} ms (renew it instead)")]
    LeaseTooLong {
        /// Asked for.
        ms: u32,
        /// The bound.
        max_ms: u32,
    },
    /// A confirm-trial without the lease.
    #[error("a confirm-trial needs the tuning lease: take it first (Lease request)")]
    LeaseNeeded,
    /// A confirm-trial without a trial length.
    #[error("a confirm-trial needs a trial length (trial_ms > 0)")]
    ConfirmNeedsTrial,
    /// An excitation signal that does not parse.
    #[error("{0}")]
    Signal(poise_engine::excite::SignalError),
    /// An excitation whose duration is not a positive number up to the bound.
    #[error("excitation of {for_s} s: the duration must be in (0, 3600] s")]
    ExciteDuration {
        /// Asked for \[s\].
        for_s: f64,
    },
    /// An excitation above `[safety] excite_max_v`.
    #[error(
        "excitation {signal}: amplitude {amplitude_v} V is above safety.excite_max_v = {cap_v} V"
    )]
    ExciteAboveCap {
        /// The signal.
        signal: String,
        /// Its amplitude (σ for Gaussian noise) \[V\].
        amplitude_v: f64,
        /// The cap \[V\].
        cap_v: f64,
    },
    /// A request that needs the motors driven.
    #[error("{0} refused: the loop is disarmed (poise arm first)")]
    NotArmed(&'static str),
    /// Another process's excitation runs.
    #[error("an excitation of pid {holder_pid} runs (for {ends_in_s:.1} s more)")]
    ExcitationHeld {
        /// Its holder.
        holder_pid: u32,
        /// Until it ends \[s\].
        ends_in_s: f64,
    },
    /// `KeepTrial` with no trial running.
    #[error("no gain trial is running")]
    NoTrial,
    /// `KeepTrial` after the trial ended otherwise.
    #[error("the trial of gain set {gain_id} already ended: gain set {running} runs")]
    TrialOver {
        /// The tried set.
        gain_id: u64,
        /// The set running now.
        running: u64,
    },
}
