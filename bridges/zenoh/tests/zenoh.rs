//! `poise zenoh` between real processes: the eclipse-zenoh Python wheel (a client nobody
//! here wrote) counts the state of two robots at once through one endpoint; a remote
//! `poise record` equals a local one row for row (both encodings); control through Zenoh
//! is refused without credentials, checked by the daemon with them; a bridge that
//! vanishes mid-stream and comes back leaves a reported gap; bad input is refused clearly.
//! The Python tests skip, saying why, only when python3 or the `zenoh` module is missing
//! (`.ci/run` installs eclipse-zenoh).

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_tests::{Daemon, World, parse_json};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn python_zenoh_or_skip(test: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import zenoh"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!(
            "SKIPPED {test}: python3 with the `zenoh` module is missing (pip install eclipse-zenoh==1.10.2)"
        );
    }
    ok
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

fn deploy(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy")
        .join(name)
}

/// A loopback TCP port nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A running `poise zenoh`, stopped by SIGTERM when dropped.
struct Bridge {
    child: Option<Child>,
    log: PathBuf,
    ready: serde_json::Value,
}

impl Bridge {
    /// Start `poise --json zenoh ARGS` for `w`'s daemon and wait for its ready line.
    fn start(w: &World, tag: &str, args: &[&str]) -> Bridge {
        let log = w.path(&format!("bridge-{tag}.log"));
        let mut child = w
            .poise()
            .args(["--json", "zenoh"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("spawn poise zenoh");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let ready: serde_json::Value = serde_json::from_str(line.trim()).unwrap_or_else(|e| {
            panic!(
                "no ready line ({e}): {line:?}; log: {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            )
        });
        assert_eq!(ready["ready"], true, "{ready}");
        Bridge {
            child: Some(child),
            log,
            ready,
        }
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn signal(&mut self, sig: Signal) {
        if let Some(mut c) = self.child.take() {
            let _ = kill(Pid::from_raw(c.id() as i32), sig);
            let _ = c.wait();
        }
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        self.signal(Signal::SIGTERM);
    }
}

fn daemon(w: &World) -> Daemon {
    let mut d = w.spawn_daemon("[sim]\nplant = \"nonlinear\"\n", &[]);
    w.wait_ready(&mut d);
    d
}

fn python(args: &[&str]) -> serde_json::Value {
    let out = Command::new("python3")
        .args(args)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "python3 {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    parse_json(&out)
}

fn spawn_record(w: &World, args: &[&str]) -> Child {
    w.poise()
        .args(["--json", "record"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn poise record")
}

fn finish(c: Child) -> (String, String) {
    let out = c.wait_with_output().expect("wait poise");
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "poise failed: {se}");
    (so, se)
}

/// The data rows of a CSV recording by tick (the header checked equal across files).
fn csv_rows(path: &Path) -> (String, BTreeMap<u64, String>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().to_string();
    let tick = head
        .split(',')
        .position(|c| c == "tick")
        .expect("a tick column");
    let rows = lines
        .map(|l| {
            (
                l.split(',').nth(tick).unwrap().parse().unwrap(),
                l.to_string(),
            )
        })
        .collect();
    (head, rows)
}

#[test]
fn a_python_client_gets_two_robots_at_full_rate_and_a_fleet_record_splits_them() {
    if !python_zenoh_or_skip("two_robots") {
        return;
    }
    let (wa, wb) = (World::new("zenohA"), World::new("zenohB"));
    let (_da, _db) = (daemon(&wa), daemon(&wb));
    let port = free_port();
    let ep = endpoint(port);
    let _ba = Bridge::start(&wa, "a", &["--robot", "alpha", "--listen", &ep]);
    // The second bridge reaches the client through the first one.
    let _bb = Bridge::start(&wb, "b", &["--robot", "beta", "--connect", &ep]);
    let fleet_dir = wa.path("fleet/");
    // The fleet recorder listens for every robot of one instance: both worlds' daemons
    // have their own instance names, so it records alpha (instance of A) only, and a
    // second one records beta.
    let fleet_a = spawn_record(
        &wa,
        &[
            "--remote",
            &ep,
            "--robot",
            "*",
            "--out",
            fleet_dir.to_str().unwrap(),
            "--duration",
            "3",
        ],
    );
    let counts = python(&[script("zenoh_count.py").to_str().unwrap(), &ep, "4", "2"]);
    let obj = counts.as_object().unwrap();
    let ka = format!("poise/alpha/{}/state", wa.instance);
    let kb = format!("poise/beta/{}/state", wb.instance);
    for k in [&ka, &kb] {
        let c = &obj
            .get(k.as_str())
            .unwrap_or_else(|| panic!("no {k} in {counts}"));
        assert!(c["rate_hz"].as_f64().unwrap() >= 95.0, "{k}: {c}");
        assert_eq!(c["missing_ticks"], 0, "{k}: {c}");
        assert!(
            c["max_abs_theta_rad"].as_f64().unwrap() < 0.1,
            "upright: {k}: {c}"
        );
        assert!(
            c["encoding"]
                .as_str()
                .unwrap()
                .starts_with("application/json"),
            "{k}: {c}"
        );
    }
    let (so, _) = finish(fleet_a);
    let sum: serde_json::Value =
        serde_json::from_str(so.trim()).unwrap_or_else(|e| panic!("{e}: {so}"));
    assert_eq!(sum["robot"], "alpha", "{sum}");
    assert_eq!(sum["samples"], 300, "{sum}");
    let files: Vec<String> = std::fs::read_dir(&fleet_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(
        files[0].starts_with(&format!("alpha-{}-", wa.instance)),
        "{files:?}"
    );
}

#[test]
fn a_remote_record_equals_a_local_one_row_for_row_in_both_encodings() {
    let w = World::new("zenohrec");
    let _d = daemon(&w);
    let (pj, pr) = (free_port(), free_port());
    let _bj = Bridge::start(&w, "json", &["--robot", "rj", "--listen", &endpoint(pj)]);
    let _br = Bridge::start(
        &w,
        "raw",
        &[
            "--robot",
            "rr",
            "--listen",
            &endpoint(pr),
            "--encoding",
            "raw",
        ],
    );
    let out = |n: &str| w.path(n).to_str().unwrap().to_string();
    let local = spawn_record(&w, &["--out", &out("local.csv"), "--duration", "60"]);
    let rj = spawn_record(
        &w,
        &[
            "--remote",
            &endpoint(pj),
            "--robot",
            "rj",
            "--out",
            &out("json.csv"),
            "--duration",
            "60",
        ],
    );
    // Without --robot: the only robot behind the endpoint.
    let rr = spawn_record(
        &w,
        &[
            "--remote",
            &endpoint(pr),
            "--out",
            &out("raw.csv"),
            "--duration",
            "60",
        ],
    );
    let (l_out, _) = finish(local);
    let (head, local_rows) = csv_rows(&w.path("local.csv"));
    let l_sum: serde_json::Value = serde_json::from_str(l_out.trim()).unwrap();
    assert_eq!(l_sum["samples"], 6000, "{l_sum}");
    for (c, file) in [(rj, "json.csv"), (rr, "raw.csv")] {
        let (so, _) = finish(c);
        let sum: serde_json::Value = serde_json::from_str(so.trim()).unwrap();
        assert_eq!(sum["samples"], 6000, "{file}: {sum}");
        assert_eq!(sum["lost_ticks"], 0, "{file}: {sum}");
        let (h, rows) = csv_rows(&w.path(file));
        assert_eq!(h, head, "{file}");
        let common: Vec<&u64> = rows.keys().filter(|t| local_rows.contains_key(t)).collect();
        // Started within a second of each other: nearly all ticks are in both.
        assert!(
            common.len() >= 5800,
            "{file}: {} common ticks",
            common.len()
        );
        for t in common {
            assert_eq!(rows[t], local_rows[t], "{file}: tick {t}");
        }
    }
}

fn bridge_config(w: &World) -> PathBuf {
    let users = w.path("users.txt");
    std::fs::copy(deploy("zenoh-users.txt"), &users).unwrap();
    let text = std::fs::read_to_string(deploy("zenoh-bridge.json5"))
        .unwrap()
        .replace("/etc/poise/zenoh-users.txt", users.to_str().unwrap());
    let p = w.path("zenoh-bridge.json5");
    std::fs::write(&p, text).unwrap();
    p
}

fn query(ep: &str, key: &str, payload: &str, user: Option<(&str, &str)>) -> serde_json::Value {
    let mut args = vec![
        script("zenoh_query.py").to_str().unwrap().to_string(),
        ep.to_string(),
        key.to_string(),
        payload.to_string(),
    ];
    if let Some((u, p)) = user {
        args.extend([u.to_string(), p.to_string()]);
    }
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    python(&a)
}

#[test]
fn control_through_zenoh_needs_credentials_and_the_daemon_checks_it() {
    if !python_zenoh_or_skip("control") {
        return;
    }
    let w = World::new("zenohctl");
    let mut d = daemon(&w);
    let port = free_port();
    let ep = endpoint(port);
    let cfg = bridge_config(&w);
    let b = Bridge::start(
        &w,
        "ctl",
        &[
            "--robot",
            "r1",
            "--listen",
            &ep,
            "--allow-control",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(b.ready["control"], true);
    let control = format!("poise/r1/{}/control", w.instance);
    let status = format!("poise/r1/{}/status", w.instance);
    let observer = Some(("observer", "change-me-observer"));
    let operator = Some(("operator", "change-me-operator"));

    // No credentials: the handshake is refused.
    let v = query(&ep, &status, "-", None);
    assert_eq!(v["opened"], false, "{v}");
    let v = query(&ep, &status, "-", Some(("operator", "wrong")));
    assert_eq!(v["opened"], false, "{v}");

    // An observer reads the status (the daemon's own object) but gets no control.
    let (_, local) = w.poise_json(&["status"]);
    let v = query(&ep, &status, "-", observer);
    assert_eq!(v["replies"][0]["ok"], true, "{v}");
    assert_eq!(
        v["replies"][0]["payload"]["gain_id"], local["gain_id"],
        "{v}"
    );
    assert_eq!(v["replies"][0]["payload"]["k"], local["k"], "{v}");
    let valid = local["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() * 1.02)
        .collect::<Vec<_>>();
    let set = |k: &[f64]| serde_json::json!({"command": "gains set", "k": k}).to_string();
    let v = query(&ep, &control, &set(&valid), observer);
    assert_eq!(
        v["replies"].as_array().unwrap().len(),
        0,
        "the ACL drops it: {v}"
    );

    // The operator: a destabilizing gain set is refused with the daemon's own message.
    let bad = [1.0, 1.0, 1.0, 1.0];
    let mut cli = vec!["gains".to_string(), "set".to_string()];
    cli.extend(bad.iter().map(|x| x.to_string()));
    let (ok, cli_refusal) = w.poise_json(&cli.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!ok, "{cli_refusal}");
    let v = query(&ep, &control, &set(&bad), operator);
    let r = &v["replies"][0];
    assert_eq!(r["ok"], true, "{v}");
    assert_eq!(r["payload"]["accepted"], false, "{v}");
    assert_eq!(r["payload"]["error"], cli_refusal["error"], "{v}");

    // A valid one is applied, and `poise status` shows it.
    let v = query(&ep, &control, &set(&valid), operator);
    let r = &v["replies"][0]["payload"];
    assert_eq!(r["accepted"], true, "{v}");
    let (_, after) = w.poise_json(&["status"]);
    assert_eq!(after["gain_id"], r["gain_id"], "{after}");
    let k: Vec<f64> = after["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (a, b) in k.iter().zip(&valid) {
        assert!((a - b).abs() < 1e-12, "{k:?} vs {valid:?}");
    }

    // Malformed queries: a Zenoh error reply that says what is wrong.
    for (payload, want) in [
        ("not json", "not a JSON object"),
        (r#"{"command": "gains set", "k": [1, 2]}"#, "4"),
        (r#"{"command": "explode"}"#, "unknown command"),
    ] {
        let v = query(&ep, &control, payload, operator);
        let r = &v["replies"][0];
        let text = r["payload"].to_string();
        assert!(text.contains(want), "{payload}: {v}");
        assert_eq!(r["payload"]["accepted"], false, "{payload}: {v}");
    }

    // `poise status --remote` logs in with a client config.
    let client_cfg = deploy("zenoh-client.json5");
    let out = w
        .poise()
        .args([
            "--json",
            "status",
            "--remote",
            &ep,
            "--robot",
            "r1",
            "--zenoh-config",
        ])
        .arg(&client_cfg)
        .output()
        .unwrap();
    let v = parse_json(&out);
    assert_eq!(v["gain_id"], after["gain_id"], "{v}");
    assert!(d.is_running());
    // The daemon warns of the requests it refused, and of nothing else.
    let log = d.log_text();
    for line in log.lines().filter(|l| l.contains("WARN")) {
        assert!(line.contains("request rejected"), "{log}");
    }
    assert!(b.log_text().contains("refused a query"), "{}", b.log_text());
}

#[test]
fn without_allow_control_there_is_no_control_queryable() {
    if !python_zenoh_or_skip("no_control") {
        return;
    }
    let w = World::new("zenohnoctl");
    let _d = daemon(&w);
    let ep = endpoint(free_port());
    let b = Bridge::start(&w, "noctl", &["--robot", "r2", "--listen", &ep]);
    assert_eq!(b.ready["control"], false);
    let v = query(
        &ep,
        &format!("poise/r2/{}/control", w.instance),
        r#"{"command": "arm"}"#,
        None,
    );
    assert_eq!(v["replies"].as_array().unwrap().len(), 0, "{v}");
    let v = query(&ep, &format!("poise/r2/{}/status", w.instance), "-", None);
    assert_eq!(v["replies"][0]["ok"], true, "{v}");
}

#[test]
fn a_bridge_that_vanishes_and_returns_leaves_a_reported_gap() {
    let w = World::new("zenohgap");
    let mut d = daemon(&w);
    let ep = endpoint(free_port());
    let args = ["--robot", "g", "--listen", ep.as_str()];
    let mut b = Bridge::start(&w, "gap1", &args);
    let rec = spawn_record(
        &w,
        &[
            "--remote",
            &ep,
            "--robot",
            "g",
            "--out",
            w.path("gap.csv").to_str().unwrap(),
            "--ticks",
            "800",
            "--idle-timeout",
            "20",
        ],
    );
    std::thread::sleep(Duration::from_secs(2));
    // Killed without a goodbye, mid-stream; then back on the same endpoint.
    b.signal(Signal::SIGKILL);
    std::thread::sleep(Duration::from_secs(2));
    let _b2 = Bridge::start(&w, "gap2", &args);
    let t0 = Instant::now();
    let (so, se) = finish(rec);
    assert!(t0.elapsed() < Duration::from_secs(60));
    let sum: serde_json::Value = serde_json::from_str(so.trim()).unwrap();
    assert_eq!(sum["samples"], 800, "{sum}");
    let gaps = sum["gaps"].as_array().unwrap();
    assert!(!gaps.is_empty(), "{sum}");
    assert!(sum["lost_ticks"].as_u64().unwrap() >= 100, "{sum}");
    assert!(
        se.contains("WARN") && se.contains("gone"),
        "said on stderr: {se}"
    );
    assert!(se.contains("after a gap of"), "{se}");
    assert!(d.is_running());
    assert!(
        !d.log_text().contains("WARN"),
        "the daemon never noticed: {}",
        d.log_text()
    );
}

#[test]
fn bad_input_is_refused_clearly() {
    let w = World::new("zenohbad");
    let fail = |args: &[&str], want: &str| {
        let out = w.poise().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
    };
    fail(&["zenoh", "--robot", "a*"], "--robot \"a*\"");
    fail(&["zenoh", "--robot", "lab/1"], "'/' separates");
    fail(
        &["zenoh", "--robot", "r", "--listen", "nonsense"],
        "--listen nonsense",
    );
    let dead = endpoint(free_port());
    fail(
        &["watch", "--remote", &dead, "--robot", "r"],
        "cannot open a Zenoh session",
    );
    fail(&["status", "--remote", &dead], &dead);
    fail(
        &["watch", "--remote", "tcp/127.0.0.1:1", "--robot", "*"],
        "watch shows one robot",
    );
    fail(
        &[
            "record",
            "--remote",
            &dead,
            "--robot",
            "*",
            "--out",
            w.path("x.csv").to_str().unwrap(),
        ],
        "--out must be a directory",
    );
    // A bridge whose router is not there.
    let _d = daemon(&w);
    fail(
        &["zenoh", "--robot", "r", "--connect", &dead],
        "cannot open a Zenoh session",
    );
}
