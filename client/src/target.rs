//! Which daemon: its instance name and the iceoryx2 configuration it runs under.

use crate::ClientError;
use poise_ipc::{IpcConfig, IpcNode};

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
    /// `POISE_IPC_ICEORYX2_CONFIG` names the iceoryx2 config file, as `[ipc] iceoryx2_config`.
    pub fn new(instance: &str) -> Target {
        let var = |name| std::env::var(name).unwrap_or_default();
        Target {
            instance: instance.to_string(),
            ipc: IpcConfig::from_settings(
                instance,
                &var("POISE_IPC_PREFIX"),
                &var("POISE_IPC_ROOT"),
                &var("POISE_IPC_ICEORYX2_CONFIG"),
            ),
        }
    }

    /// An iceoryx2 node named `name` under the target's configuration.
    ///
    /// # Errors
    /// [`ClientError::Node`] with what iceoryx2 said.
    pub fn node(&self, name: &str) -> Result<IpcNode, ClientError> {
        self.ipc.open_node(name).map_err(ClientError::Node)
    }

    /// The daemon of `instance` under an explicit iceoryx2 configuration.
    pub fn with_ipc(instance: &str, ipc: IpcConfig) -> Target {
        Target {
            instance: instance.to_string(),
            ipc,
        }
    }
}
