//! `poise bench foxglove`, and the Foxglove side of `poise bench daemon --attach foxglove`:
//! a real `poised` at a loop rate, a real `poise foxglove` on a free loopback port, and
//! WebSocket clients (tungstenite, blocking, one thread each) that subscribe to the state
//! channel and check that every tick arrives. The bridge's CPU time comes from
//! `/proc/<pid>/stat` over the measured window.

use crate::bridge::topic;
use poise_bench::{BenchDaemon, BenchError};
use poise_client::Target;
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The subprotocol the clients ask for.
const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// What one client has seen so far.
#[derive(Default)]
struct Counts {
    messages: AtomicU64,
    gaps: AtomicU64,
    lost: AtomicU64,
    /// The newest tick received.
    last_tick: AtomicU64,
}

/// A client subscribed to a state channel, reading on its own thread until dropped.
pub struct StateClient {
    counts: Arc<Counts>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), String>>>,
}

fn connect(port: u16) -> Result<tungstenite::WebSocket<TcpStream>, String> {
    use tungstenite::client::IntoClientRequest;
    let url = format!("ws://127.0.0.1:{port}/");
    let mut req = url
        .as_str()
        .into_client_request()
        .map_err(|e| e.to_string())?;
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
    );
    let stream = TcpStream::connect(("127.0.0.1", port)).map_err(|e| format!("{url}: {e}"))?;
    let (ws, _) = tungstenite::client(req, stream).map_err(|e| format!("{url}: {e}"))?;
    Ok(ws)
}

/// The tick of a message-data frame (opcode 1, subscription id, log time, JSON).
fn frame_tick(frame: &[u8]) -> Option<u64> {
    if frame.len() < 13 || frame[0] != 1 {
        return None;
    }
    let v: Value = serde_json::from_slice(&frame[13..]).ok()?;
    v["tick"].as_u64()
}

impl StateClient {
    /// Connect to the bridge on `port`, subscribe to `topic`, and read until dropped;
    /// with `remote_of`, the reading thread keeps off that daemon's loop CPU (the client
    /// stands in for another machine).
    ///
    /// # Errors
    /// No connection, or no advertisement of `topic` within 10 s.
    pub fn start(
        port: u16,
        topic: &str,
        remote_of: Option<Target>,
    ) -> Result<StateClient, BenchError> {
        let mut ws = connect(port)?;
        let t0 = Instant::now();
        let channel_id = loop {
            if t0.elapsed() > Duration::from_secs(10) {
                return Err(format!("no advertisement of {topic} within 10 s").into());
            }
            let m = ws.read().map_err(|e| format!("{topic}: {e}"))?;
            if let tungstenite::Message::Text(t) = m {
                let v: Value = serde_json::from_str(t.as_str()).unwrap_or_default();
                if v["op"] == "advertise"
                    && let Some(id) = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .find(|c| c["topic"] == topic)
                        .and_then(|c| c["id"].as_u64())
                {
                    break id;
                }
            }
        };
        let sub = json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel_id}]});
        ws.send(tungstenite::Message::text(sub.to_string()))
            .map_err(|e| e.to_string())?;
        ws.get_mut()
            .set_read_timeout(Some(Duration::from_millis(100)))?;
        let counts = Arc::new(Counts::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (Arc::clone(&counts), Arc::clone(&stop));
        let thread = std::thread::spawn(move || -> Result<(), String> {
            if let Some(t) = &remote_of {
                poise_client::keep_off_loop_cpu(t);
            }
            let mut last: Option<u64> = None;
            while !s.load(Ordering::Acquire) {
                match ws.read() {
                    Ok(tungstenite::Message::Binary(b)) => {
                        if let Some(tick) = frame_tick(&b) {
                            if let Some(p) = last
                                && tick != p + 1
                            {
                                c.gaps.fetch_add(1, Ordering::Relaxed);
                                c.lost
                                    .fetch_add(tick.saturating_sub(p + 1), Ordering::Relaxed);
                            }
                            last = Some(tick);
                            c.last_tick.store(tick, Ordering::Release);
                            c.messages.fetch_add(1, Ordering::Release);
                        }
                    }
                    Ok(_) => {}
                    Err(tungstenite::Error::Io(e))
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(e) => return Err(e.to_string()),
                }
            }
            let _ = ws.close(None);
            Ok(())
        });
        Ok(StateClient {
            counts,
            stop,
            thread: Some(thread),
        })
    }

    /// (messages, gaps, ticks lost, newest tick) so far.
    fn counts(&self) -> (u64, u64, u64, u64) {
        (
            self.counts.messages.load(Ordering::Acquire),
            self.counts.gaps.load(Ordering::Acquire),
            self.counts.lost.load(Ordering::Acquire),
            self.counts.last_tick.load(Ordering::Acquire),
        )
    }

    /// Stop reading; what went wrong, if the connection failed.
    fn finish(mut self) -> Option<String> {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .and_then(Result::err)
    }
}

impl Drop for StateClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A `poise foxglove` child on a free loopback port, stopped when dropped.
pub struct BridgeProcess {
    child: Child,
    /// Its port.
    pub port: u16,
}

impl BridgeProcess {
    /// Start `poise foxglove` for `instance` under the iceoryx2 prefix and root given.
    ///
    /// # Errors
    /// It does not start, or does not say its port within 20 s.
    pub fn start(instance: &str, prefix: &str, root: &Path) -> Result<BridgeProcess, BenchError> {
        let exe = std::env::current_exe().map_err(BenchError::io("this executable"))?;
        let mut child = Command::new(exe)
            .args(["--instance", instance, "--listen", "127.0.0.1:0"])
            .env("POISE_IPC_PREFIX", prefix)
            .env("POISE_IPC_ROOT", root)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot start poise foxglove: {e}"))?;
        let stderr = child.stderr.take().ok_or("poise foxglove: no stderr")?;
        let (tx, rx) = std::sync::mpsc::channel();
        // Keeps reading its stderr so it never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(port) = line
                    .split("ws://")
                    .nth(1)
                    .and_then(|r| r.split_whitespace().next())
                    .and_then(|a| a.rsplit(':').next())
                    .and_then(|p| p.parse::<u16>().ok())
                {
                    let _ = tx.send(port);
                }
            }
        });
        let mut b = BridgeProcess { child, port: 0 };
        b.port = rx
            .recv_timeout(Duration::from_secs(20))
            .map_err(|_| "poise foxglove did not say its port within 20 s")?;
        Ok(b)
    }

    /// Its CPU time so far [s].
    pub fn cpu_s(&self) -> Result<f64, BenchError> {
        poise_bench::cpu_seconds(self.child.id())
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
        let t0 = Instant::now();
        while self.child.try_wait().ok().flatten().is_none()
            && t0.elapsed() < Duration::from_secs(5)
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What `bench daemon --attach foxglove` runs next to the daemon: the bridge and one
/// subscribed client.
pub struct Attached {
    client: Option<StateClient>,
    _bridge: BridgeProcess,
}

impl Attached {
    /// The messages the client has received so far.
    pub fn received(&self) -> u64 {
        self.client.as_ref().map_or(0, |c| c.counts().0)
    }
}

impl Drop for Attached {
    fn drop(&mut self) {
        // The client first, so the bridge is not stopped under it.
        drop(self.client.take());
    }
}

/// Start the bridge for `instance` and connect one client to its state channel.
///
/// # Errors
/// The bridge does not start, or the client cannot subscribe.
pub fn attach(instance: &str, prefix: &str, root: &Path) -> Result<Attached, BenchError> {
    let bridge = BridgeProcess::start(instance, prefix, root)?;
    let daemon = Target {
        instance: instance.to_string(),
        ipc: poise_ipc::IpcConfig::isolated(instance, prefix, root),
    };
    let client = StateClient::start(bridge.port, &topic(instance, "state"), Some(daemon))?;
    Ok(Attached {
        client: Some(client),
        _bridge: bridge,
    })
}

/// `poise-foxglove attach`: [`attach`], kept until SIGINT or SIGTERM; then the messages
/// its client received. The load of `poise bench daemon --attach foxglove`, which runs it
/// as a process of its own so that `poise` links no Foxglove code.
///
/// # Errors
/// As [`attach`].
pub fn attach_until_stopped(instance: &str, prefix: &str, root: &Path) -> Result<u64, BenchError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&stop));
    }
    let attached = attach(instance, prefix, root)?;
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(attached.received())
}

/// One measurement: `clients` clients on a bridge of a daemon at `rate_hz`.
fn one_run(dir: &Path, rate_hz: f64, clients: usize, seconds: f64) -> Result<Value, BenchError> {
    let tag = format!("{}-{clients}", rate_hz.round() as u64);
    let d = BenchDaemon::start(dir, "bench-fox", &tag, rate_hz, "")?;
    let bridge = BridgeProcess::start(&d.instance, &d.prefix, &d.root)?;
    let topic = topic(&d.instance, "state");
    let mut cs = Vec::new();
    for _ in 0..clients {
        cs.push(StateClient::start(bridge.port, &topic, None)?);
    }
    // Warm up: every client receiving, the daemon's start behind us.
    let t0 = Instant::now();
    while cs.iter().any(|c| c.counts().0 == 0) || t0.elapsed() < Duration::from_secs(1) {
        if t0.elapsed() > Duration::from_secs(20) {
            return Err(format!("{rate_hz} Hz, {clients} clients: no messages within 20 s").into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let before: Vec<(u64, u64, u64, u64)> = cs.iter().map(StateClient::counts).collect();
    let cpu0 = bridge.cpu_s()?;
    let w0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let wall = w0.elapsed().as_secs_f64();
    let cpu1 = bridge.cpu_s()?;
    let after: Vec<(u64, u64, u64, u64)> = cs.iter().map(StateClient::counts).collect();
    let mut failures = Vec::new();
    for c in cs {
        failures.extend(c.finish());
    }
    let rates: Vec<f64> = before
        .iter()
        .zip(&after)
        .map(|(b, a)| (a.0 - b.0) as f64 / wall)
        .collect();
    let lost: u64 = before.iter().zip(&after).map(|(b, a)| a.2 - b.2).sum();
    let gaps: u64 = before.iter().zip(&after).map(|(b, a)| a.1 - b.1).sum();
    // What the daemon published meanwhile (a loaded machine makes it skip slots).
    let ticks_per_s = before
        .first()
        .zip(after.first())
        .map(|(b, a)| (a.3 - b.3) as f64 / wall);
    let mut sorted = rates.clone();
    sorted.sort_by(f64::total_cmp);
    let cpu_pct = 100.0 * (cpu1 - cpu0) / wall;
    Ok(json!({
        "rate_hz": rate_hz, "clients": clients, "seconds": wall,
        "msgs_per_s_per_client": rates,
        "msgs_per_s_median": sorted.get(sorted.len() / 2),
        "msgs_per_s_min": sorted.first(),
        "daemon_ticks_per_s": ticks_per_s,
        "lost_ticks": lost, "gaps": gaps, "client_errors": failures,
        "bridge_cpu_percent_of_a_core": cpu_pct,
    }))
}

/// `poise bench foxglove`: each rate × each client count, with the bridge's CPU per
/// client over the run without clients.
///
/// # Errors
/// Bad arguments, or a daemon, bridge or client that fails.
pub fn run(
    json_out: bool,
    seconds: f64,
    rates: &[f64],
    clients: &[usize],
) -> Result<(), BenchError> {
    if !(seconds.is_finite() && seconds > 0.0) || rates.is_empty() || clients.is_empty() {
        return Err("--seconds must be positive, --rates and --clients non-empty".into());
    }
    for &r in rates {
        if !(1.0..=10_000.0).contains(&r) {
            return Err(format!("--rates {r}: poised runs at 1 to 10000 Hz").into());
        }
    }
    let dir = tempfile::Builder::new()
        .prefix("poise-bench-foxglove-")
        .tempdir()?;
    let mut rows = Vec::new();
    if !json_out {
        println!(
            "{:>7} {:>7} {:>11} {:>14} {:>14} {:>6} {:>13} {:>13}",
            "rate Hz",
            "clients",
            "ticks/s",
            "msg/s median",
            "msg/s min",
            "lost",
            "bridge CPU %",
            "CPU %/client"
        );
    }
    for &rate in rates {
        // The bridge alone (no client) is the base the per-client cost is taken over.
        let mut base: Option<f64> = None;
        let mut counts: Vec<usize> = clients.to_vec();
        if !counts.contains(&0) {
            counts.insert(0, 0);
        }
        for &n in &counts {
            let mut row = one_run(dir.path(), rate, n, seconds)?;
            let cpu = row["bridge_cpu_percent_of_a_core"]
                .as_f64()
                .unwrap_or(f64::NAN);
            let per_client = match base {
                Some(b) if n > 0 => Some((cpu - b) / n as f64),
                _ => None,
            };
            if n == 0 {
                base = Some(cpu);
            }
            row["cpu_percent_per_client"] = json!(per_client);
            if !json_out {
                let f = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.1}"));
                println!(
                    "{:>7} {:>7} {:>11} {:>14} {:>14} {:>6} {:>13.2} {:>13}",
                    rate,
                    n,
                    f(&row["daemon_ticks_per_s"]),
                    f(&row["msgs_per_s_median"]),
                    f(&row["msgs_per_s_min"]),
                    row["lost_ticks"],
                    cpu,
                    per_client.map_or("-".into(), |c| format!("{c:.2}"))
                );
                if let Some(e) = row["client_errors"].as_array().filter(|e| !e.is_empty()) {
                    println!("        client errors: {e:?}");
                }
            }
            rows.push(row);
        }
    }
    if json_out {
        println!("{}", json!({"seconds": seconds, "runs": rows}));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_frame_gives_its_tick() {
        let mut f = vec![1u8];
        f.extend(7u32.to_le_bytes());
        f.extend(9u64.to_le_bytes());
        f.extend(br#"{"tick": 42, "phi_rad": 0.1}"#);
        assert_eq!(frame_tick(&f), Some(42));
        f[0] = 2;
        assert_eq!(frame_tick(&f), None);
        assert_eq!(frame_tick(&[1, 0]), None);
    }
}
