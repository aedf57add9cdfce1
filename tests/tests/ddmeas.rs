//! `poise tune dd` on what the robot measures (issue 12, part 4), as processes: seeded
//! excited lockstep runs of Bessel t_s = 0.6 designed for Bessel t_s = 1 from the recorded
//! estimate, with and without `--smooth`; `--integral` (5 gains); the excitation flag on
//! data that only show the running controller, whatever the smoothing; the bad inputs.

use poise_tests::{World, balboa_log, parse_json};
use serde_json::Value;
use std::path::Path;
use std::process::Output;

/// The run: Bessel 0.6 tracking, 0.05° measurement noise, σ_v = 0.5 V excitation,
/// recorded to `out` (20 s: the design window is 5–15 s, T = 1 000), with `extra` options.
fn excited_run(w: &World, out: &Path, seed: u64, extra: &[&str]) {
    let seed = seed.to_string();
    let mut args = vec![
        "experiment",
        "--lockstep",
        "--controller",
        "bessel",
        "--param",
        "ts=0.6",
        "--scenario",
        "thesis-tracking",
        "--duration",
        "20",
        "--noise-deg",
        "0.05",
        "--excite-v",
        "0.5",
        "--seed",
        &seed,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (ok, v) = w.poise_json(&args);
    assert!(ok, "{v}");
    assert_eq!(v["fell"], false, "{v}");
}

fn tune_dd(w: &World, data: &Path, extra: &[&str]) -> Output {
    tune_dd_by(w, data, "sysid", extra)
}

fn tune_dd_by(w: &World, data: &Path, method: &str, extra: &[&str]) -> Output {
    w.poise()
        .args(["--json", "tune", "dd", "--data"])
        .arg(data)
        .args(["--method", method, "--poles", "bessel:1.0"])
        .args(extra)
        .output()
        .unwrap()
}

fn design(w: &World, data: &Path, extra: &[&str]) -> Value {
    let o = tune_dd(w, data, extra);
    assert!(
        o.status.success(),
        "{extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    parse_json(&o)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn the_default_estimator_meets_the_goal_and_smoothing_cures_most_of_the_raw_one() {
    let w = World::new("ddsmooth");
    let win = ["--window", "5:15"];
    let (mut kalman, mut plain, mut smooth, mut truth_i) = (vec![], vec![], vec![], vec![]);
    for seed in 1..=3 {
        // The default sensors and estimator (kalman), the default prefilter (motor).
        let out = w.path(&format!("k{seed}.csv"));
        excited_run(&w, &out, seed, &[]);
        let r = design(&w, &out, &win);
        assert_eq!(r["transitions"], 999, "{r}");
        assert_eq!(r["excitation"]["running_controller_only"], false, "{r}");
        assert_eq!(r["stable_on_model"], true, "{r}");
        kalman.push(r["mre"].as_f64().unwrap());
        // Integral action from the plant truth: 5 gains, 5 poles, the model's gain.
        let r = design(
            &w,
            &out,
            &[&win[..], &["--integral", "--state", "true"]].concat(),
        );
        assert_eq!(r["k"].as_array().unwrap().len(), 5, "{r}");
        assert_eq!(r["poles"].as_array().unwrap().len(), 5, "{r}");
        assert_eq!(r["k_model"].as_array().unwrap().len(), 5, "{r}");
        assert_eq!(r["integral"], true);
        assert_eq!(r["stable_on_model"], true, "{r}");
        truth_i.push(r["mre"].as_f64().unwrap());
        // The raw estimate (one-tick differences, gyro integration).
        let out = w.path(&format!("r{seed}.csv"));
        excited_run(&w, &out, seed, &["--estimator", "raw"]);
        let comp = ["--prefilter", "compensated"];
        let r = design(&w, &out, &[&win[..], &comp].concat());
        plain.push(r["mre"].as_f64().unwrap());
        let r = design(
            &w,
            &out,
            &[&win[..], &comp, &["--smooth", "sg:11"]].concat(),
        );
        assert_eq!(r["smooth"], "sg:11", "{r}");
        smooth.push(r["mre"].as_f64().unwrap());
    }
    eprintln!(
        "MRE kalman {kalman:?}; raw {plain:?}, raw sg:11 {smooth:?}; integral from truth {truth_i:?}"
    );
    // Issue 12's goal (median ≤ 0.1 over 10 seeds), here on 3; today's raw gave 3.5.
    assert!(median(kalman.clone()) <= 0.1, "{kalman:?}");
    // The backward-differenced estimate fails ...
    assert!(median(plain.clone()) > 1.0, "{plain:?}");
    // ... and the zero-phase fit takes most of that out (its own floor on noise-free data
    // is 0.1–0.3, see poise_control::smooth), every seed.
    for (s, p) in smooth.iter().zip(&plain) {
        assert!(*s < 0.5 * p, "{smooth:?} vs {plain:?}");
    }
    assert!(median(truth_i.clone()) < 0.04, "{truth_i:?}");
}

#[test]
fn reestimating_the_recorded_measurements_gives_the_same_quality_of_design() {
    let w = World::new("ddreest");
    let out = w.path("k.csv");
    excited_run(&w, &out, 2, &[]);
    let win = ["--window", "5:15"];
    let recorded = design(&w, &out, &win);
    let again = design(&w, &out, &[&win[..], &["--reestimate", "kalman"]].concat());
    assert_eq!(again["states"], "re-estimated by kalman", "{again}");
    // Not bit-equal: the recorded x̂ carries the run's 0.05° of measurement noise on top
    // of the filter; the re-estimate is the filter alone. Both meet the goal's bound.
    let (m0, m1) = (
        recorded["mre"].as_f64().unwrap(),
        again["mre"].as_f64().unwrap(),
    );
    assert!(
        m0 < 0.2 && m1 < 0.2 && (m0 - m1).abs() < 0.05,
        "{m0} vs {m1}"
    );
    // A Kalman filter on a model 10 % off: the design moves, and says against what.
    let wrong = design(
        &w,
        &out,
        &[
            &win[..],
            &["--reestimate", "kalman", "--kalman-model-error", "0.1"],
        ]
        .concat(),
    );
    assert!(wrong["mre_filter_model"].as_f64().unwrap() > 0.0, "{wrong}");
    assert_ne!(wrong["k"], recorded["k"]);
}

#[test]
fn data_of_the_running_controller_are_flagged_smoothed_or_not() {
    let w = World::new("ddquiet");
    let out = w.path("quiet.csv");
    let (ok, v) = w.poise_json(&[
        "experiment",
        "--lockstep",
        "--controller",
        "bessel",
        "--param",
        "ts=0.6",
        "--scenario",
        "hold",
        "--duration",
        "12",
        "--noise-deg",
        "0.05",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{v}");
    let k_running: Vec<f64> = v["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for extra in [
        &[][..],
        &["--smooth", "sg:21"],
        &["--smooth", "sg-all:31:2"],
        &["--integral"],
        &["--integral", "--smooth", "sg:11"],
    ] {
        let args = [&["--window", "2:12"][..], extra].concat();
        let o = tune_dd(&w, &out, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("only show the running controller"),
            "{extra:?}: {err}"
        );
        let r = parse_json(&o);
        assert_eq!(
            r["excitation"]["running_controller_only"], true,
            "{extra:?}: {r}"
        );
        if !extra.contains(&"--integral") {
            // The gain is the running one, not a smoothed fit that looks excited.
            for (g, want) in r["k"].as_array().unwrap().iter().zip(&k_running) {
                let g = g.as_f64().unwrap();
                assert!((g - want).abs() < 1e-6 * want.abs(), "{extra:?}: {r}");
            }
        }
        let o = tune_dd(&w, &out, &[&args[..], &["--apply"]].concat());
        assert!(!o.status.success(), "{extra:?}");
    }
}

/// Issue 21: DD on measured data over any 10 s window. The free least squares (sysid,
/// place) swings with the window and the seed; the gray-box fit of the Balboa's six
/// physical numbers holds every window, on the same data.
#[test]
fn the_gray_box_fit_holds_every_10_s_window_where_free_least_squares_swings() {
    let w = World::new("ddgray");
    let (ok, v) = w.poise_json(&["bench", "dd", "--seeds", "3", "--seconds", "22"]);
    assert!(ok, "{v}");
    let windows = v["windows"].as_array().unwrap();
    assert_eq!(windows.len(), 6, "2–12 s … 12–22 s: {v}");
    let worst = |m: &str| v["worst_window_median"][m].as_f64().unwrap();
    for w in windows {
        for m in ["sysid", "place", "graybox"] {
            assert_eq!(w["mre"][m].as_array().unwrap().len(), 3, "{w}");
        }
        let g = w["mre_median"]["graybox"].as_f64().unwrap();
        assert!(g <= worst("graybox") && g > 0.0, "{w}");
    }
    // The goal, and what free least squares misses on the same windows.
    assert!(worst("graybox") <= 0.1, "{v}");
    assert!(worst("sysid") > 0.1, "{v}");
    assert!(worst("graybox") < 0.5 * worst("sysid"), "{v}");
    // One design by hand: the window on seed 3, as `tune dd` gives it.
    let out = w.path("s3.csv");
    excited_run(&w, &out, 3, &[]);
    let o = tune_dd_by(&w, &out, "graybox", &["--window", "2:12"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = parse_json(&o);
    assert_eq!(r["method"], "graybox", "{r}");
    assert_eq!(r["stable_on_model"], true, "{r}");
    assert!(r["mre"].as_f64().unwrap() <= 0.1, "{r}");
    let o = tune_dd_by(&w, &out, "graybox", &["--integral"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--method graybox: identifies the Balboa's 4 states"),
        "{e}"
    );
}

#[test]
fn bad_smoothing_integral_and_reestimation_requests_are_named() {
    let w = World::new("ddbad");
    let out = w.path("ex.csv");
    excited_run(&w, &out, 1, &[]);
    let log = balboa_log("itae_1.0_excited.txt");
    let cases: [(&Path, &[&str], &str); 7] = [
        (
            &out,
            &["--window", "5:5.2", "--smooth", "sg:31"],
            "--smooth \"sg:31\": the window of 31 samples is longer than the data (20 samples",
        ),
        (
            &out,
            &["--smooth", "sg:10"],
            "--smooth \"sg:10\": window 10: must be an odd",
        ),
        (
            &out,
            &["--smooth", "sg:11:11"],
            "--smooth \"sg:11:11\": order 11",
        ),
        (
            &out,
            &["--smooth", "box:5"],
            "--smooth \"box:5\": expected sg:WINDOW",
        ),
        (
            &log,
            &["--window", "5:30", "--integral"],
            "--integral needs the reference r(t) of one of our recordings",
        ),
        (
            &out,
            &["--reestimate", "kalman", "--kalman-model-error=-2"],
            "--kalman-model-error -2: must be a fraction above",
        ),
        (
            &out,
            &["--kalman-model-error", "0.1", "--reestimate", "raw"],
            "--kalman-model-error: only with --reestimate kalman",
        ),
    ];
    for (data, extra, want) in cases {
        let o = tune_dd(&w, data, extra);
        assert!(!o.status.success(), "{extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(want), "{extra:?}: {err}");
    }
    let o = tune_dd(&w, &out, &["--reestimate", "magic"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--reestimate") && err.contains("magic"),
        "{err}"
    );
}
