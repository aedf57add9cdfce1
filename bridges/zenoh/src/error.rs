//! Why a `poise-zenoh` command (the bridge, a remote reader, a benchmark) refused or
//! stopped.

use crate::session::ZenohError;
use poise_bench::BenchError;
use poise_client::{ClientError, FeedError, RequestError, SubscribeError};
use poise_ipc::IpcError;
use poise_record::RecordError;

/// Why a remote reader found nothing to read, or a fleet recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// No bridge answered the status query.
    #[error(
        "--remote {endpoint}: no bridge answers on {key} within {wait_s} s (is `poise zenoh --instance {instance}` running there?)"
    )]
    NoBridge {
        /// `--remote`.
        endpoint: String,
        /// The status key queried.
        key: String,
        /// The instance.
        instance: String,
        /// How long it waited [s].
        wait_s: u64,
    },
    /// More than one robot serves the instance and `--robot` was not given.
    #[error("--remote {endpoint}: several robots serve instance {instance}: {}; pick one with --robot", robots.join(", "))]
    SeveralRobots {
        /// `--remote`.
        endpoint: String,
        /// The instance.
        instance: String,
        /// The robots that answered.
        robots: Vec<String>,
    },
    /// The bridge answered the status query with a refusal.
    #[error("{0}")]
    Refused(String),
    /// The subscription's callback side went away.
    #[error("{source_name}: the Zenoh subscription closed")]
    Closed {
        /// The state key.
        source_name: String,
    },
    /// `--robot '*'` with `--out FILE`.
    #[error(
        "--robot '*' records one series of files per robot: --out must be a directory (DIR/), not {out}"
    )]
    FleetNeedsDir {
        /// `--out`.
        out: String,
    },
    /// No robot published within `--wait`.
    #[error(
        "--remote {endpoint}: no robot publishes on {key} within {wait_s} s (is a `poise zenoh --instance {instance}` bridge reachable there?)"
    )]
    NoRobot {
        /// `--remote`.
        endpoint: String,
        /// The state key subscribed to.
        key: String,
        /// The instance.
        instance: String,
        /// `--wait` [s].
        wait_s: f64,
    },
    /// A signal came before any robot did.
    #[error("stopped before any robot appeared")]
    Stopped,
    /// Some robots' recordings failed (each said why on stderr).
    #[error("the recording of robot(s) {} failed", robots.join(", "))]
    FleetFailed {
        /// Those robots.
        robots: Vec<String>,
    },
}

/// Why a `poise-zenoh` command stopped.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Zenoh refused (a bad robot name, endpoint or configuration, a session, a query).
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    /// A remote reader found nothing to read.
    #[error(transparent)]
    Remote(#[from] RemoteError),
    /// The daemon could not be reached.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The daemon's topics could not be subscribed to.
    #[error(transparent)]
    Subscribe(#[from] SubscribeError),
    /// A stream failed or went quiet.
    #[error(transparent)]
    Feed(#[from] FeedError),
    /// A recording was refused or failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// A request could not be built.
    #[error(transparent)]
    Request(#[from] RequestError),
    /// Shared memory or an instance name refused.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A benchmark stopped.
    #[error(transparent)]
    Bench(#[from] BenchError),
    /// A thread or output operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
}

impl From<std::io::Error> for Error {
    fn from(source: std::io::Error) -> Self {
        Error::Io {
            what: "writing the output",
            source,
        }
    }
}

impl From<poise_bench::DaemonNotFound> for Error {
    fn from(e: poise_bench::DaemonNotFound) -> Self {
        Error::Bench(e.into())
    }
}

/// A benchmark run that did not go as measured, said where it happened.
impl From<String> for Error {
    fn from(s: String) -> Self {
        Error::Bench(BenchError::Run(s))
    }
}

impl From<&str> for Error {
    fn from(s: &str) -> Self {
        Error::Bench(BenchError::Run(s.to_string()))
    }
}
