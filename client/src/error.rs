//! Why a client could not reach the daemon, or what a request or subscription refused.

use poise_ipc::IpcError;
use poise_ipc::socket::SocketError;

/// Why a client could not reach the daemon.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The iceoryx2 node could not be opened.
    #[error("cannot open iceoryx2 node: {0}")]
    Node(#[source] IpcError),
    /// The control service could not be opened.
    #[error("cannot open the control service: {0}")]
    Service(#[source] IpcError),
    /// Nobody serves the instance's control service (or it did not answer in time).
    #[error(
        "no daemon answers on poise/{instance}/control: is poised running with instance `{instance}` (and the same iceoryx2 configuration)?{}",
        cause.as_ref().map(|e| format!(" ({e})")).unwrap_or_default()
    )]
    NoDaemon {
        /// The instance asked for.
        instance: String,
        /// What the request saw (no server, or a timeout); none when connecting.
        cause: Option<NoReply>,
    },
    /// The request failed otherwise.
    #[error(transparent)]
    Request(IpcError),
    /// The control socket failed otherwise.
    #[error(transparent)]
    Socket(SocketError),
    /// The control socket's path could not be made from the iceoryx2 configuration.
    #[error("control socket path: {0}")]
    SocketPath(#[source] IpcError),
}

/// What a request that got no reply saw, by the way it went.
#[derive(Debug, thiserror::Error)]
pub enum NoReply {
    /// Over the control socket.
    #[error(transparent)]
    Socket(SocketError),
    /// Over the iceoryx2 service.
    #[error(transparent)]
    Shm(IpcError),
}

/// Why a subscription to a daemon's topics did not open.
#[derive(Debug, thiserror::Error)]
pub enum SubscribeError {
    /// The iceoryx2 node could not be opened.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The daemon did not offer its topics in time.
    #[error(
        "cannot subscribe to poise/{instance}/{topics} within {timeout_s} s: {source} (is poised running with instance `{instance}`?)"
    )]
    Timeout {
        /// The instance asked for.
        instance: String,
        /// The topics: `state`, or `{state,gains,stats}`.
        topics: &'static str,
        /// How long it waited [s].
        timeout_s: f64,
        /// What iceoryx2 said the last time.
        #[source]
        source: IpcError,
    },
    /// The stop flag was set before the daemon appeared.
    #[error("stopped before the daemon appeared")]
    Stopped,
}

/// Why a feed of a daemon's payloads failed.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    /// The shared-memory subscription failed (a signal interrupting its wait is one).
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Another transport's feed failed (a `poise-zenoh` remote), with its own error.
    #[error(transparent)]
    Transport(Box<dyn std::error::Error + Send + Sync>),
    /// No sample arrived for the idle timeout.
    #[error("no sample on {source_name} for {idle_timeout_s} s ({hint})")]
    Quiet {
        /// The state topic's name.
        source_name: String,
        /// The idle timeout [s].
        idle_timeout_s: f64,
        /// What to check.
        hint: &'static str,
    },
    /// Writing what was received failed.
    #[error("writing the output: {0}")]
    Output(#[from] std::io::Error),
}

/// Why a request could not be built from the CLI's words.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// `--trial` out of range.
    #[error("--trial {0}: must be a duration in (0, 3600] s")]
    Trial(f64),
    /// A `--param KEY=VALUE` is not a pair.
    #[error("--param {item:?}: expected KEY=VALUE, e.g. ts=0.6")]
    Param {
        /// The item as given.
        item: String,
        /// What the shared parser said.
        #[source]
        source: poise_plugin::ParamError,
    },
    /// A value the message format cannot carry.
    #[error(transparent)]
    Message(#[from] IpcError),
}

/// `e` and each cause its message does not already say (`MCAP: I/O error …: No space left
/// on device`), so a user reads what was wrong, not only where: how every poise binary
/// prints a failure.
pub fn with_causes(e: &dyn std::error::Error) -> String {
    let mut message = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !message.contains(&text) {
            message = format!("{message}: {text}");
        }
        cause = c.source();
    }
    message
}

/// Say a failure the way every poise binary does: `poise: MESSAGE` on stderr, and with
/// `--json` also `{"accepted": false, "error": MESSAGE}` on stdout, for a script.
pub fn report(message: &str, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::json!({"accepted": false, "error": message})
        );
    }
    eprintln!("poise: {message}");
}
