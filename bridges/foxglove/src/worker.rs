//! The control worker of `poise foxglove`: one thread that owns the connection to the
//! daemon's control service and answers the clients' `getParameters` and `setParameters`
//! one at a time, so the SDK's threads never wait on the daemon.

use crate::params::{NAMES, ParamError, Snapshot, Write};
use foxglove::WebSocketServerHandle;
use foxglove::websocket::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, SetParametersResponder,
};
use poise_client::reply::error_of;
use poise_client::{ClientError, Control, Target};
use poise_ipc::{ControlKind, ControlReply, ControlRequest};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Weak};

/// Requests waiting for the worker; past this a client is told the bridge is busy.
const QUEUE: usize = 64;

/// A client's parameter request, for the worker.
pub(crate) enum Job {
    Get {
        names: Vec<String>,
        responder: GetParametersResponder,
    },
    Set {
        parameters: Vec<Parameter>,
        responder: SetParametersResponder,
    },
}

/// The SDK's parameter handler: queues each request for the worker and returns.
pub(crate) struct Handler {
    tx: SyncSender<Job>,
}

impl Handler {
    pub(crate) fn new() -> (Handler, Receiver<Job>) {
        let (tx, rx) = sync_channel(QUEUE);
        (Handler { tx }, rx)
    }

    fn queue(&self, job: Job) {
        match self.tx.try_send(job) {
            Ok(()) => {}
            Err(TrySendError::Full(job) | TrySendError::Disconnected(job)) => {
                let busy = "poise foxglove is busy: too many parameter requests waiting for the daemon; try again";
                match job {
                    Job::Get { responder, .. } => {
                        responder.client().send_error(busy);
                        responder.respond(Vec::new());
                    }
                    Job::Set { responder, .. } => {
                        responder.client().send_error(busy);
                        responder.respond(Vec::new());
                    }
                }
            }
        }
    }
}

impl ParameterHandler for Handler {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        self.queue(Job::Get { names, responder });
    }

    fn set(
        &self,
        _client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        self.queue(Job::Set {
            parameters,
            responder,
        });
    }
}

struct Worker {
    target: Target,
    allow_control: bool,
    shared: Arc<Shared>,
    server: Weak<WebSocketServerHandle>,
}

/// Start the worker thread; it ends when the server (and with it the handler) is gone.
pub(crate) fn spawn(
    target: Target,
    allow_control: bool,
    shared: Arc<Shared>,
    server: Weak<WebSocketServerHandle>,
    jobs: Receiver<Job>,
) {
    let spawned = std::thread::Builder::new()
        .name("poise-foxglove-control".into())
        .spawn(move || {
            // The control connection is not `Send`: it lives on this thread only, kept
            // between requests (and opened afresh for a restarted daemon).
            poise_client::keep_connections();
            let mut w = Worker {
                target,
                allow_control,
                shared,
                server,
            };
            while let Ok(job) = jobs.recv() {
                w.job(job);
            }
        });
    if let Err(e) = spawned {
        eprintln!("poise foxglove: ERROR cannot start the control thread: {e}");
    }
}

impl Worker {
    /// One request to the daemon, on the connection this thread keeps.
    fn request(&mut self, req: &ControlRequest) -> Result<ControlReply, ClientError> {
        Control::connect(&self.target)?.request(req)
    }

    fn snapshot(&mut self) -> Result<Snapshot, ClientError> {
        let reply = self.request(&ControlRequest::new(ControlKind::Status))?;
        Ok(Snapshot::from_status(&reply, self.shared.reference_rad()))
    }

    fn job(&mut self, job: Job) {
        match job {
            Job::Get { names, responder } => {
                let client = responder.client();
                match self.snapshot() {
                    Ok(s) => {
                        let (found, unknown) = s.parameters(&names);
                        for n in unknown {
                            client.send_error(ParamError::Unknown(n).to_string());
                        }
                        responder.respond(found);
                    }
                    Err(e) => {
                        client.send_error(format!("cannot read the parameters: {e}"));
                        responder.respond(Vec::new());
                    }
                }
            }
            Job::Set {
                parameters,
                responder,
            } => self.set(parameters, responder),
        }
    }

    fn set(&mut self, parameters: Vec<Parameter>, responder: SetParametersResponder) {
        let client = responder.client();
        let mut applied: Vec<&'static str> = Vec::new();
        let mut reference: Option<f64> = None;
        for p in &parameters {
            let write = match Write::parse(p) {
                Ok(w) if self.allow_control => w,
                Ok(w) => {
                    client.send_error(ParamError::ReadOnly(w.name().to_string()).to_string());
                    continue;
                }
                Err(e) => {
                    client.send_error(e.to_string());
                    continue;
                }
            };
            let req = match write.request() {
                Ok(r) => r,
                Err(e) => {
                    client.send_error(e.to_string());
                    continue;
                }
            };
            match self.request(&req) {
                Ok(reply) if reply.is_ok() => {
                    eprintln!(
                        "poise foxglove: INFO client {:?} set {} (applied at tick {})",
                        client.id(),
                        write.name(),
                        reply.applied_tick
                    );
                    if let Write::Reference(r) = write {
                        reference = Some(r);
                    }
                    applied.push(write.name());
                }
                Ok(reply) => client.send_error(format!(
                    "{}: the daemon refused: {}",
                    write.name(),
                    error_of(&reply)
                )),
                Err(e) => client.send_error(format!("{}: not applied: {e}", write.name())),
            }
        }
        // The values as they now are: a refused write shows the value it left in place.
        let names: Vec<String> = parameters
            .iter()
            .filter(|p| NAMES.contains(&p.name.as_str()))
            .map(|p| p.name.clone())
            .collect();
        match self.snapshot() {
            Ok(mut s) => {
                if reference.is_some() {
                    // The sample stream shows a new r from the next tick on.
                    s.reference_rad = reference;
                }
                let now: Vec<Parameter> = if names.is_empty() {
                    Vec::new()
                } else {
                    s.parameters(&names).0
                };
                let changed: Vec<Parameter> =
                    applied.iter().filter_map(|n| s.parameter(n)).collect();
                responder.respond(now);
                if !changed.is_empty()
                    && let Some(server) = self.server.upgrade()
                {
                    server.publish_parameter_values(changed);
                }
            }
            Err(e) => {
                client.send_error(format!("cannot read the parameters back: {e}"));
                responder.respond(Vec::new());
            }
        }
    }
}

/// What the shared-memory reader and the control worker both know.
pub(crate) struct Shared {
    /// r of the newest sample as f64 bits (NaN before the first).
    pub(crate) reference_bits: AtomicU64,
}

impl Shared {
    fn reference_rad(&self) -> Option<f64> {
        let r = f64::from_bits(self.reference_bits.load(Ordering::Acquire));
        r.is_finite().then_some(r)
    }
}
