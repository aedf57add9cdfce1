//! Hot swap of gains and controllers on `poised` running in real time on the simulated
//! robot, driven from other processes: 200 back-to-back swaps each seen in the recorded
//! stream at exactly the tick of its reply, every kind of bad request refused with its
//! reason and no effect, bumpless controller switches LQR → Bessel → ITAE → data-driven,
//! a forced destabilizing trial that reverts by itself, reference commands, and the CLI's
//! message and exit code when no daemon answers.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_ipc::{ControlKind, ControlReply, ControlRequest, StateSample, state_flags as flags};
use poise_tests::{Recorder, World, assert_contiguous, bin_dir, max_abs_theta_deg, ticks};
use serde_json::Value;
use std::collections::HashMap;
use std::time::Duration;

/// A destabilizing set: the LQR gains with their sign flipped (positive feedback on θ).
const UNSTABLE: [f64; 4] = [0.25, 5.3, 0.091, 0.46];

/// K of `poise tune lqr --r R --json` (the physical model, as the daemon validates on).
fn tune_lqr(w: &World, r: f64) -> Vec<f64> {
    let (ok, v) = w.poise_json(&["tune", "lqr", "--r", &r.to_string()]);
    assert!(ok, "{v}");
    k_of(&v["k"])
}

fn k_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn status(w: &World) -> Value {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "status failed: {v}");
    v
}

fn args_of(k: &[f64]) -> Vec<String> {
    k.iter().map(|v| v.to_string()).collect()
}

/// `poise --json gains set [extra…] -- K…`.
fn gains_set(w: &World, k: &[String], extra: &[&str]) -> (bool, Value) {
    let mut a: Vec<&str> = vec!["gains", "set"];
    a.extend(extra);
    // `--`: a value like `-inf` is not an option.
    a.push("--");
    a.extend(k.iter().map(String::as_str));
    w.poise_json(&a)
}

/// Every sample armed, upright (|θ| below `max_deg`), no fall.
fn assert_balanced(s: &[StateSample], max_deg: f64) {
    for x in s {
        assert!(
            x.has(flags::ARMED) && !x.has(flags::FELL),
            "tick {}: flags {:#x}",
            x.tick,
            x.flags
        );
    }
    let th = max_abs_theta_deg(s, 0);
    eprintln!("max |theta| {th:.2} deg over {} ticks", s.len());
    if th >= max_deg {
        // What a rare failure needs to be read: where, on which set, estimate or plant.
        let at = s
            .iter()
            .max_by(|a, b| a.x[1].abs().total_cmp(&b.x[1].abs()))
            .expect("samples");
        let late: Vec<u64> = s
            .iter()
            .filter(|x| x.has(flags::OVERRUN))
            .map(|x| x.tick)
            .collect();
        panic!(
            "|theta| reached {th:.2} deg at tick {} (of {}..={}): true theta {:.2} deg, \
             controller {} gain set {}, u {:.2} V, flags {:#x}; overruns at {late:?}",
            at.tick,
            s[0].tick,
            s[s.len() - 1].tick,
            at.x_true[1].to_degrees(),
            at.controller_id,
            at.gain_id,
            at.u_v,
            at.flags
        );
    }
}

/// Overruns are reported, not asserted: a deadline is the machine's to keep, and CI's
/// shared 2-core runners miss one now and then even under SCHED_FIFO (one at tick 37 of a
/// clean run). What these tests assert is that a late tick is still a whole, correct tick
/// (`assert_contiguous` and the law recomputed per tick); the timing is `poise bench`'s job.
fn report_overruns(s: &[StateSample]) {
    let late: Vec<u64> = s
        .iter()
        .filter(|x| x.has(flags::OVERRUN))
        .map(|x| x.tick)
        .collect();
    eprintln!("{} overrun(s) in {} ticks: {late:?}", late.len(), s.len());
}

/// The loop thread under SCHED_FIFO where the process may (a logged warning where not), so
/// that the machine's other load disturbs the swaps' timing less.
const RT: &str = "[realtime]\nsched_fifo = true\npriority = 80\n";

#[test]
fn two_hundred_swaps_apply_at_exactly_the_tick_of_their_reply() {
    let w = World::new("swap200");
    let mut d = w.spawn_daemon(RT, &[]);
    w.wait_ready(&mut d);
    let sets = [tune_lqr(&w, 8.0), tune_lqr(&w, 4.0)];
    let initial = status(&w);
    let initial_id = initial["gain_id"].as_u64().unwrap();

    let rec = Recorder::start(&w);
    let c = w.client();
    // As fast as replies come: each request is sent the moment the previous reply is in.
    let replies: Vec<(ControlReply, usize)> = (0..200)
        .map(|i| {
            let r = c.request(&ControlRequest::set_gains(&sets[i % 2], 0, false).unwrap());
            assert!(r.is_ok(), "swap {i}: {}", r.error().unwrap());
            (r, i % 2)
        })
        .collect();
    let last_tick = replies.last().unwrap().0.applied_tick;
    let s = rec.stop_after_tick(last_tick + 10);
    assert!(d.is_running(), "{}", d.log_text());

    // Ids and ticks strictly increase, one swap per tick at most.
    let mut prev = (initial_id, 0u64);
    for (r, _) in &replies {
        assert!(r.gain_id > prev.0, "gain id {} after {}", r.gain_id, prev.0);
        assert!(
            r.applied_tick > prev.1,
            "tick {} after {}",
            r.applied_tick,
            prev.1
        );
        prev = (r.gain_id, r.applied_tick);
    }

    // The stream: every tick there, each on the set the replies say, whole.
    let first_tick = replies[0].0.applied_tick;
    let window = ticks(&s, first_tick - 1, last_tick + 10);
    assert_contiguous(window);
    let by_id: HashMap<u64, &Vec<f64>> = replies
        .iter()
        .map(|(r, i)| (r.gain_id, &sets[*i]))
        .collect();
    let law = poise_plugin::StateFeedback::default();
    let mut active = initial_id;
    let mut next = replies.iter().peekable();
    for x in window {
        let changed = next.peek().is_some_and(|(r, _)| r.applied_tick == x.tick);
        if changed {
            active = next.next().unwrap().0.gain_id;
        }
        assert_eq!(x.gain_id, active, "tick {}: gain id", x.tick);
        assert_eq!(
            x.has(flags::GAINS_CHANGED),
            changed,
            "tick {}: GAINS_CHANGED",
            x.tick
        );
        // u from that very set, not a mix of two: recompute the law.
        if let Some(k) = by_id.get(&x.gain_id) {
            let k: [f64; 4] = k.as_slice().try_into().unwrap();
            let u = law.control(&k, &x.x, x.r_rad);
            assert!(
                (u - x.u_raw_v).abs() < 1e-9,
                "tick {}: u_raw {} but set {} gives {u}",
                x.tick,
                x.u_raw_v,
                x.gain_id
            );
        }
    }
    assert!(next.next().is_none(), "a swap never showed in the stream");
    assert_balanced(&s, 5.0);
    report_overruns(&s);
    let after = status(&w);
    assert_eq!(after["gain_id"].as_u64(), Some(prev.0));
    assert_eq!(k_of(&after["k"]), sets[1]);
    d.stop();
}

/// Plugin directory with the real plugins copied in and a symlink pointing out of it.
fn plugin_dir(w: &World) -> std::path::PathBuf {
    let dir = w.path("plugins");
    std::fs::create_dir_all(&dir).unwrap();
    for p in ["lqr", "bessel", "itae", "dd"] {
        let f = format!("libpoise_plugin_{p}.so");
        std::fs::copy(bin_dir().join(&f), dir.join(&f)).unwrap();
    }
    std::os::unix::fs::symlink(
        bin_dir().join("libpoise_plugin_lqr.so"),
        dir.join("libpoise_plugin_evil.so"),
    )
    .unwrap();
    dir
}

#[test]
fn every_bad_request_is_refused_with_its_reason_and_changes_nothing() {
    let w = World::new("reject");
    let dir = plugin_dir(&w);
    let mut d = w.spawn_daemon(
        &format!("{RT}[plugins]\ndir = \"{}\"\n", dir.display()),
        &[],
    );
    w.wait_ready(&mut d);
    let before = status(&w);
    let k = k_of(&before["k"]);
    let id = before["gain_id"].as_u64().unwrap();
    let rec = Recorder::start(&w);
    let unchanged = |what: &str| {
        let s = status(&w);
        assert_eq!(s["gain_id"].as_u64(), Some(id), "{what}: gain id changed");
        assert_eq!(k_of(&s["k"]), k, "{what}: gains changed");
        assert_eq!(s["controller"], "lqr", "{what}");
        assert_eq!(s["armed"], true, "{what}");
    };
    let ks = args_of(&k);
    let with = |i: usize, v: &str| {
        let mut a = ks.clone();
        a[i] = v.to_string();
        a
    };
    let cases: Vec<(Vec<String>, &[&str], &str)> = vec![
        (with(0, "NaN"), &[], "gain K1 is NaN: gains must be finite"),
        (with(1, "inf"), &[], "gain K2 is inf: gains must be finite"),
        (
            with(2, "-inf"),
            &[],
            "gain K3 is -inf: gains must be finite",
        ),
        // Not even --force lets a non-finite value through.
        (with(3, "NaN"), &["--force"], "gain K4 is NaN"),
        (ks[..3].to_vec(), &[], "expected 4 gains K1..K4, got 3"),
        (
            [ks.clone(), vec!["1".into()]].concat(),
            &[],
            "expected 4 gains K1..K4, got 5",
        ),
        (
            with(1, "-5000"),
            &[],
            "gain K2 = -5000 exceeds the bound 1000",
        ),
        (
            args_of(&UNSTABLE),
            &[],
            "closed loop on the model is not stable enough: pole",
        ),
    ];
    for (args, extra, why) in cases {
        let (ok, v) = gains_set(&w, &args, extra);
        assert!(!ok, "{args:?} accepted: {v}");
        assert_eq!(v["accepted"], false, "{v}");
        let e = v["error"].as_str().unwrap();
        assert!(e.contains(why), "{args:?}: {e}");
        unchanged(why);
    }
    // The destabilizing set names the pole and its modulus beyond 1 − margin.
    let (_, v) = gains_set(&w, &args_of(&UNSTABLE), &[]);
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains("> 0.9990 (decays at") && e.contains("safety.min_decay_per_s = 0.1)"),
        "{e}"
    );

    for (name, why) in [
        (
            "no_such",
            "libpoise_plugin_no_such.so: No such file or directory",
        ),
        ("../x", "must not contain path separators or `..`"),
        ("/etc/passwd", "must not contain path separators or `..`"),
        ("evil", "outside the plugin directory"),
    ] {
        let out = w
            .poise()
            .args(["--json", "controller", "switch", name])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{name} accepted");
        let v = poise_tests::parse_json(&out);
        let e = v["error"].as_str().unwrap();
        assert!(
            e.starts_with("controller switch refused: ") && e.contains(why),
            "{name}: {e}"
        );
        unchanged(name);
    }
    // The symlink's message says where it really points.
    let (_, v) = w.poise_json(&["controller", "switch", "evil"]);
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains(
            &bin_dir()
                .join("libpoise_plugin_lqr.so")
                .canonicalize()
                .unwrap()
                .display()
                .to_string()
        ),
        "{e}"
    );
    // A plugin that exists but designs destabilizing gains is refused too.
    let (ok, v) = w.poise_json(&["controller", "switch", "bessel", "--param", "ts=-1"]);
    assert!(!ok, "{v}");
    unchanged("bessel ts=-1");

    // Malformed requests straight onto the control service (a foreign or broken client).
    let c = w.client();
    let mut bad_kind = ControlRequest::new(ControlKind::Status);
    bad_kind.kind = 99;
    // All zero, as a client that never filled it in would send.
    let zeroed = ControlRequest::default();
    let mut bad_utf8 = ControlRequest::switch_controller("lqr", "").unwrap();
    bad_utf8.name[..4].copy_from_slice(&[0xff, 0xfe, b'l', b'q']);
    let mut bad_params = ControlRequest::switch_controller("lqr", "").unwrap();
    bad_params.params[..3].copy_from_slice(&[b'a', b'=', 0xc3]);
    let mut bad_len = ControlRequest::set_gains(&k, 0, false).unwrap();
    bad_len.len = 99;
    let mut bad_mode = ControlRequest::new(ControlKind::SetReference);
    bad_mode.ref_mode = 42;
    for (req, why) in [
        (bad_kind, "malformed request: unknown ControlKind"),
        (zeroed, "malformed request: unknown ControlKind"),
        (bad_utf8, "malformed request"),
        (bad_params, "malformed request"),
        (bad_len, "malformed request"),
        (bad_mode, "malformed request"),
    ] {
        let r = c.request(&req);
        assert!(!r.is_ok(), "{why}: accepted");
        let e = r.error().unwrap();
        assert!(e.contains(why), "{e}");
        assert_eq!(r.status.gain_id, id);
        unchanged(why);
    }
    for (req, why) in [
        (bad_utf8, "UTF-8"),
        (bad_params, "UTF-8"),
        (bad_len, "99"),
        (bad_mode, "42"),
    ] {
        let e = c.request(&req).error().unwrap().to_string();
        assert!(e.contains(why), "{e}");
    }

    // The rejections take a few ticks over the control socket: record half a second more,
    // enough to see the loop still balancing on the set it had.
    rec.wait_for(50);
    let s = rec.stop();
    eprintln!("rejections: {} ticks recorded", s.len());
    assert!(s.len() > 20, "{} samples", s.len());
    assert_contiguous(&s);
    assert!(s.iter().all(|x| x.gain_id == id), "a rejected set ran");
    assert_balanced(&s, 5.0);
    report_overruns(&s);
    assert!(d.is_running());
    d.stop();
}

/// A firmware-format log (see data/balboa/README.md) of an excited lockstep run:
/// the data the DD plugin designs from. It logs the simulated plant's true state: from the
/// daemon's estimate, whose φ̇ is a differenced 161 ticks/rad encoder (steps of 1.6 rad/s),
/// every DD design of this run is unstable on the model and refused.
fn excited_log(w: &World) -> std::path::PathBuf {
    let raw = w.path("excited.bin");
    let mut d = w.spawn_daemon(
        "[sim]\nexcitation_v = 0.5\nseed = 5\n",
        &[
            "--lockstep",
            "--duration",
            "30",
            "--samples-out",
            raw.to_str().unwrap(),
        ],
    );
    let st = d.wait(Duration::from_secs(120));
    assert!(st.success(), "{}", d.log_text());
    let s = poise_tests::read_samples(&raw);
    assert_eq!(s.len(), 3000);
    assert!(s.iter().all(|x| x.has(flags::ARMED)), "fell while excited");
    let text: String = s
        .iter()
        .map(|x| {
            format!(
                "{},{},{},{},{},{},{},1.0\n",
                x.tick * 10,
                x.x_true[0],
                x.x_true[1],
                x.x_true[2],
                x.x_true[3],
                x.u_v,
                x.excitation_v
            )
        })
        .collect();
    let p = w.path("excited.txt");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn controller_switches_lqr_bessel_itae_dd_are_bumpless_while_balancing() {
    let w = World::new("switch");
    let log = excited_log(&w);
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let bound = 0.5; // safety.bumpless_v of the default config
    let rec = Recorder::start(&w);
    let data = format!("data={}", log.display());
    // The gains the robot runs before each switch, for the step the switch puts on u.
    let switches: [(&str, Vec<&str>); 3] = [
        ("bessel", vec!["ts=0.6"]),
        ("itae", vec!["ts=1.0"]),
        (
            "dd",
            vec![
                &data,
                "method=sysid",
                "prefilter=motor",
                "poles=itae:1",
                "window=2:30",
            ],
        ),
    ];
    let mut replies = Vec::new();
    let s0 = status(&w);
    let mut last_id = s0["gain_id"].as_u64().unwrap();
    let mut k_before = k_of(&s0["k"]);
    for (name, params) in &switches {
        let mut a = vec!["controller", "switch", name];
        for p in params {
            a.extend(["--param", p]);
        }
        let (ok, v) = w.poise_json(&a);
        assert!(ok, "{name}: {v}\n{}", d.log_text());
        assert_eq!(v["controller"], *name);
        let step = v["u_step_v"].as_f64().expect("u_step_v");
        assert!(step.abs() <= bound, "{name}: step in u {step} V");
        assert!(v["gain_id"].as_u64().unwrap() > last_id);
        last_id = v["gain_id"].as_u64().unwrap();
        let st = status(&w);
        assert_eq!(st["controller"], *name);
        assert_eq!(st["gain_id"].as_u64(), Some(last_id));
        replies.push((name.to_string(), v, st.clone(), k_before));
        k_before = k_of(&st["k"]);
        // Balance on it 200 ticks before the next switch: counted in ticks, not wall
        // time, so a loaded machine that skips slots does not shorten the settling.
        let applied = replies.last().unwrap().1["applied_tick"].as_u64().unwrap();
        while status(&w)["tick"].as_u64().unwrap() < applied + 200 {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let last_tick = replies.last().unwrap().1["applied_tick"].as_u64().unwrap();
    let s = rec.stop_after_tick(last_tick + 200);
    assert_contiguous(&s);
    assert_balanced(&s, 5.0);
    let mut controller_id = s[0].controller_id;
    let law = poise_plugin::StateFeedback::default();
    let law_of = |k: &[f64], x: &StateSample| {
        let k: [f64; 4] = k.try_into().unwrap();
        law.control(&k, &x.x, x.r_rad)
    };
    for (name, v, st, k_old) in &replies {
        let t = v["applied_tick"].as_u64().unwrap();
        let w2 = ticks(&s, t - 1, t);
        let (before, at) = (&w2[0], &w2[1]);
        assert!(
            at.has(flags::CONTROLLER_CHANGED | flags::GAINS_CHANGED),
            "{name}"
        );
        assert!(!before.has(flags::CONTROLLER_CHANGED), "{name}");
        assert!(at.controller_id > controller_id, "{name}: controller id");
        controller_id = at.controller_id;
        assert_eq!(at.gain_id, v["gain_id"].as_u64().unwrap(), "{name}");
        // The new controller computes its own law with its designed gains from that tick…
        let k_new = k_of(&st["k"]);
        let u_new = law_of(&k_new, at);
        assert!(
            (u_new - at.u_raw_v).abs() < 1e-9,
            "{name}: {u_new} vs {}",
            at.u_raw_v
        );
        // …and the motors get the old law's u at the switch tick: the reply's step is the
        // stream's u against the old gains on the same state, within the bound.
        let step = at.u_v - law_of(k_old, at);
        assert!(
            (step - v["u_step_v"].as_f64().unwrap()).abs() < 1e-9,
            "{name}: stream step {step}, reply {}",
            v["u_step_v"]
        );
        assert!(step.abs() <= bound, "{name}: {step}");
        let transfer = v["transfer_v"].as_f64().unwrap();
        assert!((at.u_v - at.u_raw_v - transfer).abs() < 1e-9, "{name}");
        eprintln!("{name}: gap between the laws {transfer:+.3} V, step {step:+.2e} V");
        // The gap fades out: after 60 ticks the new law alone drives the motors.
        let later = ticks(&s, t + 60, t + 60)[0];
        assert!(
            (later.u_v - later.u_raw_v).abs() < 0.01 * transfer.abs().max(1.0),
            "{name}: offset {} after 60 ticks",
            later.u_v - later.u_raw_v
        );
    }
    // The data-driven gains: designed from the data, so not the model's gains for the same
    // (discrete ITAE, t_s = 1 s) poles, but near them.
    let (ok, model) = w.poise_json(&["tune", "itae", "--ts", "1", "--discrete"]);
    assert!(ok);
    let k_model = k_of(&model["k"]);
    let k_dd = k_of(&replies[2].2["k"]);
    let mre: f64 = k_dd
        .iter()
        .zip(&k_model)
        .map(|(a, b)| ((a - b) / b).abs())
        .sum::<f64>()
        / 4.0;
    eprintln!("DD K = {k_dd:?}, model K = {k_model:?}, MRE {mre:.3}");
    assert!(mre > 1e-3 && mre < 0.6, "MRE {mre}");
    d.stop();
}

#[test]
fn a_forced_destabilizing_trial_reverts_by_itself_before_the_robot_falls() {
    let w = World::new("trial");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let before = status(&w);
    let (id0, k0) = (before["gain_id"].as_u64().unwrap(), k_of(&before["k"]));
    let node = w.ipc().open_node("trial-gains").unwrap();
    let gains_sub = node.gains_subscriber().unwrap();
    let rec = Recorder::start(&w);

    // Refused without --force, taken with it, as a 3 s trial.
    let (ok, _) = gains_set(&w, &args_of(&UNSTABLE), &["--trial", "3"]);
    assert!(!ok);
    let (ok, v) = gains_set(&w, &args_of(&UNSTABLE), &["--force", "--trial", "3"]);
    assert!(ok, "{v}");
    let (tried, t0) = (
        v["gain_id"].as_u64().unwrap(),
        v["applied_tick"].as_u64().unwrap(),
    );
    // The daemon reports the poles it was forced past.
    let worst = v["poles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_f64().unwrap().hypot(p[1].as_f64().unwrap()))
        .fold(0.0, f64::max);
    assert!(worst > 1.0, "{v}");

    // Wait for the revert to be in the history.
    let t = std::time::Instant::now();
    let history = loop {
        let (ok, h) = w.poise_json(&["gains", "history"]);
        assert!(ok, "{h}");
        if h[0]["source"] == "TrialRevert" {
            break h;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "never reverted: {h}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(history[0]["gain_id"].as_u64(), Some(id0), "{history}");
    // The history prints 6 decimals.
    for (h, k) in k_of(&history[0]["k"]).iter().zip(&k0) {
        assert!((h - k).abs() < 1e-6, "{history}");
    }
    assert_eq!(history[1]["gain_id"].as_u64(), Some(tried));
    assert_eq!(history[1]["source"], "Cli");
    let back = history[0]["applied_tick"].as_u64().unwrap();
    let after = status(&w);
    assert_eq!(after["gain_id"].as_u64(), Some(id0));
    assert_eq!(k_of(&after["k"]), k0);

    // Two more seconds: the robot has recovered on the old set.
    let s = rec.stop_after_tick(back + 200);
    assert_contiguous(&s);
    let trial = ticks(&s, t0, back - 1);
    assert!(
        trial.len() < 300,
        "ran the whole trial: {} ticks",
        trial.len()
    );
    for x in &trial[..trial.len() - 1] {
        assert!(
            x.has(flags::TRIAL_ACTIVE) && x.gain_id == tried,
            "tick {}",
            x.tick
        );
    }
    let last = trial.last().unwrap();
    assert!(last.has(flags::TRIAL_REVERTED) && last.gain_id == tried);
    // Reverted on a trial bound (10° or 6 V), well before the fall at 45°.
    assert!(
        last.x[1].abs().to_degrees() > 10.0 || last.u_v.abs() > 6.0,
        "{last:?}"
    );
    let tail = ticks(&s, back, back + 200);
    assert!(tail[0].has(flags::GAINS_CHANGED) && tail[0].gain_id == id0);
    assert!(
        tail.iter()
            .all(|x| x.gain_id == id0 && !x.has(flags::TRIAL_ACTIVE))
    );
    let all = ticks(&s, t0 - 1, back + 200);
    assert!(
        all.iter()
            .all(|x| x.has(flags::ARMED) && !x.has(flags::FELL))
    );
    let th = max_abs_theta_deg(all, 0);
    eprintln!("trial: {} ticks, max |theta| {th:.1} deg", trial.len());
    // The momentum at the revert carries θ on for a while: below the fall angle (45°)
    // on the default trial bounds (36–37° measured).
    assert!(th < 45.0, "|theta| reached {th:.1} deg");
    assert!(max_abs_theta_deg(tail, 150) < 5.0, "not upright again");

    // The gains topic carried the tried set, then the restored one.
    let mut seen = Vec::new();
    while let Some(g) = gains_sub.receive().unwrap() {
        seen.push(g);
    }
    let restored = seen.last().expect("no gain set published");
    assert_eq!(restored.gain_id, id0);
    assert_eq!(restored.applied_tick, back);
    assert_eq!(restored.source, poise_ipc::GainSource::TrialRevert as u32);
    assert!(seen.iter().any(|g| g.gain_id == tried));

    // A stabilizing trial runs out and is kept.
    let k8 = tune_lqr(&w, 8.0);
    let (ok, v) = gains_set(&w, &args_of(&k8), &["--trial", "0.5"]);
    assert!(ok, "{v}");
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(status(&w)["gain_id"], v["gain_id"]);
    d.stop();
}

fn applied_tick(v: &Value) -> u64 {
    v["applied_tick"]
        .as_u64()
        .unwrap_or_else(|| panic!("no applied_tick: {v}"))
}

#[test]
fn reference_hold_step_ramp_and_thesis_tracking_move_r_in_the_stream() {
    let w = World::new("reference");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let rec = Recorder::start(&w);
    let reference = |a: &[&str]| {
        let mut args = vec!["reference"];
        args.extend(a);
        let (ok, v) = w.poise_json(&args);
        assert!(ok, "{a:?}: {v}");
        applied_tick(&v)
    };
    let hold = reference(&["hold", "0.5"]);
    std::thread::sleep(Duration::from_secs(3));
    let step = reference(&["step", "1.0"]);
    std::thread::sleep(Duration::from_millis(500));
    let ramp = reference(&["ramp", "2.0", "--rate", "1.0"]);
    std::thread::sleep(Duration::from_millis(1500));
    let thesis = reference(&["thesis-tracking"]);
    // Bad references are refused and change nothing.
    for (bad, why) in [
        (
            vec!["ramp", "3.0", "--rate", "0"],
            "reference ramp rate is 0: it must be non-zero",
        ),
        (
            vec!["hold", "NaN"],
            "reference value is NaN: it must be finite",
        ),
        (
            vec!["ramp", "inf", "--rate", "1"],
            "reference to is inf: it must be finite",
        ),
        (
            vec!["sine", "--amplitude", "1", "--period", "0"],
            "reference period is 0 s: it must be positive",
        ),
    ] {
        let mut args = vec!["reference"];
        args.extend(bad.iter());
        let (ok, v) = w.poise_json(&args);
        assert!(!ok, "{bad:?} accepted");
        assert!(v["error"].as_str().unwrap().contains(why), "{bad:?}: {v}");
    }
    let s = rec.stop_after_tick(thesis + 1100);
    assert_contiguous(&s);
    // Steps in r lean the robot into the move: balanced, not still.
    assert_balanced(&s, 15.0);
    eprintln!("reference: max |theta| {:.1} deg", max_abs_theta_deg(&s, 0));
    let r_at = |t: u64| ticks(&s, t, t)[0].r_rad;
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    // Each takes effect at its tick, not one before.
    assert!(!close(r_at(hold - 1), 0.5) && close(r_at(hold), 0.5));
    assert!(ticks(&s, hold, step - 1).iter().all(|x| x.r_rad == 0.5));
    // The wheels follow the reference: φ over the last second of the hold (a mean, because
    // the friction limit cycle swings φ by a few tenths of a radian).
    let last = ticks(&s, step - 100, step - 1);
    let phi = last.iter().map(|x| x.x[0]).sum::<f64>() / last.len() as f64;
    // Loose: a gyro-integrated θ̂ that drifted leaves a steady offset in φ (0.3 rad seen
    // under load); what is asserted is that the wheels went to the new reference.
    assert!(
        phi > 0.25 && phi < 0.95,
        "mean phi {phi} over the last second of hold 0.5"
    );
    assert!(ticks(&s, step, ramp - 1).iter().all(|x| x.r_rad == 1.0));
    // Ramp from where r was (1.0) at 1 rad/s, then hold at 2.0.
    for x in ticks(&s, ramp, thesis - 1) {
        let want = (1.0 + (x.tick - ramp) as f64 * 0.01).min(2.0);
        assert!(
            close(x.r_rad, want),
            "tick {}: r {} want {want}",
            x.tick,
            x.r_rad
        );
    }
    assert!(close(r_at(thesis - 1), 2.0));
    // thesis-tracking: r = 0 for 10 s, then +2.5 rad/s.
    assert!(
        ticks(&s, thesis, thesis + 999)
            .iter()
            .all(|x| x.r_rad == 0.0)
    );
    for x in ticks(&s, thesis + 1000, thesis + 1100) {
        let want = (x.tick - thesis - 1000) as f64 * 0.01 * 2.5;
        assert!(
            close(x.r_rad, want),
            "tick {}: r {} want {want}",
            x.tick,
            x.r_rad
        );
    }
    d.stop();
}

#[test]
fn the_cli_shows_sets_reverts_lists_and_refuses_to_arm_a_fallen_robot() {
    let w = World::new("cli");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let s0 = status(&w);
    for key in ["armed", "tick", "controller", "gain_id", "k"] {
        assert!(s0.get(key).is_some(), "status lacks {key}: {s0}");
    }
    assert_eq!(s0["armed"], true);
    assert_eq!(s0["controller"], "lqr");
    let (id0, k0) = (s0["gain_id"].as_u64().unwrap(), k_of(&s0["k"]));
    let (ok, show) = w.poise_json(&["gains", "show"]);
    assert!(ok);
    assert_eq!(show["gain_id"].as_u64(), Some(id0));
    assert_eq!(k_of(&show["k"]), k0);

    let (ok, list) = w.poise_json(&["controller", "list"]);
    assert!(ok, "{list}");
    let names: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for p in ["lqr", "bessel", "itae", "dd"] {
        assert!(names.contains(&p), "{names:?}");
    }

    // set: the reply's id, tick and discrete poles inside the unit circle.
    let k8 = tune_lqr(&w, 8.0);
    let (ok, v) = gains_set(&w, &args_of(&k8), &[]);
    assert!(ok, "{v}");
    assert_eq!(v["accepted"], true);
    let id8 = v["gain_id"].as_u64().unwrap();
    assert!(id8 > id0 && applied_tick(&v) > s0["tick"].as_u64().unwrap());
    let poles = v["poles"].as_array().unwrap();
    assert_eq!(poles.len(), 4);
    assert!(
        poles
            .iter()
            .all(|p| p[0].as_f64().unwrap().hypot(p[1].as_f64().unwrap()) < 1.0)
    );
    assert_eq!(k_of(&status(&w)["k"]), k8);

    // revert: back to the set before, under a new id.
    let (ok, r) = w.poise_json(&["gains", "revert"]);
    assert!(ok, "{r}");
    let st = status(&w);
    assert_eq!(k_of(&st["k"]), k0);
    assert!(st["gain_id"].as_u64().unwrap() > id8);
    // revert to a given id, and to one that never existed.
    let (ok, _) = w.poise_json(&["gains", "revert", &id8.to_string()]);
    assert!(ok);
    assert_eq!(k_of(&status(&w)["k"]), k8);
    let (ok, e) = w.poise_json(&["gains", "revert", "9999"]);
    assert!(
        !ok && e["error"].as_str().unwrap().contains("no gain set 9999"),
        "{e}"
    );

    let (ok, h) = w.poise_json(&["gains", "history"]);
    assert!(ok);
    let sources: Vec<&str> = h
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["source"].as_str().unwrap())
        .collect();
    assert_eq!(sources, ["Revert", "Revert", "Cli", "Config"], "{h}");
    assert_eq!(h[3]["gain_id"].as_u64(), Some(id0));
    assert_eq!(h[2]["gain_id"].as_u64(), Some(id8));

    // Human output goes to stdout, rejections to stderr with a non-zero exit.
    let out = w.poise().args(["gains", "set", "1", "2"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("expected 4 gains K1..K4, got 2"), "{err}");

    // disarm: motors off, the robot falls, and arming is refused far from upright.
    let (ok, v) = w.poise_json(&["disarm"]);
    assert!(ok, "{v}");
    assert_eq!(status(&w)["armed"], false);
    std::thread::sleep(Duration::from_secs(2));
    let (ok, v) = w.poise_json(&["arm"]);
    assert!(!ok, "armed a fallen robot: {v}");
    assert!(v["error"].as_str().unwrap().contains("arm refused"), "{v}");
    assert_eq!(status(&w)["armed"], false);
    d.stop();
}

#[test]
fn without_a_daemon_the_cli_says_so_and_exits_non_zero() {
    let w = World::new("nobody");
    let expect = format!(
        "no daemon answers on poise/{0}/control: is poised running with instance `{0}`",
        w.instance
    );
    let out = w.poise().arg("status").output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&expect), "{err}");
    let out = w
        .poise()
        .args(["--json", "gains", "set", "-0.25", "-5.3", "-0.09", "-0.46"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let v = poise_tests::parse_json(&out);
    assert_eq!(v["accepted"], false);
    assert!(v["error"].as_str().unwrap().contains(&expect), "{v}");

    // A daemon that is there but does not answer (stopped): the request times out.
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let pid = Pid::from_raw(d.child.as_ref().unwrap().id() as i32);
    let _ = kill(pid, Signal::SIGSTOP);
    let out = w.poise().args(["--json", "status"]).output().unwrap();
    let _ = kill(pid, Signal::SIGCONT);
    assert!(!out.status.success());
    let v = poise_tests::parse_json(&out);
    let e = v["error"].as_str().unwrap();
    assert!(e.contains(&expect) && e.contains("no reply on"), "{e}");
    // Continued, it answers again; stopped for good, nobody answers.
    assert_eq!(status(&w)["armed"], true);
    d.stop();
    let out = w.poise().arg("status").output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(&expect));
}

#[test]
fn poise_shell_answers_one_json_line_per_command_over_one_connection() {
    use std::io::Write;
    let w = World::new("shell");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let k = args_of(&tune_lqr(&w, 5.0)).join(" ");
    let mut child = w
        .poise()
        .args(["--json", "shell"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("poise shell");
    let script = format!(
        "status\n\n# a comment\ngains set -- {k}\ngains set -- 1 2\nno-such-command\ngains show\n"
    );
    child
        .stdin
        .take()
        .unwrap()
        .write_all(script.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    // Two lines were refused: the shell says so in its exit status.
    assert!(!out.status.success());
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 6, "{lines:?}");
    assert_eq!(lines[0]["instance"], w.instance.as_str());
    assert_eq!(lines[1]["accepted"], true, "{}", lines[1]);
    let id = lines[1]["gain_id"].as_u64().unwrap();
    assert_eq!(lines[2]["accepted"], false);
    assert!(
        lines[2]["error"].as_str().unwrap().contains("got 2"),
        "{}",
        lines[2]
    );
    assert_eq!(lines[3]["accepted"], false);
    assert_eq!(lines[4]["gain_id"].as_u64(), Some(id), "{}", lines[4]);
    assert_eq!(lines[5]["accepted"], false);
    assert_eq!(status(&w)["gain_id"].as_u64(), Some(id));
}
