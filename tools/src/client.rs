//! The CLI's side of the daemon: which instance, which iceoryx2 configuration, and a
//! control request with a timeout and a message that says what to check when nobody answers.

use poise_ipc::{ControlClient, ControlReply, ControlRequest, IpcConfig, IpcError, IpcNode};
use std::time::Duration;

/// How long a control request waits for its reply.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

/// The daemon a command talks to.
#[derive(Debug, Clone)]
pub struct Target {
    /// Its instance name (service names are `poise/<instance>/<topic>`).
    pub instance: String,
    /// The iceoryx2 configuration it runs under.
    pub ipc: IpcConfig,
}

impl Target {
    /// `POISE_IPC_PREFIX` / `POISE_IPC_ROOT` select a private iceoryx2 configuration (tests);
    /// otherwise iceoryx2's global one, as the deployed daemon uses.
    pub fn new(instance: &str) -> Target {
        let section = poise_engine::config::IpcSection {
            prefix: std::env::var("POISE_IPC_PREFIX").unwrap_or_default(),
            root: std::env::var("POISE_IPC_ROOT").unwrap_or_default(),
        };
        let ipc = section.ipc_config(instance);
        Target {
            instance: instance.to_string(),
            ipc,
        }
    }

    /// An iceoryx2 node named `name` under the target's configuration.
    ///
    /// # Errors
    /// [`ClientError::Node`] with what iceoryx2 said.
    pub fn node(&self, name: &str) -> Result<IpcNode, ClientError> {
        self.ipc.open_node(name).map_err(ClientError::Node)
    }
}

/// A connected control client.
pub struct Control {
    _node: IpcNode,
    client: ControlClient,
    instance: String,
}

impl Control {
    /// Connect to the control service of `t`, waiting up to 1.5 s for the daemon.
    ///
    /// # Errors
    /// A [`ClientError`]: no node, no control service, or no daemon answering.
    pub fn connect(t: &Target) -> Result<Control, ClientError> {
        let node = t.node(&format!("poise-cli-{}", std::process::id()))?;
        let client = node.control_client().map_err(ClientError::Service)?;
        if !client.wait_for_server(Duration::from_millis(1500)) {
            return Err(ClientError::NoDaemon {
                instance: t.instance.clone(),
                cause: None,
            });
        }
        Ok(Control {
            _node: node,
            client,
            instance: t.instance.clone(),
        })
    }

    /// Send a request; a reply that says "not ok" is still `Ok` here (the caller prints it).
    ///
    /// # Errors
    /// [`ClientError::NoDaemon`] when nobody answers in time, [`ClientError::Request`]
    /// otherwise.
    pub fn request(&self, req: &ControlRequest) -> Result<ControlReply, ClientError> {
        self.client
            .request(req, REQUEST_TIMEOUT)
            .map_err(|e| match e {
                IpcError::NoServer { .. } | IpcError::Timeout { .. } => ClientError::NoDaemon {
                    instance: self.instance.clone(),
                    cause: Some(e),
                },
                other => ClientError::Request(other),
            })
    }
}

/// Why the CLI could not reach the daemon.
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
        cause: Option<IpcError>,
    },
    /// The request failed otherwise.
    #[error(transparent)]
    Request(IpcError),
}
