//! The bridge itself: the daemon's shared memory read into three channels, and the
//! parameters served by the control worker.

use crate::params;
use crate::worker::{self, Shared};
use clap::Args;
use foxglove::websocket::{ChannelView, Client, Parameter, ServerListener, Status};
use foxglove::{
    ChannelBuilder, Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use poise_client::Target;
use poise_ipc::state_flags;
use poise_record::mcap::{
    gains_json, gains_schema, state_json, state_schema, stats_json, stats_schema,
};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, LazyLock, Mutex};
use std::time::{Duration, Instant};

/// Messages queued per client before its oldest are dropped, by default: 10 s of state at
/// 100 Hz, 1 s at 1 kHz.
pub const BACKLOG_MESSAGES: usize = 1024;
/// No sample for this long: the daemon is reported lost and subscribed to afresh.
pub const LOST_AFTER: Duration = Duration::from_secs(1);
/// The id of the "daemon lost" status, removed when it is back.
const LOST_STATUS_ID: &str = "poise.daemon";

/// `poise foxglove [--listen HOST:PORT] [--allow-control]`.
#[derive(Args, Debug)]
pub struct FoxgloveArgs {
    /// Address to listen on. The default is loopback only; any other address lets everyone
    /// who can reach it watch (and, with --allow-control, tune). Port 0 picks a free one.
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "HOST:PORT")]
    pub listen: String,
    /// Let clients write the parameters (each write through the daemon's control service).
    #[arg(long)]
    pub allow_control: bool,
    /// Messages queued per client; past it the client loses its own oldest ones.
    #[arg(long, default_value_t = BACKLOG_MESSAGES, value_name = "N")]
    pub backlog: usize,
}

/// Why `poise foxglove` could not start.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    /// `--listen` is not `HOST:PORT`.
    #[error("--listen {0:?}: expected an IP address and port, e.g. 127.0.0.1:8765 or [::1]:8765")]
    Listen(String),
    /// `--backlog 0`.
    #[error("--backlog 0: a client needs room for at least one message")]
    Backlog,
    /// A channel could not be created.
    #[error("cannot create channel {topic}: {source}")]
    Channel {
        /// Its topic.
        topic: String,
        /// What the SDK said.
        #[source]
        source: foxglove::FoxgloveError,
    },
    /// The server could not start (the port is taken, the address is not ours…).
    #[error("cannot listen on {addr}: {source}")]
    Start {
        /// `--listen`.
        addr: SocketAddr,
        /// What the SDK said.
        #[source]
        source: foxglove::FoxgloveError,
    },
}

/// The channel topic of `topic` (`state`, `gains`, `stats`) for `instance`.
pub fn topic(instance: &str, topic: &str) -> String {
    format!("/poise/{instance}/{topic}")
}

/// Parse `--listen`.
///
/// # Errors
/// [`FoxgloveError::Listen`].
pub fn listen_addr(s: &str) -> Result<SocketAddr, FoxgloveError> {
    s.parse().map_err(|_| FoxgloveError::Listen(s.to_string()))
}

struct Channels {
    state: Arc<RawChannel>,
    gains: Arc<RawChannel>,
    stats: Arc<RawChannel>,
    /// The newest gains message, for each client that subscribes later.
    last_gains: Arc<Mutex<Option<Vec<u8>>>>,
}

/// Gives a client that subscribes to the gains channel the gain set in use at once (the
/// channel carries a message only when a set takes effect).
struct GainsOnSubscribe {
    gains: Arc<RawChannel>,
    last: Arc<Mutex<Option<Vec<u8>>>>,
}

impl ServerListener for GainsOnSubscribe {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if channel.id() != self.gains.id() {
            return;
        }
        let last = self.last.lock().map(|g| g.clone()).unwrap_or_default();
        if let (Some(msg), Some(sink)) = (last, client.sink_id()) {
            self.gains.log_to_sink(&msg, Some(sink));
        }
    }
}

fn channel(
    ctx: &Arc<Context>,
    topic: String,
    name: &str,
    schema: serde_json::Value,
) -> Result<Arc<RawChannel>, FoxgloveError> {
    ChannelBuilder::new(&topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(
            name,
            "jsonschema",
            schema.to_string().into_bytes(),
        ))
        .build_raw()
        .map_err(|source| FoxgloveError::Channel { topic, source })
}

static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// Serve until SIGINT or SIGTERM.
///
/// # Errors
/// A bad `--listen`, or a server that cannot start.
pub fn run(t: &Target, a: FoxgloveArgs) -> Result<(), FoxgloveError> {
    let addr = listen_addr(&a.listen)?;
    if a.backlog == 0 {
        return Err(FoxgloveError::Backlog);
    }
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&STOP));
    }
    // Before the server starts its threads (a daemon not up yet is not waited for).
    poise_client::keep_off_loop_cpu(t);
    let ctx = Context::new();
    let channels = Channels {
        state: channel(
            &ctx,
            topic(&t.instance, "state"),
            "poise.StateSample",
            state_schema(),
        )?,
        gains: channel(
            &ctx,
            topic(&t.instance, "gains"),
            "poise.GainSet",
            gains_schema(),
        )?,
        stats: channel(
            &ctx,
            topic(&t.instance, "stats"),
            "poise.LoopStats",
            stats_schema(),
        )?,
        last_gains: Arc::new(Mutex::new(None)),
    };
    let listener = GainsOnSubscribe {
        gains: Arc::clone(&channels.gains),
        last: Arc::clone(&channels.last_gains),
    };
    let shared = Arc::new(Shared {
        reference_bits: AtomicU64::new(f64::NAN.to_bits()),
    });
    let (handler, jobs) = worker::Handler::new();
    let server = WebSocketServer::new()
        .name(format!("poise {}", t.instance))
        .context(&ctx)
        .bind(addr.ip().to_string(), addr.port())
        .message_backlog_size(a.backlog)
        .parameter_handler(Arc::new(handler))
        .listener(Arc::new(listener))
        .start_blocking()
        .map_err(|source| FoxgloveError::Start { addr, source })?;
    let server = Arc::new(server);
    let bound = SocketAddr::new(addr.ip(), server.port());
    eprintln!(
        "poise foxglove: INFO serving instance {} on ws://{bound} (subprotocol foxglove.sdk.v1), parameters {}",
        t.instance,
        if a.allow_control {
            "writable (--allow-control)"
        } else {
            "read-only"
        }
    );
    if !addr.ip().is_loopback() {
        eprintln!(
            "poise foxglove: INFO {bound} is not loopback: anyone who can reach it can watch{}",
            if a.allow_control {
                ", tune, arm and disarm the robot"
            } else {
                ""
            }
        );
    }
    worker::spawn(
        t.clone(),
        a.allow_control,
        Arc::clone(&shared),
        Arc::downgrade(&server),
        jobs,
    );
    forward(t, &channels, &shared, &server);
    drop(channels);
    if let Ok(server) = Arc::try_unwrap(server) {
        server.stop().wait_blocking();
    }
    eprintln!("poise foxglove: INFO stopped");
    Ok(())
}

/// What the reader last told the parameter subscribers.
#[derive(Default)]
struct Published {
    gain_id: Option<u64>,
    armed: Option<bool>,
}

/// The reader: shared memory to the channels, until a signal. A daemon that goes quiet is
/// reported and subscribed to afresh until it is back.
fn forward(t: &Target, ch: &Channels, shared: &Shared, server: &WebSocketServerHandle) {
    let mut lost_since: Option<Instant> = None;
    let mut waiting_reported = false;
    let mut published = Published::default();
    let mut last_tick: Option<u64> = None;
    while !STOP.load(Ordering::Acquire) {
        // Tried every 50 ms for 0.2 s, then reported (once) and tried again.
        let node_name = format!("poise-foxglove-{}", std::process::id());
        let subs = match poise_client::subscribe(t, &node_name, 0.2, &STOP) {
            Ok(s) => s,
            Err(e) => {
                if !waiting_reported {
                    eprintln!(
                        "poise foxglove: INFO waiting for the daemon of instance {} ({e})",
                        t.instance
                    );
                    waiting_reported = true;
                }
                continue;
            }
        };
        let mut last_rx = Instant::now();
        let mut seen = false;
        while !STOP.load(Ordering::Acquire) {
            if subs.state.wait(Duration::from_millis(100)).is_err() {
                // A signal interrupts the wait; otherwise do not spin on a broken event.
                if STOP.load(Ordering::Acquire) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let mut got = false;
            while let Ok(Some(g)) = subs.gains.receive() {
                let msg = gains_json(&g).to_string().into_bytes();
                ch.gains.log(&msg);
                if let Ok(mut last) = ch.last_gains.lock() {
                    *last = Some(msg);
                }
                if published.gain_id != Some(g.gain_id) {
                    published.gain_id = Some(g.gain_id);
                    let values = g.values().unwrap_or(&[]).to_vec();
                    server.publish_parameter_values(vec![
                        Parameter::float64_array(params::GAINS, values),
                        Parameter::string(params::CONTROLLER, g.controller().unwrap_or("?")),
                    ]);
                }
            }
            while let Ok(Some(s)) = subs.stats.receive() {
                ch.stats.log(stats_json(&s).to_string().as_bytes());
            }
            while let Ok(Some(s)) = subs.state.receive() {
                got = true;
                ch.state.log(state_json(&s).to_string().as_bytes());
                shared
                    .reference_bits
                    .store(s.r_rad.to_bits(), Ordering::Release);
                let armed = s.flags & state_flags::ARMED != 0;
                if published.armed != Some(armed) {
                    published.armed = Some(armed);
                    server.publish_parameter_values(vec![Parameter::bool(params::ARMED, armed)]);
                }
                if !seen {
                    seen = true;
                    if let Some(since) = lost_since.take() {
                        let msg = format!(
                            "the daemon of instance {} is back at tick {} after {:.1} s (last tick before: {})",
                            t.instance,
                            s.tick,
                            since.elapsed().as_secs_f64(),
                            last_tick.map_or("-".to_string(), |t| t.to_string())
                        );
                        eprintln!("poise foxglove: INFO {msg}");
                        server.remove_status(vec![LOST_STATUS_ID.to_string()]);
                        server.publish_status(Status::info(msg));
                    } else if waiting_reported {
                        eprintln!(
                            "poise foxglove: INFO the daemon of instance {} publishes, from tick {}",
                            t.instance, s.tick
                        );
                    }
                    waiting_reported = false;
                }
                last_tick = Some(s.tick);
            }
            if got {
                last_rx = Instant::now();
            } else if last_rx.elapsed() >= LOST_AFTER {
                if seen && lost_since.is_none() {
                    let msg = format!(
                        "lost the daemon of instance {}: no sample on poise/{}/state for {} s after tick {}; waiting for it to come back",
                        t.instance,
                        t.instance,
                        LOST_AFTER.as_secs_f64(),
                        last_tick.map_or("-".to_string(), |t| t.to_string())
                    );
                    eprintln!("poise foxglove: WARN {msg}");
                    server.publish_status(Status::warning(msg).with_id(LOST_STATUS_ID));
                    lost_since = Some(Instant::now());
                    // Sent again once it is back: the new daemon's gain set and arm state.
                    published = Published::default();
                }
                // A fresh node and subscriptions: those of a killed daemon never deliver.
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    #[test]
    fn listen_takes_an_address_and_port_only() {
        assert_eq!(listen_addr("127.0.0.1:8765").unwrap().port(), 8765);
        assert!(listen_addr("[::1]:0").unwrap().ip().is_loopback());
        for bad in ["localhost:8765", "127.0.0.1", ":8765", "127.0.0.1:99999"] {
            let e = listen_addr(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--listen {bad:?}: expected")), "{e}");
        }
    }

    /// The field a message path of the layout names, in the channel's JSON Schema.
    fn schema_has(schema: &Value, path: &str) -> bool {
        let mut node = schema;
        for part in path.split('.') {
            let (name, indexed) = match part.split_once('[') {
                Some((n, _)) => (n, true),
                None => (part, false),
            };
            node = &node["properties"][name];
            if node.is_null() {
                return false;
            }
            if indexed {
                node = &node["items"];
            }
        }
        node.get("type").is_some()
    }

    #[test]
    fn the_layout_plots_fields_the_channels_have() {
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/foxglove-layout.json"
        );
        let layout: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        let panels = layout["configById"].as_object().unwrap();
        let mut plotted = Vec::new();
        for (id, cfg) in panels {
            for p in cfg["paths"].as_array().into_iter().flatten() {
                let value = p["value"].as_str().unwrap();
                let (topic_name, field) = value.split_once('.').unwrap();
                let schema = match topic_name.strip_prefix("/poise/default/") {
                    Some("state") => state_schema(),
                    Some("gains") => gains_schema(),
                    Some("stats") => stats_schema(),
                    _ => panic!("{id}: {value} is not a poise channel of instance default"),
                };
                assert!(
                    schema_has(&schema, field),
                    "{id}: no field {field} in {topic_name}"
                );
                plotted.push(field.to_string());
            }
        }
        for want in [
            "phi_rad",
            "r_rad",
            "theta_rad",
            "u_v",
            "k[0]",
            "k[3]",
            "wake_latency_ns",
        ] {
            assert!(
                plotted.iter().any(|f| f == want),
                "{want} not plotted: {plotted:?}"
            );
        }
        assert!(panels.keys().any(|k| k.starts_with("Parameters!")));
        // Every panel of the tree is configured, and every configured panel is placed.
        fn leaves<'a>(v: &'a Value, out: &mut Vec<&'a str>) {
            match v {
                Value::String(s) => out.push(s),
                _ => {
                    leaves(&v["first"], out);
                    leaves(&v["second"], out);
                }
            }
        }
        let mut placed = Vec::new();
        leaves(&layout["layout"], &mut placed);
        placed.sort_unstable();
        let mut ids: Vec<&str> = panels.keys().map(String::as_str).collect();
        ids.sort_unstable();
        assert_eq!(placed, ids);
    }
}
