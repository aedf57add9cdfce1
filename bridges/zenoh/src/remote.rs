//! The remote side: `poise watch|record|status --remote ENDPOINT [--robot NAME]` as a Zenoh
//! client of a `poise zenoh` bridge (or of a router the bridges connect to).
//!
//! Samples reach the command through a [`Feed`] like shared memory's, so a remote
//! recording is written by the same code as a local one: same CSV or MCAP, same gap report.
//! A bridge or router that goes away is said (WARN once the stream is quiet for a second),
//! Zenoh reconnects by itself, and the first sample after says how many ticks were lost
//! (INFO); the recording's summary lists the gap. Without `--robot`, the one robot that
//! answers on `poise/*/<instance>/status` is taken (several: the command names them).

use crate::codec::Message;
use crate::error::{Error, RemoteError};
use crate::keys::{self, check_robot};
use crate::session::{SessionSpec, ZenohError};
use poise_client::watch::{self, WatchArgs};
use poise_client::{Feed, FeedError, RemoteArgs, Target};
use poise_ipc::{GainSet, LoopStats, StateSample};
use poise_record::RecordArgs;
use poise_record::recorder::{self as record, is_dir_out};
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::Sample;

/// What a feed's channel carries: a decoded message, or why one could not be.
type Item = Result<Message, ZenohError>;

/// How long a query waits for its replies.
const QUERY_TIMEOUT: Duration = Duration::from_secs(3);

/// How long a stream may be quiet before the reader says the bridge or router is gone.
const QUIET: Duration = Duration::from_secs(1);

fn spec(r: &RemoteArgs) -> SessionSpec {
    SessionSpec {
        config: r.zenoh_config.clone(),
        mode: Some("client"),
        listen: Vec::new(),
        connect: r.remote.iter().cloned().collect(),
        connect_flag: "remote",
    }
}

fn open(r: &RemoteArgs) -> Result<zenoh::Session, Error> {
    Ok(spec(r).open()?)
}

/// The robots answering on `poise/<robot>/<instance>/status`, with their answers (a
/// status object, or the bridge's refusal).
fn statuses(
    session: &zenoh::Session,
    robot: &str,
    instance: &str,
) -> Result<BTreeMap<String, Result<Value, String>>, Error> {
    let key = keys::key(robot, instance, keys::STATUS);
    let replies = session
        .get(key.as_str())
        .timeout(QUERY_TIMEOUT)
        .wait()
        .map_err(|e| ZenohError::Query {
            key: key.clone(),
            problem: e.to_string(),
        })?;
    let mut out = BTreeMap::new();
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => {
                let k = sample.key_expr().as_str();
                let Some((robot, _, _)) = keys::split(k) else {
                    continue;
                };
                let bytes = sample.payload().to_bytes();
                let v = serde_json::from_slice::<Value>(&bytes)
                    .map_err(|e| format!("{k}: the reply is not JSON: {e}"));
                out.insert(robot.to_string(), v);
            }
            Err(e) => {
                let text = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                let why = serde_json::from_str::<Value>(&text)
                    .ok()
                    .and_then(|v| v["error"].as_str().map(str::to_string))
                    .unwrap_or(text);
                // A refusal does not say whose: the key of the query is all there is.
                out.insert(format!("{robot} (refused)"), Err(why));
            }
        }
    }
    Ok(out)
}

/// The robot to read: `--robot`, or the only one that answers.
fn resolve_robot(
    session: &zenoh::Session,
    r: &RemoteArgs,
    instance: &str,
    wildcard: bool,
) -> Result<String, Error> {
    if let Some(name) = &r.robot {
        check_robot(name, wildcard)?;
        return Ok(name.clone());
    }
    let found: Vec<String> = statuses(session, "*", instance)?
        .into_keys()
        .filter(|k| !k.ends_with(" (refused)"))
        .collect();
    let endpoint = r.remote.as_deref().unwrap_or("?");
    match found.as_slice() {
        [one] => Ok(one.clone()),
        [] => Err(RemoteError::NoBridge {
            endpoint: endpoint.to_string(),
            key: keys::key("*", instance, keys::STATUS),
            instance: instance.to_string(),
            wait_s: QUERY_TIMEOUT.as_secs(),
        }
        .into()),
        many => Err(RemoteError::SeveralRobots {
            endpoint: endpoint.to_string(),
            instance: instance.to_string(),
            robots: many.to_vec(),
        }
        .into()),
    }
}

/// A feed fed by a Zenoh subscriber's callback through a channel.
pub struct ChannelFeed {
    rx: mpsc::Receiver<Item>,
    state: VecDeque<StateSample>,
    gains: VecDeque<GainSet>,
    stats: VecDeque<LoopStats>,
    source: String,
    last_rx: Instant,
    last_tick: Option<u64>,
    quiet: bool,
    bad: u64,
}

impl ChannelFeed {
    fn new(rx: mpsc::Receiver<Item>, robot: &str, instance: &str) -> ChannelFeed {
        ChannelFeed {
            rx,
            state: VecDeque::new(),
            gains: VecDeque::new(),
            stats: VecDeque::new(),
            source: keys::key(robot, instance, keys::STATE),
            last_rx: Instant::now(),
            last_tick: None,
            quiet: false,
            bad: 0,
        }
    }

    fn take(&mut self, item: Item) {
        match item {
            Ok(Message::State(s)) => {
                self.last_rx = Instant::now();
                if self.quiet {
                    let lost = self.last_tick.map_or(0, |t| s.tick.saturating_sub(t + 1));
                    eprintln!(
                        "poise: INFO {}: samples again from tick {} after a gap of {lost} ticks",
                        self.source, s.tick
                    );
                    self.quiet = false;
                }
                self.last_tick = Some(s.tick);
                self.state.push_back(s);
            }
            Ok(Message::Gains(g)) => self.gains.push_back(g),
            Ok(Message::Stats(s)) => self.stats.push_back(s),
            Err(e) => {
                self.bad += 1;
                // The first few in full; then one line per thousand, never a flood.
                if self.bad <= 3 || self.bad.is_multiple_of(1000) {
                    eprintln!("poise: WARN dropped a message ({} so far): {e}", self.bad);
                }
            }
        }
    }
}

impl Feed for ChannelFeed {
    fn wait(&mut self, timeout: Duration) -> Result<(), FeedError> {
        match self.rx.recv_timeout(timeout) {
            Ok(item) => self.take(item),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(FeedError::Transport(Box::new(RemoteError::Closed {
                    source_name: self.source.clone(),
                })));
            }
        }
        while let Ok(item) = self.rx.try_recv() {
            self.take(item);
        }
        if !self.quiet && self.last_tick.is_some() && self.last_rx.elapsed() > QUIET {
            eprintln!(
                "poise: WARN {}: no sample for {} s: the bridge or router is gone or restarting; waiting for it",
                self.source,
                QUIET.as_secs()
            );
            self.quiet = true;
        }
        Ok(())
    }
    fn state(&mut self) -> Result<Option<StateSample>, FeedError> {
        Ok(self.state.pop_front())
    }
    fn gains(&mut self) -> Result<Option<GainSet>, FeedError> {
        Ok(self.gains.pop_front())
    }
    fn stats(&mut self) -> Result<Option<LoopStats>, FeedError> {
        Ok(self.stats.pop_front())
    }
    fn source(&self) -> String {
        self.source.clone()
    }
}

/// Decode a sample of `poise/<robot>/<instance>/<topic>`: (robot, item), or None for a
/// key that is not a topic (a stray put on `status`).
fn decode(sample: &Sample) -> Option<(String, Item)> {
    let key = sample.key_expr().as_str();
    let (robot, _, topic) = keys::split(key)?;
    if ![keys::STATE, keys::GAINS, keys::STATS].contains(&topic) {
        return None;
    }
    let bytes = sample.payload().to_bytes();
    Some((
        robot.to_string(),
        Message::decode(key, topic, &bytes, sample.encoding()),
    ))
}

/// The latest gain sets and statistics the bridge of `robot` holds, into `tx`: what a
/// subscriber that joins late has not seen published.
fn latest(session: &zenoh::Session, robot: &str, instance: &str, tx: &mpsc::Sender<Item>) {
    for topic in [keys::GAINS, keys::STATS] {
        let key = keys::key(robot, instance, topic);
        let Ok(replies) = session.get(key.as_str()).timeout(QUERY_TIMEOUT).wait() else {
            continue;
        };
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some((_, item)) = decode(sample)
            {
                let _ = tx.send(item);
            }
        }
    }
}

/// A subscription to one robot's topics, as a feed.
struct Subscription {
    _sub: zenoh::pubsub::Subscriber<()>,
    feed: ChannelFeed,
}

fn subscribe(session: &zenoh::Session, robot: &str, instance: &str) -> Result<Subscription, Error> {
    let (tx, rx) = mpsc::channel::<Item>();
    let key = keys::key(robot, instance, "*");
    let sender = Mutex::new(tx.clone());
    let sub = session
        .declare_subscriber(key.as_str())
        .callback(move |s: Sample| {
            if let Some((_, item)) = decode(&s) {
                let _ = sender.lock().unwrap_or_else(|p| p.into_inner()).send(item);
            }
        })
        .wait()
        .map_err(|source| ZenohError::Declare {
            what: format!("subscriber {key}"),
            source,
        })?;
    latest(session, robot, instance, &tx);
    Ok(Subscription {
        _sub: sub,
        feed: ChannelFeed::new(rx, robot, instance),
    })
}

/// `poise watch --remote`.
///
/// # Errors
/// A bad robot name, an unreachable endpoint, or a quiet stream.
pub fn watch(t: &Target, json_out: bool, a: &WatchArgs) -> Result<(), Error> {
    if a.remote.robot.as_deref() == Some("*") {
        return Err(ZenohError::Robot {
            name: "*".into(),
            why: "watch shows one robot: name it (record and status take '*')",
        }
        .into());
    }
    let session = open(&a.remote)?;
    let robot = resolve_robot(&session, &a.remote, &t.instance, false)?;
    let mut s = subscribe(&session, &robot, &t.instance)?;
    Ok(watch::watch_from(&mut s.feed, json_out, a)?)
}

/// `poise status --remote`.
///
/// # Errors
/// A bad robot name, an unreachable endpoint, or no bridge answering.
pub fn status(t: &Target, json_out: bool, r: &RemoteArgs) -> Result<(), Error> {
    let robot = r.robot.clone().unwrap_or_else(|| "*".into());
    check_robot(&robot, true)?;
    let session = open(r)?;
    let all = statuses(&session, &robot, &t.instance)?;
    let endpoint = r.remote.as_deref().unwrap_or("?");
    if all.is_empty() {
        return Err(RemoteError::NoBridge {
            endpoint: endpoint.to_string(),
            key: keys::key(&robot, &t.instance, keys::STATUS),
            instance: t.instance.clone(),
            wait_s: QUERY_TIMEOUT.as_secs(),
        }
        .into());
    }
    let single = robot != "*" || (r.robot.is_none() && all.len() == 1);
    if let Some(Err(why)) = all.values().find(|v| v.is_err())
        && single
    {
        return Err(RemoteError::Refused(why.clone()).into());
    }
    if json_out {
        if single {
            let v = all.into_values().next().expect("one").expect("ok");
            println!("{v}");
        } else {
            let m: serde_json::Map<String, Value> = all
                .into_iter()
                .map(|(k, v)| (k, v.unwrap_or_else(|e| json!({"error": e}))))
                .collect();
            println!("{}", Value::Object(m));
        }
        return Ok(());
    }
    for (robot, v) in all {
        match v {
            Ok(v) => println!(
                "robot {robot} instance {}: {} at tick {}, controller {}, gain set {}: K = [{}]",
                t.instance,
                if v["armed"] == true {
                    "armed"
                } else {
                    "disarmed"
                },
                v["tick"],
                v["controller"].as_str().unwrap_or("?"),
                v["gain_id"],
                v["k"]
                    .as_array()
                    .map(|k| k
                        .iter()
                        .filter_map(Value::as_f64)
                        .map(|x| format!("{x:.5}"))
                        .collect::<Vec<_>>()
                        .join(" "))
                    .unwrap_or_default()
            ),
            Err(why) => println!("robot {robot}: {why}"),
        }
    }
    Ok(())
}

/// `poise record --remote`: one robot into `--out`, or with `--robot '*'` every robot
/// seen, each into its own series in `--out DIR/` named `<robot>-<instance>-…`.
///
/// # Errors
/// Bad options, a bad robot name, an unreachable endpoint, no robot, or a write failure.
pub fn record(t: &Target, json_out: bool, a: &RecordArgs) -> Result<(), Error> {
    poise_ipc::validate_instance(&t.instance)?;
    if a.remote.robot.as_deref() == Some("*") {
        if !is_dir_out(&a.out) {
            return Err(RemoteError::FleetNeedsDir {
                out: a.out.display().to_string(),
            }
            .into());
        }
        return fleet(t, json_out, a);
    }
    if let Some(r) = &a.remote.robot {
        check_robot(r, false)?;
    }
    let out = record::prepare(a, &t.instance)?;
    let session = open(&a.remote)?;
    let robot = resolve_robot(&session, &a.remote, &t.instance, false)?;
    let mut s = subscribe(&session, &robot, &t.instance)?;
    Ok(record::record_from(&mut s.feed, out, a, json_out, None)?)
}

/// Every robot of `poise/*/<instance>/…`, one recorder thread each.
fn fleet(t: &Target, json_out: bool, a: &RecordArgs) -> Result<(), Error> {
    // Checks the options once, before any robot: the per-robot recorders repeat it.
    drop(record::prepare(a, &format!("probe-{}", t.instance))?);
    let session = open(&a.remote)?;
    let instance = t.instance.clone();
    let (new_tx, new_rx) = mpsc::channel::<(String, mpsc::Receiver<Item>, mpsc::Sender<Item>)>();
    let routes: Mutex<HashMap<String, mpsc::Sender<Item>>> = Mutex::new(HashMap::new());
    let new_tx = Mutex::new(new_tx);
    let key = keys::key("*", &instance, "*");
    let _sub = session
        .declare_subscriber(key.as_str())
        .callback(move |s: Sample| {
            let Some((robot, item)) = decode(&s) else {
                return;
            };
            let mut routes = routes.lock().unwrap_or_else(|p| p.into_inner());
            let tx = routes.entry(robot.clone()).or_insert_with(|| {
                let (tx, rx) = mpsc::channel();
                let _ =
                    new_tx
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .send((robot, rx, tx.clone()));
                tx
            });
            let _ = tx.send(item);
        })
        .wait()
        .map_err(|source| ZenohError::Declare {
            what: format!("subscriber {key}"),
            source,
        })?;
    let t0 = Instant::now();
    let mut failed = Vec::new();
    let mut last_new = Instant::now();
    let mut seen = 0usize;
    std::thread::scope(|scope| -> Result<(), Error> {
        let mut running = Vec::new();
        loop {
            match new_rx.recv_timeout(Duration::from_millis(100)) {
                Ok((robot, rx, tx)) => {
                    if check_robot(&robot, false).is_err() {
                        eprintln!(
                            "poise record: WARN ignoring robot {robot:?}: not a valid robot name"
                        );
                        continue;
                    }
                    eprintln!("poise record: INFO recording robot {robot}");
                    latest(&session, &robot, &instance, &tx);
                    drop(tx);
                    last_new = Instant::now();
                    let name = format!("{robot}-{instance}");
                    let (r, inst) = (robot.clone(), instance.clone());
                    let h = std::thread::Builder::new()
                        .name(format!("record-{robot}"))
                        .spawn_scoped(scope, move || -> Result<(), String> {
                            let out = record::prepare(a, &name).map_err(|e| e.to_string())?;
                            let mut feed = ChannelFeed::new(rx, &r, &inst);
                            record::record_from(&mut feed, out, a, json_out, Some(&r))
                                .map_err(|e| e.to_string())
                        })
                        .map_err(|e| Error::Io {
                            what: "poise record: a recorder thread",
                            source: e,
                        })?;
                    running.push((robot, h));
                    seen += 1;
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            let mut i = 0;
            while i < running.len() {
                if running[i].1.is_finished() {
                    let (robot, h) = running.swap_remove(i);
                    if let Ok(Err(e)) | Err(e) = h.join().map_err(|_| "panicked".to_string()) {
                        eprintln!("poise record: ERROR robot {robot}: {e}");
                        failed.push(robot);
                    }
                } else {
                    i += 1;
                }
            }
            if seen == 0 && t0.elapsed().as_secs_f64() > a.wait {
                return Err(RemoteError::NoRobot {
                    endpoint: a.remote.remote.as_deref().unwrap_or("?").to_string(),
                    key: keys::key("*", &instance, keys::STATE),
                    instance: instance.clone(),
                    wait_s: a.wait,
                }
                .into());
            }
            if seen == 0 && record::stopped() {
                return Err(RemoteError::Stopped.into());
            }
            let idle = last_new.elapsed().as_secs_f64() > a.idle_timeout;
            if running.is_empty()
                && (record::stopped() || (t0.elapsed().as_secs_f64() > a.wait && idle))
            {
                break;
            }
        }
        Ok(())
    })?;
    if !failed.is_empty() {
        return Err(RemoteError::FleetFailed { robots: failed }.into());
    }
    Ok(())
}
