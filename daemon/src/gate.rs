//! The access gate in front of the request dispatch: a request that changes the loop is
//! answered only if its sender may make it (see `access.rs`); a refusal is logged and
//! answered with the reason.

use crate::access::Access;
use crate::service::Service;
use poise_ipc::{ControlReply, ControlRequest};

/// Answer a control request from process `pid` if the sender may make it.
pub fn answer(
    access: &Access,
    service: &mut Service,
    req: &ControlRequest,
    pid: Option<u32>,
) -> ControlReply {
    match access.check(req, pid) {
        Ok(()) => service.handle(req),
        Err(e) => {
            tracing::warn!("control request (kind {}) refused: {e}", req.kind);
            ControlReply::failure(req.kind, &e.to_string())
        }
    }
}
