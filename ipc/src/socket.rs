//! The control socket: the same [`ControlRequest`] and [`ControlReply`] as the `control`
//! service, as datagrams on a Unix socket beside the instance's iceoryx2 files.
//!
//! A CLI call lives for a few milliseconds, and opening an iceoryx2 node and the two
//! control services is most of them (their files, their ports, and dropping them again at
//! exit). A datagram socket costs a `socket`, a `bind` and a `connect`. So `poised` serves
//! both: the control service for the long-running clients that keep it open (`poise
//! shell`, the bridges, the Python wheel), this socket for one-shot calls. Each datagram is
//! one request's bytes (`#[repr(C)]`, native endian: the socket never leaves the machine);
//! the reply goes back to the sender's address.
//!
//! The kernel attaches the sender's pid, uid and gid to every datagram (`SO_PASSCRED`), so
//! the daemon's access rule reads who sent a request from the kernel rather than from a
//! header the client wrote.
//!
//! # Example
//!
//! ```
//! use poise_ipc::socket::{ControlSocket, SocketClient};
//! use poise_ipc::{ControlKind, ControlReply, ControlRequest};
//! use std::time::Duration;
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("control.sock");
//! let server = ControlSocket::bind(&path)?;
//! let client = SocketClient::connect(&path)?;
//! client.send(&ControlRequest::new(ControlKind::Status))?;
//! server.wait(Duration::from_secs(1));
//! let served = server.serve(|req, peer| {
//!     assert_eq!(peer.pid, std::process::id());
//!     ControlReply::success(req.kind)
//! });
//! assert_eq!(served, 1);
//! let reply = client.receive(Duration::from_secs(1))?;
//! assert!(reply.is_ok());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::control::{ControlReply, ControlRequest};
use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use nix::errno::Errno;
use nix::sys::socket::{
    AddressFamily, ControlMessageOwned, MsgFlags, SockFlag, SockType, UnixAddr, UnixCredentials,
    bind, connect, recv, recvmsg, send, sendto, setsockopt, socket, sockopt,
};
use std::io::IoSliceMut;
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, OwnedFd};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The longest socket path Linux takes (`sun_path` less its NUL).
pub const MAX_PATH_LEN: usize = 107;

/// Bytes of one request datagram.
pub const REQUEST_BYTES: usize = size_of::<ControlRequest>();
/// Bytes of one reply datagram.
pub const REPLY_BYTES: usize = size_of::<ControlReply>();

/// Why the control socket could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SocketError {
    /// The path does not fit a Unix socket address.
    #[error(
        "control socket {path:?}: {len} bytes, a Unix socket path holds at most {MAX_PATH_LEN}"
    )]
    PathTooLong {
        /// The path.
        path: PathBuf,
        /// Its length in bytes.
        len: usize,
    },
    /// Another live process serves this path.
    #[error(
        "control socket {path:?} is served by another process (another poised with this instance?)"
    )]
    InUse {
        /// The path.
        path: PathBuf,
    },
    /// Nobody serves the path (no file, or a file a dead daemon left).
    #[error("control socket {path:?}: no daemon serves it ({source})")]
    NotServing {
        /// The path.
        path: PathBuf,
        /// What `connect` said.
        source: std::io::Error,
    },
    /// No reply came in time.
    #[error("no reply on control socket {path:?} within {timeout_ms} ms")]
    Timeout {
        /// The path.
        path: PathBuf,
        /// The time waited.
        timeout_ms: u64,
    },
    /// A reply of the wrong size (another program on the path).
    #[error("control socket {path:?}: a reply of {got} bytes, a ControlReply is {REPLY_BYTES}")]
    BadReply {
        /// The path.
        path: PathBuf,
        /// The datagram's size.
        got: usize,
    },
    /// A system call failed.
    #[error("control socket {path:?}: {what}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The call.
        what: &'static str,
        /// Its error.
        source: std::io::Error,
    },
}

/// Who sent a datagram, as the kernel says (`SCM_CREDENTIALS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    /// The sending process.
    pub pid: u32,
    /// Its uid.
    pub uid: u32,
    /// Its gid.
    pub gid: u32,
}

/// `what` on `path` failed (an `Errno` of nix or an `io::Error` of std).
fn io<'a, E: Into<std::io::Error>>(
    path: &'a Path,
    what: &'static str,
) -> impl FnOnce(E) -> SocketError + 'a {
    move |e| SocketError::Io {
        path: path.to_path_buf(),
        what,
        source: e.into(),
    }
}

fn address(path: &Path) -> Result<UnixAddr, SocketError> {
    let len = path.as_os_str().len();
    if len > MAX_PATH_LEN {
        return Err(SocketError::PathTooLong {
            path: path.to_path_buf(),
            len,
        });
    }
    UnixAddr::new(path).map_err(io(path, "address"))
}

/// Sleep until `fd` is readable or `timeout` passes; `true` if it is. Rounded up to whole
/// ms: a wait rounded down to 0 would return at once, and its caller would spin.
fn wait_readable(fd: BorrowedFd<'_>, timeout: Duration) -> bool {
    use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
    let ms = timeout.as_nanos().div_ceil(1_000_000).min(i32::MAX as u128) as i32;
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    matches!(
        poll(&mut fds, PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX)),
        Ok(n) if n > 0
    )
}

fn datagram_socket() -> Result<OwnedFd, Errno> {
    socket(
        AddressFamily::Unix,
        SockType::Datagram,
        SockFlag::SOCK_CLOEXEC,
        None,
    )
}

/// The daemon's end: a bound datagram socket that answers each request with `handle`.
#[derive(Debug)]
pub struct ControlSocket {
    fd: OwnedFd,
    /// `fd` as iceoryx2's wait primitives take it (not owning).
    iox: FileDescriptor,
    path: PathBuf,
    /// The socket file's inode, so a drop removes only the file this socket made.
    inode: u64,
}

impl ControlSocket {
    /// Bind `path` (mode 0666: who may change the loop is the daemon's access rule, and
    /// who may reach the file is bounded by its directory, as for iceoryx2's files). A
    /// file a dead daemon left is replaced; one a live process serves is an error.
    ///
    /// # Errors
    /// [`SocketError::PathTooLong`], [`SocketError::InUse`], [`SocketError::Io`].
    pub fn bind(path: &Path) -> Result<ControlSocket, SocketError> {
        let addr = address(path)?;
        let fd = datagram_socket().map_err(io(path, "socket"))?;
        match bind(fd.as_raw_fd(), &addr) {
            Ok(()) => {}
            Err(Errno::EADDRINUSE) => {
                if SocketClient::connect(path).is_ok() {
                    return Err(SocketError::InUse {
                        path: path.to_path_buf(),
                    });
                }
                // A file nobody serves: a daemon that died without removing it.
                std::fs::remove_file(path).map_err(io(path, "remove a stale socket file"))?;
                bind(fd.as_raw_fd(), &addr).map_err(io(path, "bind"))?;
            }
            Err(e) => return Err(io(path, "bind")(e)),
        }
        let meta = std::fs::metadata(path).map_err(io(path, "stat"))?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o666))
            .map_err(io(path, "chmod 0666"))?;
        setsockopt(&fd, sockopt::PassCred, &true).map_err(io(path, "SO_PASSCRED"))?;
        let iox = FileDescriptor::non_owning_new(fd.as_raw_fd())
            .ok_or_else(|| io(path, "iceoryx2 file descriptor")(Errno::EBADF))?;
        Ok(ControlSocket {
            fd,
            iox,
            path: path.to_path_buf(),
            inode: meta.ino(),
        })
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sleep until a datagram is waiting or `timeout` passes; `true` if one is.
    pub fn wait(&self, timeout: Duration) -> bool {
        wait_readable(self.fd.as_fd(), timeout)
    }

    /// Answer every waiting request with `handle`, without blocking; returns how many
    /// were answered. A datagram that is not one request's size gets a failure reply that
    /// says so; one without a return address or credentials is dropped. A reply the
    /// sender's queue cannot take at once is dropped (that client is not reading): the
    /// daemon never waits for a client.
    pub fn serve(&self, mut handle: impl FnMut(&ControlRequest, Peer) -> ControlReply) -> usize {
        let mut answered = 0;
        let mut buf = [0u8; REQUEST_BYTES];
        loop {
            let mut cmsg = nix::cmsg_space!(UnixCredentials);
            let (len, truncated, from, peer) = {
                let mut iov = [IoSliceMut::new(&mut buf)];
                let msg = match recvmsg::<UnixAddr>(
                    self.fd.as_raw_fd(),
                    &mut iov,
                    Some(&mut cmsg),
                    MsgFlags::MSG_DONTWAIT | MsgFlags::MSG_TRUNC,
                ) {
                    Ok(m) => m,
                    Err(Errno::EINTR) => continue,
                    Err(_) => break,
                };
                let peer = msg.cmsgs().ok().and_then(|mut c| {
                    c.find_map(|m| match m {
                        ControlMessageOwned::ScmCredentials(c) => Some(Peer {
                            pid: c.pid() as u32,
                            uid: c.uid(),
                            gid: c.gid(),
                        }),
                        _ => None,
                    })
                });
                (
                    msg.bytes,
                    msg.flags.contains(MsgFlags::MSG_TRUNC),
                    msg.address,
                    peer,
                )
            };
            let (Some(from), Some(peer)) = (from, peer) else {
                continue;
            };
            let reply = if len != REQUEST_BYTES || truncated {
                ControlReply::failure(
                    0,
                    &format!(
                        "control socket: a request is {REQUEST_BYTES} bytes (a ControlRequest), this datagram was {len}"
                    ),
                )
            } else {
                handle(&bytemuck::pod_read_unaligned(&buf), peer)
            };
            let _ = sendto(
                self.fd.as_raw_fd(),
                bytemuck::bytes_of(&reply),
                &from,
                MsgFlags::MSG_DONTWAIT,
            );
            answered += 1;
        }
        answered
    }
}

impl FileDescriptorBased for ControlSocket {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.iox
    }
}

impl SynchronousMultiplexing for ControlSocket {}

impl Drop for ControlSocket {
    fn drop(&mut self) {
        // Not a file a newer daemon bound over ours.
        if std::fs::metadata(&self.path).is_ok_and(|m| m.ino() == self.inode) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// A client's end: a datagram socket bound to an address of its own (an abstract one the
/// kernel picks) and connected to the daemon's path, so only the daemon's replies reach it.
#[derive(Debug)]
pub struct SocketClient {
    fd: OwnedFd,
    path: PathBuf,
}

impl SocketClient {
    /// Connect to the daemon serving `path`.
    ///
    /// # Errors
    /// [`SocketError::NotServing`] when no file is there or nobody serves it (the caller
    /// may try the shared-memory service instead), otherwise [`SocketError::PathTooLong`]
    /// or [`SocketError::Io`].
    pub fn connect(path: &Path) -> Result<SocketClient, SocketError> {
        let addr = address(path)?;
        let fd = datagram_socket().map_err(io(path, "socket"))?;
        // Autobind: the kernel gives the socket a free abstract address to reply to.
        bind(fd.as_raw_fd(), &UnixAddr::new_unnamed()).map_err(io(path, "bind"))?;
        let client = SocketClient {
            fd,
            path: path.to_path_buf(),
        };
        client.reconnect_to(&addr)?;
        Ok(client)
    }

    /// Connect again to the path (a restarted daemon binds a new socket there).
    ///
    /// # Errors
    /// As [`SocketClient::connect`].
    pub fn reconnect(&self) -> Result<(), SocketError> {
        self.reconnect_to(&address(&self.path)?)
    }

    fn reconnect_to(&self, addr: &UnixAddr) -> Result<(), SocketError> {
        connect(self.fd.as_raw_fd(), addr).map_err(|e| self.failed("connect", e))
    }

    /// `what` failed with `e`: [`SocketError::NotServing`] for the errors that say nobody
    /// serves the path (no file, a file a dead daemon left, not a datagram socket, or a
    /// peer gone since), [`SocketError::Io`] for the rest.
    fn failed(&self, what: &'static str, e: Errno) -> SocketError {
        match e {
            Errno::ENOENT
            | Errno::ECONNREFUSED
            | Errno::ENOTCONN
            | Errno::ENOTSOCK
            | Errno::EPROTOTYPE => SocketError::NotServing {
                path: self.path.clone(),
                source: e.into(),
            },
            e => io(&self.path, what)(e),
        }
    }

    /// The daemon's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Send `request`, dropping any late reply to an earlier one first.
    ///
    /// # Errors
    /// [`SocketError::NotServing`] when the daemon is gone, [`SocketError::Io`] otherwise.
    pub fn send(&self, request: &ControlRequest) -> Result<(), SocketError> {
        let mut stale = [0u8; 1];
        while recv(self.fd.as_raw_fd(), &mut stale, MsgFlags::MSG_DONTWAIT).is_ok() {}
        loop {
            match send(
                self.fd.as_raw_fd(),
                bytemuck::bytes_of(request),
                MsgFlags::empty(),
            ) {
                Ok(_) => return Ok(()),
                Err(Errno::EINTR) => continue,
                Err(e) => return Err(self.failed("send", e)),
            }
        }
    }

    /// Wait up to `timeout` for the reply.
    ///
    /// # Errors
    /// [`SocketError::Timeout`], [`SocketError::BadReply`], [`SocketError::Io`].
    pub fn receive(&self, timeout: Duration) -> Result<ControlReply, SocketError> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; REPLY_BYTES + 1];
        loop {
            match recv(self.fd.as_raw_fd(), &mut buf, MsgFlags::MSG_DONTWAIT) {
                Ok(n) if n == REPLY_BYTES => return Ok(bytemuck::pod_read_unaligned(&buf[..n])),
                Ok(n) => {
                    return Err(SocketError::BadReply {
                        path: self.path.clone(),
                        got: n,
                    });
                }
                Err(Errno::EAGAIN | Errno::EINTR) => {}
                Err(e) => return Err(self.failed("recv", e)),
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(SocketError::Timeout {
                    path: self.path.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            wait_readable(self.fd.as_fd(), left);
        }
    }

    /// Send `request` and wait up to `timeout` for its reply.
    ///
    /// # Errors
    /// As [`SocketClient::send`] and [`SocketClient::receive`].
    pub fn request(
        &self,
        request: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlReply, SocketError> {
        self.send(request)?;
        self.receive(timeout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ControlKind;

    #[test]
    fn a_datagram_of_the_wrong_size_is_answered_with_the_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.sock");
        let server = ControlSocket::bind(&path).unwrap();
        let client = SocketClient::connect(&path).unwrap();
        send(client.fd.as_raw_fd(), b"garbage", MsgFlags::empty()).unwrap();
        assert!(server.wait(Duration::from_secs(2)));
        let mut handled = 0;
        assert_eq!(
            server.serve(|_, _| {
                handled += 1;
                ControlReply::success(1)
            }),
            1
        );
        assert_eq!(handled, 0, "a short datagram must not reach the handler");
        let reply = client.receive(Duration::from_secs(2)).unwrap();
        assert!(!reply.is_ok());
        let text = reply.error().unwrap();
        assert!(
            text.contains("512 bytes") && text.contains("was 7"),
            "{text}"
        );
        // The socket still serves.
        let reply = {
            client
                .send(&ControlRequest::new(ControlKind::Status))
                .unwrap();
            assert!(server.wait(Duration::from_secs(2)));
            server.serve(|req, _| ControlReply::success(req.kind));
            client.receive(Duration::from_secs(2)).unwrap()
        };
        assert!(reply.is_ok());
        assert_eq!(reply.kind, ControlKind::Status as u32);
    }

    #[test]
    fn the_kernel_names_the_sender_and_a_reply_goes_only_to_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.sock");
        let server = ControlSocket::bind(&path).unwrap();
        let a = SocketClient::connect(&path).unwrap();
        let b = SocketClient::connect(&path).unwrap();
        a.send(&ControlRequest::new(ControlKind::Status)).unwrap();
        assert!(server.wait(Duration::from_secs(2)));
        let mut peers = Vec::new();
        server.serve(|req, peer| {
            peers.push(peer);
            ControlReply::success(req.kind)
        });
        assert_eq!(
            peers,
            [Peer {
                pid: std::process::id(),
                uid: nix::unistd::getuid().as_raw(),
                gid: nix::unistd::getgid().as_raw(),
            }]
        );
        assert!(a.receive(Duration::from_secs(2)).unwrap().is_ok());
        assert!(matches!(
            b.receive(Duration::from_millis(50)),
            Err(SocketError::Timeout { .. })
        ));
    }

    #[test]
    fn a_dead_daemons_file_is_replaced_and_a_live_ones_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.sock");
        let first = ControlSocket::bind(&path).unwrap();
        assert!(matches!(
            ControlSocket::bind(&path),
            Err(SocketError::InUse { .. })
        ));
        drop(first);
        // A SIGKILLed daemon leaves its file: a socket bound there and closed.
        let dead = datagram_socket().unwrap();
        bind(dead.as_raw_fd(), &UnixAddr::new(&path).unwrap()).unwrap();
        drop(dead);
        assert!(path.exists());
        assert!(matches!(
            SocketClient::connect(&path),
            Err(SocketError::NotServing { .. })
        ));
        let second = ControlSocket::bind(&path).unwrap();
        assert!(SocketClient::connect(&path).is_ok());
        drop(second);
        assert!(!path.exists(), "the socket file is removed with its socket");
        assert!(matches!(
            SocketClient::connect(&path),
            Err(SocketError::NotServing { .. })
        ));
    }

    #[test]
    fn a_path_too_long_for_a_socket_is_named() {
        let long = PathBuf::from(format!("/tmp/{}", "x".repeat(120)));
        let e = ControlSocket::bind(&long).unwrap_err();
        assert!(e.to_string().contains("at most 107"), "{e}");
    }
}
