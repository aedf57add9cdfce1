//! Integral action on seeded lockstep runs of the real plugins (`lqr`, `bessel`, `itae` with
//! `integral=true`), through `poise_engine::lockstep::simulate`: the thesis-tracking run
//! with the reference robot's pitch-zero error and measurement noise loses its steady
//! offset at little cost in ū and σ_φ, a step of r by 1 rad settles to under 0.01 rad, and
//! bad integral parameters are refused by name. Bounds come from the seeds, never times.

use poise_engine::Config;
use poise_engine::config::{EstimateKind, ParamValue, PlantKind, ReferenceKind};
use poise_ipc::StateSample;
use poise_tests::bin_dir;

/// The issue's run as `poise experiment --lockstep --scenario thesis-tracking
/// --pitch-offset-deg 8.45 --noise-deg 0.5 --seed 1` makes it (linear plant, the robot's
/// sensors).
fn tracking_config(plugin: &str, params: &[(&str, &str)]) -> Config {
    let mut cfg = Config::default();
    cfg.sim.plant.kind = PlantKind::Linear;
    cfg.sim.estimate = EstimateKind::Sensors;
    cfg.plugins.dir = bin_dir().display().to_string();
    cfg.loop_.status_line = false;
    cfg.sim.seed = 1;
    cfg.sim.pitch_offset_deg = 8.45;
    cfg.sim.measurement_noise_deg = 0.5;
    cfg.safety.arm_at_start = true;
    // As `poise experiment` does: arm within the usual band around the offset.
    cfg.safety.arm_max_deg += 8.45;
    cfg.reference.mode = ReferenceKind::ThesisTracking;
    cfg.controller.plugin = plugin.into();
    cfg.controller.params = params
        .iter()
        .map(|(k, v)| (k.to_string(), ParamValue::Text(v.to_string())))
        .collect();
    cfg.controller.gains = None;
    cfg
}

/// ū [V], |ε_φ| = |mean(φ − r)| [deg], σ_φ [deg] over the whole run, as `poise experiment`.
fn metrics(s: &[StateSample]) -> (f64, f64, f64) {
    let n = s.len() as f64;
    let u = s.iter().map(|s| s.u_v.abs()).sum::<f64>() / n;
    let e: Vec<f64> = s.iter().map(|s| s.x[0] - s.r_rad).collect();
    let mean = e.iter().sum::<f64>() / n;
    let var = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (u, mean.abs().to_degrees(), var.sqrt().to_degrees())
}

fn fell(s: &[StateSample]) -> bool {
    s.iter()
        .any(|s| s.has(poise_ipc::state_flags::FELL) || !s.x.iter().all(|v| v.is_finite()))
}

#[test]
fn integral_action_removes_the_pitch_offset_error_at_little_cost() {
    // Each plugin's defaults against the same plugin with integral=true at its defaults
    // (Bessel-5 at t_s = 0.9 s, ITAE-5 at 1.5 s, LQI with q_int = 1).
    for (plugin, p) in [
        ("lqr", vec![]),
        ("bessel", vec![("ts", "0.6")]),
        ("itae", vec![]),
    ] {
        let four = poise_engine::lockstep::simulate(&tracking_config(plugin, &p), 40.0).unwrap();
        let pi = [("integral", "true")];
        let five = poise_engine::lockstep::simulate(&tracking_config(plugin, &pi), 40.0).unwrap();
        assert!(!fell(&four) && !fell(&five), "{plugin}: fell");
        assert_eq!(five.len(), 4000);
        let (u4, e4, s4) = metrics(&four);
        let (u5, e5, s5) = metrics(&five);
        eprintln!(
            "{plugin}: 4-state u {u4:.3} V, |e| {e4:.2} deg, s {s4:.2} deg; integral u {u5:.3} V, |e| {e5:.2} deg, s {s5:.2} deg"
        );
        assert!(e5 <= 5.0, "{plugin}: integral |ε_φ| = {e5} deg");
        assert!(u5 <= 1.15 * u4, "{plugin}: ū {u5} vs {u4}");
        assert!(s5 <= s4, "{plugin}: σ_φ {s5} vs {s4}");
    }
}

#[test]
fn a_step_of_r_by_one_radian_settles_without_steady_state_error() {
    for plugin in ["lqr", "bessel", "itae"] {
        // `--scenario step --pitch-offset-deg 8.45 --process-noise-deg 0`: with the
        // pitch-zero error that leaves a 4-state loop far off, and no noise moving the
        // plant, so the steady state is one (the robot's sensors still quantize φ).
        let mut cfg = tracking_config(plugin, &[("integral", "true")]);
        cfg.sim.measurement_noise_deg = 0.0;
        cfg.sim.process_noise_deg = 0.0;
        cfg.reference.mode = ReferenceKind::Hold;
        cfg.reference.value_rad = 1.0;
        let s = poise_engine::lockstep::simulate(&cfg, 30.0).unwrap();
        assert!(!fell(&s), "{plugin}: fell");
        assert!(s.iter().all(|s| s.r_rad == 1.0));
        // The last 10 s: mean and worst |φ − r|.
        let tail = &s[2000..];
        let mean = tail.iter().map(|s| s.x[0] - s.r_rad).sum::<f64>() / tail.len() as f64;
        let worst = tail
            .iter()
            .map(|s| (s.x[0] - s.r_rad).abs())
            .fold(0.0, f64::max);
        eprintln!("{plugin}: step steady-state error {mean:.5} rad, worst {worst:.5} rad");
        assert!(mean.abs() < 0.01, "{plugin}: steady-state error {mean} rad");
        // Settled: what is left is the sensors' quantization and friction chatter.
        assert!(worst < 0.2, "{plugin}: worst {worst} rad in the last 10 s");
    }
}

#[test]
fn bad_integral_parameters_and_gain_counts_are_refused_by_name() {
    let err = |plugin: &str, p: &[(&str, &str)], gains: Option<Vec<f64>>| {
        let mut cfg = tracking_config(plugin, p);
        cfg.controller.gains = gains;
        poise_engine::lockstep::simulate(&cfg, 1.0)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let e = err(
        "bessel",
        &[("integral", "true")],
        Some(vec![-0.25, -5.3, -0.091, -0.46]),
    );
    assert!(
        e.contains("expected 5 gains K1..K5") && e.contains("got 4"),
        "{e}"
    );
    let e = err(
        "bessel",
        &[],
        Some(vec![-0.2563, -3.9870, -0.0690, -0.3412, -0.4490]),
    );
    assert!(
        e.contains("5 gains need a controller with integral=true"),
        "{e}"
    );
    for q in ["0", "-1", "nan", "inf"] {
        let e = err("lqr", &[("integral", "true"), ("q_int", q)], None);
        assert!(e.contains("`q_int`"), "q_int = {q}: {e}");
    }
    let e = err("bessel", &[("integral", "sometimes")], None);
    assert!(e.contains("`integral`"), "{e}");
    let e = err("bessel", &[("q_int", "2")], None);
    assert!(e.contains("unknown parameter `q_int`"), "{e}");
}

fn gains_of(v: &serde_json::Value) -> Vec<String> {
    v["k"]
        .as_array()
        .unwrap_or_else(|| panic!("no k in {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap().to_string())
        .collect()
}

#[test]
fn tune_integral_prints_five_gains_and_five_poles() {
    let w = poise_tests::World::new("tuneint");
    let (ok, v) = w.poise_json(&["tune", "bessel", "--ts", "1", "--discrete", "--integral"]);
    assert!(ok, "{v}");
    let k: Vec<f64> = v["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    // control::integral's checked Bessel-5 gain (physical model, 10 ms).
    for (k, want) in k.iter().zip([-0.2563, -3.9870, -0.0690, -0.3412, -0.4490]) {
        assert!((k - want).abs() < 5e-5, "{k} vs {want}: {v}");
    }
    assert_eq!(k.len(), 5);
    let poles = v["poles"].as_array().unwrap();
    assert_eq!(poles.len(), 5, "{v}");
    // The same [re, im] pairs as the 4-state poles, complex ones included.
    assert!(poles.iter().all(|p| p.as_array().unwrap().len() == 2));
    assert_eq!(
        poles
            .iter()
            .filter(|p| p[1].as_f64().unwrap() != 0.0)
            .count(),
        4
    );
    for (args, flag) in [
        (&["tune", "lqr", "--r", "4", "--integral"][..], None),
        (&["tune", "itae", "--ts", "1", "--integral"][..], None),
        (
            &["tune", "lqr", "--r", "4", "--integral", "--q-int", "0"][..],
            Some("--q-int 0"),
        ),
        (
            &["tune", "lqr", "--r", "4", "--q-int", "2"][..],
            Some("needs --integral"),
        ),
    ] {
        let out = w.poise().arg("--json").args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        match flag {
            None => {
                let v = poise_tests::parse_json(&out);
                assert_eq!(v["k"].as_array().unwrap().len(), 5, "{args:?}: {v}");
                assert_eq!(v["poles"].as_array().unwrap().len(), 5, "{args:?}: {v}");
            }
            Some(f) => {
                assert!(!out.status.success(), "{args:?}");
                assert!(err.contains(f), "{args:?}: {err}");
            }
        }
    }
}

#[test]
fn gains_set_takes_the_count_of_the_running_controller() {
    let w = poise_tests::World::new("gainsint");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let set = |k: &[String]| {
        let mut args = vec!["gains", "set"];
        args.extend(k.iter().map(String::as_str));
        let out = w.poise().args(&args).output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (_, v5) = w.poise_json(&["tune", "bessel", "--ts", "1", "--discrete", "--integral"]);
    let (_, v4) = w.poise_json(&["tune", "bessel", "--ts", "1", "--discrete"]);
    let (k5, k4) = (gains_of(&v5), gains_of(&v4));
    // The default controller is 4-state: five gains are refused, by count and why.
    let (ok, err) = set(&k5);
    assert!(!ok);
    assert!(
        err.contains(
            "expected 4 gains K1..K4, got 5; 5 gains need a controller with integral=true"
        ),
        "{err}"
    );
    // Switched to an integral controller, the other way round; the loop runs on.
    let (ok, v) = w.poise_json(&[
        "controller",
        "switch",
        "bessel",
        "--param",
        "ts=1",
        "--param",
        "discrete=true",
        "--param",
        "integral=true",
    ]);
    assert!(ok, "{v}");
    let (ok, err) = set(&k4);
    assert!(!ok);
    assert!(
        err.contains("expected 5 gains K1..K5") && err.contains("got 4"),
        "{err}"
    );
    let (ok, err) = set(&k5);
    assert!(ok, "{err}");
    let (ok, st) = w.poise_json(&["status"]);
    assert!(ok, "{st}");
    assert_eq!(st["k"].as_array().unwrap().len(), 5, "{st}");
    d.stop();
}
