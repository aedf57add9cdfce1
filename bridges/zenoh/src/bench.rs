//! `poise bench zenoh`: how long a state sample takes from the daemon's tick to a remote
//! Zenoh subscriber on loopback, per encoding, next to a direct shared-memory subscriber
//! measured over the same seconds. It starts its own daemon (simulated robot, real time,
//! private iceoryx2 configuration) and, per round, one `poise zenoh` bridge per encoding in
//! turn (the order alternating between rounds); the subscriber is a Zenoh client in this
//! process. Latency = CLOCK_MONOTONIC at the subscriber's callback − the sample's
//! `time_ns` (the tick's start, same clock, same machine): it includes the tick's own
//! compute and publish.

use crate::codec::{Message, Wire};
use crate::error::Error;
use crate::keys;
use crate::session::{SessionSpec, ZenohError};
use poise_bench::latency::{Figures, percentiles};
use poise_bench::{BenchError, poised_path};
use poise_client::Target;
use serde_json::json;
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::Sample;

/// Zenoh's own published latency figures, quoted next to ours.
pub const PUBLISHED: [(&str, &str); 2] = [
    (
        "latency as low as 5 µs (peer-to-peer, NTU's comparison with MQTT, Kafka and DDS)",
        "https://zenoh.io/blog/2023-03-21-zenoh-vs-mqtt-kafka-dds/",
    ),
    (
        "a latency as little as 35 µs in backlogged scenarios",
        "https://zenoh.io/blog/2021-07-13-zenoh-performance-async/",
    ),
];

fn now_ns() -> u64 {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .expect("CLOCK_MONOTONIC is always there");
    t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64
}

fn us_since(time_ns: u64) -> f64 {
    now_ns().saturating_sub(time_ns) as f64 / 1e3
}

/// A child process, stopped by SIGTERM (and reaped) when dropped.
pub(crate) struct Killed(pub(crate) Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.0.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let _ = self.0.wait();
    }
}

/// A loopback TCP port nobody listens on now.
pub(crate) fn free_port() -> Result<u16, BenchError> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Start `poise zenoh` for `t` and wait for its ready line.
pub(crate) fn bridge(
    t: &Target,
    prefix: &str,
    root: &str,
    wire: Wire,
    ep: &str,
) -> Result<Killed, BenchError> {
    let mut c = Command::new(std::env::current_exe()?)
        .args(["--json", "--instance", &t.instance, "--robot", "bench"])
        .args(["--listen", ep, "--encoding"])
        .arg(match wire {
            Wire::Json => "json",
            Wire::Raw => "raw",
        })
        .env("POISE_IPC_PREFIX", prefix)
        .env("POISE_IPC_ROOT", root)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let mut line = String::new();
    std::io::BufReader::new(c.stdout.take().ok_or("no stdout")?).read_line(&mut line)?;
    let k = Killed(c);
    if !line.contains("\"ready\":true") {
        return Err(format!("poise zenoh did not start: {line:?}").into());
    }
    Ok(k)
}

/// One round of one encoding: (Zenoh latencies, direct shm latencies) [µs].
fn round(
    t: &Target,
    prefix: &str,
    root: &str,
    wire: Wire,
    seconds: f64,
) -> Result<(Vec<f64>, Vec<f64>), Error> {
    let ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let _b = bridge(t, prefix, root, wire, &ep)?;
    let session = SessionSpec {
        mode: Some("client"),
        connect: vec![ep.clone()],
        connect_flag: "remote",
        ..SessionSpec::default()
    }
    .open()?;
    let lat = Arc::new(Mutex::new(Vec::<f64>::new()));
    let sink = Arc::clone(&lat);
    let key = keys::key("bench", &t.instance, keys::STATE);
    let _sub = session
        .declare_subscriber(key.as_str())
        .callback(move |s: Sample| {
            let bytes = s.payload().to_bytes();
            let k = s.key_expr().as_str();
            if let Ok(Message::State(st)) = Message::decode(k, keys::STATE, &bytes, s.encoding()) {
                let us = us_since(st.time_ns);
                sink.lock().unwrap_or_else(|p| p.into_inner()).push(us);
            }
        })
        .wait()
        .map_err(|source| ZenohError::Declare {
            what: format!("subscriber {key}"),
            source,
        })?;
    let node = t.node(&format!("poise-bench-zenoh-{}", std::process::id()))?;
    let shm = node.state_subscriber()?;
    // Let the subscription reach the bridge before counting.
    std::thread::sleep(Duration::from_millis(500));
    lat.lock().unwrap_or_else(|p| p.into_inner()).clear();
    while shm.receive()?.is_some() {}
    let mut direct = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        shm.wait(Duration::from_millis(100))?;
        while let Some(s) = shm.receive()? {
            direct.push(us_since(s.time_ns));
        }
    }
    let z = std::mem::take(&mut *lat.lock().unwrap_or_else(|p| p.into_inner()));
    let _ = session.close().wait();
    Ok((z, direct))
}

fn row(name: &str, f: &Figures) -> String {
    format!(
        "{name:<24} {:>8} {:>9.1} {:>9.1} {:>9.1}",
        f.samples, f.p50_us, f.p99_us, f.max_us
    )
}

fn figures_json(f: &Figures) -> serde_json::Value {
    json!({"samples": f.samples, "p50_us": f.p50_us, "p99_us": f.p99_us, "p999_us": f.p999_us, "max_us": f.max_us})
}

/// Run the benchmark and print its table (or one JSON object).
///
/// # Errors
/// Bad arguments, no poised next to poise, or a bridge that did not start.
pub fn run(json_out: bool, seconds: f64, rounds: u32, rate: f64) -> Result<(), Error> {
    if !(seconds.is_finite() && seconds > 0.0) || rounds == 0 || !(rate.is_finite() && rate > 0.0) {
        return Err(
            "bench zenoh: --seconds and --rate must be positive, --rounds at least 1".into(),
        );
    }
    let pid = std::process::id();
    let dir = tempfile::Builder::new()
        .prefix("poise-bench-zenoh-")
        .tempdir()?;
    let instance = format!("bench-z{pid}");
    let prefix = format!("bz{pid}_");
    let root = dir.path().join("iox2").display().to_string();
    let cfg = dir.path().join("poised.toml");
    std::fs::write(
        &cfg,
        format!(
            "instance = {instance:?}\n[loop]\nrate_hz = {rate:?}\nstatus_line = false\n[ipc]\nprefix = {prefix:?}\nroot = {root:?}\n"
        ),
    )?;
    let ipc = poise_ipc::IpcConfig::isolated(&instance, &prefix, &root);
    let t = Target {
        instance: instance.clone(),
        ipc: ipc.clone(),
    };
    let daemon = Killed(
        Command::new(poised_path()?)
            .arg("--config")
            .arg(&cfg)
            .arg("--quiet")
            .env("POISE_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()?,
    );
    // The daemon is up once its control service answers.
    let t0 = Instant::now();
    while let Err(e) = poise_client::Control::connect(&t) {
        if t0.elapsed() > Duration::from_secs(30) {
            return Err(e.into());
        }
    }
    let mut pooled: [(Vec<f64>, Vec<f64>); 2] = Default::default();
    let mut per_round = Vec::new();
    for r in 0..rounds {
        let order = if r % 2 == 0 {
            [Wire::Json, Wire::Raw]
        } else {
            [Wire::Raw, Wire::Json]
        };
        for wire in order {
            let (z, direct) = round(&t, &prefix, &root, wire, seconds)?;
            let i = usize::from(wire == Wire::Raw);
            let fz = percentiles(z.clone(), None);
            per_round.push(json!({"round": r, "encoding": if i == 0 { "json" } else { "raw" },
                "zenoh": figures_json(&fz), "shm": figures_json(&percentiles(direct.clone(), None))}));
            pooled[i].0.extend(z);
            pooled[i].1.extend(direct);
        }
    }
    drop(daemon);
    let _ = ipc.remove_private_shm();
    let [(zj, sj), (zr, sr)] = pooled;
    let mut shm_all = sj;
    shm_all.extend(sr);
    let (fj, fr, fs) = (
        percentiles(zj, None),
        percentiles(zr, None),
        percentiles(shm_all, None),
    );
    if json_out {
        println!(
            "{}",
            json!({
                "rate_hz": rate, "seconds": seconds, "rounds": rounds,
                "shm": figures_json(&fs), "zenoh_json": figures_json(&fj), "zenoh_raw": figures_json(&fr),
                "p50_ratio_json_to_shm": fj.p50_us / fs.p50_us, "p50_ratio_raw_to_shm": fr.p50_us / fs.p50_us,
                "rounds_detail": per_round,
                "published": PUBLISHED.iter().map(|(f, u)| json!({"figure": f, "url": u})).collect::<Vec<_>>(),
            })
        );
        return Ok(());
    }
    println!(
        "tick start -> subscriber, loopback, {rounds} round(s) x {seconds} s per encoding at {rate} Hz (alternating order)"
    );
    println!(
        "{:<24} {:>8} {:>9} {:>9} {:>9}",
        "path", "samples", "p50 µs", "p99 µs", "max µs"
    );
    println!("{}", row("shm subscriber (direct)", &fs));
    println!("{}", row("shm -> zenoh json", &fj));
    println!("{}", row("shm -> zenoh raw", &fr));
    println!(
        "ratios of p50 to the direct subscriber: json {:.2}, raw {:.2}",
        fj.p50_us / fs.p50_us,
        fr.p50_us / fs.p50_us
    );
    for (f, u) in PUBLISHED {
        println!("Zenoh's published figure: {f} ({u})");
    }
    Ok(())
}
