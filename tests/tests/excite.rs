//! `poise excite` against `poised` running in real time on the simulated robot, from other
//! processes: the signal in the recorded stream (flagged, bounded by the cap, added to the
//! controller's output), the status while it runs, refusals by name with the loop
//! untouched, a second client refused while the first holds the lease, and a SIGKILLed
//! client whose excitation ends by itself when its lease lapses.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_ipc::state_flags as flags;
use poise_tests::{Recorder, World, assert_contiguous};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

fn spawn_excite(w: &World, signal: &str, for_s: &str) -> Child {
    w.poise()
        .args(["--json", "excite", "--signal", signal, "--for", for_s])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn poise excite")
}

/// Poll `poise status` until the excitation is `running` (or not), at most 20 s.
fn wait_excitation(w: &World, running: bool) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let (ok, v) = w.poise_json(&["status"]);
        assert!(ok, "{v}");
        if v["excitation"].is_object() == running {
            return v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "excitation still {}: {v}",
            if running { "absent" } else { "running" }
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_excitation_runs_bounded_reports_itself_and_ends_with_its_time() {
    let w = World::new("excite");
    let mut d = w.spawn_daemon("[safety]\nexcite_max_v = 0.8\n", &[]);
    w.wait_ready(&mut d);
    let (ok, st) = w.poise_json(&["status"]);
    assert!(
        ok && st["excitation"].is_null() && st["lease"].is_null(),
        "{st}"
    );

    // Refused by name, the loop untouched.
    for (signal, want) in [
        ("sine:1", "excitation signal `sine:1`: expected"),
        (
            "prbs:1.2",
            "amplitude 1.2 V is above safety.excite_max_v = 0.8 V",
        ),
        ("chirp:0.5:1", "excitation signal `chirp:0.5:1`"),
    ] {
        let (ok, v) = w.poise_json(&["excite", "--signal", signal, "--for", "1"]);
        assert!(!ok, "{signal}: {v}");
        let e = v["error"].as_str().unwrap();
        assert!(e.contains(want), "{signal}: {e}");
    }

    let rec = Recorder::start(&w);
    let mut first = spawn_excite(&w, "prbs:0.6:5", "1.5");
    let running = wait_excitation(&w, true);
    let x = &running["excitation"];
    assert_eq!(x["signal"], "prbs:0.6:5");
    assert_eq!(x["amplitude_v"], 0.6);
    assert_eq!(x["holder_pid"], first.id());
    assert_eq!(running["lease"]["holder_pid"], first.id());

    // A second tuner is refused while the first holds the lease.
    let (ok, v) = w.poise_json(&["excite", "--signal", "gauss:0.2", "--for", "1"]);
    assert!(!ok, "{v}");
    let e = v["error"].as_str().unwrap();
    assert!(
        e.starts_with(&format!("the tuning lease is held by pid {}", first.id())),
        "{e}"
    );

    let out = first.wait().expect("poise excite");
    assert!(out.success(), "poise excite failed");
    let end = wait_excitation(&w, false);
    assert!(end["lease"].is_null(), "given up at the end: {end}");
    let s = rec.stop_after_tick(end["tick"].as_u64().unwrap());
    assert_contiguous(&s);
    let excited: Vec<_> = s.iter().filter(|x| x.has(flags::EXCITING)).collect();
    // 1.5 s at 100 Hz, every tick of it in one run.
    assert_eq!(excited.len(), 150, "ticks excited");
    assert_eq!(
        excited.last().unwrap().tick - excited[0].tick,
        149,
        "one run"
    );
    for x in &excited {
        assert_eq!(x.excitation_v.abs(), 0.6, "tick {}: PRBS level", x.tick);
        // Added to the controller's output before the limits.
        if !x.has(flags::SATURATED) {
            assert!((x.u_v - (x.u_raw_v + x.excitation_v)).abs() < 1e-9);
        }
    }
    assert!(
        s.iter()
            .filter(|x| !x.has(flags::EXCITING))
            .all(|x| x.excitation_v == 0.0)
    );
    assert!(s.iter().all(|x| x.has(flags::ARMED)), "it kept balancing");
    assert!(d.is_running(), "{}", d.log_text());
}

#[test]
fn a_killed_clients_excitation_ends_when_its_lease_lapses() {
    let w = World::new("excitekill");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let rec = Recorder::start(&w);
    let mut client = spawn_excite(&w, "gauss:0.3", "600");
    let running = wait_excitation(&w, true);
    assert_eq!(running["excitation"]["holder_pid"], client.id());
    std::thread::sleep(Duration::from_millis(500));
    let killed_at = w.tick();
    kill(Pid::from_raw(client.id() as i32), Signal::SIGKILL).unwrap();
    let _ = client.wait();
    let t0 = Instant::now();
    let end = wait_excitation(&w, false);
    eprintln!(
        "excitation ended {:.2} s after the SIGKILL (lease 1 s)",
        t0.elapsed().as_secs_f64()
    );
    let s = rec.stop_after_tick(end["tick"].as_u64().unwrap());
    let last = s
        .iter()
        .filter(|x| x.has(flags::EXCITING))
        .map(|x| x.tick)
        .max()
        .unwrap();
    eprintln!(
        "last excited tick {last}, {} ticks after the kill was sent",
        last as i64 - killed_at as i64
    );
    assert!(s.iter().all(|x| x.has(flags::ARMED)));
    let log = d.log_text();
    assert!(
        log.contains("excitation ended at tick") && log.contains("lease ended"),
        "{log}"
    );
    assert!(
        !log.contains("WARN"),
        "a lapse is no misbehaviour of the loop: {log}"
    );
}
