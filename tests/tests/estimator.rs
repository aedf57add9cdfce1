//! The state estimators of `[estimator] kind`, wired end to end: each kind balances the
//! simulated robot in lockstep with its estimation error at the seeded reference figures,
//! the Kalman filter finds a mounting offset of the IMU that the others carry into the
//! wheel angle, recordings carry the raw measurement and replay to the same estimate, and
//! bad estimator settings are refused by name — through the config loader, `poised` and
//! `poise experiment`.

use poise_control::EstimatorKind;
use poise_engine::Config;
use poise_ipc::{StateSample, state_flags};
use poise_record::recording::Recording;
use poise_tests::{World, bin_dir};

/// The embedded default (nonlinear plant, LQR at cost factor 4) on thesis-tracking.
fn config(kind: EstimatorKind) -> Config {
    let mut cfg = Config::default();
    cfg.sim.seed = 3;
    cfg.estimator.kind = kind;
    cfg.reference.mode = poise_engine::config::ReferenceKind::ThesisTracking;
    cfg.plugins.dir = bin_dir().display().to_string();
    cfg
}

fn rms(s: &[StateSample], f: impl Fn(&StateSample) -> f64) -> f64 {
    (s.iter().map(|s| f(s).powi(2)).sum::<f64>() / s.len() as f64).sqrt()
}

/// (rms θ̂ − θ [°], rms φ̂̇ − φ̇ [rad/s]) of the embedded default on thesis-tracking, seed
/// 3, 20 s, measured with this commit (deterministic: the seed fixes every draw).
const REFERENCE: [(EstimatorKind, f64, f64); 3] = [
    (EstimatorKind::Raw, RAW_THETA_DEG, RAW_PHI_DOT),
    (
        EstimatorKind::Complementary,
        COMPLEMENTARY_THETA_DEG,
        COMPLEMENTARY_PHI_DOT,
    ),
    (EstimatorKind::Kalman, KALMAN_THETA_DEG, KALMAN_PHI_DOT),
];
const RAW_THETA_DEG: f64 = 0.4272;
const RAW_PHI_DOT: f64 = 0.29245;
const COMPLEMENTARY_THETA_DEG: f64 = 0.6182;
const COMPLEMENTARY_PHI_DOT: f64 = 0.29883;
const KALMAN_THETA_DEG: f64 = 0.04484;
const KALMAN_PHI_DOT: f64 = 0.06161;

#[test]
fn each_estimator_balances_in_lockstep_at_its_reference_error() {
    let mut failed = Vec::new();
    let mut measured = Vec::new();
    for (kind, theta_deg, phi_dot) in REFERENCE {
        let s = poise_engine::lockstep::simulate(&config(kind), 20.0).unwrap();
        assert_eq!(s.len(), 2000);
        assert!(
            s.iter()
                .all(|s| !s.has(state_flags::FELL) && s.x.iter().all(|v| v.is_finite())),
            "{kind}: fell"
        );
        assert!(
            s.iter().skip(1).all(|s| s.has(state_flags::ARMED)),
            "{kind}"
        );
        let th = rms(&s, |s| s.x[1] - s.x_true[1]).to_degrees();
        let w = rms(&s, |s| s.x[2] - s.x_true[2]);
        eprintln!("{kind}: rms θ̂−θ {th:.4}°, rms φ̂̇−φ̇ {w:.5} rad/s");
        measured.push((th, w));
        // 2 %: the figures move only if the estimator or the simulation does.
        if !((th - theta_deg).abs() <= 0.02 * theta_deg && (w - phi_dot).abs() <= 0.02 * phi_dot) {
            failed.push(format!(
                "{kind}: {th}° (want {theta_deg}), {w} rad/s (want {phi_dot})"
            ));
        }
        // The sample carries the raw measurement the estimate was made from.
        let last = s.last().unwrap();
        assert_eq!(last.board_time_us, 1999 * 10_000);
        assert!(last.accel_lsb[1] > 15_000, "{last:?}");
        let phi_enc = 0.5 * (last.enc_counts[0] as f64 + last.enc_counts[1] as f64) / 161.0;
        assert!(
            (phi_enc - last.x_true[0]).abs() < 0.01,
            "{phi_enc} vs {last:?}"
        );
    }
    assert!(failed.is_empty(), "{failed:#?}");
    // The Kalman filter estimates best, the reason it is the default.
    let [raw, comp, kf] = [measured[0], measured[1], measured[2]];
    assert!(kf.0 < comp.0 && kf.0 < raw.0, "{measured:?}");
    assert!(kf.1 < comp.1 && kf.1 < raw.1, "{measured:?}");
    assert_eq!(Config::default().estimator.kind, EstimatorKind::Kalman);
}

#[test]
fn the_kalman_filter_finds_a_pitch_offset_the_others_carry_into_the_wheel_angle() {
    // IMU 8.45° off the balance axis, r = 0: with θ̂ = θ + 8.45° the robot balances with
    // the wheels −K₂/K₁ times the offset away; the Kalman filter estimates the pitch zero.
    let mean_phi = |kind| {
        let mut cfg = config(kind);
        cfg.reference.mode = poise_engine::config::ReferenceKind::Hold;
        cfg.sim.pitch_offset_deg = 8.45;
        cfg.safety.arm_max_deg = 15.0;
        let s = poise_engine::lockstep::simulate(&cfg, 40.0).unwrap();
        assert!(!s.iter().any(|s| s.has(state_flags::FELL)), "{kind} fell");
        let tail = &s[3000..];
        let phi = tail.iter().map(|s| s.x_true[0]).sum::<f64>() / tail.len() as f64;
        let theta_err = tail.iter().map(|s| s.x[1] - s.x_true[1]).sum::<f64>() / tail.len() as f64;
        eprintln!(
            "{kind}: mean φ {phi:.3} rad, mean θ̂−θ {:.3}°",
            theta_err.to_degrees()
        );
        (phi, theta_err.to_degrees())
    };
    let (phi_raw, err_raw) = mean_phi(EstimatorKind::Raw);
    let (phi_comp, err_comp) = mean_phi(EstimatorKind::Complementary);
    let (phi_kf, err_kf) = mean_phi(EstimatorKind::Kalman);
    // Raw integrates the gyro's noise as well: it drifts off the offset by a degree.
    assert!((err_raw - 8.45).abs() < 2.0, "{err_raw}");
    assert!((err_comp - 8.45).abs() < 0.5, "{err_comp}");
    assert!(err_kf.abs() < 0.5, "{err_kf}");
    assert!(
        phi_raw.abs() > 1.0 && phi_comp.abs() > 1.0,
        "{phi_raw} {phi_comp}"
    );
    assert!(phi_kf.abs() < 0.1 * phi_raw.abs(), "{phi_kf} vs {phi_raw}");
}

#[test]
fn recordings_carry_the_raw_measurement_and_replay_to_the_same_estimate() {
    let w = World::new("rawrec");
    for ext in ["csv", "mcap"] {
        let out = w.path(&format!("run.{ext}"));
        let st = w
            .poise()
            .args([
                "experiment",
                "--lockstep",
                "--controller",
                "bessel",
                "--param",
                "ts=0.6",
                "--duration",
                "10",
                "--estimator",
                "complementary",
                "--seed",
                "5",
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let rec = Recording::load(&out).unwrap();
        let raw = rec.raw.as_ref().expect("the raw columns");
        assert_eq!(raw.len(), 1000);
        assert!(raw.iter().all(|m| m.accel_lsb[1] > 15_000), "{ext}");
        assert_eq!(raw[999].time_us, 999 * 10_000);
        // The same estimator over the recorded raw measurements and commands gives the
        // recorded estimate exactly (no measurement noise here).
        let cfg = Config::default();
        let model = poise_engine::model::Models::from_config(&cfg).c;
        let again = rec
            .reestimate(
                EstimatorKind::Complementary,
                &cfg.estimator_config(),
                &model,
            )
            .unwrap()
            .unwrap();
        assert_eq!(again, rec.x, "{ext}");
        // Another kind re-estimates offline too: the Kalman filter, close to the truth.
        let kf = rec
            .reestimate(EstimatorKind::Kalman, &cfg.estimator_config(), &model)
            .unwrap()
            .unwrap();
        let s = rec.samples.as_ref().unwrap();
        let err = (kf[200..]
            .iter()
            .zip(&s[200..])
            .map(|(x, s)| (x[1] - s.x_true[1]).powi(2))
            .sum::<f64>()
            / 800.0)
            .sqrt();
        assert!(err.to_degrees() < 1.0, "{ext}: {}", err.to_degrees());
    }
    // A CSV of before the raw columns reads, without them.
    let text = std::fs::read_to_string(w.path("run.csv")).unwrap();
    let old: String = text
        .lines()
        .map(|l| l.split(',').take(25).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    let p = w.path("old.csv");
    std::fs::write(&p, old).unwrap();
    let rec = Recording::load(&p).unwrap();
    assert!(rec.raw.is_none());
    assert_eq!(rec.x.len(), 1000);
}

#[test]
fn bad_estimator_settings_are_refused_by_name() {
    let w = World::new("estbad");
    for (extra, want) in [
        (
            "[estimator]\ngyro_sigma_dps = 0\n",
            "estimator.gyro_sigma_dps = 0: must be a positive number",
        ),
        (
            "[estimator]\ninput_sigma_v = -1\n",
            "estimator.input_sigma_v = -1: must be a positive number",
        ),
        (
            "[estimator]\nbody_disturbance_rad = inf\n",
            "estimator.body_disturbance_rad = inf: must be a positive number",
        ),
        (
            "[estimator]\nkind = \"ekf\"\n",
            "unknown variant `ekf`, expected one of `raw`, `complementary`, `kalman`",
        ),
    ] {
        let cfg = w.config("bad.toml", extra);
        // The config loader itself.
        let e = Config::load(&cfg).unwrap_err().to_string();
        assert!(e.contains(want), "{extra:?}: {e}");
        // poised at start and --check-config: exit 2, the message on stderr.
        let out = w
            .poised(&cfg)
            .args(["--lockstep", "--duration", "1"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
        let out = std::process::Command::new(bin_dir().join("poised"))
            .arg("--check-config")
            .arg(&cfg)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(want),
            "{extra:?}"
        );
    }
    // The flags name themselves.
    let cfg = w.config("good.toml", "");
    let out = w
        .poised(&cfg)
        .args(["--estimator", "ekf"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("'--estimator <KIND>'")
            && err.contains("unknown estimator kind \"ekf\" (known: raw, complementary, kalman)"),
        "{err}"
    );
    for cmd in [
        &[
            "experiment",
            "--lockstep",
            "--controller",
            "lqr",
            "--estimator",
            "Kalman",
        ][..],
        &[
            "sweep",
            "--vary",
            "ts=0.5:0.6:2",
            "--csv",
            "x.csv",
            "--controller",
            "bessel",
            "--estimator",
            "ekf",
        ],
    ] {
        let out = w.poise().args(cmd).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd:?}");
        assert!(
            err.contains("--estimator") && err.contains("known: raw, complementary, kalman"),
            "{cmd:?}: {err}"
        );
    }
    let out = w
        .poise()
        .args([
            "sweep",
            "--vary",
            "estimator=0:2:3",
            "--csv",
            "x.csv",
            "--controller",
            "bessel",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--vary estimator"),
        "{err}"
    );
    // A good --estimator runs, and the run it names is the one made.
    let out = w
        .poised(&cfg)
        .args(["--lockstep", "--duration", "1", "--estimator", "raw"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bench_estimator_prints_both_tables() {
    let w = World::new("benchest");
    let (ok, v) = w.poise_json(&["bench", "estimator", "--seconds", "20"]);
    assert!(ok, "{v}");
    let rows = v["accuracy"].as_array().unwrap();
    assert_eq!(rows.len(), 6, "{v}");
    let get = |plant: &str, kind: &str, key: &str| {
        rows.iter()
            .find(|r| r["plant"] == plant && r["estimator"] == kind)
            .and_then(|r| r[key].as_f64())
            .unwrap_or_else(|| panic!("{plant}/{kind}/{key}: {v}"))
    };
    for plant in ["linear", "nonlinear"] {
        for key in ["theta_err_rms_deg", "phi_dot_err_rms_radps"] {
            let kf = get(plant, "kalman", key);
            assert!(
                kf > 0.0 && kf < get(plant, "raw", key),
                "{plant} {key}: {v}"
            );
        }
        assert!(
            get(plant, "kalman", "phi_dot_err_rms_radps")
                < get(plant, "complementary", "phi_dot_err_rms_radps"),
            "{v}"
        );
        // No mounting offset here: ẑ stays near 0.
        assert!(get(plant, "kalman", "pitch_zero_deg").abs() < 0.5, "{v}");
    }
    let off = &v["pitch_offset"];
    assert_eq!(off["pitch_offset_deg"], 8.45);
    let rows = off["rows"].as_array().unwrap();
    let eps = |i: usize| rows[i]["eps_phi_deg"].as_f64().unwrap();
    // The offset puts the wheels −K₂/K₁·8.45° ≈ 130° and more off with raw and
    // complementary; the Kalman filter finds the offset and takes most of it away.
    assert!(eps(0) > 100.0 && eps(1) > 100.0, "{off}");
    assert_eq!(rows[0]["offset_removed_percent"], 0.0);
    let removed = rows[2]["offset_removed_percent"].as_f64().unwrap();
    assert!(
        (removed - 100.0 * (1.0 - eps(2) / eps(0))).abs() < 1e-9,
        "{off}"
    );
    assert!(removed > 70.0, "{off}");
    let z = rows[2]["pitch_zero_deg"].as_f64().unwrap();
    assert!((z - 8.45).abs() < 0.5, "{off}");
    assert!(rows.iter().all(|r| r["fell"] == false), "{off}");
}
