//! Why a benchmark could not run.

use crate::daemon::DaemonNotFound;
use poise_client::ClientError;

/// Why a benchmark (or the load it attaches) stopped.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The daemon under test is not there.
    #[error(transparent)]
    Daemon(#[from] DaemonNotFound),
    /// The daemon did not answer.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// A file or process operation failed.
    #[error("{what}: {source}")]
    Io {
        /// The file or program, and what was done with it.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// An operation of the OS failed where the message says enough.
    #[error(transparent)]
    Os(#[from] std::io::Error),
    /// A run did not go as measured (no advertisement, no messages, a bad flag): what
    /// happened, with the run's parameters.
    #[error("{0}")]
    Run(String),
}

impl BenchError {
    /// An I/O error on `what`.
    pub fn io(what: impl std::fmt::Display) -> impl FnOnce(std::io::Error) -> BenchError {
        let what = what.to_string();
        move |source| BenchError::Io { what, source }
    }
}

impl From<String> for BenchError {
    fn from(s: String) -> Self {
        BenchError::Run(s)
    }
}

impl From<&str> for BenchError {
    fn from(s: &str) -> Self {
        BenchError::Run(s.to_string())
    }
}
