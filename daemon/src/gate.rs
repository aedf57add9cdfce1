//! The access gate in front of the request dispatch: a request that changes the loop is
//! answered only if its sender may make it (see `access.rs`); a refusal is logged and
//! answered with the reason.

use crate::access::{Access, Sender, SenderCache};
use crate::service::Service;
use poise_ipc::socket::Peer;
use poise_ipc::{ControlReply, ControlRequest, RequestOrigin};

/// Answer a control request from process `pid` if the sender may make it (looked up
/// afresh: the tests' way in).
#[cfg(test)]
pub fn answer(
    access: &Access,
    service: &mut Service,
    req: &ControlRequest,
    pid: Option<u32>,
) -> ControlReply {
    decide(access.check(req, pid), service, req, pid)
}

/// As [`answer`], looking the sender up through `cache` by its node.
pub fn answer_cached(
    access: &Access,
    cache: &mut SenderCache,
    service: &mut Service,
    req: &ControlRequest,
    origin: RequestOrigin,
) -> ControlReply {
    let verdict = access.check_with(req, origin.pid, |pid| cache.sender(origin.node_id, pid));
    decide(verdict, service, req, origin.pid)
}

/// As [`answer`], for a request of the control socket, whose sender the kernel names. Its
/// uid is the kernel's; its supplementary groups come from `/proc` (only the primary group
/// when the process is gone or no longer has that uid).
pub fn answer_peer(
    access: &Access,
    service: &mut Service,
    req: &ControlRequest,
    peer: Peer,
) -> ControlReply {
    let verdict = access.check_with(req, Some(peer.pid), |pid| {
        let gids = match Sender::of_pid(pid) {
            Ok(s) if s.uid == peer.uid => s.gids,
            _ => vec![peer.gid],
        };
        Ok(Sender {
            pid,
            uid: peer.uid,
            gids,
        })
    });
    decide(verdict, service, req, Some(peer.pid))
}

fn decide(
    verdict: Result<(), crate::access::Refusal>,
    service: &mut Service,
    req: &ControlRequest,
    pid: Option<u32>,
) -> ControlReply {
    match verdict {
        Ok(()) => service.handle_from(req, pid),
        Err(e) => {
            tracing::warn!("control request (kind {}) refused: {e}", req.kind);
            ControlReply::failure(req.kind, &e.to_string())
        }
    }
}
