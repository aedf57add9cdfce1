//! systemd integration without libsystemd: the `sd_notify` datagram protocol (one Unix
//! datagram of `KEY=VALUE` lines to `$NOTIFY_SOCKET`, a filesystem path or an abstract name
//! written with a leading '@'), and the daemon's use of it — `READY=1` once the loop has
//! ticked and the services are open, `WATCHDOG=1` only while the tick keeps advancing,
//! a one-line `STATUS=`, `RELOADING=1` around a config reload and `STOPPING=1` at shutdown.
//! Everything here runs on the service thread; the tick only updates `Mailbox::last_tick`.

use poise_engine::engine::Mailbox;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Why `$NOTIFY_SOCKET` could not be used.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// An abstract name the kernel refuses.
    #[error("NOTIFY_SOCKET={path}: bad abstract socket name: {source}")]
    BadAbstractName {
        /// The variable's value.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A path the kernel refuses (too long, …).
    #[error("NOTIFY_SOCKET={path}: bad socket path: {source}")]
    BadPath {
        /// The variable's value.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Neither absolute nor abstract.
    #[error("NOTIFY_SOCKET={path}: must be an absolute path or start with '@'")]
    Relative {
        /// The variable's value.
        path: String,
    },
    /// No datagram socket could be created.
    #[error("NOTIFY_SOCKET={path}: cannot create a socket: {source}")]
    Socket {
        /// The variable's value.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A notification was not delivered.
    #[error("sd_notify to {path}: {source}")]
    Send {
        /// The socket.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// A malformed watchdog variable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WatchdogError {
    /// `WATCHDOG_PID` is not a number.
    #[error("WATCHDOG_PID={0}: not a process id")]
    Pid(String),
    /// `WATCHDOG_USEC` is not a positive number.
    #[error("WATCHDOG_USEC={0}: must be a positive number of microseconds")]
    Usec(String),
}

/// A connection to the service manager's notification socket.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    addr: SocketAddr,
    path: String,
}

impl Notifier {
    /// The notifier of `$NOTIFY_SOCKET`, or `None` when the variable is unset or empty (not
    /// started by systemd with `Type=notify`).
    pub fn from_env() -> Result<Option<Notifier>, NotifyError> {
        match std::env::var("NOTIFY_SOCKET") {
            Ok(p) if !p.is_empty() => Notifier::connect(&p).map(Some),
            _ => Ok(None),
        }
    }

    /// A notifier sending to `path`: a socket file, or an abstract name when it starts
    /// with '@' (the '@' stands for the leading NUL byte).
    pub fn connect(path: &str) -> Result<Notifier, NotifyError> {
        let p = || path.to_string();
        let addr = if let Some(name) = path.strip_prefix('@') {
            abstract_addr(name.as_bytes())
                .map_err(|source| NotifyError::BadAbstractName { path: p(), source })?
        } else if path.starts_with('/') {
            SocketAddr::from_pathname(path)
                .map_err(|source| NotifyError::BadPath { path: p(), source })?
        } else {
            return Err(NotifyError::Relative { path: p() });
        };
        let socket =
            UnixDatagram::unbound().map_err(|source| NotifyError::Socket { path: p(), source })?;
        Ok(Notifier {
            socket,
            addr,
            path: path.to_string(),
        })
    }

    /// Send one notification (newline-separated `KEY=VALUE` assignments).
    pub fn send(&self, message: &str) -> Result<(), NotifyError> {
        self.socket
            .send_to_addr(message.as_bytes(), &self.addr)
            .map(|_| ())
            .map_err(|source| NotifyError::Send {
                path: self.path.clone(),
                source,
            })
    }
}

#[cfg(target_os = "linux")]
fn abstract_addr(name: &[u8]) -> std::io::Result<SocketAddr> {
    use std::os::linux::net::SocketAddrExt;
    SocketAddr::from_abstract_name(name)
}

#[cfg(not(target_os = "linux"))]
fn abstract_addr(_name: &[u8]) -> std::io::Result<SocketAddr> {
    Err(std::io::Error::other(
        "abstract sockets exist on Linux only",
    ))
}

/// The watchdog interval systemd asks for: `WATCHDOG_USEC` (µs), if `WATCHDOG_PID` is unset
/// or names this process. A malformed value is an error naming it.
pub fn watchdog_interval(
    usec: Option<&str>,
    pid: Option<&str>,
    my_pid: u32,
) -> Result<Option<Duration>, WatchdogError> {
    let Some(usec) = usec.filter(|s| !s.is_empty()) else {
        return Ok(None);
    };
    if let Some(pid) = pid.filter(|s| !s.is_empty()) {
        let p: u32 = pid
            .trim()
            .parse()
            .map_err(|_| WatchdogError::Pid(pid.to_string()))?;
        if p != my_pid {
            // Meant for another process (e.g. our parent); not ours to pet.
            return Ok(None);
        }
    }
    match usec.trim().parse::<u64>() {
        Ok(0) | Err(_) => Err(WatchdogError::Usec(usec.to_string())),
        Ok(us) => Ok(Some(Duration::from_micros(us))),
    }
}

/// The daemon's side of systemd, polled from the service loop.
pub struct Systemd {
    notifier: Option<Notifier>,
    /// Pet every half of this.
    watchdog: Option<Duration>,
    /// The loop counts as stalled when no tick completed for this long.
    stall_after: Duration,
    ready: bool,
    last_pet: Instant,
    last_status: Instant,
    seen_tick: u64,
    seen_at: Instant,
    stalled: bool,
    send_failed: bool,
}

/// How often `STATUS=` is refreshed.
const STATUS_EVERY: Duration = Duration::from_secs(1);

impl Systemd {
    /// From the environment (`NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID`); problems are
    /// logged and turn the integration off rather than stopping the daemon.
    pub fn from_env(period_ns: u64) -> Systemd {
        let notifier = Notifier::from_env().unwrap_or_else(|e| {
            tracing::error!("{e}; not notifying systemd");
            None
        });
        let watchdog = watchdog_interval(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        )
        .unwrap_or_else(|e| {
            tracing::error!("{e}; the watchdog is not petted");
            None
        });
        if notifier.is_some() {
            tracing::info!(
                "systemd notification socket found{}",
                watchdog.map_or(String::new(), |w| format!(
                    ", watchdog every {} ms",
                    w.as_millis()
                ))
            );
        }
        Systemd::new(notifier, watchdog, period_ns)
    }

    /// With `notifier` (none: systemd is not told anything) and the watchdog interval.
    pub fn new(notifier: Option<Notifier>, watchdog: Option<Duration>, period_ns: u64) -> Systemd {
        // A pet vouches that the loop ticked within the last pet interval (half the
        // watchdog); never less than twenty periods or 200 ms, far beyond the wake-up
        // latency of a healthy loop.
        let stall_after = Duration::from_nanos(period_ns.saturating_mul(20))
            .max(Duration::from_millis(200))
            .max(watchdog.map_or(Duration::ZERO, |w| w / 2));
        let now = Instant::now();
        Systemd {
            notifier,
            watchdog,
            stall_after,
            ready: false,
            last_pet: now,
            last_status: now,
            seen_tick: 0,
            seen_at: now,
            stalled: false,
            send_failed: false,
        }
    }

    fn send(&mut self, message: &str) {
        if let Some(n) = &self.notifier
            && let Err(e) = n.send(message)
            && !self.send_failed
        {
            // Logged once: a service manager that went away is not worth a log line per ms.
            tracing::warn!("{e}");
            self.send_failed = true;
        }
    }

    /// Called every pass of the service loop: READY once the loop has completed ticks,
    /// the watchdog while it keeps ticking, the status line once a second.
    pub fn poll(&mut self, mailbox: &Mailbox, status: impl FnOnce() -> String) {
        if self.notifier.is_none() {
            return;
        }
        let tick = mailbox.last_tick.load(Ordering::Acquire);
        let now = Instant::now();
        if tick != self.seen_tick {
            self.seen_tick = tick;
            self.seen_at = now;
        }
        if !self.ready {
            // last_tick moves off 0 when the second tick completes: the loop runs.
            if tick >= 1 {
                self.ready = true;
                self.seen_at = now;
                self.last_pet = now;
                self.last_status = now;
                let msg = format!("READY=1\nSTATUS={}", status());
                self.send(&msg);
                if self.watchdog.is_some() {
                    self.send("WATCHDOG=1");
                }
            }
            return;
        }
        let healthy = now.duration_since(self.seen_at) < self.stall_after;
        if let Some(w) = self.watchdog
            && now.duration_since(self.last_pet) >= w / 2
        {
            if healthy {
                self.send("WATCHDOG=1");
                self.last_pet = now;
                if self.stalled {
                    tracing::warn!("the loop ticks again (tick {tick}); petting the watchdog");
                    self.stalled = false;
                }
            } else if !self.stalled {
                self.stalled = true;
                let ms = now.duration_since(self.seen_at).as_millis();
                tracing::error!(
                    "the loop has completed no tick for {ms} ms (last tick {tick}): no longer petting the watchdog, systemd will restart poised"
                );
                let msg = format!("STATUS=loop stalled: no tick since tick {tick}");
                self.send(&msg);
                self.last_status = now;
            }
        }
        if healthy && now.duration_since(self.last_status) >= STATUS_EVERY {
            let msg = format!("STATUS={}", status());
            self.send(&msg);
            self.last_status = now;
        }
    }

    /// A reload begins (`Type=notify-reload` wants the monotonic time with it).
    pub fn reloading(&mut self) {
        let msg = format!(
            "RELOADING=1\nMONOTONIC_USEC={}",
            poise_engine::rt::now_ns() / 1000
        );
        self.send(&msg);
    }

    /// A reload finished (well or not): ready again, with what happened.
    pub fn reloaded(&mut self, outcome: &str) {
        let msg = format!("READY=1\nSTATUS={outcome}");
        self.send(&msg);
        self.last_status = Instant::now();
    }

    /// Shutdown begins.
    pub fn stopping(&mut self) {
        self.send("STOPPING=1\nSTATUS=stopping");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watchdog_usec_is_read_for_this_process_only() {
        assert_eq!(watchdog_interval(None, None, 7), Ok(None));
        assert_eq!(
            watchdog_interval(Some("2000000"), None, 7),
            Ok(Some(Duration::from_secs(2)))
        );
        assert_eq!(
            watchdog_interval(Some("500000"), Some("7"), 7),
            Ok(Some(Duration::from_millis(500)))
        );
        assert_eq!(watchdog_interval(Some("500000"), Some("8"), 7), Ok(None));
        for bad in ["0", "-5", "2s", "1.5"] {
            let e = watchdog_interval(Some(bad), None, 7)
                .unwrap_err()
                .to_string();
            assert!(e.contains("WATCHDOG_USEC"), "{e}");
        }
        assert!(
            watchdog_interval(Some("1000"), Some("x"), 7)
                .unwrap_err()
                .to_string()
                .contains("WATCHDOG_PID")
        );
    }

    #[test]
    fn notifications_reach_path_and_abstract_sockets() {
        let dir = std::env::temp_dir().join(format!("poise-sdn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        Notifier::connect(path.to_str().unwrap())
            .unwrap()
            .send("READY=1\nSTATUS=x")
            .unwrap();
        let mut buf = [0u8; 256];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1\nSTATUS=x");

        let name = format!("poise-sdn-test-{}", std::process::id());
        let rx = UnixDatagram::bind_addr(&abstract_addr(name.as_bytes()).unwrap()).unwrap();
        Notifier::connect(&format!("@{name}"))
            .unwrap()
            .send("WATCHDOG=1")
            .unwrap();
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"WATCHDOG=1");
        std::fs::remove_dir_all(&dir).unwrap();

        let e = Notifier::connect("relative/sock").unwrap_err().to_string();
        assert!(e.contains("absolute"), "{e}");
    }
}
