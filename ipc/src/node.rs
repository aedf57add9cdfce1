//! The iceoryx2 node and the open helpers of each port.
//!
//! Port settings (all in this file, so both sides open a service the same way):
//!
//! | service | pattern | settings |
//! |---|---|---|
//! | `state` | pub-sub [`StateSample`] | subscriber buffer [`STATE_BUFFER`] = 512 (5.12 s at 100 Hz), history 0, 1 publisher, [`MAX_SUBSCRIBERS`] subscribers |
//! | `state-event` | event | one notification per published sample |
//! | `gains` | pub-sub [`GainSet`] | history 1, subscriber buffer [`GAINS_BUFFER`], 1 publisher |
//! | `stats` | pub-sub [`LoopStats`] | history 1, subscriber buffer [`STATS_BUFFER`], 1 publisher |
//! | `control` | request-response | [`ControlRequest`] → [`ControlReply`], 1 server |
//!
//! Publishers never block the real-time thread: publish-subscribe services are created
//! with *safe overflow* (a full subscriber buffer drops its oldest sample to take the new
//! one) and publishers use `BackpressureStrategy::DiscardData` (iceoryx2 0.10's name for
//! what 0.6 called `UnableToDeliverStrategy::DiscardSample`), which is what applies when a
//! service was created without safe overflow by someone else. A subscriber that reads at
//! least every 512 ticks loses nothing.
//!
//! A single publisher (and a single control server) per service makes a second daemon on
//! the same instance fail at start instead of interleaving samples. A publisher whose
//! process died (SIGKILL) holds its slot until its node is cleaned up as dead: iceoryx2
//! does that when a node is created or a service opened (both on by default, off for a
//! [short-lived client](IpcConfig::short_lived)), and
//! [`IpcNode::cleanup_dead_nodes`] does it on demand.
//!
//! `ipc::Service` ports are single-threaded (`Rc` inside): create each port on the thread
//! that uses it. [`IpcNode`] itself is `Send`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::node::CleanupState;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{
    event as event_factory, publish_subscribe as pubsub_factory, request_response as rr_factory,
};

use crate::control::{ControlReply, ControlRequest};
use crate::error::{IpcError, PublishError, Result};
use crate::names::{Topic, service_name, service_name_string, validate_instance};
use crate::payload::{GainSet, LoopStats, StateSample};

/// The iceoryx2 service flavour poise uses: inter-process, single-threaded ports.
pub type Svc = ipc::Service;

/// Subscriber buffer of `state` \[samples\]: a subscriber may sleep this many ticks.
pub const STATE_BUFFER: usize = 512;
/// Subscriber buffer of `gains`.
pub const GAINS_BUFFER: usize = 4;
/// Subscriber buffer of `stats`.
pub const STATS_BUFFER: usize = 16;
/// Most subscribers per publish-subscribe service (recorder, watch, Python, tests).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most control clients connected at once.
pub const MAX_CONTROL_CLIENTS: usize = 8;

/// Where a daemon's services live.
///
/// Every node is created with an iceoryx2 [`Config`] built here and set explicitly, never
/// with iceoryx2's lazily loaded global one (whose lookup logs a WARN on every start when no
/// config file exists). The base is the file [`IpcConfig::iceoryx2_config`] names, else the
/// first file of iceoryx2's own search path ([`iceoryx2_config_search_path`]), else
/// iceoryx2's defaults (prefix `iox2_`, root `/tmp/iceoryx2/`): the same configuration
/// `iox2` and the Python bindings load, so they see a deployed daemon's services. A private
/// prefix and root (tests) go over that base.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcConfig {
    /// Instance name: the `<instance>` of `poise/<instance>/<topic>`.
    pub instance: String,
    /// Private iceoryx2 file prefix (shared memory and files), tests only.
    pub prefix: Option<String>,
    /// Private iceoryx2 root directory, tests only.
    pub root: Option<PathBuf>,
    /// An iceoryx2 config file to load instead of searching iceoryx2's path.
    pub iceoryx2_config: Option<PathBuf>,
    /// A short-lived client (a CLI call) rather than a long-running port owner. Such a
    /// node skips iceoryx2's dead-node scans (on node creation and drop, and on opening a
    /// service: that one reads every attached node's details file, a TOML parse each and a
    /// `Debug` format of the whole config per node, over a millisecond of a call's few),
    /// and its client keeps 4 expired server connections instead of 128 (each slot is a
    /// 3.6 kB structure written at creation and again at drop: 0.9 MB of copies per call,
    /// for a service that has one server). The daemon cleans up at start, and a client
    /// that finds the service full cleans up and retries ([`IpcNode::control_client`]).
    pub short_lived: bool,
}

/// iceoryx2 0.10's own config file search path, in its order: `config/iceoryx2.toml`
/// (relative to the working directory), `$HOME/.config/iceoryx2/iceoryx2.toml`,
/// `/etc/iceoryx2/iceoryx2.toml`.
pub fn iceoryx2_config_search_path() -> Vec<PathBuf> {
    let mut paths = vec![PathBuf::from("config/iceoryx2.toml")];
    if let Some(home) = std::env::var_os("HOME").filter(|h| !h.is_empty()) {
        paths.push(PathBuf::from(home).join(".config/iceoryx2/iceoryx2.toml"));
    }
    paths.push(PathBuf::from("/etc/iceoryx2/iceoryx2.toml"));
    paths
}

impl IpcConfig {
    /// A deployed daemon: iceoryx2's global configuration (its config file if any, else
    /// the defaults: prefix `iox2_`, root `/tmp/iceoryx2/`), so `iox2` and the Python
    /// bindings see the services.
    pub fn deployed(instance: &str) -> Self {
        IpcConfig {
            instance: instance.to_string(),
            prefix: None,
            root: None,
            iceoryx2_config: None,
            short_lived: false,
        }
    }

    /// A private configuration (iceoryx2 defaults with this prefix and root), invisible to
    /// anyone not using the same two; for tests that run side by side.
    pub fn isolated(instance: &str, prefix: &str, root: impl Into<PathBuf>) -> Self {
        IpcConfig {
            instance: instance.to_string(),
            prefix: Some(prefix.to_string()),
            root: Some(root.into()),
            iceoryx2_config: None,
            short_lived: false,
        }
    }

    /// The configuration the settings `prefix`, `root` and `iceoryx2_config` select (the
    /// daemon's `[ipc]` section, the CLI's `POISE_IPC_*` variables; empty means unset):
    /// [`IpcConfig::deployed`] when neither prefix nor root is set, else
    /// [`IpcConfig::isolated`] with `poise_` and `$TMPDIR/poise-iox2` for the one not set.
    pub fn from_settings(instance: &str, prefix: &str, root: &str, iceoryx2_config: &str) -> Self {
        let file = (!iceoryx2_config.is_empty()).then(|| PathBuf::from(iceoryx2_config));
        if prefix.is_empty() && root.is_empty() {
            return IpcConfig::deployed(instance).with_iceoryx2_config(file);
        }
        let root = if root.is_empty() {
            std::env::temp_dir().join("poise-iox2")
        } else {
            PathBuf::from(root)
        };
        let prefix = if prefix.is_empty() { "poise_" } else { prefix };
        IpcConfig::isolated(instance, prefix, root).with_iceoryx2_config(file)
    }

    /// The configuration of a short-lived client (see [`IpcConfig::short_lived`]).
    pub fn short_lived_client(mut self) -> Self {
        self.short_lived = true;
        self
    }

    /// Load the iceoryx2 configuration from `file` instead of iceoryx2's search path.
    pub fn with_iceoryx2_config(mut self, file: Option<PathBuf>) -> Self {
        self.iceoryx2_config = file;
        self
    }

    /// The iceoryx2 config file the base configuration comes from, `None` for iceoryx2's
    /// defaults: [`IpcConfig::iceoryx2_config`], else the first existing file of
    /// [`iceoryx2_config_search_path`].
    pub fn iceoryx2_config_file(&self) -> Option<PathBuf> {
        if let Some(file) = &self.iceoryx2_config {
            return Some(file.clone());
        }
        iceoryx2_config_search_path()
            .into_iter()
            .find(|p| p.is_file())
    }

    /// The iceoryx2 configuration nodes are created with (see [`IpcConfig`]). Creates `root`.
    ///
    /// # Errors
    /// [`IpcError::ConfigFile`] (the file cannot be read or parsed),
    /// [`IpcError::InvalidPrefix`], [`IpcError::InvalidRoot`] (not absolute, not UTF-8,
    /// cannot be created).
    pub fn iceoryx_config(&self) -> Result<Config> {
        let mut config = match self.iceoryx2_config_file() {
            Some(file) => load_config_file(&file)?,
            None => Config::default(),
        };
        if let Some(prefix) = &self.prefix {
            validate_prefix(prefix)?;
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| IpcError::iceoryx("FileName::new(prefix)", e))?;
        }
        if let Some(root) = &self.root {
            let invalid = |why: String| IpcError::InvalidRoot {
                root: root.display().to_string(),
                why,
            };
            if !root.is_absolute() {
                return Err(invalid("must be absolute".into()));
            }
            std::fs::create_dir_all(root).map_err(|e| invalid(e.to_string()))?;
            let text = root.to_str().ok_or_else(|| invalid("not UTF-8".into()))?;
            let path = Path::new(text.as_bytes()).map_err(|e| invalid(format!("{e:?}")))?;
            config.global.set_root_path(&path);
        }
        if self.short_lived {
            config.global.node.cleanup_dead_nodes_on_creation = false;
            config.global.node.cleanup_dead_nodes_on_destruction = false;
            config.global.service.cleanup_dead_nodes_on_open = false;
            config
                .defaults
                .request_response
                .client_expired_connection_buffer = 4;
        }
        Ok(config)
    }

    /// The instance's control socket ([`crate::socket`]): `<root>/<prefix>poise_<instance>_control.sock`,
    /// beside the iceoryx2 files of the same configuration, so whoever can reach those (the
    /// root directory's permissions) can reach it, and a private configuration has its own.
    ///
    /// # Errors
    /// [`IpcError::InvalidInstance`], or the errors of [`IpcConfig::iceoryx_config`].
    pub fn control_socket_path(&self) -> Result<PathBuf> {
        validate_instance(&self.instance)?;
        let config = self.iceoryx_config()?;
        let root = String::from_utf8_lossy(config.global.root_path().as_bytes()).into_owned();
        let prefix = String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned();
        Ok(PathBuf::from(root).join(format!("{prefix}poise_{}_control.sock", self.instance)))
    }

    /// Creates the iceoryx2 node `node_name` (shown by `iox2 node list`) for this instance.
    ///
    /// # Errors
    /// [`IpcError::InvalidInstance`], the errors of [`IpcConfig::iceoryx_config`], or
    /// [`IpcError::Iceoryx`] when iceoryx2 cannot create the node.
    pub fn open_node(&self, node_name: &str) -> Result<IpcNode> {
        validate_instance(&self.instance)?;
        let name = NodeName::new(node_name).map_err(|e| IpcError::iceoryx("NodeName::new", e))?;
        // The daemon owns SIGINT/SIGTERM; iceoryx2 must not install handlers of its own.
        let builder = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled);
        let config = self.iceoryx_config()?;
        set_global_config(&config);
        let node = builder
            .config(&config)
            .create::<Svc>()
            .map_err(|e| IpcError::iceoryx("NodeBuilder::create", e))?;
        Ok(IpcNode {
            node,
            instance: self.instance.clone(),
        })
    }
}

impl IpcConfig {
    /// Deletes this private configuration's shared-memory files (`/dev/shm/<prefix>*`)
    /// and returns how many there were. iceoryx2 0.10 removes its ports' segments when
    /// they close (or when a dead node is cleaned up) but keeps a 16-byte
    /// `<prefix>…_node.0_10_0.global_mgmt` segment per prefix for ever; tests that make a
    /// fresh prefix per run would pile them up. Call it only once every node using this
    /// prefix is gone. Does nothing for a deployed (global) configuration.
    ///
    /// # Errors
    /// An I/O error listing `/dev/shm` or removing a file; an invalid prefix as
    /// [`std::io::ErrorKind::Other`].
    pub fn remove_private_shm(&self) -> std::io::Result<usize> {
        let Some(prefix) = &self.prefix else {
            return Ok(0);
        };
        validate_prefix(prefix).map_err(std::io::Error::other)?;
        let mut removed = 0;
        for entry in std::fs::read_dir("/dev/shm")? {
            let entry = entry?;
            if entry
                .file_name()
                .as_encoded_bytes()
                .starts_with(prefix.as_bytes())
            {
                std::fs::remove_file(entry.path())?;
                removed += 1;
            }
        }
        Ok(removed)
    }
}

/// An iceoryx2 config file, parsed as iceoryx2 does (missing keys take its defaults).
/// Make `config` iceoryx2's process-global configuration, once per process (the first
/// node's). iceoryx2 0.10 falls back to that global where it has no node's own: cleaning
/// up a dead node whose details file is missing (a process killed while creating its
/// node) calls `Config::global_config()`, which searches iceoryx2's file path, logs a WARN
/// ("No config file was loaded") when it finds none, and then looks for the dead node's
/// files under the default prefix and root, not ours, so they stay. iceoryx2 takes the
/// global only from a file: the effective config is written to a temporary one, loaded,
/// and removed. A failure leaves iceoryx2's own fallback, as before.
fn set_global_config(config: &Config) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let Ok(text) = toml::to_string(config) else {
            return;
        };
        let file =
            std::env::temp_dir().join(format!("poise-iceoryx2-global-{}.toml", std::process::id()));
        if std::fs::write(&file, text).is_ok()
            && let Some(path) = file.to_str().and_then(|p| FilePath::new(p.as_bytes()).ok())
        {
            let _ = Config::setup_global_config_from_file(&path);
        }
        let _ = std::fs::remove_file(&file);
    });
}

fn load_config_file(file: &std::path::Path) -> Result<Config> {
    let bad = |why: String| IpcError::ConfigFile {
        path: file.display().to_string(),
        why,
    };
    let text = file.to_str().ok_or_else(|| bad("not UTF-8".into()))?;
    let path = FilePath::new(text.as_bytes()).map_err(|e| bad(format!("{e:?}")))?;
    Config::from_file(&path).map_err(|e| bad(format!("{e:?}")))
}

fn validate_prefix(prefix: &str) -> Result<()> {
    let bad = |why| {
        Err(IpcError::InvalidPrefix {
            prefix: prefix.to_string(),
            why,
        })
    };
    if prefix.is_empty() || prefix.len() > 32 {
        return bad("must be 1..=32 bytes");
    }
    if !prefix
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return bad("only letters, digits, '_' and '-' are allowed");
    }
    Ok(())
}

/// An iceoryx2 node bound to one daemon instance; opens that instance's ports.
#[derive(Debug)]
pub struct IpcNode {
    node: Node<Svc>,
    instance: String,
}

/// A payload type with its topic and service settings.
pub trait Topical: Copy + core::fmt::Debug + ZeroCopySend + 'static {
    /// The topic this payload is published on.
    const TOPIC: Topic;
    /// Subscriber buffer size the service is created with.
    const BUFFER: usize;
    /// History a late subscriber receives.
    const HISTORY: usize;
}

impl Topical for StateSample {
    const TOPIC: Topic = Topic::State;
    const BUFFER: usize = STATE_BUFFER;
    const HISTORY: usize = 0;
}

impl Topical for GainSet {
    const TOPIC: Topic = Topic::Gains;
    const BUFFER: usize = GAINS_BUFFER;
    const HISTORY: usize = 1;
}

impl Topical for LoopStats {
    const TOPIC: Topic = Topic::Stats;
    const BUFFER: usize = STATS_BUFFER;
    const HISTORY: usize = 1;
}

/// Publisher of one topic, with the event notifier for `state`.
#[derive(Debug)]
pub struct TopicPublisher<T: Topical> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Option<Notifier<Svc>>,
    event: Option<event_factory::PortFactory<Svc>>,
    service: pubsub_factory::PortFactory<Svc, T, ()>,
}

/// Subscriber of one topic, with the event listener for `state`.
#[derive(Debug)]
pub struct TopicSubscriber<T: Topical> {
    subscriber: Subscriber<Svc, T, ()>,
    listener: Option<Listener<Svc>>,
    service: pubsub_factory::PortFactory<Svc, T, ()>,
}

/// Publisher of `state` (the daemon, one sample per tick).
pub type StatePublisher = TopicPublisher<StateSample>;
/// Subscriber to `state`.
pub type StateSubscriber = TopicSubscriber<StateSample>;
/// Publisher of `gains` (the daemon, on every change).
pub type GainsPublisher = TopicPublisher<GainSet>;
/// Subscriber to `gains`.
pub type GainsSubscriber = TopicSubscriber<GainSet>;
/// Publisher of `stats` (the daemon, about once a second).
pub type StatsPublisher = TopicPublisher<LoopStats>;
/// Subscriber to `stats`.
pub type StatsSubscriber = TopicSubscriber<LoopStats>;

impl IpcNode {
    /// The instance these ports belong to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The underlying iceoryx2 node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// `poise/<instance>/<topic>` of this instance.
    ///
    /// # Errors
    /// [`IpcError::InvalidInstance`].
    pub fn service_name(&self, topic: Topic) -> Result<ServiceName> {
        service_name(&self.instance, topic)
    }

    /// Removes the stale resources of dead nodes (e.g. a SIGKILLed daemon) of this
    /// node's configuration; returns how many were cleaned and how many could not be.
    pub fn cleanup_dead_nodes(&self) -> CleanupState {
        self.node.try_cleanup_dead_nodes()
    }

    /// Open or create a topic's service. `overflow` is `Some(safe)` for the publishing side,
    /// which creates the service with that overflow behaviour (and checks it when opening);
    /// subscribers pass `None` and accept whatever the publisher chose, so a lossless
    /// (lockstep) daemon and an ordinary one are read the same way.
    fn pubsub<T: Topical>(
        &self,
        overflow: Option<bool>,
    ) -> Result<pubsub_factory::PortFactory<Svc, T, ()>> {
        let mut b = self
            .node
            .service_builder(&self.service_name(T::TOPIC)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(T::BUFFER)
            .history_size(T::HISTORY)
            .max_publishers(1)
            .max_subscribers(MAX_SUBSCRIBERS);
        if let Some(safe) = overflow {
            b = b.enable_safe_overflow(safe);
        }
        b.open_or_create()
            .map_err(|e| IpcError::iceoryx("publish_subscribe open_or_create", e))
    }

    fn state_event(&self) -> Result<event_factory::PortFactory<Svc>> {
        self.node
            .service_builder(&self.service_name(Topic::StateEvent)?)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::iceoryx("event open_or_create", e))
    }

    fn control_event(&self) -> Result<event_factory::PortFactory<Svc>> {
        self.node
            .service_builder(&self.service_name(Topic::ControlEvent)?)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::iceoryx("event open_or_create", e))
    }

    fn publisher<T: Topical>(&self, with_event: bool, lossless: bool) -> Result<TopicPublisher<T>> {
        let service = self.pubsub::<T>(Some(!lossless))?;
        let strategy = if lossless {
            BackpressureStrategy::RetryUntilDelivered
        } else {
            BackpressureStrategy::DiscardData
        };
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(strategy)
            .create()
            .map_err(|e| IpcError::iceoryx("publisher create", e))?;
        let (notifier, event) = match with_event {
            true => {
                let event = self.state_event()?;
                let n = event
                    .notifier_builder()
                    .create()
                    .map_err(|e| IpcError::iceoryx("notifier create", e))?;
                (Some(n), Some(event))
            }
            false => (None, None),
        };
        Ok(TopicPublisher {
            publisher,
            notifier,
            event,
            service,
        })
    }

    fn subscriber<T: Topical>(&self, with_event: bool) -> Result<TopicSubscriber<T>> {
        // Open only: the service is the daemon's, created with its overflow behaviour; a
        // subscriber that created it first would fix that behaviour for the daemon.
        let service = self
            .node
            .service_builder(&self.service_name(T::TOPIC)?)
            .publish_subscribe::<T>()
            .open()
            .map_err(|e| match e {
                iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError::DoesNotExist => {
                    IpcError::NoPublisher { service: self.service_name(T::TOPIC).map(|n| n.to_string()).unwrap_or_default() }
                }
                other => IpcError::iceoryx("publish_subscribe open", other),
            })?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(T::BUFFER)
            .history_request(T::HISTORY)
            .create()
            .map_err(|e| IpcError::iceoryx("subscriber create", e))?;
        let listener = match with_event {
            true => Some(
                self.state_event()?
                    .listener_builder()
                    .create()
                    .map_err(|e| IpcError::iceoryx("listener create", e))?,
            ),
            false => None,
        };
        Ok(TopicSubscriber {
            subscriber,
            listener,
            service,
        })
    }

    /// The daemon's `state` publisher plus the `state-event` notifier.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the service or a port cannot be opened (e.g. another
    /// daemon already publishes on this instance, or the service was created with other settings).
    pub fn state_publisher(&self) -> Result<StatePublisher> {
        self.publisher(true, false)
    }

    /// A `state` publisher that never drops: the service is created without safe overflow
    /// and `publish` waits while a subscriber's buffer is full. For lockstep simulation,
    /// where the loop may outrun its readers; never on a real-time path.
    ///
    /// # Errors
    /// As [`IpcNode::state_publisher`].
    pub fn state_publisher_lossless(&self) -> Result<StatePublisher> {
        self.publisher(true, true)
    }

    /// A `state` subscriber plus a `state-event` listener to sleep on.
    ///
    /// # Errors
    /// [`IpcError::NoPublisher`] when no daemon has created the service;
    /// [`IpcError::Iceoryx`] when a port cannot be created (e.g. too many subscribers).
    pub fn state_subscriber(&self) -> Result<StateSubscriber> {
        self.subscriber(true)
    }

    /// The daemon's `gains` publisher (history 1).
    ///
    /// # Errors
    /// As [`IpcNode::state_publisher`].
    pub fn gains_publisher(&self) -> Result<GainsPublisher> {
        self.publisher(false, false)
    }

    /// A `gains` subscriber; receives the current gain set at once if one was published.
    ///
    /// # Errors
    /// As [`IpcNode::state_subscriber`].
    pub fn gains_subscriber(&self) -> Result<GainsSubscriber> {
        self.subscriber(false)
    }

    /// The daemon's `stats` publisher (history 1).
    ///
    /// # Errors
    /// As [`IpcNode::state_publisher`].
    pub fn stats_publisher(&self) -> Result<StatsPublisher> {
        self.publisher(false, false)
    }

    /// A `stats` subscriber; receives the latest stats at once if any were published.
    ///
    /// # Errors
    /// As [`IpcNode::state_subscriber`].
    pub fn stats_subscriber(&self) -> Result<StatsSubscriber> {
        self.subscriber(false)
    }

    fn control(
        &self,
    ) -> Result<rr_factory::PortFactory<Svc, ControlRequest, (), ControlReply, ()>> {
        self.node
            .service_builder(&self.service_name(Topic::Control)?)
            .request_response::<ControlRequest, ControlReply>()
            .max_servers(1)
            .max_clients(MAX_CONTROL_CLIENTS)
            .open_or_create()
            .map_err(|e| IpcError::iceoryx("request_response open_or_create", e))
    }

    /// The daemon's control server.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the service or the server cannot be created (a second
    /// server on the same instance).
    pub fn control_server(&self) -> Result<ControlServer> {
        let service = self.control()?;
        let server = service
            .server_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| IpcError::iceoryx("server create", e))?;
        let listener = self
            .control_event()?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::iceoryx("listener create", e))?;
        Ok(ControlServer {
            server,
            service,
            listener,
        })
    }

    /// A control client (CLI, tuner).
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the service or the client cannot be created.
    pub fn control_client(&self) -> Result<ControlClient> {
        let service = self.control()?;
        let client =
            match service.client_builder().create() {
                Ok(c) => c,
                // Every client slot taken, perhaps by killed clients: clean up and try again.
                Err(_) if self.cleanup_dead_nodes().cleanups > 0 => service
                    .client_builder()
                    .create()
                    .map_err(|e| IpcError::iceoryx("client create", e))?,
                Err(e) => return Err(IpcError::iceoryx("client create", e)),
            };
        let notifier = self
            .control_event()?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::iceoryx("notifier create", e))?;
        let name = service_name_string(&self.instance, Topic::Control)?;
        Ok(ControlClient {
            client,
            service,
            notifier,
            name,
        })
    }
}

impl<T: Topical> TopicPublisher<T> {
    /// Publishes one sample and, for `state`, notifies the listeners. Returns the number
    /// of subscribers it was delivered to. Never blocks (a full subscriber loses its
    /// oldest sample), but is not allocation-free: iceoryx2 0.10's loan allocates one
    /// 48-byte `Rc` per sample, and the first send after a subscriber joins sets up its
    /// connection (see the crate docs and `tests/alloc.rs`).
    ///
    /// # Errors
    /// [`PublishError`]: no free sample to loan, a failed send, or a failed notify.
    pub fn publish(&self, value: &T) -> Result<usize, PublishError> {
        let sample = self.publisher.loan_uninit().map_err(PublishError::Loan)?;
        let delivered = sample
            .write_payload(*value)
            .send()
            .map_err(PublishError::Send)?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(PublishError::Notify)?;
        }
        Ok(delivered)
    }

    /// Connects subscribers that appeared since the last send and hands them the history
    /// (the current gain set / stats). iceoryx2 does this only inside `send` or here, so
    /// a publisher that sends rarely (`gains`) must call this every few ms, or a late
    /// subscriber waits for the next change.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`].
    pub fn update_connections(&self) -> Result<()> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| IpcError::iceoryx("publisher update_connections", e))?;
        if let Some(n) = &self.notifier {
            n.update_connections()
                .map_err(|e| IpcError::iceoryx("notifier update_connections", e))?;
        }
        Ok(())
    }

    /// Subscribers currently connected to the service.
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// The iceoryx2 publisher.
    pub fn publisher(&self) -> &Publisher<Svc, T, ()> {
        &self.publisher
    }

    /// Listeners attached to the `state-event` service (0 for topics without an event).
    /// A subscriber's listener attaches just after its subscriber: a publisher that must not
    /// miss a wake-up waits for both.
    pub fn listener_count(&self) -> usize {
        self.event
            .as_ref()
            .map_or(0, |e| e.dynamic_config().number_of_listeners())
    }

    /// The `state-event` notifier (only on `state`).
    pub fn notifier(&self) -> Option<&Notifier<Svc>> {
        self.notifier.as_ref()
    }
}

impl<T: Topical> TopicSubscriber<T> {
    /// The next sample, copied out, or `None` when the buffer is empty.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when iceoryx2 fails to receive (e.g. a corrupted segment).
    pub fn receive(&self) -> Result<Option<T>> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::iceoryx("subscriber receive", e)),
        }
    }

    /// Sleeps on the `state-event` listener until the publisher notifies or `timeout`
    /// passes; returns the number of notifications collected (0 on timeout). A zero
    /// `timeout` only collects what is pending. Topics without an event sleep the whole
    /// timeout and return 0.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the listener fails.
    pub fn wait(&self, timeout: Duration) -> Result<u64> {
        match &self.listener {
            Some(l) => {
                listener_wait(l, timeout).map_err(|e| IpcError::iceoryx("listener timed_wait", e))
            }
            None => {
                std::thread::sleep(timeout);
                Ok(0)
            }
        }
    }

    /// Publishers currently connected to the service.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The iceoryx2 subscriber.
    pub fn subscriber(&self) -> &Subscriber<Svc, T, ()> {
        &self.subscriber
    }

    /// The `state-event` listener (only on `state`), e.g. to attach to a `WaitSet`.
    pub fn listener(&self) -> Option<&Listener<Svc>> {
        self.listener.as_ref()
    }
}

/// The daemon's end of `control`. iceoryx2 0.10 request-response has no wake-up of its
/// own: clients notify `control-event` after each request, and [`ControlServer::wait`]
/// sleeps on its listener, so the server wakes as soon as a request arrives (a client that
/// does not notify is served at the caller's next timeout).
#[derive(Debug)]
pub struct ControlServer {
    server: Server<Svc, ControlRequest, (), ControlReply, ()>,
    service: rr_factory::PortFactory<Svc, ControlRequest, (), ControlReply, ()>,
    listener: Listener<Svc>,
}

impl ControlServer {
    /// Sleeps until a client notifies `control-event` (a request was sent) or `timeout`
    /// passes; returns the notifications collected (0 on timeout; a zero `timeout` only
    /// collects what is pending).
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the listener fails.
    pub fn wait(&self, timeout: Duration) -> Result<u64> {
        listener_wait(&self.listener, timeout)
            .map_err(|e| IpcError::iceoryx("listener timed_wait", e))
    }

    /// As [`ControlServer::wait`], and wakes also when a datagram waits on `socket`: the
    /// daemon's service thread sleeps on both of its ways in at once. The listener is
    /// drained only when it fired: a datagram's request is served without that syscall.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when the listener or the wait fails.
    pub fn wait_with_socket(
        &self,
        socket: &crate::socket::ControlSocket,
        timeout: Duration,
    ) -> Result<u64> {
        use iceoryx2_bb_posix::file_descriptor_set::{
            FileDescriptorSet, FileDescriptorSetWaitError, FileEvent,
        };
        let set = FileDescriptorSet::new();
        let _listener = set
            .add(&self.listener)
            .map_err(|e| IpcError::iceoryx("file descriptor set add (listener)", e))?;
        let _socket = set
            .add(socket)
            .map_err(|e| IpcError::iceoryx("file descriptor set add (socket)", e))?;
        let mut listener_fired = false;
        let woke = set.timed_wait(timeout, FileEvent::Read, |fd| {
            listener_fired |= fd != socket.file_descriptor();
        });
        match woke {
            // A signal ends the wait as a timeout would (see `listener_wait`).
            Ok(_) | Err(FileDescriptorSetWaitError::Interrupt) => {}
            Err(e) => return Err(IpcError::iceoryx("select", e)),
        }
        if listener_fired {
            self.wait(Duration::ZERO)
        } else {
            Ok(0)
        }
    }

    /// Answers every waiting request with `handle`; returns how many were answered.
    ///
    /// # Errors
    /// [`IpcError::Iceoryx`] when receiving a request or sending a reply fails.
    pub fn serve(&self, mut handle: impl FnMut(&ControlRequest) -> ControlReply) -> Result<usize> {
        self.serve_with_origin(|req, _| handle(req))
    }

    /// As [`serve`](Self::serve), and tells `handle` the pid of the process whose node
    /// sent the request (iceoryx2 builds node ids from the creating pid), for a permission
    /// check. `None` when the id does not tell. The header is written by the client, so
    /// the pid is what the client claims: good against mistakes, not against forgery.
    ///
    /// # Errors
    /// As [`ControlServer::serve`].
    pub fn serve_with_origin(
        &self,
        mut handle: impl FnMut(&ControlRequest, Option<u32>) -> ControlReply,
    ) -> Result<usize> {
        self.serve_with_node(|req, origin| handle(req, origin.pid))
    }

    /// As [`serve_with_origin`](Self::serve_with_origin), with the sending node's id too
    /// ([`RequestOrigin`]), so the caller can remember what it learnt of a client.
    ///
    /// # Errors
    /// As [`ControlServer::serve`].
    pub fn serve_with_node(
        &self,
        mut handle: impl FnMut(&ControlRequest, RequestOrigin) -> ControlReply,
    ) -> Result<usize> {
        use iceoryx2::service::header::payload_header::PayloadHeader;
        let mut answered = 0;
        while let Some(active) = self
            .server
            .receive()
            .map_err(|e| IpcError::iceoryx("server receive", e))?
        {
            let node = active.header().node_id();
            let origin = RequestOrigin {
                pid: node
                    .pid::<Svc>()
                    .ok()
                    .and_then(|p| u32::try_from(p.value()).ok()),
                node_id: node.value(),
            };
            let reply = handle(active.payload(), origin);
            let response = active
                .loan_uninit()
                .map_err(|e| IpcError::iceoryx("response loan", e))?;
            response
                .write_payload(reply)
                .send()
                .map_err(|e| IpcError::iceoryx("response send", e))?;
            answered += 1;
        }
        Ok(answered)
    }

    /// Clients currently connected.
    pub fn client_count(&self) -> usize {
        self.service.dynamic_config().number_of_clients()
    }

    /// The iceoryx2 server.
    pub fn server(&self) -> &Server<Svc, ControlRequest, (), ControlReply, ()> {
        &self.server
    }
}

/// Who sent a control request, as its header says (written by the client: good against
/// mistakes, not against forgery).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RequestOrigin {
    /// The pid of the process that created the sending node (`None` when the id does not
    /// tell).
    pub pid: Option<u32>,
    /// The sending node's id: unique per node ever created on the machine (pid, creation
    /// time and a counter), so it also tells a reused pid apart.
    pub node_id: u128,
}

/// A client of `control`.
#[derive(Debug)]
pub struct ControlClient {
    client: Client<Svc, ControlRequest, (), ControlReply, ()>,
    service: rr_factory::PortFactory<Svc, ControlRequest, (), ControlReply, ()>,
    notifier: Notifier<Svc>,
    name: String,
}

/// How often [`ControlClient::request`] looks for the reply while one is due soon: a
/// query is answered in tens of µs, a swap within a period or two of a fast loop.
const REPLY_POLL_FAST: Duration = Duration::from_micros(20);
/// How long the fast polling lasts before [`REPLY_POLL`] takes over.
const REPLY_FAST_WINDOW: Duration = Duration::from_millis(25);
/// How often [`ControlClient::request`] looks for a late reply.
const REPLY_POLL: Duration = Duration::from_micros(500);

impl ControlClient {
    /// Sends `request` and waits up to `timeout` for the reply.
    ///
    /// # Errors
    /// [`IpcError::NoServer`] when no daemon serves the instance, [`IpcError::Timeout`]
    /// when no reply comes in time, [`IpcError::Iceoryx`] for a failed send or receive.
    pub fn request(&self, request: &ControlRequest, timeout: Duration) -> Result<ControlReply> {
        let sent = Instant::now();
        let deadline = sent + timeout;
        let pending = self
            .client
            .loan_uninit()
            .map_err(|e| IpcError::iceoryx("request loan", e))?
            .write_payload(*request)
            .send()
            .map_err(|e| IpcError::iceoryx("request send", e))?;
        if pending.number_of_server_connections() == 0 {
            return Err(IpcError::NoServer {
                service: self.name.clone(),
            });
        }
        // Wake the server now rather than at its next timeout.
        self.notifier
            .notify()
            .map_err(|e| IpcError::iceoryx("control-event notify", e))?;
        loop {
            if let Some(reply) = pending
                .receive()
                .map_err(|e| IpcError::iceoryx("response receive", e))?
            {
                return Ok(*reply.payload());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(IpcError::Timeout {
                    service: self.name.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            std::thread::sleep(if now - sent < REPLY_FAST_WINDOW {
                REPLY_POLL_FAST
            } else {
                REPLY_POLL
            });
        }
    }

    /// Servers currently connected (0 = no daemon).
    pub fn server_count(&self) -> usize {
        self.service.dynamic_config().number_of_servers()
    }

    /// Waits up to `timeout` for a server to appear; returns whether one did.
    pub fn wait_for_server(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.server_count() == 0 {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }

    /// The iceoryx2 client.
    pub fn client(&self) -> &Client<Svc, ControlRequest, (), ControlReply, ()> {
        &self.client
    }
}

/// `timed_wait`, except that a zero timeout polls: iceoryx2 0.10 hands the timeout to the
/// socket's receive timeout, where zero means "block forever" (a recorder draining with
/// `wait(Duration::ZERO)` hung there until killed).
///
/// A signal that interrupts the wait ends it early, as a timeout: the caller looks at its
/// own flags (SIGTERM, SIGHUP). Any other signal must not end a process either: a recorder
/// stopped and continued, or attached to by a debugger or profiler, exited on it.
fn listener_wait(
    l: &Listener<Svc>,
    timeout: Duration,
) -> core::result::Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    let r = if timeout.is_zero() {
        l.try_wait(|_| {})
    } else {
        l.timed_wait(|_| {}, timeout)
    };
    match r {
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(0),
        r => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deployed_uses_the_global_config_and_isolated_a_private_one() {
        // Deployed with no config file: iceoryx2's defaults, as `iox2` has them.
        let deployed = IpcConfig::deployed("balboa");
        if deployed.iceoryx2_config_file().is_none() {
            let cfg = deployed.iceoryx_config().unwrap();
            let defaults = Config::default();
            assert_eq!(cfg.global.prefix, defaults.global.prefix);
            assert_eq!(
                cfg.global.root_path().as_bytes(),
                defaults.global.root_path().as_bytes()
            );
        }
        let dir = std::env::temp_dir().join(format!("poise-ipc-cfg-{}", std::process::id()));
        let cfg = IpcConfig::isolated("t", "unit_x_", &dir)
            .iceoryx_config()
            .unwrap();
        assert_eq!(cfg.global.prefix.as_bytes(), b"unit_x_");
        assert_eq!(
            cfg.global.root_path().as_bytes(),
            dir.to_str().unwrap().as_bytes()
        );
        assert!(dir.is_dir());
        // The control socket lies beside the iceoryx2 files, under the same prefix.
        assert_eq!(
            IpcConfig::isolated("lab-1", "unit_x_", &dir)
                .control_socket_path()
                .unwrap(),
            dir.join("unit_x_poise_lab-1_control.sock")
        );
        assert!(
            IpcConfig::isolated("no/slash", "unit_x_", &dir)
                .control_socket_path()
                .is_err()
        );
        std::fs::remove_dir(&dir).unwrap();
    }

    #[test]
    fn a_named_config_file_is_the_base_and_a_broken_one_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("iceoryx2.toml");
        std::fs::write(&file, "[global]\nprefix = 'fromfile_'\n").unwrap();
        let ipc = IpcConfig::deployed("t").with_iceoryx2_config(Some(file.clone()));
        assert_eq!(ipc.iceoryx2_config_file(), Some(file.clone()));
        let cfg = ipc.iceoryx_config().unwrap();
        assert_eq!(cfg.global.prefix.as_bytes(), b"fromfile_");
        // A private prefix goes over the file's.
        let root = dir.path().join("iox2");
        let cfg = IpcConfig::isolated("t", "over_", &root)
            .with_iceoryx2_config(Some(file.clone()))
            .iceoryx_config()
            .unwrap();
        assert_eq!(cfg.global.prefix.as_bytes(), b"over_");
        std::fs::write(&file, "[global\n").unwrap();
        assert!(matches!(
            ipc.iceoryx_config(),
            Err(IpcError::ConfigFile { .. })
        ));
        let missing = IpcConfig::deployed("t").with_iceoryx2_config(Some(dir.path().join("no")));
        assert!(matches!(
            missing.iceoryx_config(),
            Err(IpcError::ConfigFile { .. })
        ));
        assert_eq!(
            iceoryx2_config_search_path().last().unwrap(),
            std::path::Path::new("/etc/iceoryx2/iceoryx2.toml")
        );
    }

    #[test]
    fn bad_private_configs_are_rejected() {
        let root = std::env::temp_dir();
        for bad in ["", "a/b", "a.b", &"p".repeat(33)] {
            assert!(matches!(
                IpcConfig::isolated("t", bad, &root).iceoryx_config(),
                Err(IpcError::InvalidPrefix { .. })
            ));
        }
        assert!(matches!(
            IpcConfig::isolated("t", "ok_", "relative/dir").iceoryx_config(),
            Err(IpcError::InvalidRoot { .. })
        ));
        assert!(matches!(
            IpcConfig::isolated("no/slash", "ok_", &root).open_node("n"),
            Err(IpcError::InvalidInstance { .. })
        ));
    }
}
