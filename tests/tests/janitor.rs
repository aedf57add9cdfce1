//! A peer killed with SIGKILL leaves its iceoryx2 node behind (its files under the root, a
//! port slot); the daemon's janitor thread cleans it up within a scan period, so a
//! daemon that runs for months beside watches and recorders that die does not pile them
//! up, and new subscribers still find a slot.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_tests::World;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Entries of the iceoryx2 root's node directory (one directory and a few monitor files
/// per node).
fn node_entries(root: &Path) -> usize {
    std::fs::read_dir(root.join("nodes")).map_or(0, |d| d.count())
}

#[test]
fn the_nodes_of_killed_peers_are_cleaned_up_while_the_daemon_runs() {
    let w = World::new("janitor");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let quiet = node_entries(&w.root);
    assert!(quiet > 0, "no nodes under {}", w.root.display());

    let mut watchers = Vec::new();
    for _ in 0..3 {
        watchers.push(
            w.poise()
                .args(["watch"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("poise watch"),
        );
    }
    let t0 = Instant::now();
    while node_entries(&w.root) <= quiet {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the watches made no nodes"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Let them subscribe, then kill them without a chance to clean up.
    std::thread::sleep(Duration::from_millis(500));
    let crowded = node_entries(&w.root);
    for c in &mut watchers {
        kill(Pid::from_raw(c.id() as i32), Signal::SIGKILL).unwrap();
        c.wait().unwrap();
    }
    assert_eq!(
        node_entries(&w.root),
        crowded,
        "SIGKILL cleaned up by itself"
    );

    // One scan period (10 s) and a margin; no other process runs meanwhile.
    let t0 = Instant::now();
    while node_entries(&w.root) > quiet {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{} node entries left, {quiet} before the watches",
            node_entries(&w.root)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(d.is_running(), "{}", d.log_text());
    d.stop();
}
