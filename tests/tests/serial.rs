//! `poised` driving the emulated robot (`poise fakebot`) through a pseudo-terminal with the
//! serial driver: each controller plugin balances for a minute of real time with the
//! published estimate matching the emulator's true state; damaged, truncated, oversized
//! and replayed frames are counted and never accepted; a stalled robot disarms within
//! `stale_ticks`; a hung-up and reopened pty reconnects and stays disarmed.

use poise_ipc::StateSample;
use poise_ipc::state_flags as flags;
use poise_tests::{Daemon, World, read_samples};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

/// A running `poise fakebot`, killed when dropped.
struct Fakebot {
    child: Child,
    stdin: ChildStdin,
    /// Kept open: the fakebot prints the new path on `reopen`.
    _stdout: BufReader<std::process::ChildStdout>,
}

impl Fakebot {
    fn spawn(w: &World, seed: u64) -> Fakebot {
        let mut child = Command::new(poise_tests::bin_dir().join("poise"))
            .args([
                "fakebot",
                "--seed",
                &seed.to_string(),
                "--theta0-deg",
                "1.0",
            ])
            .arg("--link")
            .arg(w.path("robot"))
            .arg("--truth")
            .arg(w.path("truth.txt"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(w.path("fakebot.log")).unwrap())
            .spawn()
            .expect("spawn poise fakebot");
        let mut line = String::new();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        stdout.read_line(&mut line).unwrap();
        assert!(line.starts_with("pty /dev/"), "fakebot said {line:?}");
        let stdin = child.stdin.take().unwrap();
        Fakebot {
            child,
            stdin,
            _stdout: stdout,
        }
    }

    fn send(&mut self, cmd: &str) {
        writeln!(self.stdin, "{cmd}").expect("fakebot stdin");
        self.stdin.flush().unwrap();
    }

    /// `quit`, then wait for the exit: the truth file is flushed and whole only then.
    fn quit(&mut self) {
        self.send("quit");
        let t0 = Instant::now();
        while self.child.try_wait().expect("fakebot wait").is_none() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "fakebot did not quit"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Fakebot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serial_config(w: &World, paced: bool, stale_ticks: u32, controller: &str) -> String {
    format!(
        "[driver]\nkind = \"serial\"\npath = \"{}\"\npaced_by_frames = {paced}\nstale_ticks = {stale_ticks}\n{controller}",
        w.path("robot").display()
    )
}

fn status(w: &World) -> serde_json::Value {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    v
}

fn wait_for(what: &str, d: &Daemon, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < timeout,
            "timed out waiting for {what}:\n{}",
            d.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The emulator's truth: (monotonic send time [ns], x).
fn read_truth(p: &Path) -> Vec<(u64, [f64; 4])> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            (v.len() == 6).then(|| {
                let f = |i: usize| v[i].parse::<f64>().unwrap();
                (v[0].parse().unwrap(), [f(2), f(3), f(4), f(5)])
            })
        })
        .collect()
}

/// Estimate errors against the frame sent last before each sample: (rms θ [deg], rms φ
/// [rad], matched samples).
fn compare(samples: &[StateSample], truth: &[(u64, [f64; 4])]) -> (f64, f64, usize) {
    let (mut sq, mut n, mut phi_sq) = (0.0, 0usize, 0.0f64);
    for s in samples {
        let i = truth.partition_point(|(t, _)| *t <= s.time_ns);
        if i == 0 || i >= truth.len() {
            continue;
        }
        let x = truth[i - 1].1;
        sq += (s.x[1] - x[1]).powi(2);
        phi_sq += (s.x[0] - x[0]).powi(2);
        n += 1;
    }
    let m = n.max(1) as f64;
    ((sq / m).sqrt().to_degrees(), (phi_sq / m).sqrt(), n)
}

fn balance_run(plugin: &str, params: &str, paced: bool, seed: u64) -> String {
    let w = World::new(&format!("ser{plugin}"));
    let mut bot = Fakebot::spawn(&w, seed);
    let samples_path = w.path("s.bin");
    let ctl = format!("[controller]\nplugin = \"{plugin}\"\nparams = {{ {params} }}\n");
    let mut d = w.spawn_daemon(
        // 250 ms of silence before disarming: the test machine is shared and loaded (load
        // 8–10 on 2 cores), and a minute of real time on it sees scheduling gaps of up to
        // 100 ms. The stall test checks the 5-tick limit.
        &serial_config(&w, paced, 25, &ctl),
        &["--samples-out", samples_path.to_str().unwrap()],
    );
    w.wait_ready(&mut d);
    std::thread::sleep(Duration::from_secs(60));
    let st = status(&w);
    let st_ok = d.stop();
    bot.quit();
    assert!(
        st_ok.success(),
        "{plugin}: poised failed:\n{}",
        d.log_text()
    );
    let s = read_samples(&samples_path);
    let truth = read_truth(&w.path("truth.txt"));
    assert!(s.len() > 5000, "{plugin}: only {} samples", s.len());
    let serial = &st["serial"];
    assert_eq!(st["armed"], true, "{plugin}: {st}\n{}", d.log_text());
    let armed_from = s.iter().position(|x| x.has(flags::ARMED)).expect("armed");
    assert!(armed_from < 10, "{plugin}: armed only at tick {armed_from}");
    let disarmed = s[armed_from..]
        .iter()
        .filter(|x| !x.has(flags::ARMED))
        .count();
    assert_eq!(
        disarmed,
        0,
        "{plugin}: disarmed during the run\n{}",
        d.log_text()
    );
    let th = s[500..]
        .iter()
        .map(|x| x.x[1].abs().to_degrees())
        .fold(0.0, f64::max);
    let (rms_deg, phi_err, n) = compare(&s, &truth);
    assert!(n > 5000, "{n} matched samples");
    // θ: the complementary filter's error (gyro noise, wheel acceleration on the
    // accelerometer) plus at most one frame of motion between send and tick.
    assert!(rms_deg < 0.5, "{plugin}: rms θ error {rms_deg:.3}°");
    // φ: half a count of quantization plus, at times, a frame of wheel motion.
    assert!(
        phi_err < 0.5 / 161.0 + 0.01,
        "{plugin}: rms φ error {phi_err:.4} rad"
    );
    assert!(th < 8.0, "{plugin}: |θ| reached {th:.2}°");
    assert_eq!(serial["crc_errors"], 0, "{serial}");
    assert_eq!(serial["framing_errors"], 0, "{serial}");
    assert!(serial["frames_ok"].as_u64().unwrap() > 5000, "{serial}");
    format!(
        "{plugin} (paced {paced}): max|θ| {th:.2}°, rms θ error {rms_deg:.3}°, rms φ error {phi_err:.4} rad, serial {serial}"
    )
}

#[test]
fn each_plugin_balances_the_emulated_robot_through_the_pty_for_a_minute() {
    let runs = [
        ("lqr", "cost_factor = 4.0", true, 21),
        ("bessel", "ts = 0.6", false, 22),
        ("itae", "ts = 1.0", true, 23),
    ];
    let handles: Vec<_> = runs
        .into_iter()
        .map(|(p, params, paced, seed)| {
            std::thread::spawn(move || balance_run(p, params, paced, seed))
        })
        .collect();
    for h in handles {
        let line = h.join().expect("a balance run failed");
        eprintln!("{line}");
    }
}

#[test]
fn damaged_and_replayed_frames_are_counted_never_accepted() {
    let w = World::new("serfaults");
    let mut bot = Fakebot::spawn(&w, 31);
    let samples_path = w.path("s.bin");
    let mut d = w.spawn_daemon(
        // Counting is the point here; stale detection is the stall test's (see above).
        &serial_config(&w, true, 25, ""),
        &["--samples-out", samples_path.to_str().unwrap()],
    );
    w.wait_ready(&mut d);
    wait_for("armed", &d, Duration::from_secs(10), || {
        status(&w)["armed"] == true
    });
    let before = status(&w)["serial"].clone();
    // Faults one frame at a time, 100 ms apart, so no run of lost frames reaches the stale
    // limit: the robot keeps balancing through all of them.
    let kinds = [
        "garbage", "bitflip", "truncate", "oversize", "badcrc", "replay",
    ];
    let rounds = 10;
    for _ in 0..rounds {
        for k in kinds {
            bot.send(&format!("{k} 1"));
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    let st = status(&w);
    let s = &st["serial"];
    let delta = |key: &str| s[key].as_u64().unwrap() - before[key].as_u64().unwrap();
    eprintln!("after faults: {s}");
    assert_eq!(st["armed"], true, "{st}\n{}", d.log_text());
    // badcrc frames are CRC errors; truncated and oversized ones framing errors; a bit flip
    // is either; garbage bursts add framing/CRC errors of their own.
    assert!(delta("crc_errors") >= rounds, "{s}");
    assert!(delta("framing_errors") >= 2 * rounds, "{s}");
    assert!(
        delta("crc_errors") + delta("framing_errors") >= 5 * rounds,
        "{s}"
    );
    // Every replayed frame refused. Each round destroys four frames; destroyed frames that
    // arrive back to back (a loaded machine delays the emulator) make one gap, so at least
    // two gaps a round, not always four.
    assert_eq!(delta("replays"), rounds, "{s}");
    assert!(delta("seq_gaps") >= 2 * rounds, "{s}");
    assert_eq!(s["stale"], false);
    d.stop();
    let samples = read_samples(&samples_path);
    assert!(samples.iter().all(|x| x.x.iter().all(|v| v.is_finite())));
    let th = samples
        .iter()
        .filter(|x| x.has(flags::ARMED))
        .map(|x| x.x[1].abs().to_degrees())
        .fold(0.0, f64::max);
    assert!(th < 8.0, "|θ| reached {th:.2}° under faults");
}

#[test]
fn a_stall_disarms_within_stale_ticks_and_a_reopened_pty_reconnects_disarmed() {
    let w = World::new("serstall");
    let mut bot = Fakebot::spawn(&w, 41);
    let samples_path = w.path("s.bin");
    let mut d = w.spawn_daemon(
        &serial_config(&w, false, 5, ""),
        &["--samples-out", samples_path.to_str().unwrap()],
    );
    w.wait_ready(&mut d);
    wait_for("armed", &d, Duration::from_secs(10), || {
        status(&w)["armed"] == true
    });
    std::thread::sleep(Duration::from_millis(500));
    bot.send("stall 400");
    wait_for("disarm on stale", &d, Duration::from_secs(5), || {
        status(&w)["armed"] == false
    });
    std::thread::sleep(Duration::from_millis(600));
    let st = status(&w);
    assert_eq!(st["armed"], false, "stays disarmed after the stall: {st}");
    assert_eq!(st["serial"]["stale"], false, "frames flow again: {st}");
    assert!(st["serial"]["stale_events"].as_u64().unwrap() >= 1);

    // Pull the cable: the pty hangs up; the daemon keeps running, disarmed.
    bot.send("upright");
    bot.send("close");
    wait_for("disconnect", &d, Duration::from_secs(5), || {
        status(&w)["serial"]["connected"] == false
    });
    assert!(d.is_running());
    // No frames for stale_ticks: arming is refused, and the reply says why (the last
    // frame's θ is not the reason: the daemon cannot know it any more).
    wait_for(
        "stale after the hang-up",
        &d,
        Duration::from_secs(5),
        || status(&w)["serial"]["stale"] == true,
    );
    let (ok, v) = w.poise_json(&["arm"]);
    assert!(!ok, "armed with no sensor: {v}");
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains("arm refused") && e.contains("the sensor is stale"),
        "{e}\n{}\n{}",
        status(&w),
        d.log_text()
    );
    let frames_before = status(&w)["serial"]["frames_ok"].as_u64().unwrap();
    bot.send("reopen");
    wait_for("reconnect", &d, Duration::from_secs(10), || {
        let s = status(&w)["serial"].clone();
        s["connected"] == true
            && s["reconnects"].as_u64().unwrap() >= 1
            && s["frames_ok"].as_u64().unwrap() > frames_before + 20
    });
    let st = status(&w);
    assert_eq!(
        st["armed"], false,
        "reconnected but must stay disarmed: {st}"
    );
    // And it can be armed again once upright.
    bot.send("upright");
    std::thread::sleep(Duration::from_millis(100));
    let (ok, v) = w.poise_json(&["arm"]);
    assert!(ok, "arm after reconnect: {v}");
    d.stop();

    // The stall in the samples: the estimate froze (no new frame) and the supervisor
    // disarmed at the tick the age reached stale_ticks = 5.
    let s = read_samples(&samples_path);
    let first_disarm = s
        .windows(2)
        .position(|p| p[0].has(flags::ARMED) && !p[1].has(flags::ARMED))
        .expect("a disarm")
        + 1;
    assert!(s[first_disarm].has(flags::STALE_SENSOR));
    let frozen = s[..=first_disarm]
        .iter()
        .rev()
        .take_while(|x| x.x == s[first_disarm].x)
        .count();
    // The frame read fresh plus 5 ticks of age: 6 identical estimates at most.
    assert!(
        (5..=6).contains(&frozen),
        "disarmed after {frozen} ticks of a frozen estimate"
    );
}

#[test]
fn bench_serial_prints_paced_and_free_running_latencies_as_json() {
    let out = Command::new(poise_tests::bin_dir().join("poise"))
        .args(["--json", "bench", "serial", "--seconds", "1.5"])
        .output()
        .expect("run poise bench serial");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = poise_tests::parse_json(&out);
    assert_eq!(v["seconds"].as_f64(), Some(1.5), "{v}");
    for (mode, paced) in [("paced", true), ("free_running", false)] {
        let m = &v[mode];
        assert_eq!(m["paced_by_frames"], paced, "{v}");
        assert!(m["commands"].as_u64().unwrap() > 0, "{v}");
        assert!(m["window"].as_u64().unwrap() > 0, "{v}");
        for k in ["p50_us", "p99_us", "max_us", "mean_us"] {
            assert!(m[k].as_f64().unwrap() >= 0.0, "{mode}.{k}: {v}");
        }
        assert!(m["p50_us"].as_f64() <= m["p99_us"].as_f64(), "{v}");
        assert!(m["p99_us"].as_f64() <= m["max_us"].as_f64(), "{v}");
    }
}

#[test]
fn autotune_runs_end_to_end_on_the_emulated_robot_over_the_pty() {
    let w = World::new("serat");
    let _bot = Fakebot::spawn(&w, 11);
    let mut d = w.spawn_daemon(
        &serial_config(&w, true, 25, "[controller]\nplugin = \"lqr\"\n"),
        &[],
    );
    w.wait_ready(&mut d);
    let k0 = status(&w)["k"].clone();
    let out = w
        .poise()
        .args(["--json", "autotune", "--target", "lqr:4", "--rounds", "1"])
        .output()
        .expect("run poise autotune");
    let v = poise_tests::parse_json(&out);
    assert!(out.status.success(), "{v}\n{}", d.log_text());
    eprintln!("autotune over the pty: {v}");
    assert_eq!(v["falls"], 0, "{v}");
    assert_eq!(v["k0"], k0, "{v}");
    let rounds = v["rounds"].as_array().expect("rounds");
    assert_eq!(rounds.len(), 1, "{v}");
    let r = &rounds[0];
    assert!(
        ["kept", "reverted", "refused"].contains(&r["verdict"].as_str().unwrap()),
        "{r}"
    );
    assert!(!r["reason"].as_str().unwrap().is_empty(), "{r}");
    // The baseline ran through the serial link, in real time.
    assert!(r["phase_s"]["baseline"].as_f64().unwrap() >= 5.9, "{r}");
    let st = status(&w);
    assert_eq!(st["armed"], true, "still balancing: {st}");
    assert!(st["excitation"].is_null() && st["lease"].is_null(), "{st}");
    assert_eq!(
        st["k"], v["final_k"],
        "the daemon runs what autotune reports: {st}"
    );
    assert_eq!(st["serial"]["crc_errors"], 0, "{st}");
}
