//! `poise foxglove` between real processes: a poised on the simulated robot, the bridge on
//! a free loopback port, and a Foxglove client nobody here wrote the WebSocket side of —
//! Python's `websockets` wheel speaking `foxglove.sdk.v1` (bridges/foxglove/tests/python/foxglove_client.py).
//! The tests skip, saying why, only when python3 or the wheel is missing outside CI;
//! `.ci/run` installs the wheel, and under CI a missing one fails.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_tests::{Daemon, Logged, World};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// K the model calls unstable (`tests/hotswap.rs`): NaN-free, refused by the daemon.
const UNSTABLE: [f64; 4] = [0.25, 5.3, 0.091, 0.46];
/// Consecutive state messages a client must see in its 2–3 s window (the loop makes
/// 200–300): enough that "no gap" says something. Not a rate: how fast a Python client
/// reads on a loaded machine is the machine's business, and a bridge that thinned the
/// stream would show gaps.
const MIN_STREAMED: u64 = 50;
/// The loop under SCHED_FIFO (`tests/hotswap.rs`), so that the shared machine's load does
/// not make the daemon itself skip slots: the rate measured is then the bridge's.
const RT: &str = "[realtime]\nsched_fifo = true\npriority = 80\n";

fn client_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/foxglove_client.py")
}

/// Whether python3 with `websockets` is there; outside CI a missing one skips the test.
fn python_or_skip(test: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import websockets.asyncio.client"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "{test}: python3 with the `websockets` wheel is missing (.ci/run installs it)"
        );
        eprintln!("SKIPPED {test}: python3 with `websockets` is missing (pip install websockets)");
    }
    ok
}

/// A running `poise foxglove`, stopped when dropped.
struct Bridge {
    p: Logged,
    url: String,
}

impl Bridge {
    fn start(w: &World, args: &[&str]) -> Bridge {
        let log = w.path(&format!("foxglove-{}.log", args.len()));
        let mut cmd = w.poise();
        cmd.args(["foxglove", "--listen", "127.0.0.1:0"]).args(args);
        let mut p = Logged::spawn(cmd, log, "poise foxglove");
        let line = p.wait_log("serving instance", Duration::from_secs(20));
        let addr = line
            .split("ws://")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .expect("address in the start line");
        Bridge {
            p,
            url: format!("ws://{addr}"),
        }
    }

    fn log_text(&self) -> String {
        self.p.log_text()
    }

    fn wait_log(&mut self, what: &str, timeout: Duration) -> String {
        self.p.wait_log(what, timeout)
    }

    fn is_running(&mut self) -> bool {
        self.p.is_running()
    }

    /// One scenario of the Python client; its JSON.
    fn client(&self, args: &[&str]) -> Value {
        let out = Command::new("python3")
            .arg(client_script())
            .arg(&self.url)
            .args(args)
            .output()
            .expect("run python3");
        assert!(
            out.status.success(),
            "foxglove_client.py {args:?}: {}\nbridge log:\n{}",
            String::from_utf8_lossy(&out.stderr),
            self.log_text()
        );
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!("{e}: {}", String::from_utf8_lossy(&out.stdout));
        })
    }
}

fn daemon(w: &World) -> Daemon {
    let mut d = w.spawn_daemon(RT, &[]);
    w.wait_ready(&mut d);
    d
}

fn status(w: &World) -> Value {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "status: {v}");
    v
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn state_topic(w: &World) -> String {
    format!("/poise/{}/state", w.instance)
}

/// The parameters of a reply, by name.
fn params(reply: &Value) -> serde_json::Map<String, Value> {
    let rs = reply["replies"].as_array().expect("replies");
    assert_eq!(rs.len(), 1, "one parameterValues reply: {reply}");
    rs[0]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["name"].as_str().unwrap().to_string(), p["value"].clone()))
        .collect()
}

fn messages(reply: &Value) -> Vec<String> {
    reply["statuses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["message"].as_str().unwrap_or_default().to_string())
        .collect()
}

fn assert_stream(what: &str, s: &Value) {
    let count = s["count"].as_u64().unwrap();
    assert!(count >= MIN_STREAMED, "{what}: only {count} messages: {s}");
    assert_eq!(s["gap_count"], 0, "{what}: ticks not consecutive: {s}");
}

#[test]
fn server_info_advertises_the_three_channels_and_streams_every_tick() {
    if !python_or_skip("foxglove_streams") {
        return;
    }
    let w = World::new("fxstream");
    let mut d = daemon(&w);
    let b = Bridge::start(&w, &[]);
    let v = b.client(&["probe"]);
    assert_eq!(v["serverInfo"]["op"], "serverInfo", "{v}");
    let caps: Vec<&str> = v["serverInfo"]["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(caps.contains(&"parameters"), "{caps:?}");
    let ch = v["channels"].as_object().unwrap();
    let mut topics: Vec<&String> = ch.keys().collect();
    topics.sort();
    let want: Vec<String> = ["gains", "state", "stats"]
        .iter()
        .map(|t| format!("/poise/{}/{t}", w.instance))
        .collect();
    assert_eq!(topics, want.iter().collect::<Vec<_>>(), "{v}");
    for (topic, title) in want
        .iter()
        .zip(["poise.GainSet", "poise.StateSample", "poise.LoopStats"])
    {
        let c = &ch[topic.as_str()];
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        assert_eq!(c["schemaName"], title, "{c}");
        let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert_eq!(schema["title"], title, "{schema}");
    }
    let s = b.client(&["stream", &state_topic(&w), "3"]);
    assert_stream("state", &s);
    assert!(s["count"].as_u64().unwrap() >= 250, "{s}");
    // The recorder's message: flat numbers with their units, NaN as null.
    let m = &s["sample"][0];
    for key in [
        "tick",
        "time_ns",
        "phi_rad",
        "theta_rad",
        "r_rad",
        "u_v",
        "gain_id",
        "wake_latency_ns",
    ] {
        assert!(m[key].is_number(), "{key} in {m}");
    }
    assert!(
        m["theta_rad"].as_f64().unwrap().abs() < 0.2,
        "not balancing: {m}"
    );
    assert!(m["flag_names"].as_str().unwrap().contains("ARMED"), "{m}");
    // The gain set in use, at once on subscribing (and no more while it stays).
    let g = b.client(&["stream", &format!("/poise/{}/gains", w.instance), "1.5"]);
    assert_eq!(g["count"], 1, "{g}");
    let m = &g["sample"][0];
    assert_eq!(m["gain_id"], status(&w)["gain_id"], "{m}");
    assert_eq!(numbers(&m["values"]), numbers(&status(&w)["k"]), "{m}");
    assert_eq!(m["k"].as_array().unwrap().len(), 4, "{m}");
    d.stop();
}

#[test]
fn parameters_read_the_daemon_and_writes_go_through_its_validation() {
    if !python_or_skip("foxglove_parameters") {
        return;
    }
    let w = World::new("fxparams");
    let mut d = daemon(&w);
    let b = Bridge::start(&w, &["--allow-control"]);
    let st = status(&w);
    let got = b.client(&["get"]);
    let p = params(&got);
    assert_eq!(numbers(&p["poise.gains"]), numbers(&st["k"]), "{got}");
    assert_eq!(p["poise.controller"], st["controller"], "{got}");
    assert_eq!(p["poise.armed"], true, "{got}");
    assert!(
        p["poise.reference_rad"].as_f64().unwrap().abs() < 1e-9,
        "{got}"
    );

    // Destabilizing: the daemon refuses it with its reason, and nothing changes.
    let unstable = serde_json::to_string(&UNSTABLE).unwrap();
    let r = b.client(&["set", "poise.gains", &unstable]);
    let msgs = messages(&r);
    assert!(
        msgs.iter().any(|m| m.contains("the daemon refused")
            && m.contains("closed loop on the model is not stable enough")),
        "{r}"
    );
    assert_eq!(
        numbers(&params(&r)["poise.gains"]),
        numbers(&st["k"]),
        "{r}"
    );
    assert_eq!(status(&w)["gain_id"], st["gain_id"]);

    // The wrong length: the daemon's message, nothing changes.
    let r = b.client(&["set", "poise.gains", "[-0.25, -5.3]"]);
    assert!(
        messages(&r)
            .iter()
            .any(|m| m.contains("expected 4 gains K1..K4, got 2")),
        "{r}"
    );
    assert_eq!(status(&w)["gain_id"], st["gain_id"]);

    // A valid set is applied, and `poise status` shows it.
    let k: Vec<f64> = numbers(&st["k"]).iter().map(|v| v * 1.02).collect();
    let r = b.client(&["set", "poise.gains", &serde_json::to_string(&k).unwrap()]);
    assert!(messages(&r).is_empty(), "{r}");
    let now = status(&w);
    assert_ne!(now["gain_id"], st["gain_id"], "{now}");
    for (a, b) in numbers(&now["k"]).iter().zip(&k) {
        assert!((a - b).abs() < 1e-12, "{now} vs {k:?}");
    }
    assert_eq!(
        numbers(&params(&r)["poise.gains"]),
        numbers(&now["k"]),
        "{r}"
    );

    // The reference: held at the value, and the stream shows it.
    let r = b.client(&["set", "poise.reference_rad", "0.5"]);
    assert!(messages(&r).is_empty(), "{r}");
    assert_eq!(params(&r)["poise.reference_rad"], 0.5, "{r}");
    std::thread::sleep(Duration::from_millis(200));
    let got = b.client(&["get", "poise.reference_rad"]);
    assert_eq!(params(&got)["poise.reference_rad"], 0.5, "{got}");

    // A controller the daemon has not: refused by name.
    let r = b.client(&["set", "poise.controller", "\"no-such-plugin\""]);
    assert!(
        messages(&r)
            .iter()
            .any(|m| m.contains("the daemon refused") && m.contains("no-such-plugin")),
        "{r}"
    );
    assert_eq!(status(&w)["controller"], st["controller"]);

    // Disarm through Foxglove: motors off.
    let r = b.client(&["set", "poise.armed", "false"]);
    assert!(messages(&r).is_empty(), "{r}");
    assert_eq!(params(&r)["poise.armed"], false, "{r}");
    assert_eq!(status(&w)["armed"], false);
    d.stop();
}

#[test]
fn without_allow_control_every_write_is_refused() {
    if !python_or_skip("foxglove_read_only") {
        return;
    }
    let w = World::new("fxreadonly");
    let mut d = daemon(&w);
    let b = Bridge::start(&w, &[]);
    let st = status(&w);
    let k: Vec<f64> = numbers(&st["k"]).iter().map(|v| v * 1.02).collect();
    let r = b.client(&[
        "set",
        "poise.gains",
        &serde_json::to_string(&k).unwrap(),
        "poise.armed",
        "false",
        "poise.controller",
        "\"bessel\"",
        "poise.reference_rad",
        "1.0",
    ]);
    let msgs = messages(&r);
    for name in [
        "poise.gains",
        "poise.armed",
        "poise.controller",
        "poise.reference_rad",
    ] {
        assert!(
            msgs.iter().any(|m| m
                == &format!("{name} is read-only: poise foxglove runs without --allow-control")),
            "{name}: {r}"
        );
    }
    let p = params(&r);
    assert_eq!(numbers(&p["poise.gains"]), numbers(&st["k"]), "{r}");
    assert_eq!(p["poise.armed"], true, "{r}");
    let now = status(&w);
    assert_eq!(now["gain_id"], st["gain_id"]);
    assert_eq!(now["armed"], true);
    assert_eq!(now["controller"], st["controller"]);
    d.stop();
}

#[test]
fn bad_frames_and_parameters_get_an_error_status_and_lose_nothing() {
    if !python_or_skip("foxglove_bad_input") {
        return;
    }
    let w = World::new("fxbad");
    let mut d = daemon(&w);
    let mut b = Bridge::start(&w, &["--allow-control"]);
    let st = status(&w);
    // A peer that is not a WebSocket client at all.
    {
        use std::io::Write;
        let port: u16 = b.url.rsplit(':').next().unwrap().parse().unwrap();
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        let _ = s.write_all(b"GARBAGE / HTTP/0.1\r\n\x00\xff\r\n\r\n");
    }
    // Meanwhile a well-behaved client keeps its stream.
    let url = b.url.clone();
    let topic = state_topic(&w);
    let watcher = std::thread::spawn(move || {
        let out = Command::new("python3")
            .arg(client_script())
            .args([url.as_str(), "stream", topic.as_str(), "6"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    });
    let r = b.client(&["bad"]);
    let msgs = messages(&r);
    let has = |what: &str| msgs.iter().any(|m| m.contains(what));
    assert!(has("Invalid message"), "malformed JSON: {r}");
    assert!(has("unknown parameter \"poise.nope\""), "{r}");
    assert!(
        has("poise.armed: expected a boolean, got the string \"yes\""),
        "{r}"
    );
    assert!(
        has("poise.gains: expected an array of numbers, got the string \"1 2 3 4\""),
        "{r}"
    );
    assert!(
        has("poise.reference_rad: expected a number [rad], got an array of 2 value(s)"),
        "{r}"
    );
    assert!(
        has("poise.controller: expected a string (a controller plugin's name), got the integer 3"),
        "{r}"
    );
    assert!(has("Unknown channel ID"), "{r}");
    // A frame that breaks the WebSocket framing: that connection is closed with a
    // protocol error, nothing else.
    eprintln!("raw frame: {}", r["raw_frame"]);
    assert_eq!(r["raw_frame"]["closed"], true, "{r}");
    // The same connection still streams every tick, and so does the other client.
    assert!(r["after"]["count"].as_u64().unwrap() >= 150, "{r}");
    assert_eq!(r["after"]["gap_count"], 0, "{r}");
    assert_stream("the other client", &watcher.join().unwrap());
    assert!(b.is_running(), "the bridge died:\n{}", b.log_text());
    assert!(d.is_running());
    let now = status(&w);
    assert_eq!(now["gain_id"], st["gain_id"]);
    assert_eq!(now["armed"], true);
    assert!(!b.log_text().contains("WARN"), "{}", b.log_text());
    d.stop();
}

#[test]
fn a_client_that_stops_reading_loses_its_own_oldest_messages_only() {
    if !python_or_skip("foxglove_slow_client") {
        return;
    }
    let w = World::new("fxslow");
    // 1 kHz: the stalled client's kernel buffers (up to 4 MB of send buffer on loopback)
    // fill within seconds, and then the bridge's queue of 500.
    let mut d = w.spawn_daemon(&format!("{RT}[loop]\nrate_hz = 1000\n"), &[]);
    w.wait_ready(&mut d);
    let b = Bridge::start(&w, &["--backlog", "500"]);
    let r = b.client(&["slow", &state_topic(&w), "8"]);
    eprintln!("{r}");
    // The client that kept reading: every tick.
    let good = &r["good"];
    assert_eq!(good["gap_count"], 0, "the reading client lost ticks: {r}");
    // The stalled one lost messages (a forward jump in its ticks), then is live again.
    let late = &r["stalled_catch_up"];
    assert!(
        late["gap_count"].as_u64().unwrap() >= 1,
        "nothing lost: {r}"
    );
    let gaps = late["gaps"].as_array().unwrap();
    let jumped: u64 = gaps
        .iter()
        .map(|g| g[1].as_u64().unwrap() - g[0].as_u64().unwrap() - 1)
        .sum();
    assert!(jumped >= 500, "lost only {jumped}: {r}");
    // The ticks the stalled client lost, the reading one received, all of them, in the
    // same seconds: it was not held back (a rate in msg/s would measure the machine: a
    // loaded one runs the 1 kHz loop itself slower).
    let (first, last) = (
        good["first"].as_u64().unwrap(),
        good["last"].as_u64().unwrap(),
    );
    for g in gaps {
        let (from, to) = (g[0].as_u64().unwrap(), g[1].as_u64().unwrap());
        assert!(
            first <= from && to <= last,
            "the reading client got ticks {first}..={last}, not the lost {from}..{to}: {r}"
        );
    }
    let after = &r["stalled_after"];
    assert_eq!(after["gap_count"], 0, "{r}");
    // Reading again, it gets consecutive ticks (Python drains at its own pace).
    assert!(after["count"].as_u64().unwrap() >= 300, "{r}");
    assert!(d.is_running());
    d.stop();
}

#[test]
fn a_killed_daemon_is_reported_and_picked_up_again() {
    if !python_or_skip("foxglove_daemon_restart") {
        return;
    }
    let w = World::new("fxrestart");
    let mut d = daemon(&w);
    let mut b = Bridge::start(&w, &[]);
    assert_stream("before", &b.client(&["stream", &state_topic(&w), "2"]));
    let pid = Pid::from_raw(d.child.as_ref().unwrap().id() as i32);
    kill(pid, Signal::SIGKILL).unwrap();
    let _ = d.child.take().unwrap().wait();
    let lost = b.wait_log("lost the daemon", Duration::from_secs(10));
    assert!(
        lost.contains("WARN") && lost.contains(&w.instance),
        "{lost}"
    );
    let mut d = daemon(&w);
    b.wait_log("is back at tick", Duration::from_secs(30));
    assert_stream("after", &b.client(&["stream", &state_topic(&w), "2"]));
    assert!(b.is_running());
    d.stop();
}
