//! A control request with a timeout, and a message that says what to check when nobody
//! answers.
//!
//! A request goes over the daemon's control socket when it serves one (a one-shot call then
//! costs a `socket` and a `connect`, not an iceoryx2 node and two services), else over the
//! iceoryx2 `control` service, which waits for a daemon that is still starting.

use crate::Target;
use crate::error::{ClientError, NoReply};
use crate::timing::stage;
use poise_ipc::socket::{SocketClient, SocketError};
use poise_ipc::{ControlClient, ControlReply, ControlRequest, IpcConfig, IpcError, IpcNode};
use std::time::Duration;

/// How long a control request waits for its reply.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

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
