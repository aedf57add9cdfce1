//! A full disk is not a crash: `poise record --out DIR/` on a small tmpfs (mounted here
//! when the test runs as root; skipped otherwise, saying why) survives the disk filling up,
//! logs one error, resumes in a new file once space is freed and reports the gap in ticks;
//! the real-time daemon's tick advances throughout, and every file left reads whole.

use poise_tests::{World, parse_json};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Result<Tmpfs, String> {
        if !nix::unistd::geteuid().is_root() {
            return Err("not root: cannot mount a tmpfs".into());
        }
        std::fs::create_dir_all(dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "mount -t tmpfs failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn tick(w: &World) -> u64 {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    v["tick"].as_u64().unwrap()
}

fn wait_for(log: &Path, what: &str, timeout: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains(what) {
            return text;
        }
        assert!(
            t0.elapsed() < timeout,
            "no {what:?} in the recorder's log:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Fill the disk: write until it refuses.
fn fill(path: &Path) {
    use std::io::Write;
    let mut f = std::fs::File::create(path).unwrap();
    let block = vec![0u8; 16 * 1024];
    while f.write_all(&block).is_ok() {}
    let _ = f.sync_all();
}

#[test]
fn the_recorder_survives_a_full_disk_and_resumes() {
    let w = World::new("fulldisk");
    let disk = w.path("disk");
    let _mount = match Tmpfs::mount(&disk, "1m") {
        Ok(m) => m,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let log = w.path("record.log");
    let rec = w
        .poise()
        .args([
            "--json",
            "record",
            "--compression",
            "none",
            "--split-every",
            "2",
        ])
        .arg("--out")
        .arg(format!("{}/", disk.display()))
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let filler = disk.join("filler");
    fill(&filler);
    let text = wait_for(&log, "ERROR", Duration::from_secs(20));
    let tick_full = tick(&w);
    std::thread::sleep(Duration::from_secs(4));
    // Still paused: one error for the whole outage.
    assert_eq!(text.matches("ERROR").count(), 1, "{text}");
    std::fs::remove_file(&filler).unwrap();
    wait_for(&log, "resumed", Duration::from_secs(20));
    std::thread::sleep(Duration::from_secs(2));
    let df = Command::new("df").arg(&disk).output().unwrap();
    eprintln!("{}", String::from_utf8_lossy(&df.stdout));
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(rec.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let out = rec.wait_with_output().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(out.status.success(), "recorder failed:\n{text}");
    let sum = parse_json(&out);
    assert_eq!(sum["ended_by"], "signal", "{sum}");
    let gaps = sum["disk_gaps"].as_array().unwrap();
    assert!(!gaps.is_empty(), "{sum}");
    let (a, b) = (gaps[0][0].as_u64().unwrap(), gaps[0][1].as_u64().unwrap());
    assert!(b > a + 1, "{sum}");
    assert!(
        text.contains(&format!("after a gap of {} ticks", b - a - 1)),
        "{text}"
    );
    // The daemon never noticed.
    assert!(d.child.as_mut().unwrap().try_wait().unwrap().is_none());
    assert!(tick(&w) > tick_full + 300);
    // Every file left reads whole.
    let mut files = 0;
    for e in std::fs::read_dir(&disk).unwrap() {
        let p = e.unwrap().path();
        let bytes = std::fs::read(&p).unwrap();
        assert!(
            matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
            "{}: no summary",
            p.display()
        );
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            m.unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        }
        files += 1;
    }
    assert!(files >= 1, "{files} files");
    eprintln!("the recorder said:\n{text}");
    d.stop();
}

#[test]
fn with_retention_a_full_disk_costs_the_oldest_file_not_the_recording() {
    let w = World::new("fullkeep");
    let disk = w.path("disk");
    let _mount = match Tmpfs::mount(&disk, "1m") {
        Ok(m) => m,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);
    let log = w.path("record.log");
    // --keep-files alone would never bound it: the disk fills first (57 kB/s uncompressed).
    let rec = w
        .poise()
        .args([
            "--json",
            "record",
            "--compression",
            "none",
            "--split-every",
            "1",
        ])
        .args(["--keep-files", "1000", "--duration", "30"])
        .arg("--out")
        .arg(format!("{}/", disk.display()))
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let out = rec.wait_with_output().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(out.status.success(), "recorder failed:\n{text}");
    let sum = parse_json(&out);
    assert_eq!(sum["ended_by"], "limit", "{sum}");
    assert!(!text.contains("ERROR"), "{text}");
    assert!(text.contains("to make room"), "{text}");
    assert!(!sum["deleted"].as_array().unwrap().is_empty(), "{sum}");
    for e in std::fs::read_dir(&disk).unwrap() {
        let p = e.unwrap().path();
        let bytes = std::fs::read(&p).unwrap();
        assert!(
            matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
            "{}: no summary; the recorder said:\n{text}\n{sum}",
            p.display()
        );
    }
    d.stop();
}
