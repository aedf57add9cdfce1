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
}
