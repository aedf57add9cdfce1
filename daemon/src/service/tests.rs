//! `Service` against a real engine ticking on its own thread (simulated robot, an
//! in-process state-feedback law): dispatch of every request kind, malformed and refused
//! requests, and the gain history (ids, applied ticks, reverts).

use super::*;
use crate::access::Access;
use crate::gate::answer;
use poise_engine::config::{ControlAccess, ControlSection};
use poise_engine::controllers::InProcess;
use poise_engine::driver::sim::SimDriver;
use poise_engine::engine::{ControllerSlot, Engine, EngineParts, SampleSink, Wake};
use poise_ipc::{ControlKind, ControlRequest, ReferenceCommand, ReferenceMode, StateSample};
use poise_plugin::{Controller, Params, StateFeedback};
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;

const K_LQR4: [f64; 4] = [-0.25, -5.25, -0.0914, -0.462];
const K_LQR8: [f64; 4] = [-0.125, -4.174, -0.0555, -0.362];

struct Discard;
impl SampleSink for Discard {
    fn publish(&mut self, _: &StateSample) {}
}

/// A service and the tick thread that answers its mailbox.
struct Rig {
    service: Service,
    stop: Arc<AtomicBool>,
    tick: Option<JoinHandle<()>>,
    plugin_dir: PathBuf,
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.tick.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_dir_all(&self.plugin_dir);
    }
}

/// `running`: whether a tick thread serves the mailbox; `tune` adjusts the configuration.
fn rig(running: bool, tune: impl FnOnce(&mut Config)) -> Rig {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let plugin_dir = std::env::temp_dir().join(format!(
        "poise-service-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&plugin_dir).unwrap();
    let mut cfg = Config::default();
    cfg.plugins.dir = plugin_dir.display().to_string();
    tune(&mut cfg);
    let mailbox = Mailbox::new();
    let sf = StateFeedback::create(&Params::parse("").unwrap()).unwrap();
    let mut engine = Engine::new(
        mailbox.clone(),
        EngineParts {
            driver: Box::new(SimDriver::new(&cfg).unwrap()),
            controller: Box::new(ControllerSlot {
                stepper: Box::new(InProcess(sf)),
                id: 1,
                name: "lqr".into(),
            }),
            gains: GainSlot {
                gains: PoiseGains::new(1, &K_LQR4).unwrap(),
                source: GainSource::Config,
            },
            limits: limits_of(&cfg),
            // Armed and balancing from the first tick: the loop runs far faster than real
            // time, and a disarmed robot would be lying down by the time a test arms it.
            arm_at_start: true,
            dt_s: 0.01,
            excitation: Some(poise_engine::excite::Excitation::gaussian(
                0.1, 3, 0.01, 1.5,
            )),
            virtual_clock: true,
            reference: poise_control::Reference::Hold { value_rad: 0.0 },
        },
    );
    let stop = Arc::new(AtomicBool::new(false));
    let tick = running.then(|| {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(Ordering::Acquire) {
                // Wall time, as the real-time runner: the heartbeat the service reads.
                let wake = Wake {
                    now_ns: poise_engine::rt::now_ns(),
                    latency_ns: 0,
                    missed: 0,
                };
                engine.tick(wake, &mut Discard);
                std::thread::sleep(Duration::from_micros(200));
            }
        })
    });
    if running {
        // The loop is up: a request is applied after the initial set's tick 0.
        while mailbox.last_tick.load(Ordering::Acquire) < 1 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let models = Models::from_config(&cfg);
    let service = Service::new(
        cfg,
        mailbox,
        models,
        "lqr",
        poise_engine::validate::GainLayout::State,
        &K_LQR4,
    );
    Rig {
        service,
        stop,
        tick,
        plugin_dir,
    }
}

fn error_of(r: &ControlReply) -> String {
    assert!(!r.is_ok(), "expected a failure");
    let e = r.error().unwrap().to_string();
    if e.len() + 1 >= poise_ipc::control::REPLY_ERROR_LEN {
        r.text().unwrap().to_string()
    } else {
        e
    }
}

fn set(s: &mut Service, k: &[f64]) -> ControlReply {
    s.handle(&ControlRequest::set_gains(k, 0, false).unwrap())
}

#[test]
fn status_says_what_the_daemon_runs_with() {
    let mut rig = rig(true, |_| {});
    let r = rig
        .service
        .handle(&ControlRequest::new(ControlKind::Status));
    assert!(r.is_ok());
    let text = r.text().unwrap();
    for line in [
        "instance=",
        "config=embedded default",
        "driver=sim",
        "reloads=0",
    ] {
        assert!(text.contains(line), "{text}");
    }
    assert_eq!(r.status.gain_id, 1);
    assert_eq!(r.status.controller().unwrap(), "lqr");
    assert_eq!(r.status.k().unwrap(), &K_LQR4);
    // Taken, and nothing sent to the tick.
    assert!(r.received_ns > 0 && r.queued_ns == 0);
}

#[test]
fn set_gains_applies_with_a_new_id_the_tick_and_the_poles() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let before = poise_engine::rt::now_ns();
    let r = set(s, &K_LQR8);
    let after = poise_engine::rt::now_ns();
    assert!(r.is_ok(), "{:?}", r.error());
    // Stamped on the caller's clock: taken, then queued for the tick, within the call.
    assert!(
        before <= r.received_ns && r.received_ns <= r.queued_ns && r.queued_ns <= after,
        "{before} {} {} {after}",
        r.received_ns,
        r.queued_ns
    );
    assert_eq!(r.gain_id, 2);
    assert_eq!(r.pole_count, 4);
    assert_eq!(r.status.gain_id, 2);
    // The reply may leave before its tick: the service's own view follows the tick.
    s.settle();
    let active = s.active().clone();
    assert_eq!(
        (active.gain_id, active.applied_tick, active.source),
        (2, r.applied_tick, GainSource::Cli)
    );
    assert_eq!(active.values, K_LQR8);
    // Published: the initial set and the new one.
    let published: Vec<u64> = s.take_gain_sets().iter().map(|g| g.gain_id).collect();
    assert_eq!(published, [1, 2]);
    let r2 = set(s, &K_LQR4);
    assert_eq!(r2.gain_id, 3);
    assert!(r2.applied_tick > r.applied_tick);
}

#[test]
fn back_to_back_sets_are_promised_successive_ticks_and_a_status_sees_the_last() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let sets = [K_LQR8, K_LQR4, K_LQR8, K_LQR4];
    let replies: Vec<ControlReply> = sets.iter().map(|k| set(s, k)).collect();
    for (r, k) in replies.iter().zip(&sets) {
        assert!(r.is_ok(), "{:?}", r.error());
        // Each reply already shows its own set as the one in force.
        assert_eq!(
            (r.status.gain_id, r.status.k().unwrap()),
            (r.gain_id, &k[..])
        );
    }
    // Promised ticks: one set per tick, in order (consecutive unless a push met a tick
    // taking its commands and waited for it).
    let ticks: Vec<u64> = replies.iter().map(|r| r.applied_tick).collect();
    assert!(ticks.windows(2).all(|w| w[1] > w[0]), "{ticks:?}");
    // A status waits for all four: the last is in force, each applied where promised.
    let st = s.handle(&ControlRequest::new(ControlKind::Status));
    assert_eq!(st.status.gain_id, replies[3].gain_id);
    assert!(
        st.status.tick >= ticks[3],
        "{} < {}",
        st.status.tick,
        ticks[3]
    );
    let applied: Vec<(u64, u64)> = s
        .history()
        .records()
        .iter()
        .skip(1)
        .map(|r| (r.gain_id, r.applied_tick))
        .collect();
    let promised: Vec<(u64, u64)> = replies
        .iter()
        .map(|r| (r.gain_id, r.applied_tick))
        .collect();
    assert_eq!(applied, promised);
}

#[test]
fn rejected_gains_change_nothing_and_use_no_id() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let refused = set(s, &[1.0, 2.0]);
    assert_eq!(refused.queued_ns, 0, "a refused set never reaches the tick");
    let e = error_of(&refused);
    assert_eq!(e, "gains rejected: expected 4 gains K1..K4, got 2");
    let e = error_of(&set(s, &[0.25, 5.3, 0.091, 0.46]));
    assert!(
        e.starts_with("gains rejected: closed loop on the model is not stable enough"),
        "{e}"
    );
    assert_eq!(s.history().records().len(), 1);
    assert_eq!(set(s, &K_LQR8).gain_id, 2);
}

#[test]
fn revert_goes_back_by_position_or_by_id_under_a_new_id() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let e = error_of(&s.handle(&ControlRequest::revert_gains(0)));
    assert_eq!(e, "no previous gain set to revert to");
    assert!(set(s, &K_LQR8).is_ok());
    let b = [-0.2, -5.0, -0.08, -0.43];
    assert!(set(s, &b).is_ok());
    // 0: the set before the active one (K_LQR8, id 2).
    let r = s.handle(&ControlRequest::revert_gains(0));
    assert!(r.is_ok(), "{:?}", r.error());
    assert_eq!(r.gain_id, 4);
    assert_eq!(r.pole_count, 4);
    s.settle();
    let a = s.active().clone();
    assert_eq!(
        (a.gain_id, a.source, a.applied_tick),
        (4, GainSource::Revert, r.applied_tick)
    );
    assert_eq!(a.values, K_LQR8);
    // By id: back to the initial set.
    let r = s.handle(&ControlRequest::revert_gains(1));
    assert_eq!(r.gain_id, 5);
    s.settle();
    assert_eq!(s.active().values, K_LQR4);
    let e = error_of(&s.handle(&ControlRequest::revert_gains(9999)));
    assert_eq!(e, "no gain set 9999 in the history");
    let ids: Vec<u64> = s.history().records().iter().map(|r| r.gain_id).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5]);
    let ticks: Vec<u64> = s
        .history()
        .records()
        .iter()
        .map(|r| r.applied_tick)
        .collect();
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "{ticks:?}");
}

#[test]
fn gain_history_lists_newest_first() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let applied = set(s, &K_LQR8).applied_tick;
    let r = s.handle(&ControlRequest::new(ControlKind::GainHistory));
    assert!(r.is_ok());
    let lines: Vec<String> = r.text().unwrap().lines().map(String::from).collect();
    assert_eq!(lines.len(), 2);
    assert!(
        lines[0].starts_with(&format!("2 {applied} Cli lqr -0.125000")),
        "{lines:?}"
    );
    assert!(
        lines[1].starts_with("1 0 Config lqr -0.250000"),
        "{lines:?}"
    );
}

#[test]
fn a_trial_out_of_bounds_reverts_and_the_history_says_so() {
    // Bounds no running law stays within: the trial reverts on its first ticks.
    let mut rig = rig(true, |c| {
        c.trial.theta_max_deg = 1e-9;
        c.trial.u_max_v = 1e-9;
    });
    let s = &mut rig.service;
    let r = s.handle(&ControlRequest::set_gains(&K_LQR8, 5000, false).unwrap());
    assert!(r.is_ok(), "{:?}", r.error());
    let t0 = Instant::now();
    while s.active().source != GainSource::TrialRevert && t0.elapsed() < Duration::from_secs(10) {
        s.drain_events();
        std::thread::sleep(Duration::from_millis(1));
    }
    let a = s.active().clone();
    assert_eq!((a.gain_id, a.source), (1, GainSource::TrialRevert));
    assert_eq!(a.values, K_LQR4);
    assert!(a.applied_tick > r.applied_tick);
    let ids: Vec<u64> = s.history().records().iter().map(|r| r.gain_id).collect();
    assert_eq!(ids, [1, 2, 1]);
}

#[test]
fn arm_and_disarm_report_the_tick_and_the_state() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    s.drain_events();
    assert!(s.armed(), "armed at start");
    let r = s.handle(&ControlRequest::new(ControlKind::Disarm));
    assert!(r.is_ok(), "{:?}", r.error());
    assert!(!s.armed() && !r.status.armed());
    // Straight back on, before the robot tips past the arming bound.
    let r2 = s.handle(&ControlRequest::new(ControlKind::Arm));
    assert!(r2.is_ok(), "{:?}", r2.error());
    assert!(r2.applied_tick > r.applied_tick);
    assert!(s.armed() && r2.status.armed());
}

#[test]
fn arm_refused_gives_the_supervisors_reason() {
    // Limits no measured pitch is within.
    let mut rig = rig(true, |c| c.safety.arm_max_deg = 1e-12);
    let s = &mut rig.service;
    std::thread::sleep(Duration::from_millis(50));
    let e = error_of(&s.handle(&ControlRequest::new(ControlKind::Arm)));
    assert!(e.starts_with("arm refused at tick "), "{e}");
    assert!(!s.armed());
}

#[test]
fn references_are_applied_or_refused_by_name() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let cmd = |mode| ReferenceCommand {
        mode,
        value_rad: 1.0,
        rate_rad_s: 0.5,
        amplitude_rad: 0.0,
        period_s: 0.0,
    };
    let r = s.handle(&ControlRequest::set_reference(cmd(ReferenceMode::Hold), "").unwrap());
    assert!(r.is_ok() && r.applied_tick > 0, "{:?}", r.error());
    let r = s.handle(&ControlRequest::set_reference(cmd(ReferenceMode::Ramp), "").unwrap());
    assert!(r.is_ok(), "{:?}", r.error());
    let ok = ControlRequest::set_reference(cmd(ReferenceMode::Scenario), "thesis-tracking");
    assert!(s.handle(&ok.unwrap()).is_ok());
    let bad = ControlRequest::set_reference(cmd(ReferenceMode::Scenario), "nope").unwrap();
    let e = error_of(&s.handle(&bad));
    assert_eq!(e, "unknown scenario `nope` (known: thesis-tracking)");
}

#[test]
fn plugins_are_listed_from_the_plugin_dir() {
    let mut rig = rig(true, |_| {});
    let r = rig
        .service
        .handle(&ControlRequest::new(ControlKind::ListPlugins));
    assert!(r.is_ok());
    assert_eq!(r.text().unwrap(), "");
    std::fs::remove_dir_all(&rig.plugin_dir).unwrap();
    let e = error_of(
        &rig.service
            .handle(&ControlRequest::new(ControlKind::ListPlugins)),
    );
    assert!(
        e.starts_with(&format!("cannot list {}", rig.plugin_dir.display())),
        "{e}"
    );
}

#[test]
fn a_switch_to_a_missing_plugin_is_refused_and_changes_nothing() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let r = s.handle(&ControlRequest::switch_controller("no-such-plugin", "ts=0.6").unwrap());
    let e = error_of(&r);
    assert!(e.starts_with("controller switch refused: "), "{e}");
    assert!(e.contains("no-such-plugin"), "{e}");
    assert_eq!(r.status.controller().unwrap(), "lqr");
    assert_eq!(s.history().records().len(), 1);
    // The next set still gets id 2: the refused switch used none.
    assert_eq!(set(s, &K_LQR8).gain_id, 2);
}

#[test]
fn malformed_requests_are_answered_as_such() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    let mut unknown = ControlRequest::new(ControlKind::Status);
    unknown.kind = 999;
    let r = s.handle(&unknown);
    assert_eq!(r.kind, 999);
    assert!(
        error_of(&r).starts_with("malformed request: "),
        "{:?}",
        r.error()
    );
    let mut too_many = ControlRequest::set_gains(&K_LQR8, 0, false).unwrap();
    too_many.len = 1000;
    assert!(error_of(&s.handle(&too_many)).starts_with("malformed request: "));
    let mut bad_name = ControlRequest::switch_controller("lqr", "").unwrap();
    bad_name.name[0] = 0xff;
    assert!(error_of(&s.handle(&bad_name)).starts_with("malformed request: "));
    assert_eq!(s.history().records().len(), 1);
}

#[test]
fn the_gate_refuses_unidentified_senders_of_changes_only() {
    let mut rig = rig(true, |_| {});
    let listed = Access::from_config(&ControlSection {
        allow: ControlAccess::Listed,
        users: vec![],
        groups: vec![],
    })
    .unwrap();
    let set_req = ControlRequest::set_gains(&K_LQR8, 0, false).unwrap();
    let r = answer(&listed, &mut rig.service, &set_req, None);
    assert_eq!(
        error_of(&r),
        "permission denied: the sender's process cannot be identified"
    );
    assert_eq!(rig.service.history().records().len(), 1);
    let status = ControlRequest::new(ControlKind::Status);
    assert!(answer(&listed, &mut rig.service, &status, None).is_ok());
    // Our own process may.
    let r = answer(
        &listed,
        &mut rig.service,
        &set_req,
        Some(std::process::id()),
    );
    assert!(r.is_ok(), "{:?}", r.error());
}

#[test]
fn without_a_running_loop_a_change_times_out_and_is_not_recorded() {
    let mut rig = rig(false, |_| {});
    let e = error_of(&set(&mut rig.service, &K_LQR8));
    assert_eq!(
        e,
        "the loop did not apply the request within 2000 ms (is it running?)"
    );
    assert_eq!(rig.service.history().records().len(), 1);
}

fn excite(s: &mut Service, signal: &str, for_s: f64, pid: u32) -> ControlReply {
    s.handle_from(&ControlRequest::excite(signal, for_s).unwrap(), Some(pid))
}

fn status_line(s: &mut Service, key: &str) -> serde_json::Value {
    let r = s.handle(&ControlRequest::new(ControlKind::Status));
    let text = r.text().unwrap().to_string();
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no {key}= in {text}"));
    serde_json::from_str(line).unwrap()
}

#[test]
fn excitation_requests_are_checked_and_named() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    assert_eq!(
        error_of(&excite(s, "sine:1", 1.0, 10)),
        "excitation signal `sine:1`: expected gauss:SIGMA_V, prbs:AMP_V[:BAND_HZ] or chirp:AMP_V:F0_HZ:F1_HZ"
    );
    assert_eq!(
        error_of(&excite(s, "prbs:2", 1.0, 10)),
        "excitation prbs:2:5: amplitude 2 V is above safety.excite_max_v = 1.5 V"
    );
    assert_eq!(
        error_of(&excite(s, "gauss:0.3", 0.0, 10)),
        "excitation of 0 s: the duration must be in (0, 3600] s"
    );
    assert!(
        excite(s, "gauss:0.3", f64::NAN, 10)
            .error()
            .unwrap()
            .contains("NaN s")
    );
    assert_eq!(status_line(s, "excitation"), serde_json::Value::Null);
    assert!(s.handle(&ControlRequest::new(ControlKind::Disarm)).is_ok());
    assert_eq!(
        error_of(&excite(s, "gauss:0.3", 1.0, 10)),
        "excitation refused: the loop is disarmed (poise arm first)"
    );
}

#[test]
fn the_lease_holder_alone_excites_and_runs_confirm_trials() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    assert!(
        s.handle_from(&ControlRequest::lease(5000), Some(10))
            .is_ok()
    );
    let lease = status_line(s, "lease");
    assert_eq!(lease["holder_pid"], 10);
    // A second tuner is refused while the first holds the lease.
    let e = error_of(&s.handle_from(&ControlRequest::lease(5000), Some(11)));
    assert!(e.starts_with("the tuning lease is held by pid 10"), "{e}");
    let e = error_of(&excite(s, "prbs:0.5", 5.0, 11));
    assert!(e.starts_with("the tuning lease is held by pid 10"), "{e}");
    let mut trial = ControlRequest::set_gains(&K_LQR8, 5000, false).unwrap();
    trial.flags |= poise_ipc::control::request_flags::CONFIRM;
    let e = error_of(&s.handle_from(&trial, Some(11)));
    assert!(e.starts_with("the tuning lease is held by pid 10"), "{e}");

    assert!(excite(s, "prbs:0.5:4", 60.0, 10).is_ok());
    let x = status_line(s, "excitation");
    assert_eq!(x["signal"], "prbs:0.5:4");
    assert_eq!(x["amplitude_v"], 0.5);
    assert_eq!(x["holder_pid"], 10);
    let ends = x["ends_in_s"].as_f64().unwrap();
    assert!(ends > 0.0 && ends <= 60.0, "{ends}");
    assert!(
        s.handle(&ControlRequest::new(ControlKind::ExciteStop))
            .is_ok()
    );
    assert_eq!(status_line(s, "excitation"), serde_json::Value::Null);

    // The holder's confirm-trial, kept as autotune's: the history names both.
    trial.flags |= poise_ipc::control::request_flags::AUTOTUNE;
    let r = s.handle_from(&trial, Some(10));
    assert!(r.is_ok(), "{}", error_of(&r));
    let mut keep = ControlRequest::new(ControlKind::KeepTrial);
    keep.flags |= poise_ipc::control::request_flags::AUTOTUNE;
    let r = s.handle_from(&keep, Some(10));
    assert!(r.is_ok(), "{}", error_of(&r));
    let sources: Vec<GainSource> = s.history().records().iter().map(|r| r.source).collect();
    assert_eq!(
        sources,
        [
            GainSource::Config,
            GainSource::AutotuneTrial,
            GainSource::Autotune
        ]
    );
    assert_eq!(
        error_of(&s.handle_from(&keep, Some(10))),
        "no gain trial is running"
    );
    // Given up, the lease is free for another.
    assert!(s.handle_from(&ControlRequest::lease(0), Some(10)).is_ok());
    assert_eq!(status_line(s, "lease"), serde_json::Value::Null);
    assert!(
        s.handle_from(&ControlRequest::lease(1000), Some(11))
            .is_ok()
    );
}

#[test]
fn an_unrenewed_lease_reverts_its_confirm_trial() {
    let mut rig = rig(true, |_| {});
    let s = &mut rig.service;
    assert!(s.handle_from(&ControlRequest::lease(50), Some(10)).is_ok());
    let mut trial = ControlRequest::set_gains(&K_LQR8, 60_000, false).unwrap();
    trial.flags |= poise_ipc::control::request_flags::CONFIRM;
    let r = s.handle_from(&trial, Some(10));
    assert!(r.is_ok(), "{}", error_of(&r));
    let tried = r.gain_id;
    // 5 ticks of lease, at about a tick per 0.2 ms here.
    std::thread::sleep(Duration::from_millis(100));
    let st = s.handle(&ControlRequest::new(ControlKind::Status));
    assert_eq!(st.status.gain_id, 1, "back on the set before the trial");
    assert_eq!(s.history().active().source, GainSource::TrialRevert);
    assert_ne!(tried, 1);
    assert_eq!(status_line(s, "lease"), serde_json::Value::Null);
}
