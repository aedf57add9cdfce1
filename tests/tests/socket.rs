//! The control socket between real processes: `poise` calls go over it while the daemon
//! serves it, fall back to the iceoryx2 service when it is gone, and garbage sent to it
//! is answered with what was wrong while the loop ticks on. A daemon killed with SIGKILL
//! leaves its socket file; the next start replaces it without a warning.

use poise_ipc::ControlReply;
use poise_tests::World;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// `poise --json <args>` with the CLI's stage timing on: (success, JSON, stderr).
fn timed(w: &World, args: &[&str]) -> (bool, serde_json::Value, String) {
    let out = w
        .poise()
        .env("POISE_CLI_TIMING", "1")
        .arg("--json")
        .args(args)
        .output()
        .expect("run poise");
    let v = poise_tests::parse_json(&out);
    (
        out.status.success(),
        v,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_calls_use_the_socket_and_fall_back_to_shared_memory_without_it() {
    let w = World::new("socket");
    let path = w.ipc().control_socket_path().unwrap();
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    assert!(path.exists(), "no control socket at {}", path.display());

    let (ok, v, err) = timed(&w, &["status"]);
    assert!(ok, "{v}");
    assert!(err.contains("socket connected"), "{err}");
    assert!(!err.contains("node created"), "{err}");
    let kf: Vec<f64> = v["k"]
        .as_array()
        .unwrap_or_else(|| panic!("no gains in {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let k: Vec<String> = kf.iter().map(|x| format!("{}", x * 1.01)).collect();
    let mut set = vec!["gains", "set"];
    set.extend(k.iter().map(String::as_str));
    let (ok, v, err) = timed(&w, &set);
    assert!(ok, "{v}");
    assert!(err.contains("socket connected"), "{err}");
    assert_eq!(v["gain_id"], 2, "{v}");
    // A refused set over the socket names the daemon's reason: the gains flipped in sign
    // are positive feedback.
    let flipped: Vec<String> = kf.iter().map(|x| format!("{}", -x)).collect();
    let mut bad = vec!["gains", "set"];
    bad.extend(flipped.iter().map(String::as_str));
    let (ok, v, err) = timed(&w, &bad);
    assert!(!ok, "{v}");
    assert!(err.contains("socket connected"), "{err}");
    let why = v["error"].as_str().unwrap_or_default();
    assert!(
        why.contains("closed loop on the model is not stable enough"),
        "{v}"
    );

    // Without the socket file the CLI reaches the same daemon through iceoryx2.
    std::fs::remove_file(&path).unwrap();
    let (ok, v, err) = timed(&w, &["status"]);
    assert!(ok, "{v}");
    assert!(!err.contains("socket connected"), "{err}");
    assert!(err.contains("server seen"), "{err}");
    assert_eq!(v["gain_id"], 2, "{v}");
    assert!(d.stop().success());
    // The one WARN is the refused set's.
    let log = d.log_text();
    let warns: Vec<&str> = log.lines().filter(|l| l.contains("WARN")).collect();
    assert_eq!(warns.len(), 1, "{log}");
    assert!(warns[0].contains("not stable enough"), "{log}");
}

#[test]
fn garbage_on_the_socket_is_answered_and_the_loop_ticks_on() {
    let w = World::new("sockgarb");
    let path = w.ipc().control_socket_path().unwrap();
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let me = UnixDatagram::bind_addr(
        &SocketAddr::from_abstract_name(format!("poise-test-{}", std::process::id())).unwrap(),
    )
    .unwrap();
    me.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let before = w.tick();
    let mut buf = vec![0u8; 4096];
    for garbage in [&b"hello"[..], &[0xffu8; 600][..], &[0u8; 512][..]] {
        me.send_to(garbage, &path).unwrap();
        let n = me.recv(&mut buf).expect("a reply to garbage");
        assert_eq!(n, size_of::<ControlReply>());
        let reply: ControlReply = bytemuck::pod_read_unaligned(&buf[..n]);
        assert!(
            !reply.is_ok(),
            "garbage of {} bytes accepted",
            garbage.len()
        );
        let text = reply.error().unwrap().to_string();
        if garbage.len() == 512 {
            // The right size, but kind 0 and version 0: the service's own refusal.
            assert!(!text.is_empty());
        } else {
            assert!(
                text.contains("512 bytes") && text.contains(&format!("was {}", garbage.len())),
                "{text}"
            );
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(d.is_running(), "{}", d.log_text());
    let after = w.tick();
    assert!(after > before + 20, "ticks {before} → {after}");
    assert!(d.stop().success());
}

#[test]
fn a_killed_daemons_socket_file_is_replaced_by_the_next_start() {
    let w = World::new("sockkill");
    let path = w.ipc().control_socket_path().unwrap();
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let mut child = d.child.take().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(path.exists(), "SIGKILL leaves the socket file");
    // Nobody serves it: the CLI says no daemon answers (after iceoryx2's wait).
    let (ok, v, _) = timed(&w, &["status"]);
    assert!(!ok, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap_or_default()
            .contains("no daemon"),
        "{v}"
    );

    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let (ok, v, err) = timed(&w, &["status"]);
    assert!(ok, "{v}");
    assert!(err.contains("socket connected"), "{err}");
    assert!(d.stop().success());
    let log = d.log_text();
    assert!(!log.contains("WARN") && !log.contains("ERROR"), "{log}");
    assert!(!path.exists(), "a stopped daemon removes its socket file");
}
