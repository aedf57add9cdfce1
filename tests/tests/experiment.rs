//! `poise experiment` against a running, real-time `poised` (not the embedded lockstep
//! daemon), and the `poise bench` commands, which must run and print their figures. The
//! benchmark figures themselves are never asserted against a deadline: only that they are
//! there, consistent with each other, and counted right.

use poise_tests::{World, parse_json};
use serde_json::Value;
use std::collections::HashMap;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The CSV's rows as column name → values.
fn columns(path: &std::path::Path) -> HashMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let mut cols: HashMap<String, Vec<f64>> = head.iter().map(|h| (h.clone(), vec![])).collect();
    for l in lines {
        for (h, f) in head.iter().zip(l.split(',')) {
            cols.get_mut(h).unwrap().push(f.parse().unwrap_or(f64::NAN));
        }
    }
    cols
}

#[test]
fn an_experiment_on_the_running_daemon_switches_its_controller_and_records_the_scenario() {
    let w = World::new("explive");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let out = w.path("live.csv");
    let (ok, v) = w.poise_json(&[
        "experiment",
        "--controller",
        "bessel",
        "--param",
        "ts=0.6",
        "--duration",
        "12",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{v}\n{}", d.log_text());
    assert_eq!(v["fell"], false, "{v}");
    // 12 s at 100 Hz, first to last sample: 1201 samples, fewer by the slots a loaded
    // machine made the loop miss (skipped, not burst: see run_realtime).
    let n = v["samples"].as_u64().unwrap();
    assert!((1000..=1203).contains(&n), "{v}");
    for key in [
        "u_mean_abs_v",
        "phi_err_mean_abs_deg",
        "phi_std_deg",
        "theta_rms_deg",
    ] {
        let x = v[key].as_f64().unwrap();
        assert!(x.is_finite() && x >= 0.0, "{key}: {v}");
    }

    // The daemon now runs the Bessel design for t_s = 0.6, the gain the model gives.
    let (ok, want) = w.poise_json(&["tune", "bessel", "--ts", "0.6"]);
    assert!(ok, "{want}");
    let (k, k_want) = (floats(&v["k"]), floats(&want["k"]));
    assert_eq!(k.len(), 4);
    for (g, e) in k.iter().zip(&k_want) {
        assert!((g - e).abs() <= 1e-9 * e.abs(), "K {k:?} vs {k_want:?}");
    }
    let (ok, st) = w.poise_json(&["status"]);
    assert!(ok, "{st}");
    assert_eq!(st["controller"], "bessel", "{st}");

    // The recording: consecutive ticks, that gain in every row, the thesis-tracking
    // reference started with the experiment: r = 0 for 10 s, then the 2.5 rad/s ramp.
    let c = columns(&out);
    // Every sample received is kept; the metrics are over the first 12 s of them.
    let rows = c["tick"].len() as u64;
    assert!(
        (n..=n + 2).contains(&rows),
        "{rows} rows, {n} in the metrics"
    );
    assert!(c["tick"].windows(2).all(|p| p[1] == p[0] + 1.0), "a gap");
    for (i, name) in ["k1", "k2", "k3", "k4"].iter().enumerate() {
        assert!(c[*name].iter().all(|x| *x == k[i]), "{name}");
    }
    // The scenario's clock is the tick count (a slot a loaded machine skipped is not loop
    // time), so the expected r is read off the tick column, not the wall clock.
    let k0 = c["tick"][0];
    for (k, r) in c["tick"].iter().zip(&c["ref"]) {
        let s = (k - k0) * 0.01;
        let want = if s <= 10.0 { 0.0 } else { 2.5 * (s - 10.0) };
        // One tick of slack at the corner: the scenario's clock is the tick's.
        assert!(
            (r - want).abs() <= 2.5 * 0.011,
            "r({s} s) = {r}, expected {want}"
        );
    }
    assert!(c["ref"].last().unwrap() > &4.0, "the ramp ran");
    // The robot follows: by the end the wheels are under way towards r.
    assert!(c["phi"].last().unwrap() > &1.0, "{:?}", c["phi"].last());

    // The simulation of a running daemon is its config's: those options need --lockstep.
    for flag in [
        "--noise-deg",
        "--excite-v",
        "--seed",
        "--plant",
        "--estimate",
        "--pitch-offset-deg",
        "--process-noise-deg",
    ] {
        let o = w
            .poise()
            .args(["experiment", "--controller", "lqr", flag, "1"])
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(flag) && err.contains("--lockstep"), "{err}");
    }
    assert!(d.stop().success());

    // No daemon: a clear error, not a hang.
    let o = w
        .poise()
        .args(["experiment", "--controller", "bessel", "--duration", "1"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no daemon publishes it"), "{err}");
}

#[test]
fn bench_experiment_times_lockstep_runs() {
    let w = World::new("benchexp");
    let (ok, v) = w.poise_json(&["bench", "experiment", "--runs", "3", "--seconds", "2"]);
    assert!(ok, "{v}");
    assert_eq!(v["robot_time_s"], 2.0);
    assert_eq!(v["runs"], 3);
    let (lo, med, hi) = (
        v["min_wall_s"].as_f64().unwrap(),
        v["median_wall_s"].as_f64().unwrap(),
        v["max_wall_s"].as_f64().unwrap(),
    );
    assert!(0.0 < lo && lo <= med && med <= hi, "{v}");
    let speedup = v["speedup"].as_f64().unwrap();
    assert!((speedup - 2.0 / med).abs() < 1e-9 * speedup, "{v}");
    eprintln!("2 s of robot time: median {med:.3} s wall, {speedup:.0}× real time");
}

#[test]
fn bench_record_counts_every_tick_and_the_recorders_cpu() {
    let w = World::new("benchrec");
    let out = w
        .poise()
        .args([
            "--json",
            "bench",
            "record",
            "--seconds",
            "2",
            "--rates",
            "100,500",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = parse_json(&out);
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    let mut lossless = None;
    for (r, rate) in runs.iter().zip([100.0, 500.0]) {
        assert_eq!(r["rate_hz"], rate);
        let (samples, lost) = (
            r["samples"].as_u64().unwrap(),
            r["lost_ticks"].as_u64().unwrap(),
        );
        // `--ticks rate × seconds`: what was not received was counted as lost.
        assert_eq!(samples + lost, (rate * 2.0) as u64, "{r}");
        let cpu = r["cpu_percent_of_a_core"].as_f64().unwrap();
        assert!(cpu > 0.0 && cpu < 100.0, "{r}");
        let (cpu_s, wall_s) = (r["cpu_s"].as_f64().unwrap(), r["wall_s"].as_f64().unwrap());
        assert!((cpu - 100.0 * cpu_s / wall_s).abs() < 1e-9, "{r}");
        if lost == 0 {
            lossless = Some(rate);
        }
        eprintln!("{rate} Hz: {samples} samples, {lost} lost, recorder {cpu:.2} % of a core");
    }
    assert_eq!(v["highest_lossless_rate_hz"].as_f64(), lossless, "{v}");
}

#[test]
fn bench_loop_reports_the_wake_latency() {
    let w = World::new("benchloop");
    let (ok, v) = w.poise_json(&["bench", "loop", "--seconds", "2", "--no-cyclictest"]);
    assert!(ok, "{v}");
    let p = &v["poise"];
    // Ticks 1…200 have a wake-up (the first tick starts the clock).
    let n = p["samples"].as_u64().unwrap();
    assert!((199..=200).contains(&n), "{v}");
    let f = |k: &str| p[k].as_f64().unwrap();
    assert!(0.0 < f("p50_us") && f("p50_us") <= f("p99_us"), "{v}");
    assert!(
        f("p99_us") <= f("p999_us") && f("p999_us") <= f("max_us"),
        "{v}"
    );
    assert!(p["overruns"].as_u64().is_some(), "{v}");
    assert!(v["cyclictest"].is_null(), "{v}");
}
