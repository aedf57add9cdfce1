//! `poise record` against a real-time `poised`: every tick reaches the file with no gap,
//! gain swaps show at the tick they took effect, the CSV equals what was published (the
//! daemon's own raw sample file), the MCAP file reads back through the `mcap` crate with
//! its schemas, and a recording stopped with SIGTERM is complete.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_ipc::{StateSample, state_flags};
use poise_tests::{World, parse_json, read_samples};
use std::collections::HashMap;
use std::process::{Child, Stdio};
use std::time::Duration;

fn spawn_recorder(w: &World, out: &str, args: &[&str]) -> Child {
    w.poise()
        .args(["--json", "record", "--out"])
        .arg(w.path(out))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn poise record")
}

fn finish(c: Child) -> serde_json::Value {
    let out = c.wait_with_output().expect("wait poise record");
    assert!(
        out.status.success(),
        "poise record failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    parse_json(&out)
}

fn sigterm(c: &Child) {
    let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
}

/// The CSV rows as (sample, k), parsed here independently of the tool.
fn read_csv(path: &std::path::Path) -> Vec<(StateSample, [f64; 4])> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        head[..8],
        [
            "millis",
            "phi",
            "theta",
            "phi_dot",
            "theta_dot",
            "ua",
            "ref",
            "tag"
        ],
        "the firmware's column order first"
    );
    let col: HashMap<&str, usize> = head.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), head.len(), "short line: {l}");
            let g = |n: &str| -> f64 { f[col[n]].parse().unwrap() };
            let u = |n: &str| -> u64 { f[col[n]].parse().unwrap() };
            let s = StateSample {
                tick: u("tick"),
                time_ns: u("time_ns"),
                x: [g("phi"), g("theta"), g("phi_dot"), g("theta_dot")],
                x_true: [
                    g("phi_true"),
                    g("theta_true"),
                    g("phi_dot_true"),
                    g("theta_dot_true"),
                ],
                r_rad: g("ref"),
                u_v: g("ua"),
                u_raw_v: g("u_raw_v"),
                gain_id: u("gain_id"),
                controller_id: u("controller_id") as u32,
                flags: u("flags") as u32,
                wake_latency_ns: f[col["wake_latency_ns"]].parse().unwrap(),
                compute_ns: u("compute_ns") as u32,
                _pad0: 0,
                excitation_v: g("excitation_v"),
                enc_counts: [
                    f[col["enc_left_counts"]].parse().unwrap(),
                    f[col["enc_right_counts"]].parse().unwrap(),
                ],
                gyro_radps: g("gyro_radps"),
                accel_lsb: [
                    f[col["accel_x_lsb"]].parse().unwrap(),
                    f[col["accel_z_lsb"]].parse().unwrap(),
                ],
                board_time_us: u("board_time_us") as u32,
                u_fb_v: g("u_fb_v"),
                x_int: g("x_int"),
            };
            assert_eq!(g("millis"), s.time_ns as f64 / 1e6);
            (s, [g("k1"), g("k2"), g("k3"), g("k4")])
        })
        .collect()
}

fn assert_contiguous(s: &[StateSample]) {
    for w in s.windows(2) {
        assert_eq!(w[1].tick, w[0].tick + 1, "gap after tick {}", w[0].tick);
    }
}

fn same(a: &StateSample, b: &StateSample) -> bool {
    let f = |s: &StateSample| {
        let mut v: Vec<u64> = s.x.iter().chain(&s.x_true).map(|x| x.to_bits()).collect();
        v.extend([s.r_rad, s.u_v, s.u_raw_v, s.excitation_v].map(f64::to_bits));
        v.extend([
            s.tick,
            s.time_ns,
            s.gain_id,
            s.controller_id as u64,
            s.flags as u64,
        ]);
        v.extend([s.wake_latency_ns as u64, s.compute_ns as u64]);
        v.extend(s.enc_counts.map(|c| c as u64));
        v.extend(s.accel_lsb.map(|a| a as u64));
        v.extend([s.gyro_radps.to_bits(), s.board_time_us as u64]);
        v
    };
    f(a) == f(b)
}

/// The LQR gain for cost factor `r`, as `poise tune lqr` designs it.
fn lqr_gain(w: &World, r: f64) -> Vec<f64> {
    let (ok, v) = w.poise_json(&["tune", "lqr", "--r", &r.to_string()]);
    assert!(ok, "{v}");
    v["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn sixty_seconds_of_a_realtime_run_with_gain_swaps() {
    let w = World::new("record60");
    let raw = w.path("raw.bin");
    let mut d = w.spawn_daemon(
        "[sim]\nplant = \"nonlinear\"\n",
        &["--samples-out", raw.to_str().unwrap()],
    );
    w.wait_ready(&mut d);
    let csv = spawn_recorder(&w, "run.csv", &["--duration", "60"]);
    let mcap = spawn_recorder(&w, "run.mcap", &["--duration", "60"]);
    // Two more that are stopped by SIGTERM partway.
    let csv_t = spawn_recorder(&w, "term.csv", &[]);
    let mcap_t = spawn_recorder(&w, "term.mcap", &[]);
    std::thread::sleep(Duration::from_secs(3));

    let gains: Vec<Vec<f64>> = [3.0, 5.0, 4.0, 6.0, 3.5]
        .iter()
        .map(|&r| lqr_gain(&w, r))
        .collect();
    let mut applied = Vec::new();
    for (i, k) in gains.iter().enumerate() {
        let mut args = vec!["gains".to_string(), "set".to_string()];
        args.extend(k.iter().map(|v| v.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, v) = w.poise_json(&args);
        assert!(ok, "gains set: {v}");
        applied.push((
            v["applied_tick"].as_u64().unwrap(),
            v["gain_id"].as_u64().unwrap(),
            k.clone(),
        ));
        if i == 1 {
            sigterm(&csv_t);
            sigterm(&mcap_t);
        }
        std::thread::sleep(Duration::from_secs(8));
    }
    let csv_sum = finish(csv);
    let mcap_sum = finish(mcap);
    let term_csv_sum = finish(csv_t);
    let term_mcap_sum = finish(mcap_t);
    d.stop();
    let published = read_samples(&raw);
    let by_tick: HashMap<u64, &StateSample> = published.iter().map(|s| (s.tick, s)).collect();

    for sum in [&csv_sum, &mcap_sum] {
        assert_eq!(sum["samples"], 6000, "{sum}");
        assert_eq!(sum["lost_ticks"], 0, "{sum}");
        assert_eq!(sum["gaps"].as_array().unwrap().len(), 0, "{sum}");
        let changes: Vec<(u64, u64)> = sum["gain_changes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c["tick"].as_u64().unwrap(), c["gain_id"].as_u64().unwrap()))
            .collect();
        let want: Vec<(u64, u64)> = applied.iter().map(|a| (a.0, a.1)).collect();
        assert_eq!(changes, want, "{sum}");
    }

    // The CSV: contiguous, equal to the published samples, every swap at its tick.
    let rows = read_csv(&w.path("run.csv"));
    assert_eq!(rows.len(), 6000);
    let samples: Vec<StateSample> = rows.iter().map(|r| r.0).collect();
    assert_contiguous(&samples);
    for (s, _) in &rows {
        assert!(same(s, by_tick[&s.tick]), "tick {} differs", s.tick);
    }
    for (tick, gain_id, k) in &applied {
        let i = rows
            .iter()
            .position(|r| r.0.tick == *tick)
            .expect("swap inside");
        let (s, ks) = &rows[i];
        assert_eq!(s.gain_id, *gain_id);
        assert!(s.has(state_flags::GAINS_CHANGED));
        assert_ne!(rows[i - 1].0.gain_id, *gain_id);
        assert_eq!(ks.to_vec(), *k, "K columns at tick {tick}");
    }

    // The MCAP file, through the mcap crate: three channels with JSON schemas.
    let bytes = std::fs::read(w.path("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let mut topics: Vec<(String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("schema");
            let schema: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
            assert!(schema["properties"].is_object(), "{schema}");
            (c.topic.clone(), s.name.clone(), s.encoding.clone())
        })
        .collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            (
                "/poise/gains".into(),
                "poise.GainSet".into(),
                "jsonschema".into()
            ),
            (
                "/poise/state".into(),
                "poise.StateSample".into(),
                "jsonschema".into()
            ),
            (
                "/poise/stats".into(),
                "poise.LoopStats".into(),
                "jsonschema".into()
            ),
        ]
    );
    let mut states = Vec::new();
    let mut gain_msgs = Vec::new();
    let mut stats = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match m.channel.topic.as_str() {
            "/poise/state" => states.push(v),
            "/poise/gains" => gain_msgs.push(v),
            "/poise/stats" => stats += 1,
            t => panic!("unexpected topic {t}"),
        }
    }
    assert_eq!(states.len(), 6000);
    for v in &states {
        let tick = v["tick"].as_u64().unwrap();
        let p = by_tick[&tick];
        assert_eq!(v["phi_rad"].as_f64().unwrap(), p.x[0]);
        assert_eq!(v["theta_dot_radps"].as_f64().unwrap(), p.x[3]);
        assert_eq!(v["u_v"].as_f64().unwrap(), p.u_v);
        assert_eq!(v["gain_id"].as_u64().unwrap(), p.gain_id);
        assert_eq!(v["flags"].as_u64().unwrap(), p.flags as u64);
        // The raw measurement travels with x̂.
        assert_eq!(
            v["enc_left_counts"].as_i64().unwrap(),
            p.enc_counts[0] as i64
        );
        assert_eq!(v["gyro_radps"].as_f64().unwrap(), p.gyro_radps);
        assert_eq!(v["accel_z_lsb"].as_i64().unwrap(), p.accel_lsb[1] as i64);
        assert_eq!(v["board_time_us"].as_u64().unwrap(), p.board_time_us as u64);
    }
    let msg_ticks: Vec<u64> = gain_msgs
        .iter()
        .map(|g| g["applied_tick"].as_u64().unwrap())
        .collect();
    for (tick, _, _) in &applied {
        assert!(msg_ticks.contains(tick), "{msg_ticks:?} lacks {tick}");
    }
    assert!(stats >= 50, "{stats} stats messages in 60 s");

    // Stopped by SIGTERM: ended by the signal, and the files are complete and readable.
    for sum in [&term_csv_sum, &term_mcap_sum] {
        assert_eq!(sum["ended_by"], "signal", "{sum}");
        assert_eq!(sum["lost_ticks"], 0, "{sum}");
    }
    let rows = read_csv(&w.path("term.csv"));
    assert_eq!(rows.len() as u64, term_csv_sum["samples"].as_u64().unwrap());
    assert!(rows.len() > 500, "{} rows", rows.len());
    let bytes = std::fs::read(w.path("term.mcap")).unwrap();
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "no summary: not finished"
    );
    let n = mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().channel.topic == "/poise/state")
        .count();
    assert_eq!(n as u64, term_mcap_sum["samples"].as_u64().unwrap());
}

#[test]
fn the_recorder_says_what_is_wrong() {
    let w = World::new("recbad");
    for (args, want) in [
        (
            vec!["record", "--out", "/nonexistent/dir/x.csv", "--wait", "0.2"],
            "cannot create",
        ),
        (
            vec!["record", "--out", "x.csv", "--format", "xml"],
            "--format xml",
        ),
        (
            vec!["record", "--out", "x.csv", "--duration", "0"],
            "--duration",
        ),
    ] {
        let out = w
            .poise()
            .args(&args)
            .current_dir(w.dir.path())
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
    // No daemon: a clear message after --wait.
    let out = w
        .poise()
        .args(["record", "--wait", "0.3", "--out"])
        .arg(w.path("y.csv"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is poised running"), "{err}");
}
