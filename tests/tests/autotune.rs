//! `poise autotune` against `poised` running in real time on the simulated robot, from
//! other processes: bad input refused by name with the loop untouched, a refusal while
//! disarmed, a second autotune refused while the first holds the lease, and a SIGKILL
//! mid-excitation after which the daemon is back on K0 with no excitation, by itself.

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
