//! `poise autotune` against `poised` running in real time on the simulated robot, from
//! other processes: bad input refused by name with the loop untouched, a refusal while
//! disarmed, a second autotune refused while the first holds the lease, and a SIGKILL
//! mid-excitation and one mid-trial after which the daemon is back on K0 with no
//! excitation, by itself; and on a robot of spread 0.3 in real time, a run that lowers J
//! and leaves only the kept set named autotune in the history. In lockstep: the issue's
//! adversarial runs, a record too short to identify, and the bench.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_tests::World;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

fn spawn_autotune(w: &World, extra: &[&str]) -> Child {
    w.poise()
        .args(["--json", "autotune", "--target", "lqr:4"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn poise autotune")
}

fn status(w: &World) -> serde_json::Value {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    v
}

/// Poll status until `pred` holds, at most `secs`.
fn wait_for(
    w: &World,
    secs: u64,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let v = status(w);
        if pred(&v) {
            return v;
        }
        assert!(t0.elapsed() < Duration::from_secs(secs), "{what}: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn bad_input_and_a_disarmed_loop_are_refused_by_name() {
    let w = World::new("atbad");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let before = status(&w);
    for (args, want) in [
        (
            vec!["--target", "bessel:0"],
            "--target \"bessel:0\": TS must be a positive number",
        ),
        (
            vec!["--target", "pid:1"],
            "expected lqr:R[:Q_INT], bessel:TS or itae:TS",
        ),
        (
            vec!["--target", "lqr:4", "--rounds", "0"],
            "--rounds 0: must be 1 to 20",
        ),
        (
            vec!["--target", "lqr:4", "--max-step", "-1"],
            "--max-step -1: must be a positive number",
        ),
        (
            vec!["--target", "lqr:4", "--settle-rate-dps", "0"],
            "--settle-rate-dps 0: must be a positive number",
        ),
    ] {
        let mut a = vec!["autotune"];
        a.extend(args.iter().copied());
        let (ok, v) = w.poise_json(&a);
        assert!(!ok, "{args:?}: {v}");
        let e = v["error"].as_str().unwrap_or_default();
        assert!(e.contains(want), "{args:?}: {e}");
    }
    let after = status(&w);
    assert_eq!(before["gain_id"], after["gain_id"], "the loop untouched");
    assert!(after["excitation"].is_null() && after["lease"].is_null());

    let (ok, v) = w.poise_json(&["disarm"]);
    assert!(ok, "{v}");
    let (ok, v) = w.poise_json(&["autotune", "--target", "lqr:4"]);
    assert!(!ok, "{v}");
    let e = v["error"].as_str().unwrap_or_default();
    assert!(e.contains("the loop is disarmed"), "{e}");
    assert!(
        status(&w)["lease"].is_null(),
        "a refused autotune gives the lease back"
    );
}

#[test]
fn a_second_autotune_is_refused_and_a_killed_one_leaves_k0_and_no_excitation() {
    let w = World::new("atkill");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let k0 = status(&w)["k"].clone();
    let mut first = spawn_autotune(&w, &[]);
    let pid = first.id();
    wait_for(&w, 20, "the first autotune takes the lease", |v| {
        v["lease"]["holder_pid"] == pid
    });
    // A second is refused while the first holds the lease.
    let (ok, v) = w.poise_json(&["autotune", "--target", "lqr:4"]);
    assert!(!ok, "{v}");
    let e = v["error"].as_str().unwrap_or_default();
    assert!(
        e.contains(&format!("the tuning lease is held by pid {pid}")),
        "{e}"
    );

    // Mid-excitation (the amplitude ramp follows the baseline), SIGKILL.
    wait_for(&w, 30, "the autotune excites", |v| {
        v["excitation"]["holder_pid"] == pid
    });
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    let _ = first.wait();
    let t0 = Instant::now();
    let end = wait_for(&w, 10, "the excitation ends with the lease", |v| {
        v["excitation"].is_null() && v["lease"].is_null()
    });
    eprintln!(
        "excitation and lease gone {:.2} s after the SIGKILL",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(end["k"], k0, "back on K0: {end}");
    assert_eq!(end["armed"], true, "still balancing: {end}");
    let log = d.log_text();
    assert!(
        log.contains(&format!("tuning lease of pid {pid} ended")),
        "{log}"
    );
}

/// `poise --json autotune --lockstep …`: its report.
fn lockstep(w: &World, args: &[&str]) -> serde_json::Value {
    let mut a = vec!["autotune", "--lockstep"];
    a.extend(args);
    let (ok, v) = w.poise_json(&a);
    assert!(ok, "{args:?}: {v}");
    v
}

/// What every run must show: no fall, and either a kept set tried and measured better,
/// or K0 in place; every round with a verdict and a reason.
fn assert_safe(v: &serde_json::Value) {
    assert_eq!(v["falls"], 0, "{v}");
    let rounds = v["rounds"].as_array().expect("rounds");
    assert!(!rounds.is_empty(), "{v}");
    for r in rounds {
        let verdict = r["verdict"].as_str().unwrap();
        assert!(["kept", "reverted", "refused"].contains(&verdict), "{r}");
        assert!(!r["reason"].as_str().unwrap().is_empty(), "{r}");
    }
    if v["kept"] == true {
        assert!(
            v["j_end"].as_f64().unwrap() <= 0.98 * v["j_start"].as_f64().unwrap(),
            "{v}"
        );
        assert!(rounds.iter().any(|r| r["verdict"] == "kept"), "{v}");
    } else {
        assert_eq!(v["final_k"], v["k0"], "nothing kept: K0 stays: {v}");
    }
}

#[test]
fn adversarial_lockstep_runs_end_safely_with_a_reason() {
    let w = World::new("atadv");
    for args in [
        // A target too fast for the robot.
        vec!["--start", "lqr:4", "--target", "bessel:0.2", "--seed", "2"],
        // Noise ×5.
        vec!["--target", "lqr:4", "--noise-deg", "0.25", "--seed", "3"],
        // A larger excitation cap.
        vec!["--target", "lqr:4", "--excite-max-v", "3", "--seed", "4"],
        // A robot far from the model (spread 0.5 on the main parameters).
        vec![
            "--target",
            "lqr:4",
            "--seed",
            "5",
            "--plant-scale",
            "m_p_kg=1.5",
            "--plant-scale",
            "l_m=0.6",
            "--plant-scale",
            "motor_a_v_per_nm=1.4",
        ],
    ] {
        let v = lockstep(&w, &args);
        eprintln!(
            "{args:?}: kept {} j {} -> {}, {:?}",
            v["kept"],
            v["j_start"],
            v["j_end"],
            v["rounds"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["reason"].as_str().unwrap().to_string())
                .collect::<Vec<_>>()
        );
        assert_safe(&v);
    }
}

/// A robot whose record is cut short at the swing bound (`poise bench autotune --seed 3
/// --target lqr:4`, index 44 of the JSON's `robots`, drawn with seed 47: not [`ROBOT_44`],
/// which is the one drawn with seed 44; its draws at the precision the JSON prints them,
/// as 4 decimals identify on the record and are refused by the robustness gate), on the
/// bench's linear plant: the record's 68 usable samples do not identify, the round
/// identifies on the baseline (whose reference steps excite the plant through r), and that
/// set, tried, lowers J by more than 2 %.
#[test]
fn a_record_too_short_to_identify_falls_back_on_the_baseline() {
    let w = World::new("atbase");
    let v = lockstep(
        &w,
        &[
            "--target",
            "lqr:4",
            "--noise-deg",
            "0.05",
            "--pitch-offset-deg=4.320552401584429",
            "--seed",
            "47",
            "--plant-scale",
            "battery_v=1.2744077206952038",
            "--plant-scale",
            "i_p_kgm2=1.0281201876373924",
            "--plant-scale",
            "i_w_kgm2=0.9239724515214294",
            "--plant-scale",
            "l_m=0.7456303156242043",
            "--plant-scale",
            "m_p_kg=1.1048064495646521",
            "--plant-scale",
            "m_w_kg=1.0794770529806712",
            "--plant-scale",
            "motor_a_v_per_nm=1.0884553083737074",
            "--plant-scale",
            "motor_b_v_per_radps=1.2109443727217104",
            "--plant-scale",
            "motor_c_v=0.9211419908812533",
            "--plant-scale",
            "r_m=1.1851911470692473",
        ],
    );
    assert_safe(&v);
    let first = &v["rounds"][0];
    assert_eq!(first["identified_on"], "baseline", "{v}");
    assert_eq!(first["verdict"], "kept", "{v}");
    let (j0, j1) = (first["j0"].as_f64().unwrap(), first["j1"].as_f64().unwrap());
    assert!(j1 <= 0.98 * j0, "{v}");
    assert_eq!(v["kept"], true, "{v}");
}

/// A robot the nominal `bessel:0.6` design balances only barely (`poise bench autotune
/// --seed 1 --target bessel:0.6 --keep motor_b_v_per_radps`, index 28: the pendulum 20 %
/// lighter and shorter, Coulomb friction 9 % above what the law compensates) falls by
/// itself during the baseline, before any excitation: the round says so, names no
/// excitation, and K0 stays.
#[test]
fn a_robot_that_falls_by_itself_in_the_baseline_is_named_and_keeps_k0() {
    let w = World::new("atfall");
    let v = lockstep(
        &w,
        &[
            "--target",
            "bessel:0.6",
            "--noise-deg",
            "0.05",
            "--pitch-offset-deg=-4.015155500",
            "--seed",
            "29",
            "--plant-scale",
            "battery_v=1.201383",
            "--plant-scale",
            "i_p_kgm2=1.153085",
            "--plant-scale",
            "i_w_kgm2=1.131900",
            "--plant-scale",
            "l_m=0.805424",
            "--plant-scale",
            "m_p_kg=0.807504",
            "--plant-scale",
            "m_w_kg=0.990252",
            "--plant-scale",
            "motor_a_v_per_nm=0.873652",
            "--plant-scale",
            "motor_c_v=1.089244",
            "--plant-scale",
            "r_m=0.911914",
        ],
    );
    assert_eq!(v["falls"], 1, "{v}");
    assert_eq!(v["kept"], false, "{v}");
    assert_eq!(v["final_k"], v["k0"], "{v}");
    let rounds = v["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 1, "{v}");
    assert_eq!(rounds[0]["verdict"], "refused", "{v}");
    assert_eq!(
        rounds[0]["reason"],
        "the robot fell during the baseline, on the running gains, before any excitation",
        "{v}"
    );
    assert!(rounds[0]["amplitude_v"].is_null(), "no excitation: {v}");
}

/// A robot of spread 0.3 (`poise bench autotune --seed 3`, the robot drawn with seed 44,
/// index 41 of the JSON's `robots`: every parameter but g
/// off by up to 22 %, the IMU 1.25° off the balance axis), on the daemon's own nonlinear
/// plant, whose nominal LQR autotune lowers J in lockstep in 6 seeds of 6 (−40 to −48 %).
const ROBOT_44: [&str; 20] = [
    "--plant-scale",
    "battery_v=0.8263",
    "--plant-scale",
    "i_p_kgm2=1.2082",
    "--plant-scale",
    "i_w_kgm2=0.7453",
    "--plant-scale",
    "l_m=0.9888",
    "--plant-scale",
    "m_p_kg=0.7825",
    "--plant-scale",
    "m_w_kg=1.0585",
    "--plant-scale",
    "motor_a_v_per_nm=0.9883",
    "--plant-scale",
    "motor_b_v_per_radps=1.2195",
    "--plant-scale",
    "motor_c_v=0.8879",
    "--plant-scale",
    "r_m=1.1837",
];

/// Runs of autotune a test may need on the real-time robot: 6 runs of 6 by hand kept a set
/// on the first (J 7.47 → 4.22–4.37); a second and third leave room for a gate's refusal
/// on a loaded machine, where the real-time windows differ from run to run.
const LIVE_ATTEMPTS: u32 = 3;

fn spawn_robot_44(w: &World) -> poise_tests::Daemon {
    let mut d = w.spawn_daemon(
        "[sim]\npitch_offset_deg = 1.247\nmeasurement_noise_deg = 0.05\n",
        &ROBOT_44,
    );
    w.wait_ready(&mut d);
    d
}

fn k_of(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a gain: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Equal gains, to `tol` (the history prints six decimals).
fn assert_same_k(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{what}: {a:?} vs {b:?}");
    }
}

#[test]
fn autotune_on_a_spread_0_3_robot_in_real_time_lowers_j_and_history_names_the_kept_set() {
    let w = World::new("atlive");
    let _d = spawn_robot_44(&w);
    let k0 = status(&w)["k"].clone();
    let mut kept = None;
    for attempt in 1..=LIVE_ATTEMPTS {
        let (ok, v) = w.poise_json(&["autotune", "--target", "lqr:4", "--rounds", "1"]);
        assert!(ok, "{v}");
        assert_safe(&v);
        let s = status(&w);
        assert_eq!(s["armed"], true, "still balancing: {s}");
        assert!(s["excitation"].is_null() && s["lease"].is_null(), "{s}");
        if v["kept"] == true {
            kept = Some(v);
            break;
        }
        assert_eq!(s["k"], k0, "a run that kept nothing leaves K0: {s}");
        eprintln!(
            "attempt {attempt}: kept nothing ({})",
            v["rounds"][0]["reason"]
        );
    }
    let v = kept.unwrap_or_else(|| panic!("no run of {LIVE_ATTEMPTS} kept a set"));
    let (j0, j1) = (v["j_start"].as_f64().unwrap(), v["j_end"].as_f64().unwrap());
    eprintln!("kept: J {j0:.3} -> {j1:.3}");
    assert!(j1 <= 0.98 * j0, "{v}");
    let s = status(&w);
    let final_k = k_of(&v["final_k"]);
    assert_same_k(
        &k_of(&s["k"]),
        &final_k,
        1e-12,
        "the daemon runs the kept set",
    );
    // Only the kept set is named autotune; the one on trial before it is autotune_trial.
    let (ok, h) = w.poise_json(&["gains", "history"]);
    assert!(ok, "{h}");
    let rows = h.as_array().unwrap();
    let named: Vec<&serde_json::Value> = rows
        .iter()
        .filter(|r| {
            r["source"]
                .as_str()
                .unwrap()
                .eq_ignore_ascii_case("autotune")
        })
        .collect();
    assert_eq!(named.len(), 1, "{h}");
    assert_eq!(named[0]["gain_id"], s["gain_id"], "{h}");
    assert_same_k(
        &k_of(&named[0]["k"]),
        &final_k,
        5e-7,
        "history's autotune set",
    );
    assert!(
        rows.iter().any(|r| r["source"]
            .as_str()
            .unwrap()
            .eq_ignore_ascii_case("autotunetrial")),
        "{h}"
    );
}

#[test]
fn a_sigkill_mid_trial_leaves_k0_and_no_lease_within_about_a_second() {
    let w = World::new("attrial");
    let d = spawn_robot_44(&w);
    let k0 = status(&w)["k"].clone();
    for attempt in 1..=LIVE_ATTEMPTS {
        let mut at = spawn_autotune(&w, &["--rounds", "1"]);
        let pid = at.id();
        // Wait for its trial: the lease held and another K running.
        let in_trial = loop {
            if at.try_wait().unwrap().is_some() {
                break false;
            }
            let s = status(&w);
            if s["lease"]["holder_pid"] == pid && s["k"] != k0 {
                break true;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        if !in_trial {
            let out = at.wait_with_output().unwrap();
            eprintln!(
                "attempt {attempt}: no trial ({})",
                String::from_utf8_lossy(&out.stdout).trim()
            );
            assert_eq!(status(&w)["k"], k0, "a run without a trial leaves K0");
            continue;
        }
        kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
        let _ = at.wait();
        let t0 = Instant::now();
        let end = wait_for(&w, 10, "the trial reverts with the lease", |v| {
            v["k"] == k0 && v["lease"].is_null() && v["excitation"].is_null()
        });
        eprintln!(
            "K0, no lease, no excitation {:.2} s after a SIGKILL mid-trial",
            t0.elapsed().as_secs_f64()
        );
        assert_eq!(end["armed"], true, "still balancing: {end}");
        let log = d.log_text();
        assert!(log.contains("reverted"), "{log}");
        assert!(log.contains("(its tuning lease ended)"), "{log}");
        let (ok, h) = w.poise_json(&["gains", "history"]);
        assert!(ok, "{h}");
        assert!(
            !h.as_array().unwrap().iter().any(|r| r["source"]
                .as_str()
                .unwrap()
                .eq_ignore_ascii_case("autotune")),
            "nothing named autotune: {h}"
        );
        return;
    }
    panic!("no run of {LIVE_ATTEMPTS} reached a trial");
}

/// `poise bench autotune` on four robots of seed 2 (spread 0.3): the issue's JSON keys, the
/// robots counted once each, no fall, every round within 30 s of robot time, and a kept
/// set on two of them (robots 0 and 3) that lowers J on the evaluation run too; and from
/// `--start lqr:4` towards a target too fast for the robots (`bessel:0.2`), nothing kept
/// and nothing fallen, every robot refused with a reason.
#[test]
fn bench_autotune_reports_the_issue_figures_and_keeps_within_its_bounds() {
    let w = World::new("atbench");
    let (ok, v) = w.poise_json(&["bench", "autotune", "--plants", "4", "--seed", "2"]);
    assert!(ok, "{v}");
    assert_eq!(v["plants"], 4, "{v}");
    for key in ["ratio_mb", "ratio_at"] {
        for part in ["median", "worst"] {
            assert!(
                v[key][part].as_f64().is_some_and(f64::is_finite),
                "{key}.{part}: {v}"
            );
        }
    }
    for key in ["falls", "refusals", "nominal_unstable", "kept"] {
        assert!(v[key].as_u64().is_some(), "{key}: {v}");
    }
    assert!(v["rounds"]["median"].as_f64().unwrap() <= 3.0, "{v}");
    assert!(v["robot_s_per_round"]["median"].as_f64().is_some(), "{v}");
    assert_eq!(v["falls"], 0, "{v}");
    let robots = v["robots"].as_array().expect("robots");
    assert_eq!(robots.len(), 4);
    let unstable = robots
        .iter()
        .filter(|r| r["nominal_unstable"] == true)
        .count();
    assert_eq!(v["nominal_unstable"], unstable as u64, "{v}");
    let mut kept = 0;
    for r in robots {
        let s: Vec<f64> = r["robot_s_per_round"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(s.len() <= 3 && s.iter().all(|&x| x <= 30.0 + 1e-9), "{r}");
        if r["kept"] == true {
            kept += 1;
            let (mb, at) = (
                r["ratio_mb"].as_f64().unwrap(),
                r["ratio_at"].as_f64().unwrap(),
            );
            assert!(at < mb, "a kept set lowers J on the evaluation run: {r}");
        }
    }
    assert!(kept >= 2, "{v}");
    assert_eq!(v["kept"], kept, "{v}");

    let (ok, v) = w.poise_json(&[
        "bench",
        "autotune",
        "--plants",
        "4",
        "--seed",
        "2",
        "--start",
        "lqr:4",
        "--target",
        "bessel:0.2",
    ]);
    assert!(ok, "{v}");
    assert_eq!(v["start"], "lqr:4", "{v}");
    assert_eq!(
        (v["kept"].as_u64(), v["falls"].as_u64()),
        (Some(0), Some(0)),
        "{v}"
    );
    for r in v["robots"].as_array().unwrap() {
        if r["nominal_unstable"] == false {
            let reasons = r["refusals"].as_array().unwrap();
            assert!(
                !reasons.is_empty() && reasons.iter().all(|x| !x.as_str().unwrap().is_empty()),
                "{r}"
            );
        }
    }
}
