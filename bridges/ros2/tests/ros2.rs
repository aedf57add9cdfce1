//! `poise ros2` between real processes: a poised on the simulated robot, the bridge on a
//! DDS domain of the test's own, and ROS 2 peers nobody here wrote the DDS side of —
//! Eclipse Cyclone DDS's Python binding (`tests/python/ros2_peer.py`: readers, the
//! built-in publication topic, `ros_discovery_info`, a `cmd_vel` writer) and
//! mcap-ros2-support for the bags (`tests/python/bag_decode.py`). The tests skip, saying
//! why, only when python3 or a wheel is missing outside CI; `.ci/run` installs them, and
//! under CI a missing one fails.

use poise_ipc::StateSample;
use poise_ros2_msgs::convert::Converter;
use poise_tests::{Daemon, Logged, Recorder, World};
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::Duration;

/// The loop under SCHED_FIFO (`tests/hotswap.rs`), so that the shared machine's load does
/// not make the daemon itself skip slots: the rate measured is then the bridge's.
const RT: &str = "[realtime]\nsched_fifo = true\npriority = 80\n";

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

/// Whether python3 imports `module`; outside CI a missing one skips the test.
fn python_or_skip(test: &str, module: &str, wheel: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "{test}: python3 with the `{wheel}` wheel is missing (.ci/run installs it)"
        );
        eprintln!("SKIPPED {test}: python3 with `{wheel}` is missing (pip install {wheel})");
    }
    ok
}

fn cyclone_or_skip(test: &str) -> bool {
    python_or_skip(test, "cyclonedds.domain", "cyclonedds==11.0.1")
}

/// A DDS domain of this test alone: 20–119 by process, then by test.
fn domain() -> u16 {
    static N: AtomicU16 = AtomicU16::new(0);
    20 + ((std::process::id() % 10) as u16) * 10 + N.fetch_add(1, Ordering::Relaxed) % 10
}

/// A running `poise ros2`, stopped (SIGTERM) when dropped.
struct Bridge {
    p: Logged,
    domain: u16,
}

impl Bridge {
    fn start(w: &World, domain: u16, args: &[&str]) -> Bridge {
        Self::start_env(w, domain, args, &[])
    }

    fn start_env(w: &World, domain: u16, args: &[&str], env: &[(&str, &str)]) -> Bridge {
        let log = w.path(&format!("ros2-{domain}-{}.log", args.len()));
        let mut cmd = w.poise();
        cmd.args(["ros2", "--domain-id", &domain.to_string()])
            .args(args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut p = Logged::spawn(cmd, log, "poise ros2");
        p.wait_log("INFO node ", Duration::from_secs(20));
        Bridge { p, domain }
    }

    fn log_text(&self) -> String {
        self.p.log_text()
    }

    /// SIGTERM, and the log it leaves (its last line counts the cmd_vel messages).
    fn stop(self) -> String {
        let (st, log) = self.p.terminate();
        assert!(st.success(), "poise ros2 ended with {st}:\n{log}");
        log
    }

    /// A peer command on this bridge's domain.
    fn peer(&self, args: &[&str]) -> Command {
        let mut c = Command::new("python3");
        c.arg(script("ros2_peer.py"))
            .arg(args[0])
            .args(["--domain", &self.domain.to_string()])
            .args(&args[1..]);
        c
    }

    fn peer_json(&self, args: &[&str]) -> Value {
        let out = self.peer(args).output().expect("run python3");
        assert!(
            out.status.success(),
            "ros2_peer.py {args:?}: {}\nbridge log:\n{}",
            String::from_utf8_lossy(&out.stderr),
            self.log_text()
        );
        last_json(&out)
    }
}

fn last_json(out: &Output) -> Value {
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no JSON in {text:?}"))
}

fn json_lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn daemon(w: &World) -> Daemon {
    let mut d = w.spawn_daemon(RT, &[]);
    w.wait_ready(&mut d);
    d
}

fn topic(w: &World, name: &str) -> String {
    poise_ros2_msgs::full_name(&poise_ros2_msgs::default_namespace(&w.instance), name)
}

fn stamp_ns(m: &Value) -> u64 {
    m["header"]["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000
        + m["header"]["stamp"]["nanosec"].as_u64().unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
        "{what}: {a} vs {b}"
    );
}

/// What each standard topic must carry for sample `s`.
fn check_standard(kind: &str, m: &Value, s: &StateSample, conv: &Converter) {
    match kind {
        "joint_states" => {
            assert_eq!(
                m["name"],
                serde_json::json!(["left_wheel_joint", "right_wheel_joint"])
            );
            for i in 0..2 {
                close(
                    f(&m["position"][i]),
                    f64::from(s.enc_counts[i]) / 161.0,
                    "position",
                );
                close(f(&m["velocity"][i]), s.x[2], "velocity");
                close(f(&m["effort"][i]), s.u_v, "effort");
            }
            assert_eq!(m["header"]["frame_id"], "base_link");
        }
        "imu/data" => {
            let want = conv.imu(s);
            close(f(&m["angular_velocity"]["y"]), s.gyro_radps, "gyro");
            close(
                f(&m["linear_acceleration"]["z"]),
                want.linear_acceleration.z,
                "accel z",
            );
            close(
                f(&m["linear_acceleration"]["x"]),
                want.linear_acceleration.x,
                "accel x",
            );
            let pitch = 2.0 * f(&m["orientation"]["y"]).atan2(f(&m["orientation"]["w"]));
            close(pitch, s.x[1], "pitch");
            close(
                f(&m["orientation_covariance"][4]),
                want.orientation_covariance[4],
                "θ variance",
            );
        }
        "odom" => {
            close(
                f(&m["pose"]["pose"]["position"]["x"]),
                conv.wheel_radius_m * s.x[0],
                "x",
            );
            close(
                f(&m["twist"]["twist"]["linear"]["x"]),
                conv.wheel_radius_m * s.x[2],
                "vx",
            );
            assert_eq!(m["header"]["frame_id"], "odom");
            assert_eq!(m["child_frame_id"], "base_link");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn cyclone_readers_get_every_tick_of_the_standard_topics_with_the_shared_memory_values() {
    if !cyclone_or_skip("ros2_streams") {
        return;
    }
    let w = World::new("r2stream");
    let _d = daemon(&w);
    let b = Bridge::start(&w, domain(), &[]);
    let rec = Recorder::start(&w);
    const SECONDS: &str = "20";
    let readers: Vec<(&str, Child)> = ["joint_states", "imu/data", "odom"]
        .into_iter()
        .map(|k| {
            let c = b
                .peer(&["read", "--topic", &topic(&w, k), "--seconds", SECONDS])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (k, c)
        })
        .collect();
    // Each drained on its own thread: a full pipe would stall a reader.
    let outs: Vec<(&str, Output)> = readers
        .into_iter()
        .map(|(k, c)| (k, std::thread::spawn(move || c.wait_with_output().unwrap())))
        .collect::<Vec<_>>()
        .into_iter()
        .map(|(k, h)| (k, h.join().unwrap()))
        .collect();
    let samples = rec.stop();
    let by_time: HashMap<u64, &StateSample> = samples.iter().map(|s| (s.time_ns, s)).collect();
    let conv = Converter::balboa(0.01).unwrap();
    for (kind, out) in &outs {
        assert!(
            out.status.success(),
            "{kind}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let msgs: Vec<Value> = json_lines(out)
            .into_iter()
            .filter_map(|v| v.get("msg").cloned())
            .collect();
        let stamps: Vec<u64> = msgs.iter().map(stamp_ns).collect();
        assert!(
            stamps.len() > 1900,
            "{kind}: {} messages in 20 s",
            stamps.len()
        );
        let span_s = (stamps[stamps.len() - 1] - stamps[0]) as f64 / 1e9;
        let rate = (stamps.len() - 1) as f64 / span_s;
        eprintln!(
            "{kind}: {} messages, {rate:.2} Hz over {span_s:.2} s",
            stamps.len()
        );
        assert!(rate >= 99.0, "{kind}: {rate:.2} Hz at the reader");
        // No gap: every tick the daemon published in the window reached the reader.
        let first = samples.iter().position(|s| s.time_ns == stamps[0]).unwrap();
        let last = samples
            .iter()
            .position(|s| s.time_ns == stamps[stamps.len() - 1])
            .unwrap();
        let published: Vec<u64> = samples[first..=last].iter().map(|s| s.time_ns).collect();
        assert_eq!(stamps, published, "{kind}: the stamps are not every tick's");
        for m in &msgs {
            let s = by_time[&stamp_ns(m)];
            check_standard(kind, m, s, &conv);
        }
    }
    drop(b);
}

#[test]
fn the_publication_topic_shows_our_names_types_and_qos_and_discovery_lists_the_node() {
    if !cyclone_or_skip("ros2_publications") {
        return;
    }
    let w = World::new("r2pub");
    let _d = daemon(&w);
    let b = Bridge::start(&w, domain(), &[]);
    let pubs = b.peer_json(&["publications", "--seconds", "4"]);
    for (name, ty, rel, dur) in [
        (
            "joint_states",
            "sensor_msgs::msg::dds_::JointState_",
            "BestEffort",
            "Volatile",
        ),
        (
            "imu/data",
            "sensor_msgs::msg::dds_::Imu_",
            "BestEffort",
            "Volatile",
        ),
        (
            "odom",
            "nav_msgs::msg::dds_::Odometry_",
            "BestEffort",
            "Volatile",
        ),
        (
            "poise/state",
            "poise_msgs::msg::dds_::State_",
            "BestEffort",
            "Volatile",
        ),
        (
            "poise/gains",
            "poise_msgs::msg::dds_::Gains_",
            "Reliable",
            "TransientLocal",
        ),
        (
            "poise/stats",
            "poise_msgs::msg::dds_::Stats_",
            "Reliable",
            "TransientLocal",
        ),
    ] {
        let dds = format!("rt{}", topic(&w, name));
        let p = &pubs[&dds];
        assert_eq!(p["type_name"], ty, "{dds}: {pubs}");
        assert_eq!(p["qos"]["reliability"], rel, "{dds}: {p}");
        assert_eq!(p["qos"]["durability"], dur, "{dds}: {p}");
    }
    // ROS 2's parameter services are there too (what `ros2 param` calls).
    let ns = poise_ros2_msgs::default_namespace(&w.instance);
    assert!(
        pubs.get(format!("rr{ns}/set_parametersReply")).is_some(),
        "{pubs}"
    );
    let nodes = b.peer_json(&["discovery", "--seconds", "4"]);
    let node = &nodes[&ns];
    assert!(
        node.is_object(),
        "ros_discovery_info lists no {ns}: {nodes}"
    );
    assert!(node["writers"].as_u64().unwrap() >= 6, "{node}");
    // A late subscriber gets the gains in use (transient local).
    let out = b
        .peer(&[
            "read",
            "--topic",
            &topic(&w, "poise/gains"),
            "--count",
            "1",
            "--seconds",
            "5",
        ])
        .output()
        .unwrap();
    let g = &json_lines(&out)[0]["msg"];
    let (ok, st) = w.poise_json(&["status"]);
    assert!(ok);
    assert_eq!(g["gain_id"], st["gain_id"], "{g}");
    assert_eq!(g["values"], st["k"], "{g}");
    assert_eq!(g["source"], "config");
}

fn reference(w: &World) -> f64 {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    f(&v["reference_rad"])
}

/// The count the bridge's last line gives for `what` (`applied`, `dropped`, …).
fn counted(log: &str, what: &str) -> u64 {
    let line = log
        .lines()
        .rfind(|l| l.contains("INFO stopped; cmd_vel:"))
        .unwrap_or_else(|| panic!("no summary in:\n{log}"));
    line.split(&format!("{what} "))
        .nth(1)
        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no {what} in {line}"))
}

#[test]
fn cmd_vel_moves_the_reference_holds_without_it_and_a_nan_is_counted_and_ignored() {
    if !cyclone_or_skip("ros2_cmd_vel") {
        return;
    }
    let w = World::new("r2cmd");
    let _d = daemon(&w);
    let b = Bridge::start(&w, domain(), &["--allow-control", "--max-speed", "0.2"]);
    let r0 = reference(&w);
    // 0.4 m/s asked, 0.2 m/s allowed: r moves at 5 rad/s for 1 s and 0.5 s beyond.
    let sent = b.peer_json(&[
        "cmd-vel",
        "--topic",
        &topic(&w, "cmd_vel"),
        "--speeds",
        "0.4",
        "--each-s",
        "1",
    ]);
    assert!(sent["matched"].as_u64().unwrap() >= 1, "{sent}");
    std::thread::sleep(Duration::from_millis(800));
    let r1 = reference(&w);
    let moved = r1 - r0;
    assert!(
        (4.0..=8.0).contains(&moved),
        "r moved {moved} rad (5 rad/s for 1–1.5 s): {}",
        b.log_text()
    );
    // No cmd_vel for 0.5 s: it holds.
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(reference(&w), r1, "r moved on without cmd_vel");
    // NaN and a speed past the robot's top speed: dropped, counted, r untouched.
    b.peer_json(&[
        "cmd-vel",
        "--topic",
        &topic(&w, "cmd_vel"),
        "--speeds",
        "nan,50",
        "--each-s",
        "0.5",
    ]);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(reference(&w), r1, "a dropped command moved r");
    let log = b.stop();
    assert!(counted(&log, "dropped") >= 10, "{log}");
    assert!(counted(&log, "applied") >= 10, "{log}");
    assert!(
        log.contains("WARN cmd_vel dropped: a field is not finite"),
        "{log}"
    );
    assert!(log.contains("beyond the robot's top speed"), "{log}");
}

#[test]
fn without_allow_control_cmd_vel_moves_nothing_and_is_logged_once() {
    if !cyclone_or_skip("ros2_readonly") {
        return;
    }
    let w = World::new("r2ro");
    let _d = daemon(&w);
    let b = Bridge::start(&w, domain(), &["--cmd-vel-unstamped"]);
    let r0 = reference(&w);
    let sent = b.peer_json(&[
        "cmd-vel",
        "--unstamped",
        "--topic",
        &topic(&w, "cmd_vel"),
        "--speeds",
        "0.3",
        "--each-s",
        "1",
    ]);
    assert!(sent["sent"].as_u64().unwrap() >= 10, "{sent}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(reference(&w), r0, "r moved without --allow-control");
    let log = b.stop();
    assert_eq!(log.matches("cmd_vel ignored").count(), 1, "{log}");
    assert!(counted(&log, "ignored") >= 10, "{log}");
    assert_eq!(counted(&log, "applied"), 0, "{log}");
}

#[test]
fn a_peer_sending_garbage_on_cmd_vel_is_counted_and_the_bridge_stays_up() {
    if !cyclone_or_skip("ros2_garbage") {
        return;
    }
    let w = World::new("r2junk");
    let _d = daemon(&w);
    let mut b = Bridge::start(&w, domain(), &["--allow-control"]);
    let r0 = reference(&w);
    b.peer_json(&[
        "cmd-vel",
        "--garbage",
        "--topic",
        &topic(&w, "cmd_vel"),
        "--speeds",
        "0",
        "--each-s",
        "0.5",
    ]);
    b.p.wait_log("does not decode", Duration::from_secs(5));
    assert_eq!(reference(&w), r0);
    // Still up, and still serving.
    let s = b.peer_json(&[
        "read",
        "--summary",
        "--topic",
        &topic(&w, "odom"),
        "--seconds",
        "1",
    ]);
    assert!(s["summary"]["received"].as_u64().unwrap() >= 50, "{s}");
    let log = b.stop();
    assert!(counted(&log, "garbage") >= 1, "{log}");
}

/// `poise ros2 ARGS` with the environment `env`: its exit status and stderr.
fn refused(w: &World, args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut c = w.poise();
    c.arg("ros2").args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_options_and_a_held_port_exit_2_naming_what_was_wrong() {
    let w = World::new("r2bad");
    let (code, e) = refused(&w, &["--namespace", "poise/x"], &[]);
    assert_eq!(code, Some(2), "{e}");
    assert!(
        e.contains("--namespace \"poise/x\": it must start with /"),
        "{e}"
    );
    let (code, e) = refused(&w, &["--domain-id", "233"], &[]);
    assert_eq!(code, Some(2), "{e}");
    assert!(
        e.contains("--domain-id \"233\": a DDS domain id is 0–232"),
        "{e}"
    );
    let (code, e) = refused(&w, &[], &[("ROS_DOMAIN_ID", "many")]);
    assert_eq!(code, Some(2), "{e}");
    assert!(e.contains("ROS_DOMAIN_ID \"many\""), "{e}");
    let (code, e) = refused(&w, &[], &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "GALAXY")]);
    assert_eq!(code, Some(2), "{e}");
    assert!(
        e.contains("ROS_AUTOMATIC_DISCOVERY_RANGE=\"GALAXY\""),
        "{e}"
    );
    let (code, e) = refused(&w, &["--max-speed", "-1"], &[]);
    assert_eq!(code, Some(2), "{e}");
    assert!(
        e.contains("--max-speed -1: it must be a positive speed"),
        "{e}"
    );
    // The discovery port of a domain, held by a program that does not share it.
    let d = 120 + (std::process::id() % 100) as u16;
    let port = poise_ros2::args::discovery_port(d);
    if let Ok(_held) = std::net::UdpSocket::bind(("0.0.0.0", port)) {
        let (code, e) = refused(&w, &["--domain-id", &d.to_string()], &[]);
        assert_eq!(code, Some(2), "{e}");
        assert!(
            e.contains(&format!(
                "DDS port {port} (the discovery port of domain {d}) is in use"
            )),
            "{e}"
        );
    }
}

#[test]
fn a_ros2_recording_decodes_with_mcap_ros2_support_and_equals_the_csv_of_the_run() {
    if !python_or_skip("ros2_bag", "mcap_ros2.decoder", "mcap-ros2-support") {
        return;
    }
    let w = World::new("r2bag");
    let _d = daemon(&w);
    let bag = w.path("run.mcap");
    let csv = w.path("run.csv");
    let record = |out: &Path, format: &str| {
        w.poise()
            .args([
                "--json", "record", "--format", format, "--ticks", "300", "--out",
            ])
            .arg(out)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, c) = (record(&bag, "ros2"), record(&csv, "csv"));
    let (a, c) = (a.wait_with_output().unwrap(), c.wait_with_output().unwrap());
    assert!(a.status.success() && c.status.success());
    assert_eq!(last_json(&a)["format"], "ros2");
    let out = Command::new("python3")
        .arg(script("bag_decode.py"))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = json_lines(&out);
    let summary = &lines.last().unwrap()["summary"];
    assert_eq!(summary["profile"], "ros2");
    for t in ["joint_states", "imu/data", "odom", "poise/state"] {
        assert_eq!(summary["counts"][topic(&w, t)], 300, "{t}: {summary}");
    }
    assert!(
        summary["counts"][topic(&w, "poise/gains")]
            .as_u64()
            .unwrap()
            >= 1
    );
    assert!(
        summary["qos"][topic(&w, "poise/gains")]
            .as_str()
            .unwrap()
            .contains("durability: 1"),
        "{summary}"
    );
    let rec = poise_record::recording::Recording::load(&csv).unwrap();
    let by_tick: HashMap<u64, StateSample> = rec
        .samples
        .unwrap()
        .into_iter()
        .map(|s| (s.tick, s))
        .collect();
    let by_time: HashMap<u64, StateSample> = by_tick.values().map(|s| (s.time_ns, *s)).collect();
    let conv = Converter::balboa(0.01).unwrap();
    let mut compared = 0;
    for l in &lines[..lines.len() - 1] {
        assert_eq!(l["encoding"], serde_json::json!(["ros2msg", "cdr"]), "{l}");
        let m = &l["msg"];
        let name = l["topic"].as_str().unwrap();
        let kind = name.rsplit_once(&format!(
            "{}/",
            poise_ros2_msgs::default_namespace(&w.instance)
        ));
        let Some((_, kind)) = kind else {
            panic!("{name}")
        };
        match kind {
            "poise/state" => {
                let Some(s) = by_tick.get(&m["tick"].as_u64().unwrap()) else {
                    continue;
                };
                for i in 0..4 {
                    close(f(&m["x"][i]), s.x[i], "x");
                }
                close(f(&m["u_v"]), s.u_v, "u");
                close(f(&m["r_rad"]), s.r_rad, "r");
                assert_eq!(m["time_ns"].as_u64().unwrap(), s.time_ns);
                assert_eq!(m["enc_counts"], serde_json::json!(s.enc_counts));
                assert_eq!(m["flags"].as_u64().unwrap(), u64::from(s.flags));
                compared += 1;
            }
            "joint_states" | "imu/data" | "odom" => {
                if let Some(s) = by_time.get(&stamp_ns(m)) {
                    check_standard(kind, m, s, &conv);
                    compared += 1;
                }
            }
            _ => {}
        }
    }
    // The two recorders started within a tick or two of each other.
    assert!(
        compared >= 4 * 280,
        "only {compared} messages matched the CSV"
    );
}

/// `poise ros2 param set NAME VALUE` on the bridge's node: (exit status, its JSON).
fn param_set(w: &World, b: &Bridge, name: &str, value: &str) -> (Option<i32>, Value) {
    let out = w
        .poise()
        .args(["--json", "ros2", "--domain-id", &b.domain.to_string()])
        .args(["param", "set", name, value])
        .output()
        .unwrap();
    (out.status.code(), last_json(&out))
}

#[test]
fn parameters_set_through_ros_2_s_service_go_through_the_daemon_s_validation() {
    let w = World::new("r2param");
    let _d = daemon(&w);
    let b = Bridge::start(&w, domain(), &["--allow-control"]);
    let (code, v) = param_set(&w, &b, "gains", "[-0.3, -5.5, -0.1, -0.47]");
    assert_eq!(
        (code, &v["successful"]),
        (Some(0), &Value::Bool(true)),
        "{v}"
    );
    let (_, st) = w.poise_json(&["status"]);
    assert_eq!(
        st["k"],
        serde_json::json!([-0.3, -5.5, -0.1, -0.47]),
        "{st}"
    );
    // K the model calls unstable: the daemon's refusal is the answer.
    let (code, v) = param_set(&w, &b, "gains", "[0.25, 5.3, 0.091, 0.46]");
    assert_eq!(code, Some(1), "{v}");
    let reason = v["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("gains: the daemon refused: gains rejected: closed loop"),
        "{v}"
    );
    let (_, st) = w.poise_json(&["status"]);
    assert_eq!(
        st["k"],
        serde_json::json!([-0.3, -5.5, -0.1, -0.47]),
        "{st}"
    );
    let (code, v) = param_set(&w, &b, "armed", "false");
    assert_eq!(code, Some(0), "{v}");
    let (_, st) = w.poise_json(&["status"]);
    assert_eq!(st["armed"], false, "{st}");
    let (code, v) = param_set(&w, &b, "controller", "nosuchplugin");
    assert_eq!(code, Some(1), "{v}");
    assert!(
        v["reason"].as_str().unwrap().contains("nosuchplugin"),
        "{v}"
    );
    let (code, v) = param_set(&w, &b, "armed", "1.0");
    assert_eq!(code, Some(1), "{v}");
    drop(b);
    // Without --allow-control the parameters are read-only, and say so.
    let b = Bridge::start(&w, domain(), &[]);
    let (code, v) = param_set(&w, &b, "armed", "true");
    assert_eq!(code, Some(1), "{v}");
    assert!(
        v["reason"]
            .as_str()
            .unwrap()
            .contains("armed is read-only: poise ros2 runs without --allow-control"),
        "{v}"
    );
    let (_, st) = w.poise_json(&["status"]);
    assert_eq!(st["armed"], false, "{st}");
}

/// Cyclone DDS confined to loopback, as a ROS 2 node with ROS_AUTOMATIC_DISCOVERY_RANGE=
/// LOCALHOST is: unicast discovery to 127.0.0.1 only, no multicast.
const CYCLONE_LOOPBACK: &str = "<CycloneDDS><Domain><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address=\"127.0.0.1\"/></Peers><ParticipantIndex>auto</ParticipantIndex></Discovery></Domain></CycloneDDS>";

#[test]
fn localhost_only_discovery_reaches_a_peer_confined_to_loopback() {
    if !cyclone_or_skip("ros2_localhost") {
        return;
    }
    let w = World::new("r2lo");
    let _d = daemon(&w);
    let b = Bridge::start_env(
        &w,
        domain(),
        &[],
        &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")],
    );
    assert!(
        b.log_text().contains("(localhost-only discovery)"),
        "{}",
        b.log_text()
    );
    let out = b
        .peer(&[
            "read",
            "--summary",
            "--topic",
            &topic(&w, "joint_states"),
            "--seconds",
            "2",
        ])
        .env("CYCLONEDDS_URI", CYCLONE_LOOPBACK)
        .output()
        .unwrap();
    let s = &last_json(&out)["summary"];
    assert!(
        s["received"].as_u64().unwrap() >= 150,
        "{s}\n{}",
        b.log_text()
    );
    assert_eq!(s["gaps"], 0, "{s}");
}
