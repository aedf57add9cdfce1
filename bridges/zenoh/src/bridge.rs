//! The bridge process: the daemon's three topics from shared memory onto Zenoh on this
//! thread, the queryables answered on Zenoh's threads (gains, stats) and on one thread of
//! their own that holds the control connection (status, control).

use crate::codec::{Message, Wire};
use crate::control::{self as query, refusal, reply_value};
use crate::error::Error;
use crate::keys::{self, check_robot};
use crate::session::{SessionSpec, ZenohError};
use clap::Args;
use poise_client::{Control, Target};
use poise_ipc::{ControlKind, ControlRequest, GainSet, LoopStats};
use serde_json::json;
use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

/// `poise zenoh [--robot NAME] [--listen ENDPOINT] [--connect ENDPOINT] [--allow-control]
/// [--encoding json|raw] [--config FILE]`.
#[derive(Args, Debug)]
pub struct ZenohArgs {
    /// The robot's name in the key expressions poise/<robot>/<instance>/… (default: the
    /// host name): letters, digits, '-', '_' and '.', no '*', '$', '?', '#' or '/'.
    #[arg(long)]
    pub robot: Option<String>,
    /// Listen on this Zenoh endpoint (repeatable; default tcp/127.0.0.1:7447 without
    /// --config). Another address exposes the robot's data to that network.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect to this Zenoh endpoint: a router or another bridge (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Declare the control queryable poise/<robot>/<instance>/control (forwarded to the
    /// daemon's control service). Protect it with --config's access control.
    #[arg(long)]
    pub allow_control: bool,
    /// How messages are encoded: the MCAP channel's JSON, or the payloads' raw bytes.
    #[arg(long, value_enum, default_value_t = Wire::Json)]
    pub encoding: Wire,
    /// Zenoh's configuration (JSON5): mode, endpoints, user/password authentication,
    /// access control (see deploy/zenoh-bridge.json5).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// How long to wait for the daemon's services to appear [s].
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
}

/// How many recent gain sets the `gains` queryable answers with.
const GAINS_KEPT: usize = 16;

/// What the `gains` and `stats` queryables answer with.
#[derive(Default)]
struct Latest {
    gains: VecDeque<GainSet>,
    stats: Option<LoopStats>,
}

/// How long the state stream may be quiet before the bridge says so [s].
const QUIET_S: f64 = 2.0;

/// Run the bridge until SIGINT or SIGTERM.
///
/// # Errors
/// A bad robot name, config or endpoint, a session that cannot be opened, or no daemon.
pub fn run(t: &Target, json_out: bool, a: ZenohArgs) -> Result<(), Error> {
    let robot = a.robot.clone().unwrap_or_else(keys::hostname);
    check_robot(&robot, false)?;
    poise_ipc::validate_instance(&t.instance)?;
    let spec = SessionSpec {
        config: a.config.clone(),
        mode: if a.config.is_some() {
            None
        } else {
            Some("peer")
        },
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        connect_flag: "connect",
    };
    // Checked before anything is opened, so a typo fails at once.
    spec.config()?;
    // Before the session starts its threads (a daemon not up yet is not waited for).
    poise_client::keep_off_loop_cpu(t);
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, Arc::clone(&stop));
    }
    let name = format!("poise-zenoh-{}", std::process::id());
    let subs = poise_client::subscribe(t, &name, a.wait, &stop)?;
    let session = spec.open()?;
    let key = |topic: &str| keys::key(&robot, &t.instance, topic);
    let declare = |what: &str, topic: &str| {
        let what = format!("{what} {}", key(topic));
        move |source: zenoh::Error| ZenohError::Declare { what, source }
    };
    let publisher = |topic: &'static str, enc: Encoding| {
        session
            .declare_publisher(key(topic))
            .encoding(enc)
            // A slow or vanished subscriber loses states; the bridge never blocks on it.
            // Gain sets and statistics are rare and must arrive: those wait their turn.
            // No `express`: Zenoh's batching sends at once on an idle link anyway, and its
            // queue of batches is what absorbs a moment without CPU.
            .congestion_control(if topic == keys::STATE {
                CongestionControl::Drop
            } else {
                CongestionControl::Block
            })
            .wait()
            .map_err(declare("publisher", topic))
    };
    let enc = |m: Message| m.encode(a.encoding).1;
    let state_pub = publisher(keys::STATE, enc(Message::State(Default::default())))?;
    let gains_pub = publisher(keys::GAINS, enc(Message::Gains(Default::default())))?;
    let stats_pub = publisher(keys::STATS, enc(Message::Stats(Default::default())))?;

    let latest = Arc::new(Mutex::new(Latest::default()));
    let wire = a.encoding;
    let latest_q = |topic: &'static str| {
        let latest = Arc::clone(&latest);
        let k = key(topic);
        session
            .declare_queryable(key(topic))
            .callback(move |q: Query| {
                let l = latest.lock().unwrap_or_else(|p| p.into_inner());
                let msgs: Vec<Message> = if topic == keys::GAINS {
                    l.gains.iter().copied().map(Message::Gains).collect()
                } else {
                    l.stats.into_iter().map(Message::Stats).collect()
                };
                drop(l);
                for m in msgs {
                    let (bytes, enc) = m.encode(wire);
                    let _ = q.reply(k.clone(), bytes).encoding(enc).wait();
                }
            })
            .wait()
            .map_err(declare("queryable", topic))
    };
    let _gains_q = latest_q(keys::GAINS)?;
    let _stats_q = latest_q(keys::STATS)?;

    // status and control: one thread with its own control connection, so a slow daemon
    // reply never holds up the samples.
    let (tx, rx) = mpsc::channel::<(&'static str, Query)>();
    let routed = |topic: &'static str| {
        let tx = tx.clone();
        session
            .declare_queryable(key(topic))
            .callback(move |q: Query| {
                let _ = tx.send((topic, q));
            })
            .complete(true)
            .wait()
            .map_err(declare("queryable", topic))
    };
    let _status_q = routed(keys::STATUS)?;
    let _control_q = if a.allow_control {
        Some(routed(keys::CONTROL)?)
    } else {
        None
    };
    drop(tx);
    let answerer = {
        let t = t.clone();
        let (status_key, control_key) = (key(keys::STATUS), key(keys::CONTROL));
        std::thread::Builder::new()
            .name("zenoh-queries".into())
            .spawn(move || answer_queries(&t, &rx, &status_key, &control_key))
            .map_err(|e| Error::Io {
                what: "poise zenoh: the query thread",
                source: e,
            })?
    };

    let keys_shown: Vec<String> = [keys::STATE, keys::GAINS, keys::STATS, keys::STATUS]
        .into_iter()
        .chain(a.allow_control.then_some(keys::CONTROL))
        .map(key)
        .collect();
    if json_out {
        println!(
            "{}",
            json!({
                "ready": true, "robot": robot, "instance": t.instance,
                "zid": session.zid().to_string(), "keys": keys_shown,
                "encoding": match a.encoding { Wire::Json => "json", Wire::Raw => "raw" },
                "control": a.allow_control,
            })
        );
    } else {
        println!(
            "poise zenoh: INFO bridging poise/{} as {} ({} encoding{}) {}",
            t.instance,
            keys::key(&robot, &t.instance, "{state,gains,stats,status}"),
            match a.encoding {
                Wire::Json => "json",
                Wire::Raw => "raw",
            },
            if a.allow_control {
                ", control allowed"
            } else {
                ""
            },
            spec.describe()
        );
    }
    let _ = std::io::stdout().flush();

    let mut last_rx = Instant::now();
    let mut quiet = false;
    let mut published = 0u64;
    while !stop.load(Ordering::Acquire) {
        if let Err(e) = subs.state.wait(Duration::from_millis(100)) {
            if stop.load(Ordering::Acquire) {
                break;
            }
            return Err(e.into());
        }
        while let Some(g) = subs.gains.receive()? {
            {
                let mut l = latest.lock().unwrap_or_else(|p| p.into_inner());
                if l.gains.len() == GAINS_KEPT {
                    l.gains.pop_front();
                }
                l.gains.push_back(g);
            }
            put(&gains_pub, Message::Gains(g), a.encoding);
        }
        while let Some(s) = subs.stats.receive()? {
            latest.lock().unwrap_or_else(|p| p.into_inner()).stats = Some(s);
            put(&stats_pub, Message::Stats(s), a.encoding);
        }
        while let Some(s) = subs.state.receive()? {
            if quiet {
                eprintln!(
                    "poise zenoh: INFO poise/{}/state flows again at tick {}",
                    t.instance, s.tick
                );
                quiet = false;
            }
            last_rx = Instant::now();
            put(&state_pub, Message::State(s), a.encoding);
            published += 1;
        }
        if !quiet && last_rx.elapsed().as_secs_f64() > QUIET_S {
            eprintln!(
                "poise zenoh: WARN no sample on poise/{}/state for {QUIET_S} s (is poised running?); waiting",
                t.instance
            );
            quiet = true;
        }
    }
    // Closing the session drops the queryables' callbacks, which ends the query thread.
    let _ = session.close().wait();
    drop(_status_q);
    drop(_control_q);
    let _ = answerer.join();
    if json_out {
        // Whoever started us may have stopped reading: no failure of the bridge.
        let _ = writeln!(
            std::io::stdout(),
            "{}",
            json!({"stopped": true, "published_states": published})
        );
    }
    Ok(())
}

/// Publish one message; a failure is Zenoh's to retry, never the daemon's concern.
fn put(p: &zenoh::pubsub::Publisher<'_>, m: Message, wire: Wire) {
    let (bytes, _) = m.encode(wire);
    if let Err(e) = p.put(bytes).wait() {
        eprintln!("poise zenoh: WARN cannot publish on {}: {e}", p.key_expr());
    }
}

/// Answer status and control queries until the queryables are gone.
fn answer_queries(
    t: &Target,
    rx: &mpsc::Receiver<(&'static str, Query)>,
    status_key: &str,
    control_key: &str,
) {
    let mut control: Option<Control> = None;
    let json_enc = Encoding::APPLICATION_JSON;
    while let Ok((topic, q)) = rx.recv() {
        let (key, parsed) = if topic == super::keys::STATUS {
            (
                status_key,
                Ok(query::Parsed {
                    request: ControlRequest::new(ControlKind::Status),
                    command: "status",
                }),
            )
        } else {
            let payload = q.payload().map(|p| p.to_bytes().into_owned());
            (
                control_key,
                query::parse(payload.as_deref().unwrap_or(b"")).map_err(|e| e.to_string()),
            )
        };
        let answer = parsed.and_then(|p| {
            let r = forward(t, &mut control, &p.request);
            r.map(|reply| reply_value(p.command, &reply))
        });
        let sent = match answer {
            Ok(v) => q
                .reply(key, v.to_string())
                .encoding(json_enc.clone())
                .wait(),
            Err(why) => {
                eprintln!("poise zenoh: WARN {key}: refused a query: {why}");
                q.reply_err(refusal(&why).to_string())
                    .encoding(json_enc.clone())
                    .wait()
            }
        };
        if let Err(e) = sent {
            eprintln!("poise zenoh: WARN {key}: cannot reply: {e}");
        }
    }
}

/// Send `req` to the daemon, (re)connecting when need be.
fn forward(
    t: &Target,
    control: &mut Option<Control>,
    req: &ControlRequest,
) -> Result<poise_ipc::ControlReply, String> {
    for attempt in 0..2 {
        if control.is_none() {
            *control = Some(Control::connect(t).map_err(|e| e.to_string())?);
        }
        match control.as_ref().expect("connected").request(req) {
            Ok(r) => return Ok(r),
            // A daemon that restarted: a fresh connection, once.
            Err(e) if attempt == 0 => {
                eprintln!("poise zenoh: WARN control request failed ({e}); reconnecting");
                *control = None;
            }
            Err(e) => return Err(e.to_string()),
        }
    }
    unreachable!("the loop returns")
}
