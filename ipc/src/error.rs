//! Errors of poise-ipc.
//!
//! [`IpcError`] is for setup and for the non-real-time side; it may carry a `String`.
//! [`PublishError`] is what the real-time publish path returns: `Copy`, no heap, so a
//! failing tick does not allocate to report it.

use iceoryx2::port::notifier::NotifierNotifyError;
use iceoryx2::port::{LoanError, SendError};

/// Errors of building payloads, naming services and opening ports.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcError {
    /// Instance names are 1..=32 of `[A-Za-z0-9_-]`, starting with a letter or digit.
    #[error("invalid instance name {name:?}: {why}")]
    InvalidInstance {
        /// The name given.
        name: String,
        /// The rule it breaks.
        why: &'static str,
    },
    /// The private iceoryx2 prefix must be a plain file name fragment.
    #[error("invalid iceoryx2 prefix {prefix:?}: {why}")]
    InvalidPrefix {
        /// The prefix given.
        prefix: String,
        /// The rule it breaks.
        why: &'static str,
    },
    /// The private iceoryx2 root path could not be used.
    #[error("invalid iceoryx2 root path {root:?}: {why}")]
    InvalidRoot {
        /// The path given.
        root: String,
        /// What failed (the I/O error or the rule it breaks).
        why: String,
    },
    /// The iceoryx2 config file could not be read or parsed.
    #[error("iceoryx2 config file {path:?}: {why}")]
    ConfigFile {
        /// The file.
        path: String,
        /// What failed.
        why: String,
    },
    /// A text does not fit its fixed-size field (fields that must not be cut).
    #[error("{field} is {len} bytes, the field holds at most {max}")]
    TextTooLong {
        /// The payload field, e.g. `GainSet::controller`.
        field: &'static str,
        /// The length given.
        len: usize,
        /// The capacity of the field.
        max: usize,
    },
    /// A text contains a NUL byte, which would end it early for C and Python readers.
    #[error("{field} contains a NUL byte")]
    TextContainsNul {
        /// The payload field.
        field: &'static str,
    },
    /// A received text field is not UTF-8.
    #[error("{field} is not valid UTF-8 (valid up to byte {valid_up_to})")]
    InvalidUtf8 {
        /// The payload field.
        field: &'static str,
        /// Length of the valid UTF-8 prefix.
        valid_up_to: usize,
    },
    /// More values than a fixed array holds, or a received length beyond the array.
    #[error("{field}: {len} values, at most {max} fit")]
    TooManyValues {
        /// The payload field, e.g. `GainSet::controller`.
        field: &'static str,
        /// The length given.
        len: usize,
        /// The capacity of the field.
        max: usize,
    },
    /// A received enum discriminant that this version does not know.
    #[error("unknown {what} value {value}")]
    UnknownDiscriminant {
        /// The enum, e.g. `ControlKind`.
        what: &'static str,
        /// The value received.
        value: u32,
    },
    /// A `key=value` pair in a params text is malformed.
    #[error("params: {pair:?} is not key=value")]
    MalformedParam {
        /// The offending pair.
        pair: String,
    },
    /// No control server is connected to the client.
    #[error("no control server is connected to {service}")]
    NoServer {
        /// The control service name.
        service: String,
    },
    /// The service does not exist: no daemon (publisher) has created it.
    #[error("{service} does not exist: no daemon publishes it")]
    NoPublisher {
        /// The service name.
        service: String,
    },
    /// No reply came before the timeout.
    #[error("no reply on {service} within {timeout_ms} ms")]
    Timeout {
        /// The control service name.
        service: String,
        /// How long the client waited \[ms\].
        timeout_ms: u64,
    },
    /// An iceoryx2 call failed; `op` says which, `detail` is iceoryx2's error.
    #[error("iceoryx2: {op} failed: {detail}")]
    Iceoryx {
        /// The operation, e.g. `open state service`.
        op: &'static str,
        /// iceoryx2's error, debug-formatted.
        detail: String,
    },
}

impl IpcError {
    pub(crate) fn iceoryx(op: &'static str, err: impl core::fmt::Debug) -> Self {
        IpcError::Iceoryx {
            op,
            detail: format!("{err:?}"),
        }
    }
}

/// Result alias for poise-ipc.
pub type Result<T, E = IpcError> = core::result::Result<T, E>;

/// A failed publish on the real-time path. `Copy` and heap-free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PublishError {
    /// No free sample in the publisher's shared-memory pool.
    #[error("loan failed: {0:?}")]
    Loan(LoanError),
    /// Delivery failed (not raised for a full subscriber: that sample is discarded).
    #[error("send failed: {0:?}")]
    Send(SendError),
    /// The per-tick event could not be signalled.
    #[error("notify failed: {0:?}")]
    Notify(NotifierNotifyError),
}

impl From<PublishError> for IpcError {
    fn from(e: PublishError) -> Self {
        IpcError::iceoryx("publish", e)
    }
}
