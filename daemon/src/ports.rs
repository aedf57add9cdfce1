//! The service thread's ports: its iceoryx2 node, the `gains` and `stats` publishers, the
//! `control` server, and the control socket that serves the same requests to one-shot CLI
//! calls (`poise_ipc::socket`).

use crate::access::{Access, SenderCache};
use crate::error::RunError;
use crate::gate::{answer_cached, answer_peer};
use crate::service::Service;
use poise_ipc::socket::ControlSocket;
use poise_ipc::{ControlServer, GainsPublisher, IpcConfig, IpcNode, StatsPublisher};
use std::time::{Duration, Instant};

/// The service thread's shared-memory ports.
pub struct Ports {
    /// The node the ports belong to, kept for their lifetime.
    _node: IpcNode,
    gains: GainsPublisher,
    stats: StatsPublisher,
    server: ControlServer,
    /// `None` when it could not be bound (logged): clients then use `control`.
    socket: Option<ControlSocket>,
    last_update: Instant,
    senders: SenderCache,
}

impl Ports {
    /// Open the node and the three services.
    pub fn open(ipc: &IpcConfig) -> Result<Ports, RunError> {
        let node = ipc.open_node("poised-svc").map_err(RunError::Node)?;
        // iceoryx2 also does this when a node is created; say what an earlier crash left.
        // (Peers that die while the daemon runs are the janitor's, `janitor.rs`.)
        let cleaned = node.cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            tracing::info!(
                "cleaned up {} dead iceoryx2 node(s) of an earlier run ({} could not be cleaned)",
                cleaned.cleanups,
                cleaned.failed_cleanups
            );
        }
        let service = |what| move |source| RunError::Service { what, source };
        let server = node.control_server().map_err(service("control"))?;
        // After the server: a second daemon of this instance has failed there already, so
        // a socket in use here is another program's.
        let socket = match ipc.control_socket_path() {
            Ok(path) => match ControlSocket::bind(&path) {
                Ok(s) => Some(s),
                Err(e) => {
                    tracing::warn!("{e}; CLI calls use the shared-memory control service");
                    None
                }
            },
            Err(e) => {
                tracing::warn!(
                    "control socket: {e}; CLI calls use the shared-memory control service"
                );
                None
            }
        };
        Ok(Ports {
            gains: node.gains_publisher().map_err(service("gains"))?,
            stats: node.stats_publisher().map_err(service("stats"))?,
            server,
            socket,
            _node: node,
            last_update: Instant::now(),
            senders: SenderCache::default(),
        })
    }

    /// Sleep until a control request arrives (its client notifies, or a datagram waits on
    /// the socket) or `timeout` passes.
    pub fn wait_request(&self, timeout: Duration) {
        let waited = match &self.socket {
            Some(socket) => self.server.wait_with_socket(socket, timeout),
            None => self.server.wait(timeout),
        };
        if let Err(e) = waited {
            tracing::warn!("control service: {e}");
            std::thread::sleep(timeout);
        }
    }

    /// Answer every waiting control request, of either way in, through the access gate.
    pub fn serve(&mut self, access: &Access, service: &mut Service) {
        if let Some(socket) = &self.socket {
            socket.serve(|req, peer| answer_peer(access, service, req, peer));
        }
        let senders = &mut self.senders;
        if let Err(e) = self
            .server
            .serve_with_node(|req, origin| answer_cached(access, senders, service, req, origin))
        {
            tracing::warn!("control service: {e}");
        }
    }

    /// Publish what the service queued: gain sets, and statistics unless `gains_only`.
    pub fn publish(&mut self, service: &mut Service, gains_only: bool) {
        for g in service.take_gain_sets() {
            let _ = self.gains.publish(&g);
        }
        if gains_only {
            return;
        }
        for s in service.take_stats() {
            let _ = self.stats.publish(&s);
        }
        if self.last_update.elapsed() > Duration::from_millis(10) {
            let _ = self.gains.update_connections();
            let _ = self.stats.update_connections();
            self.last_update = Instant::now();
        }
    }
}
