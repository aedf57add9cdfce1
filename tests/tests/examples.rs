//! The runnable examples of `examples/`, each against a test daemon of its own: the Rust
//! and Python subscribers print samples of `state`, the Python `ctypes` mirror of
//! `StateSample` has poise-ipc's layout, the C plugin built with `cc` balances the
//! simulated robot in lockstep, and the Python sweep script applies its optimum to a
//! running daemon. The Python tests skip, saying why, only when `python3` (or, for the
//! subscriber, the iceoryx2 wheel) is missing; `.ci/run` installs both.

use poise_ipc::{StateSample, state_flags as flags};
use poise_tests::{World, bin_dir, max_abs_theta_deg, read_samples};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

/// `python3 -c CODE` succeeds.
fn python_has(code: &str) -> bool {
    Command::new("python3")
        .args(["-c", code])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Whether python3 (and every module of `modules`) is there; if not, say what is missing.
fn python_or_skip(test: &str, modules: &[&str]) -> bool {
    if !python_has("pass") {
        eprintln!("SKIPPED {test}: python3 is not installed");
        return false;
    }
    for m in modules {
        if !python_has(&format!("import {m}")) {
            eprintln!(
                "SKIPPED {test}: the Python module `{m}` is missing (pip install iceoryx2==0.10.0)"
            );
            return false;
        }
    }
    true
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The subscriber examples' CSV: a header, then one `tick,…` line per sample.
fn assert_samples(who: &str, out: &Output, count: usize) {
    let (stdout, stderr) = text(out);
    assert!(out.status.success(), "{who} failed: {stderr}\n{stdout}");
    let mut lines = stdout.lines();
    assert_eq!(
        lines.next(),
        Some("tick,time_ns,phi_rad,theta_rad,u_v,gain_id,armed"),
        "{who}: {stdout}"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), count, "{who}: {stdout}");
    let ticks: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    assert!(
        ticks.windows(2).all(|t| t[0] < t[1]),
        "{who}: ticks {ticks:?}"
    );
    for r in &rows {
        assert_eq!(r.len(), 7, "{who}: {r:?}");
        let theta: f64 = r[3].parse().unwrap();
        assert!(
            theta.abs() < 0.2,
            "{who}: the robot is not balancing: {r:?}"
        );
        assert_eq!(r[6], "true", "{who}: disarmed: {r:?}");
    }
}

#[test]
fn rust_subscriber_prints_samples_of_a_running_daemon() {
    let w = World::new("rustsub");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let out = Command::new(bin_dir().join("poise-example-subscriber"))
        .args([
            "--instance",
            &w.instance,
            "--count",
            "50",
            "--ipc-prefix",
            &w.prefix,
        ])
        .arg("--ipc-root")
        .arg(&w.root)
        .output()
        .expect("run poise-example-subscriber");
    assert_samples("rust-subscriber", &out, 50);
    d.stop();
}

#[test]
fn rust_control_sets_gains_sees_them_at_their_tick_and_reverts() {
    let w = World::new("rustctl");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let (_, before) = w.poise_json(&["status"]);
    let out = Command::new(bin_dir().join("poise-example-control"))
        .args(["--instance", &w.instance, "--ipc-prefix", &w.prefix])
        .arg("--ipc-root")
        .arg(&w.root)
        .args(["--k", "-0.25", "-5.25", "-0.0914", "-0.462"])
        .output()
        .expect("run poise-example-control");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    // "… applied at tick T; first sample with it: tick S": the sample of tick T is the
    // first computed with the new set.
    for (line, step) in lines[1..].iter().zip(["set:", "revert:"]) {
        assert!(line.starts_with(step), "{line}");
        let tick_after = |key: &str| -> u64 {
            let rest =
                &line[line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len()..];
            rest.split(|c: char| !c.is_ascii_digit())
                .next()
                .unwrap()
                .parse()
                .unwrap()
        };
        assert_eq!(
            tick_after("applied at tick "),
            tick_after("with it: tick "),
            "{line}"
        );
    }
    assert!(lines[1].contains("gain set "), "{text}");
    // Reverted: the daemon runs the gains it started with, under a newer set.
    let (_, after) = w.poise_json(&["status"]);
    assert_eq!(after["k"], before["k"], "{text}");
    assert!(
        after["gain_id"].as_u64() > before["gain_id"].as_u64(),
        "{after}"
    );
    d.stop();
}

#[test]
fn python_subscriber_prints_samples_of_a_running_daemon() {
    if !python_or_skip("python_subscriber", &["iceoryx2"]) {
        return;
    }
    let w = World::new("pysub");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let out = Command::new("python3")
        .arg(examples().join("python-subscriber/subscriber.py"))
        .args([
            "--instance",
            &w.instance,
            "--count",
            "20",
            "--ipc-prefix",
            &w.prefix,
        ])
        .arg("--ipc-root")
        .arg(&w.root)
        .output()
        .expect("run python3");
    assert_samples("python-subscriber", &out, 20);
    d.stop();
}

#[test]
fn python_ctypes_mirror_has_the_layout_of_state_sample() {
    if !python_or_skip("python_ctypes_mirror", &[]) {
        return;
    }
    let out = Command::new("python3")
        .arg(examples().join("python-subscriber/subscriber.py"))
        .arg("--layout")
        .output()
        .expect("run python3");
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("layout JSON");
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: `type_name` is unsafe only to implement; calling it reads a constant.
    let type_name = unsafe { <StateSample as ZeroCopySend>::type_name() };
    assert_eq!(v["type_name"], type_name);
    assert_eq!(v["size"], size_of::<StateSample>());
    assert_eq!(v["align"], align_of::<StateSample>());
    let rust = [
        ("tick", std::mem::offset_of!(StateSample, tick)),
        ("time_ns", std::mem::offset_of!(StateSample, time_ns)),
        ("x", std::mem::offset_of!(StateSample, x)),
        ("x_true", std::mem::offset_of!(StateSample, x_true)),
        ("r_rad", std::mem::offset_of!(StateSample, r_rad)),
        ("u_v", std::mem::offset_of!(StateSample, u_v)),
        ("u_raw_v", std::mem::offset_of!(StateSample, u_raw_v)),
        ("gain_id", std::mem::offset_of!(StateSample, gain_id)),
        (
            "controller_id",
            std::mem::offset_of!(StateSample, controller_id),
        ),
        ("flags", std::mem::offset_of!(StateSample, flags)),
        (
            "wake_latency_ns",
            std::mem::offset_of!(StateSample, wake_latency_ns),
        ),
        ("compute_ns", std::mem::offset_of!(StateSample, compute_ns)),
        ("_pad0", std::mem::offset_of!(StateSample, _pad0)),
        (
            "excitation_v",
            std::mem::offset_of!(StateSample, excitation_v),
        ),
        ("enc_counts", std::mem::offset_of!(StateSample, enc_counts)),
        ("gyro_radps", std::mem::offset_of!(StateSample, gyro_radps)),
        ("accel_lsb", std::mem::offset_of!(StateSample, accel_lsb)),
        (
            "board_time_us",
            std::mem::offset_of!(StateSample, board_time_us),
        ),
        ("u_fb_v", std::mem::offset_of!(StateSample, u_fb_v)),
        ("x_int", std::mem::offset_of!(StateSample, x_int)),
    ];
    let py = v["offsets"].as_object().expect("offsets");
    let names: Vec<&str> = py.keys().map(String::as_str).collect();
    let mut want: Vec<&str> = rust.iter().map(|(n, _)| *n).collect();
    let mut got = names.clone();
    want.sort_unstable();
    got.sort_unstable();
    assert_eq!(got, want, "the mirror's fields are StateSample's");
    for (name, offset) in rust {
        assert_eq!(py[name], offset, "offset of {name}");
    }
}

#[test]
fn c_plugin_balances_the_simulated_robot_in_lockstep() {
    let w = World::new("cplugin");
    let dir = w.path("plugins");
    std::fs::create_dir_all(&dir).unwrap();
    let lib = poise_plugin::testing::build_c_plugin(examples().join("c-plugin/balance.c"), &dir)
        .expect("cc builds the C plugin");
    assert!(
        lib.ends_with("libpoise_plugin_balance.so"),
        "{}",
        lib.display()
    );
    // The example's own config, with this world's instance and plugin directory.
    let shipped = std::fs::read_to_string(examples().join("c-plugin/poised.toml")).unwrap();
    assert!(shipped.contains("dir = \"examples/c-plugin\""), "{shipped}");
    let extra: String = shipped
        .lines()
        .filter(|l| !l.starts_with("instance"))
        .map(|l| {
            if l.starts_with("dir = ") {
                format!("dir = \"{}\"\n", dir.display())
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let samples = w.path("s.bin");
    let mut d = w.spawn_daemon(
        &extra,
        &[
            "--lockstep",
            "--duration",
            "30",
            "--samples-out",
            samples.to_str().unwrap(),
        ],
    );
    let st = d.wait(Duration::from_secs(120));
    let log = d.log_text();
    assert!(st.success(), "poised failed: {st}\n{log}");
    assert!(log.contains("controller balance"), "{log}");
    let s = read_samples(&samples);
    assert_eq!(s.len(), 3000, "{log}");
    assert!(
        s[1..].iter().all(|x| x.has(flags::ARMED)),
        "disarmed:\n{log}"
    );
    assert!(
        s.iter().all(|x| !x.has(flags::PLUGIN_FAULT)),
        "plugin fault:\n{log}"
    );
    let th = max_abs_theta_deg(&s, 500);
    assert!(th < 5.0, "|θ| reached {th:.2}° after settling");
}

#[test]
fn python_sweep_applies_its_optimum_to_a_running_daemon() {
    if !python_or_skip("python_sweep", &[]) {
        return;
    }
    let w = World::new("pysweep");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let out = Command::new("python3")
        .arg(examples().join("python-sweep/sweep.py"))
        .arg("--poise")
        .arg(bin_dir().join("poise"))
        .args([
            "--instance",
            &w.instance,
            "--vary",
            "ts=0.5:0.9:5",
            "--repeats",
            "2",
        ])
        .args(["--", "--noise-deg", "0.5"])
        .env("POISE_IPC_PREFIX", &w.prefix)
        .env("POISE_IPC_ROOT", &w.root)
        .output()
        .expect("run python3");
    let (stdout, stderr) = text(&out);
    assert!(
        out.status.success(),
        "sweep.py failed: {stderr}\n{stdout}\n{}",
        d.log_text()
    );
    // "sweep: 10 runs; optimum ts = 0.6 (…)"
    let ts: f64 = stdout
        .split("optimum ts = ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no optimum in: {stdout}"));
    assert!(stdout.contains("sweep: 10 runs"), "{stdout}");
    assert!(
        [0.5, 0.6, 0.7, 0.8, 0.9]
            .iter()
            .any(|v| (v - ts).abs() < 1e-9),
        "{ts}"
    );
    // The daemon runs the Bessel design for that t_s, the gain the model gives.
    let (ok, st) = w.poise_json(&["status"]);
    assert!(ok, "{st}");
    assert_eq!(st["controller"], "bessel", "{st}");
    let (ok, want) = w.poise_json(&["tune", "bessel", "--ts", &ts.to_string()]);
    assert!(ok, "{want}");
    let k = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (got, want) = (k(&st["k"]), k(&want["k"]));
    assert_eq!(got.len(), 4);
    for (g, e) in got.iter().zip(&want) {
        assert!((g - e).abs() <= 1e-9 * e.abs(), "K {got:?} vs {want:?}");
    }
    d.stop();
}
