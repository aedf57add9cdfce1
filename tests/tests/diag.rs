//! The exact excitation diagnostic (issue 21, part 3), as processes: on unexcited lockstep
//! data `poise tune dd` regresses the controller's recorded own output (`u_fb_v`) on what
//! it acted on ([x̂ − x_ref; x₅]) and so flags the data and returns the running gain to
//! rounding, for every estimator, with and without a reference and integral action; the
//! seed-3 run of the issue, which the rebuilt diagnostic called excited; and a recording
//! without the new columns still reads and takes the old path.

use poise_tests::{World, parse_json};
use serde_json::Value;
use std::path::Path;

/// `poise experiment --lockstep` of Bessel with settling time `ts` and 0.05° measurement
/// noise and no excitation, recorded to `out`; its JSON (with the K the loop ran).
fn quiet_run(w: &World, out: &Path, ts: &str, extra: &[&str]) -> Value {
    let ts = format!("ts={ts}");
    let mut args = vec![
        "experiment",
        "--lockstep",
        "--controller",
        "bessel",
        "--param",
        &ts,
        "--noise-deg",
        "0.05",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (ok, v) = w.poise_json(&args);
    assert!(ok, "{extra:?}: {v}");
    assert_eq!(v["fell"], false, "{extra:?}: {v}");
    v
}

/// `poise --json tune dd --method place --poles bessel:1.0` on `data` with `extra`.
fn tune_dd(w: &World, data: &Path, extra: &[&str]) -> Value {
    let o = w
        .poise()
        .args(["--json", "tune", "dd", "--data"])
        .arg(data)
        .args(["--method", "place", "--poles", "bessel:1.0"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    parse_json(&o)
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Flagged, fit residual ≤ 1e-6, and the running gain (and the reported K) equal to the
/// loop's `k_run` within 1e-6 relative, entry by entry.
fn assert_exact(what: &str, r: &Value, k_run: &[f64]) {
    let ex = &r["excitation"];
    assert_eq!(ex["running_controller_only"], true, "{what}: {r}");
    assert_eq!(ex["exact"], true, "{what}: {r}");
    let res = ex["fit_residual"].as_f64().unwrap();
    assert!(res <= 1e-6, "{what}: fit residual {res}");
    let kx = numbers(&ex["running_gain"]);
    assert_eq!(kx.len(), k_run.len(), "{what}: {r}");
    for (g, want) in kx
        .iter()
        .zip(k_run)
        .chain(numbers(&r["k"]).iter().zip(k_run))
    {
        assert!(
            (g - want).abs() <= 1e-6 * want.abs(),
            "{what}: running gain {kx:?}, the loop ran {k_run:?}"
        );
    }
}

#[test]
fn every_estimator_with_and_without_reference_and_integral_is_flagged_exactly() {
    let w = World::new("diagall");
    for estimator in ["raw", "complementary", "kalman"] {
        // thesis-tracking's ramp starts at 10 s: the window 10–14 s has r ≠ 0.
        for scenario in ["thesis-tracking", "hold"] {
            for integral in [false, true] {
                let what = format!("{estimator}, {scenario}, integral {integral}");
                // MCAP: its gains channel carries all five gains (the CSV's k columns four).
                let out = w.path(&format!("{estimator}-{scenario}-{integral}.mcap"));
                let mut extra = vec![
                    "--estimator",
                    estimator,
                    "--scenario",
                    scenario,
                    "--duration",
                    "14",
                ];
                if integral {
                    extra.extend(["--param", "integral=true"]);
                }
                // With integral action Bessel 0.6 on the raw and complementary estimates
                // limit-cycles into the voltage limit (θ rms ≈ 20°): clipped data are not
                // the law's alone, so take the gentler t_s = 1 s there.
                let ts = if integral { "1.0" } else { "0.6" };
                let v = quiet_run(&w, &out, ts, &extra);
                let k_run = numbers(&v["k"]);
                assert_eq!(k_run.len(), if integral { 5 } else { 4 }, "{what}: {v}");
                let rec = poise_record::recording::Recording::load(&out).unwrap();
                let samples = rec.samples.as_ref().unwrap();
                let gains = rec.gain(samples[0].gain_id).unwrap();
                assert_eq!(gains.values, k_run, "{what}: the recording's gains");
                if scenario == "thesis-tracking" {
                    assert!(samples.last().unwrap().r_rad > 5.0, "{what}: no reference");
                }
                // Unexcited and unclipped: nothing but the law in the window.
                assert!(
                    samples[1000..].iter().all(|s| s.excitation_v == 0.0
                        && !s.has(poise_ipc::state_flags::SATURATED)),
                    "{what}: the window is excited or clipped"
                );
                let mut args = vec!["--window", "10:14"];
                if integral {
                    args.push("--integral");
                }
                let r = tune_dd(&w, &out, &args);
                assert_exact(&what, &r, &gains.values);
            }
        }
    }
}

/// The case: `poise experiment --lockstep --controller bessel --param ts=0.6
/// --scenario thesis-tracking --noise-deg 0.05 --seed 3`, designed over 5–30 s. The
/// diagnostic rebuilt from x̂ and K (all a recording without `u_fb_v` allows) regressed
/// the input on x̂, not on x̂ − x_ref: the reference's K₁·r was left in the residual
/// (27 %), so the data passed for excited and the "running gain" came out near
/// [0, −1.84, 0, −0.24]. The controller's own output on [x̂ − x_ref] is exact.
#[test]
fn the_seed_3_tracking_run_is_flagged_with_its_running_gain() {
    let w = World::new("diagseed3");
    let out = w.path("nx.csv");
    let v = quiet_run(
        &w,
        &out,
        "0.6",
        &["--scenario", "thesis-tracking", "--seed", "3"],
    );
    let k_run = numbers(&v["k"]);
    let win = ["--window", "5:30"];
    let r = tune_dd(&w, &out, &win);
    eprintln!("exact: {}", r["excitation"]);
    assert_exact("seed 3", &r, &k_run);

    // The same file without the controller's report (as written before it): it still
    // reads, takes the rebuilt diagnostic, and that one is fooled by the reference.
    let text = std::fs::read_to_string(&out).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let keep = head.len() - 2;
    assert_eq!(&head[keep..], ["u_fb_v", "x_int"]);
    let old: String = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{}\n", f[..keep].join(","))
        })
        .collect();
    let old_path = w.path("nx-old.csv");
    std::fs::write(&old_path, old).unwrap();
    let r = tune_dd(&w, &old_path, &win);
    eprintln!("rebuilt: {}", r["excitation"]);
    let ex = &r["excitation"];
    assert_eq!(ex["exact"], false, "{r}");
    assert_eq!(ex["running_controller_only"], false, "{r}");
    assert!(ex["fit_residual"].as_f64().unwrap() > 0.1, "{r}");
}
