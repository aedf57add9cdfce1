//! `poise bench soak`: a short run really runs the daemon, the rotating recorder, the
//! watch and the churn (CLI calls that all succeed, subscribers killed mid-stream), reports
//! every series for both processes, and leaves none of its iceoryx2 files behind.

use poise_tests::bin_dir;
use std::path::Path;
use std::process::Command;

#[test]
fn a_short_soak_churns_reports_every_series_and_cleans_up() {
    let out = Command::new(bin_dir().join("poise"))
        .args(["--json", "bench", "soak", "--seconds", "20"])
        .output()
        .expect("run poise bench soak");
    let v = poise_tests::parse_json(&out);
    assert!(
        out.status.success(),
        "{v} {}",
        String::from_utf8_lossy(&out.stderr)
    );

    for (process, names) in [
        ("daemon", &["rss_kb", "fds", "threads", "shm_maps"][..]),
        ("recorder", &["rss_kb", "fds", "threads", "shm_maps"][..]),
        ("ipc", &["shm_files", "root_files"][..]),
    ] {
        for name in names {
            let s = &v["series"][process][name];
            for key in ["start", "end", "slope_per_h"] {
                assert!(s[key].is_f64(), "{process} {name} {key}: {s}");
            }
            assert!(
                ["flat", "grows", "falls"].contains(&s["verdict"].as_str().unwrap_or("")),
                "{s}"
            );
        }
    }
    // A live process has resident memory, descriptors and a thread; the daemon maps its
    // services' shared memory, and the run has files under /dev/shm and its root.
    for process in ["daemon", "recorder"] {
        let s = &v["series"][process];
        assert!(s["rss_kb"]["end"].as_f64().unwrap() > 1000.0, "{s}");
        assert!(s["fds"]["end"].as_f64().unwrap() >= 3.0, "{s}");
        assert!(s["threads"]["end"].as_f64().unwrap() >= 1.0, "{s}");
        assert!(s["shm_maps"]["end"].as_f64().unwrap() >= 1.0, "{s}");
    }
    assert!(v["series"]["ipc"]["shm_files"]["end"].as_f64().unwrap() >= 1.0);
    assert!(v["series"]["ipc"]["root_files"]["end"].as_f64().unwrap() >= 1.0);
    assert!(v["samples"].as_u64().unwrap() >= 5, "{v}");

    let c = &v["churn"];
    assert!(c["cli_calls"].as_u64().unwrap() > 0, "{c}");
    assert_eq!(c["cli_failed"], 0, "{c}");
    assert!(c["subscribers_killed"].as_u64().unwrap() > 0, "{c}");
    assert!(c["subscribers_finished"].as_u64().unwrap() > 0, "{c}");
    assert_eq!(c["subscribers_failed"], 0, "{c}");
    assert!(c["failures"].as_array().unwrap().is_empty(), "{c}");
    assert!(v["daemon"]["ticks"].as_u64().unwrap() > 100, "{v}");
    // The rotating recorder left readable files, no more than --keep-files.
    let r = &v["recording"];
    assert!(r["samples"].as_u64().unwrap() > 0, "{r}");
    // Stopped with SIGTERM, the recorder closed its last file whole.
    assert_eq!(r["torn"], 0, "{r}");
    let files = r["files"].as_u64().unwrap();
    assert!(
        (1..=v["keep_files"].as_u64().unwrap()).contains(&files),
        "{r}"
    );
    // The daemon ran its controller and logged no error through the churn.
    assert_eq!(v["logs"]["poised"]["error"]["count"], 0, "{v}");
    assert_eq!(v["logs"]["recorder"]["error"]["count"], 0, "{v}");
    assert_eq!(v["exits"]["poised"], "exit status: 0", "{v}");
    assert_eq!(v["exits"]["recorder"], "exit status: 0", "{v}");

    // Nothing of its prefix left under /dev/shm, nothing under its root.
    let prefix = v["prefix"].as_str().unwrap();
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let root = Path::new(v["root"].as_str().unwrap());
    assert!(
        !root.exists() || std::fs::read_dir(root).unwrap().next().is_none(),
        "{} is not empty",
        root.display()
    );
    assert_eq!(v["left_after_cleanup"]["shm_files"], 0, "{v}");
}

#[test]
fn a_soak_refuses_a_daemon_that_logged_errors_at_start() {
    // poise and poised copied where no controller plugin is: the daemon starts, says at
    // ERROR that it found no controller, and the soak must not measure it for an hour.
    let dir = tempfile::tempdir().unwrap();
    for bin in ["poise", "poised"] {
        std::fs::copy(bin_dir().join(bin), dir.path().join(bin)).unwrap();
    }
    let out = Command::new(dir.path().join("poise"))
        .args(["--json", "bench", "soak", "--seconds", "30"])
        .output()
        .expect("run poise bench soak");
    let v = poise_tests::parse_json(&out);
    assert!(!out.status.success(), "{v}");
    let e = v["error"].as_str().unwrap_or("");
    assert!(e.contains("ERROR line(s) at start"), "{v}");
}
