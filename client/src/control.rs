//! The CLI's side of the daemon: which instance, which iceoryx2 configuration, and a
//! control request with a timeout and a message that says what to check when nobody answers.
//!
//! A request goes over the daemon's control socket when it serves one (a one-shot call then
//! costs a `socket` and a `connect`, not an iceoryx2 node and two services), else over the
//! iceoryx2 `control` service, which waits for a daemon that is still starting.

use poise_ipc::socket::{SocketClient, SocketError};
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
    /// `POISE_IPC_ICEORYX2_CONFIG` names the iceoryx2 config file, as `[ipc] iceoryx2_config`.
    pub fn new(instance: &str) -> Target {
        let section = poise_engine::config::IpcSection {
            prefix: std::env::var("POISE_IPC_PREFIX").unwrap_or_default(),
            root: std::env::var("POISE_IPC_ROOT").unwrap_or_default(),
            iceoryx2_config: std::env::var("POISE_IPC_ICEORYX2_CONFIG").unwrap_or_default(),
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
    inner: std::rc::Rc<Connection>,
}

struct Connection {
    way: Way,
    instance: String,
    ipc: IpcConfig,
}

/// How requests reach the daemon.
enum Way {
    /// Its control socket.
    Socket(SocketClient),
    /// Its iceoryx2 `control` service (boxed: its ports are kilobytes).
    Shm {
        _node: Box<IpcNode>,
        client: Box<ControlClient>,
    },
}

impl Connection {
    /// Whether a kept connection still reaches a daemon (a restarted one binds a new
    /// socket at the same path: connect to that).
    fn usable(&self) -> bool {
        match &self.way {
            Way::Socket(s) => s.reconnect().is_ok(),
            Way::Shm { client, .. } => client.server_count() > 0,
        }
    }
}

thread_local! {
    /// `poise shell`: the connection kept between commands (`None` outside a shell).
    static KEPT: std::cell::RefCell<Option<Option<std::rc::Rc<Connection>>>> =
        const { std::cell::RefCell::new(None) };
}

/// From now on, on this thread, [`Control::connect`] keeps its connection and hands it to
/// the next call on the same target (`poise shell`: one node and client for every line).
pub fn keep_connections() {
    KEPT.with(|k| {
        let mut k = k.borrow_mut();
        if k.is_none() {
            *k = Some(None);
        }
    });
}

impl Control {
    /// Connect to the daemon of `t`: its control socket if it serves one, else its control
    /// service, waiting up to 1.5 s for the daemon (or the kept connection, see
    /// [`keep_connections`]).
    ///
    /// # Errors
    /// A [`ClientError`]: no node, no control service, or no daemon answering.
    pub fn connect(t: &Target) -> Result<Control, ClientError> {
        let kept = KEPT.with(|k| match &*k.borrow() {
            Some(Some(c)) if c.ipc == t.ipc && c.usable() => Some(c.clone()),
            _ => None,
        });
        if let Some(inner) = kept {
            return Ok(Control { inner });
        }
        let inner = std::rc::Rc::new(Self::open(t, Duration::from_millis(1500))?);
        KEPT.with(|k| {
            if let Some(slot) = &mut *k.borrow_mut() {
                *slot = Some(inner.clone());
            }
        });
        Ok(Control { inner })
    }

    /// Connect only if the daemon serves already (no waiting, no kept connection).
    ///
    /// # Errors
    /// As [`Control::connect`].
    pub fn connect_if_up(t: &Target) -> Result<Control, ClientError> {
        Ok(Control {
            inner: std::rc::Rc::new(Self::open(t, Duration::ZERO)?),
        })
    }

    /// Connect over the control socket only (`poise bench swap` measures each way).
    ///
    /// # Errors
    /// [`ClientError::Socket`] when nobody serves it (or the path does not fit), else as
    /// [`Control::connect`].
    pub fn connect_socket(t: &Target) -> Result<Control, ClientError> {
        Ok(Control {
            inner: std::rc::Rc::new(Self::open_socket(t)?),
        })
    }

    /// Connect over the iceoryx2 `control` service only, waiting up to `wait` for the
    /// daemon.
    ///
    /// # Errors
    /// As [`Control::connect`].
    pub fn connect_shm(t: &Target, wait: Duration) -> Result<Control, ClientError> {
        Ok(Control {
            inner: std::rc::Rc::new(Self::open_shm(t, wait)?),
        })
    }

    fn open(t: &Target, wait: Duration) -> Result<Connection, ClientError> {
        // No socket (a daemon still starting, or one that could not bind it): iceoryx2.
        Self::open_socket(t).or_else(|_| Self::open_shm(t, wait))
    }

    fn connection(t: &Target, way: Way) -> Connection {
        Connection {
            way,
            instance: t.instance.clone(),
            ipc: t.ipc.clone(),
        }
    }

    fn open_socket(t: &Target) -> Result<Connection, ClientError> {
        let path = t
            .ipc
            .control_socket_path()
            .map_err(ClientError::SocketPath)?;
        let socket = SocketClient::connect(&path).map_err(ClientError::Socket)?;
        stage("socket connected");
        Ok(Self::connection(t, Way::Socket(socket)))
    }

    fn open_shm(t: &Target, wait: Duration) -> Result<Connection, ClientError> {
        // The reply is polled every 20 µs at first: without this the kernel's default
        // 50 µs timer slack would stretch each poll to ~70 µs.
        let _ = nix::sys::prctl::set_timerslack(1);
        // A control call is short: no dead-node scans, small connection buffers. (Tools
        // that run for long open their own nodes with iceoryx2's defaults, scans included.)
        let node = t
            .ipc
            .clone()
            .short_lived_client()
            .open_node(&format!("poise-cli-{}", std::process::id()))
            .map_err(ClientError::Node)?;
        stage("node created");
        let client = node.control_client().map_err(ClientError::Service)?;
        stage("control service opened");
        if !client.wait_for_server(wait) {
            return Err(ClientError::NoDaemon {
                instance: t.instance.clone(),
                cause: None,
            });
        }
        stage("server seen");
        Ok(Self::connection(
            t,
            Way::Shm {
                _node: Box::new(node),
                client: Box::new(client),
            },
        ))
    }

    /// Send a request; a reply that says "not ok" is still `Ok` here (the caller prints it).
    ///
    /// # Errors
    /// [`ClientError::NoDaemon`] when nobody answers in time, [`ClientError::Request`]
    /// otherwise.
    pub fn request(&self, req: &ControlRequest) -> Result<ControlReply, ClientError> {
        let no_daemon = |cause: NoReply| ClientError::NoDaemon {
            instance: self.inner.instance.clone(),
            cause: Some(cause),
        };
        let reply = match &self.inner.way {
            Way::Socket(s) => s.request(req, REQUEST_TIMEOUT).map_err(|e| match e {
                SocketError::NotServing { .. } | SocketError::Timeout { .. } => {
                    no_daemon(NoReply::Socket(e))
                }
                other => ClientError::Socket(other),
            }),
            Way::Shm { client, .. } => client.request(req, REQUEST_TIMEOUT).map_err(|e| match e {
                IpcError::NoServer { .. } | IpcError::Timeout { .. } => no_daemon(NoReply::Shm(e)),
                other => ClientError::Request(other),
            }),
        };
        stage("request answered");
        reply
    }
}

/// One `key=value` line of the status of `t`'s daemon (`rate_hz`, `loop_cpu`, …), when
/// it serves now and says it.
pub fn status_field(t: &Target, key: &str) -> Option<String> {
    let reply = Control::connect_if_up(t)
        .ok()?
        .request(&ControlRequest::new(poise_ipc::ControlKind::Status))
        .ok()?;
    let text = reply.text().ok()?;
    text.lines()
        .find_map(|l| l.split_once('=').filter(|(k, _)| *k == key))
        .map(|(_, v)| v.to_string())
}

/// Keep the calling thread, and every thread it starts from now on, off the CPU the
/// daemon's loop has to itself (`loop_cpu` in its status, `realtime.isolate_loop`): a
/// bridge, recorder or watch woken on that CPU when the loop's timer fires delays the
/// tick. Call it before starting threads. Returns that CPU; `None` when the daemon
/// isolates none, does not answer, or this process may run nowhere else.
pub fn keep_off_loop_cpu(t: &Target) -> Option<usize> {
    use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
    use nix::unistd::Pid;
    let cpu: usize = status_field(t, "loop_cpu")?.parse().ok()?;
    let mut set = sched_getaffinity(Pid::from_raw(0)).ok()?;
    if !set.is_set(cpu).ok()?
        || (0..CpuSet::count()).all(|c| c == cpu || !set.is_set(c).unwrap_or(false))
    {
        return None;
    }
    set.unset(cpu).ok()?;
    sched_setaffinity(Pid::from_raw(0), &set).ok()?;
    Some(cpu)
}

/// `POISE_CLI_TIMING=1`: each stage of a CLI call on stderr, with the time since the
/// previous stage and the CLOCK_MONOTONIC stamp it ended at, so a caller that notes its
/// own spawn and wait stamps on that clock sees the process start and exit too. Nothing
/// when the variable is unset.
pub fn stage(what: &str) {
    use std::cell::Cell;
    thread_local! {
        static ON: bool = std::env::var_os("POISE_CLI_TIMING").is_some();
        static LAST: Cell<Option<u64>> = const { Cell::new(None) };
    }
    if !ON.with(|on| *on) {
        return;
    }
    let now = monotonic_ns();
    let since = LAST.with(|l| l.replace(Some(now)));
    match since {
        Some(t) => eprintln!(
            "poise timing: {what} in {:.3} ms (at {now} ns)",
            (now - t) as f64 / 1e6
        ),
        None => eprintln!("poise timing: {what} (at {now} ns)"),
    }
}

/// CLOCK_MONOTONIC in nanoseconds, the clock `stage` stamps with.
pub fn monotonic_ns() -> u64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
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
