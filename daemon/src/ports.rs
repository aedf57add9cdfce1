//! The service thread's shared-memory ports: its iceoryx2 node, the `gains` and `stats`
//! publishers and the `control` server.

use crate::access::{Access, SenderCache};
use crate::error::RunError;
use crate::gate::answer_cached;
use crate::service::Service;
use poise_ipc::{ControlServer, GainsPublisher, IpcConfig, IpcNode, StatsPublisher};
use std::time::{Duration, Instant};

/// The service thread's shared-memory ports.
pub struct Ports {
    node: IpcNode,
    gains: GainsPublisher,
    stats: StatsPublisher,
    server: ControlServer,
    last_update: Instant,
    last_cleanup: Instant,
    senders: SenderCache,
}

/// How often the service thread looks for dead iceoryx2 nodes (peers killed with SIGKILL:
/// a watch, a recorder, a CLI call). Nobody else does between starts: a CLI call skips
/// the scans to stay fast, and tools that run for long scan only when they start, so each
/// killed peer's files under the iceoryx2 root and its port slot would stay (the soak's
/// root grew by one node's four files per kill). A scan reads each node's details file:
/// a few ms on this thread, nothing on the loop's.
const CLEANUP_EVERY: Duration = Duration::from_secs(10);

impl Ports {
    /// Open the node and the three services.
    pub fn open(ipc: &IpcConfig) -> Result<Ports, RunError> {
        let node = ipc.open_node("poised-svc").map_err(RunError::Node)?;
        // iceoryx2 also does this when a node is created; say what an earlier crash left.
        let cleaned = node.cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            tracing::info!(
                "cleaned up {} dead iceoryx2 node(s) of an earlier run ({} could not be cleaned)",
                cleaned.cleanups,
                cleaned.failed_cleanups
            );
        }
        let service = |what| move |source| RunError::Service { what, source };
        Ok(Ports {
            gains: node.gains_publisher().map_err(service("gains"))?,
            stats: node.stats_publisher().map_err(service("stats"))?,
            server: node.control_server().map_err(service("control"))?,
            node,
            last_update: Instant::now(),
            last_cleanup: Instant::now(),
            senders: SenderCache::default(),
        })
    }

    /// Sleep until a control request arrives (its client notifies) or `timeout` passes.
    pub fn wait_request(&self, timeout: Duration) {
        if let Err(e) = self.server.wait(timeout) {
            tracing::warn!("control service: {e}");
            std::thread::sleep(timeout);
        }
    }

    /// Answer every waiting control request through the access gate.
    pub fn serve(&mut self, access: &Access, service: &mut Service) {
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
        if self.last_cleanup.elapsed() > CLEANUP_EVERY {
            let cleaned = self.node.cleanup_dead_nodes();
            if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
                tracing::debug!(
                    "cleaned up {} dead iceoryx2 node(s) ({} could not be cleaned)",
                    cleaned.cleanups,
                    cleaned.failed_cleanups
                );
            }
            self.last_cleanup = Instant::now();
        }
    }
}
