//! `poise bench ros2`, and the ROS 2 side of `poise bench daemon --attach ros2`: a real
//! `poised` at 100 Hz, a real `poise ros2` on a DDS domain of its own, and Eclipse Cyclone
//! DDS readers (its Python binding, the script [`PEER`]) on `joint_states`, which time
//! each message against its stamp, the daemon's CLOCK_MONOTONIC at the tick's start on
//! this same host. The bridge's CPU time comes from `/proc/<pid>/stat` over the measured
//! window. Figures are printed, never asserted.

use poise_bench::{BenchDaemon, BenchError};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The Cyclone DDS peer (`tests/python/ros2_peer.py`), written out to run.
pub const PEER: &str = include_str!("../tests/python/ros2_peer.py");

/// A domain for this process's benchmark: 150–199, away from the tests' and from 0.
fn bench_domain() -> u16 {
    150 + (std::process::id() % 50) as u16
}

fn write_peer(dir: &Path) -> Result<PathBuf, BenchError> {
    let p = dir.join("ros2_peer.py");
    std::fs::write(&p, PEER).map_err(BenchError::io(p.display()))?;
    Ok(p)
}

/// Whether python3 can import cyclonedds; the error says how to get it.
fn check_python() -> Result<(), BenchError> {
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Ok(())
    } else {
        Err(BenchError::Run(
            "the Cyclone DDS readers need python3 with cyclonedds (pip install cyclonedds==11.0.1)"
                .into(),
        ))
    }
}

/// A `poise ros2` process on a daemon, killed when dropped.
struct BridgeProcess {
    child: Child,
}

impl BridgeProcess {
    fn start(d: &BenchDaemon, domain: u16) -> Result<BridgeProcess, BenchError> {
        let exe = std::env::current_exe().map_err(BenchError::io("this executable"))?;
        Self::start_for(&exe, &d.instance, &d.prefix, &d.root, domain)
    }

    fn start_for(
        exe: &Path,
        instance: &str,
        prefix: &str,
        root: &Path,
        domain: u16,
    ) -> Result<BridgeProcess, BenchError> {
        let child = Command::new(exe)
            .args(["--instance", instance, "--domain-id", &domain.to_string()])
            .env("POISE_IPC_PREFIX", prefix)
            .env("POISE_IPC_ROOT", root)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(BenchError::io("starting poise-ros2"))?;
        Ok(BridgeProcess { child })
    }

    /// User + system CPU time so far [s].
    fn cpu_s(&self) -> Result<f64, BenchError> {
        poise_bench::cpu_seconds(self.child.id())
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
        let _ = self.child.wait();
    }
}

/// A Cyclone DDS reader of `topic` for `seconds` from its first message.
fn reader(peer: &Path, domain: u16, topic: &str, seconds: f64) -> Result<Child, BenchError> {
    Command::new("python3")
        .arg(peer)
        .args([
            "read",
            "--summary",
            "--domain",
            &domain.to_string(),
            "--topic",
            topic,
        ])
        .args(["--seconds", &seconds.to_string(), "--wait-s", "30"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(BenchError::io("starting the Cyclone DDS reader"))
}

/// The reader's summary line.
fn summary(child: Child) -> Result<Value, BenchError> {
    let out = child
        .wait_with_output()
        .map_err(BenchError::io("the Cyclone DDS reader"))?;
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<Value>(l).ok())
        .map(|v| v["summary"].clone())
        .ok_or_else(|| {
            BenchError::Run(format!(
                "the Cyclone DDS reader printed no summary: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ))
        })
}

/// One round: a fresh bridge, one reader for `seconds`, the bridge's CPU meanwhile.
fn round(d: &BenchDaemon, peer: &Path, domain: u16, seconds: f64) -> Result<Value, BenchError> {
    let bridge = BridgeProcess::start(d, domain)?;
    let topic = poise_ros2_msgs::full_name(
        &poise_ros2_msgs::default_namespace(&d.instance),
        poise_ros2_msgs::JOINT_STATES.name,
    );
    let r = reader(peer, domain, &topic, seconds)?;
    // The reader's window starts at its first message; the CPU window is the same length,
    // started once discovery is behind us.
    std::thread::sleep(Duration::from_secs(3));
    let cpu0 = bridge.cpu_s()?;
    let w0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64((seconds - 3.0).max(1.0)));
    let cpu_pct = 100.0 * (bridge.cpu_s()? - cpu0) / w0.elapsed().as_secs_f64();
    let mut s = summary(r)?;
    s["bridge_cpu_pct"] = json!(cpu_pct);
    Ok(s)
}

fn median(v: &mut [f64]) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

/// `poise bench ros2 [--seconds S] [--rounds N]`: rate and tick → reader latency at a
/// Cyclone DDS reader of `joint_states`, and the bridge's CPU, per round and as medians.
///
/// # Errors
/// [`BenchError`] when poised, python3 with cyclonedds or the bridge is missing.
pub fn run(json_out: bool, seconds: f64, rounds: usize) -> Result<(), BenchError> {
    if !(seconds.is_finite() && seconds >= 5.0) || rounds == 0 {
        return Err(BenchError::Run(
            "--seconds must be at least 5 and --rounds at least 1".into(),
        ));
    }
    check_python()?;
    let dir = tempfile::tempdir().map_err(BenchError::io("a temporary directory"))?;
    let peer = write_peer(dir.path())?;
    let d = BenchDaemon::start(dir.path(), "bench-ros2", "100", 100.0, "")?;
    let domain = bench_domain();
    let mut runs = Vec::new();
    for i in 0..rounds {
        let r = round(&d, &peer, domain, seconds)?;
        if !json_out {
            eprintln!(
                "round {}: {:.1} Hz at the reader ({} received, {} gaps), latency p50 {:.3} ms p99 {:.3} ms max {:.3} ms, bridge CPU {:.1} %",
                i + 1,
                r["rate_hz"].as_f64().unwrap_or(f64::NAN),
                r["received"],
                r["gaps"],
                r["latency_p50_ms"].as_f64().unwrap_or(f64::NAN),
                r["latency_p99_ms"].as_f64().unwrap_or(f64::NAN),
                r["latency_max_ms"].as_f64().unwrap_or(f64::NAN),
                r["bridge_cpu_pct"].as_f64().unwrap_or(f64::NAN),
            );
        }
        runs.push(r);
    }
    let med = |key: &str| {
        let mut v: Vec<f64> = runs.iter().filter_map(|r| r[key].as_f64()).collect();
        median(&mut v)
    };
    let out = json!({
        "loop_hz": 100, "seconds": seconds, "rounds": runs, "domain_id": domain,
        "median": {
            "rate_hz": med("rate_hz"), "latency_p50_ms": med("latency_p50_ms"),
            "latency_p99_ms": med("latency_p99_ms"), "bridge_cpu_pct": med("bridge_cpu_pct"),
        },
    });
    if json_out {
        println!("{out}");
    } else {
        let m = &out["median"];
        println!(
            "poise ros2, 100 Hz loop, a Cyclone DDS reader of joint_states, medians of {rounds} rounds of {seconds} s: {:.1} Hz, tick → reader p50 {:.3} ms, p99 {:.3} ms; bridge CPU {:.1} % of one core",
            m["rate_hz"].as_f64().unwrap_or(f64::NAN),
            m["latency_p50_ms"].as_f64().unwrap_or(f64::NAN),
            m["latency_p99_ms"].as_f64().unwrap_or(f64::NAN),
            m["bridge_cpu_pct"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(())
}

/// `poise-ros2 attach`: a bridge on the daemon of `instance` and two Cyclone DDS readers
/// of its `joint_states`, until SIGINT or SIGTERM; then the messages the readers received
/// together. The load of `poise bench daemon --attach ros2`, which runs it as a process of
/// its own so that `poise` links no DDS.
///
/// # Errors
/// [`BenchError`] when python3 with cyclonedds or the bridge cannot start.
pub fn attach_until_stopped(instance: &str, prefix: &str, root: &Path) -> Result<u64, BenchError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&stop));
    }
    check_python()?;
    // Off the loop's own CPU (`[realtime] isolate_loop`) before any child starts: the
    // bridge and the readers inherit it, as readers started on the lab PC would by hand.
    poise_client::keep_off_loop_cpu(&poise_client::Target {
        instance: instance.to_string(),
        ipc: poise_ipc::IpcConfig::isolated(instance, prefix, root),
    });
    let dir = tempfile::tempdir().map_err(BenchError::io("a temporary directory"))?;
    let peer = write_peer(dir.path())?;
    let domain = bench_domain();
    let exe = std::env::current_exe().map_err(BenchError::io("this executable"))?;
    let _bridge = BridgeProcess::start_for(&exe, instance, prefix, root, domain)?;
    let topic = poise_ros2_msgs::full_name(
        &poise_ros2_msgs::default_namespace(instance),
        poise_ros2_msgs::JOINT_STATES.name,
    );
    // Readers for as long as anyone could run a benchmark; stopped below.
    let readers = [
        reader(&peer, domain, &topic, 86_400.0)?,
        reader(&peer, domain, &topic, 86_400.0)?,
    ];
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut received = 0;
    for r in readers {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        // SIGTERM: the reader ends its loop and prints its summary.
        let _ = kill(Pid::from_raw(r.id() as i32), Signal::SIGTERM);
        received += summary(r)?["received"].as_u64().unwrap_or(0);
    }
    Ok(received)
}
