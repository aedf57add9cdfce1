//! Why `poised` could not start or finish a run.

use crate::access::AccessError;
use crate::service::RequestError;
use poise_ipc::IpcError;
use std::path::PathBuf;

/// An error of [`run`](crate::run()): each names what failed, and the file or service.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The engine could not be built (controller, gains, driver, reference).
    #[error(transparent)]
    Build(#[from] poise_engine::build::BuildError),
    /// `[control]` names a user or group that does not resolve.
    #[error(transparent)]
    Access(#[from] AccessError),
    /// The configured reference could not be queued for the first tick.
    #[error(transparent)]
    Request(#[from] RequestError),
    /// `--samples-out` could not be created.
    #[error("{}: {source}", path.display())]
    SamplesFile {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// `--samples-out` could not be written to the end.
    #[error("samples file: {source}")]
    SamplesWrite {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A thread could not be started.
    #[error("cannot start the {which} thread: {source}")]
    Thread {
        /// `loop`, `publisher` or `janitor`.
        which: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// The publisher thread ended before the loop could start.
    #[error("the publisher thread died at start")]
    PublisherDied,
    /// The service thread's iceoryx2 node could not be opened.
    #[error("cannot open iceoryx2 node: {0}")]
    Node(IpcError),
    /// A shared-memory service could not be opened.
    #[error("cannot open the {what} service: {source}")]
    Service {
        /// `state`, `gains`, `stats` or `control`.
        what: &'static str,
        /// Why.
        source: IpcError,
    },
    /// A thread panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
}
