//! `poise record --out DIR/` against a lockstep `poised` (every tick published losslessly):
//! `--split-every` gives files that each read on their own (the `mcap` crate, and Python's
//! `mcap` reader where it is installed) and together hold every tick once, which `poise
//! report` and `poise tune dd` read as one recording; `--split-size` splits every
//! compression; `--keep-files` leaves the newest; bad rotation options are refused before
//! recording starts.

use poise_tests::{World, parse_json};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A lockstep daemon that waits for the recorder, and `poise --json record --out DIR/ args`.
fn record(w: &World, dir: &Path, args: &[&str]) -> serde_json::Value {
    let mut d = w.spawn_daemon(
        "",
        &["--lockstep", "--duration", "60", "--wait-subscribers", "1"],
    );
    let mut out_arg = dir.as_os_str().to_owned();
    out_arg.push("/");
    let out = w
        .poise()
        .args(["--json", "record", "--out"])
        .arg(out_arg)
        .args(args)
        .output()
        .expect("poise record");
    assert!(
        out.status.success(),
        "poise record failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    d.stop();
    parse_json(&out)
}

/// The MCAP files in `dir`, by name.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

/// (state ticks, gains messages) of one file, through the `mcap` crate; it must have its
/// summary (it was closed completely).
fn read_mcap(path: &Path) -> (Vec<u64>, usize) {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap();
    assert!(summary.is_some(), "{}: no summary", path.display());
    let mut ticks = Vec::new();
    let mut gains = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match m.channel.topic.as_str() {
            "/poise/state" => ticks.push(v["tick"].as_u64().unwrap()),
            "/poise/gains" => gains += 1,
            _ => {}
        }
    }
    (ticks, gains)
}

/// The state ticks of one file through Python's `mcap` reader, or None without it.
fn read_mcap_python(path: &Path) -> Option<Vec<u64>> {
    let has = Command::new("python3")
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has {
        eprintln!("python3 with `mcap` not found: skipping the Python reader check");
        return None;
    }
    let script = [
        "import sys, json",
        "from mcap.reader import make_reader",
        "with open(sys.argv[1], 'rb') as f:",
        "    r = make_reader(f)",
        "    assert r.get_summary() is not None, 'no summary'",
        "    ms = r.iter_messages(topics=['/poise/state'])",
        "    ticks = [json.loads(m.data)['tick'] for _, _, m in ms]",
        "print(json.dumps(ticks))",
    ]
    .join("\n");
    let out = Command::new("python3")
        .args(["-c", &script])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python mcap on {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn split_every_ten_seconds_gives_files_that_read_alone_and_together() {
    let w = World::new("rotsplit");
    let dir = w.path("rec");
    let sum = record(&w, &dir, &["--split-every", "10", "--duration", "35"]);
    assert_eq!(sum["samples"], 3500, "{sum}");
    assert_eq!(sum["lost_ticks"], 0, "{sum}");
    let files = files(&dir);
    assert!(files.len() >= 4, "{files:?}");
    assert_eq!(sum["files"].as_array().unwrap().len(), files.len(), "{sum}");
    let mut all = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let name = f.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with(&format!("{}-", w.instance)), "{name}");
        let (ticks, gains) = read_mcap(f);
        assert!(!ticks.is_empty(), "{name}: no samples");
        // The first file may start before the gains topic has delivered its history (a
        // lockstep run is that fast); every later one opens with the set in use.
        assert!(
            i == 0 || gains >= 1,
            "{name}: does not open with the gain set in use"
        );
        assert!(
            name.ends_with(&format!("-{}.mcap", ticks[0])),
            "{name}: first tick {}",
            ticks[0]
        );
        if let Some(py) = read_mcap_python(f) {
            assert_eq!(py, ticks, "{name}: Python reads other ticks");
        }
        all.extend(ticks);
    }
    all.sort_unstable();
    for p in all.windows(2) {
        assert_eq!(p[1], p[0] + 1, "duplicate or gap after tick {}", p[0]);
    }
    assert_eq!(all.len(), 3500);
    one_recording_of_many_files(&w, &dir, &files);
}

/// `poise report` and `poise tune dd` read the directory, or several files, as one
/// recording in tick order: a file left out is a named gap, a file twice is refused.
fn one_recording_of_many_files(w: &World, dir: &Path, files: &[PathBuf]) {
    let (ok, v) = w.poise_json(&["report", dir.to_str().unwrap()]);
    assert!(ok, "{v}");
    assert_eq!(v["samples"], 3500, "{v}");
    assert!(v.get("gaps").is_none(), "{v}");
    // Given out of order and without the second file.
    let names: Vec<&str> = files.iter().map(|f| f.to_str().unwrap()).collect();
    let (ok, v) = w.poise_json(&["report", names[2], names[0]]);
    assert!(ok, "{v}");
    let second = read_mcap(&files[1]).0;
    let gap = serde_json::json!([[second[0] - 1, second[second.len() - 1] + 1]]);
    assert_eq!(v["gaps"], gap, "{v}");
    let text = w
        .poise()
        .args(["report", names[0], names[2]])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.contains(&format!(
            "after tick {}, next tick {}",
            second[0] - 1,
            second[second.len() - 1] + 1
        )),
        "{text}"
    );
    // dd reads across files too: the gap is in its window.
    let dd = |data: &[&str]| {
        let mut c = w.poise();
        c.args([
            "tune",
            "dd",
            "--method",
            "place",
            "--poles",
            "bessel:0.6",
            "--data",
        ]);
        c.args(data);
        let out = c.output().unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let err = dd(&[names[0], names[2]]);
    assert!(err.contains("the window has a gap"), "{err}");
    // A file twice, or the directory and one of its files: refused, naming the tick.
    for data in [
        vec![names[0], names[0]],
        vec![dir.to_str().unwrap(), names[1]],
    ] {
        let out = w.poise().arg("report").args(&data).output().unwrap();
        assert!(!out.status.success(), "{data:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("is in both") && err.contains("overlap"),
            "{data:?}: {err}"
        );
        let err = dd(&data);
        assert!(err.contains("is in both"), "{data:?}: {err}");
    }
}

#[test]
fn split_size_starts_new_files_of_every_compression() {
    for c in ["none", "lz4", "zstd"] {
        let w = World::new("rotsize");
        let dir = w.path("rec");
        let sum = record(
            &w,
            &dir,
            &["--split-size", "0.2", "--ticks", "4000", "--compression", c],
        );
        assert_eq!(sum["compression"], c, "{sum}");
        let files = files(&dir);
        let mut all = Vec::new();
        for f in &files {
            all.extend(read_mcap(f).0);
        }
        assert!(files.len() >= 2, "{c}: {files:?}");
        all.sort_unstable();
        assert_eq!(all, (all[0]..all[0] + 4000).collect::<Vec<u64>>(), "{c}");
    }
}

#[test]
fn keep_files_leaves_the_newest() {
    let w = World::new("rotkeep");
    let dir = w.path("rec");
    let sum = record(
        &w,
        &dir,
        &[
            "--split-every",
            "10",
            "--duration",
            "35",
            "--keep-files",
            "2",
        ],
    );
    let written: Vec<PathBuf> = sum["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| PathBuf::from(f.as_str().unwrap()))
        .collect();
    assert!(written.len() >= 4, "{sum}");
    assert_eq!(files(&dir), written[written.len() - 2..], "{sum}");
    assert_eq!(
        sum["deleted"].as_array().unwrap().len(),
        written.len() - 2,
        "{sum}"
    );
}

#[test]
fn bad_rotation_options_are_refused_before_recording() {
    let w = World::new("rotbad");
    let file = w.path("plain");
    std::fs::write(&file, "x").unwrap();
    let dir = format!("{}/", w.path("d").display());
    let under_file = format!("{}/sub/", file.display());
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--out", &under_file], "--out"),
        (vec!["--out", "/dev/null/x/"], "cannot create the directory"),
        (vec!["--out", &dir, "--split-every", "0"], "--split-every 0"),
        (
            vec!["--out", &dir, "--split-every", "-5"],
            "--split-every -5",
        ),
        (
            vec!["--out", &dir, "--split-every", "NaN"],
            "--split-every NaN",
        ),
        (vec!["--out", &dir, "--split-size", "0"], "--split-size 0"),
        (vec!["--out", &dir, "--keep-size", "-1"], "--keep-size -1"),
        (vec!["--out", &dir, "--keep-files", "0"], "--keep-files 0"),
        (vec!["--out", &dir, "--keep-files", "-2"], "--keep-files -2"),
        (vec!["--out", &dir, "--keep-files", "x"], "--keep-files"),
        (
            vec!["--out", "x.mcap", "--split-every", "10"],
            "--split-every needs --out DIR/",
        ),
        (
            vec!["--out", "x.csv", "--keep-files", "3"],
            "--keep-files needs --out DIR/",
        ),
    ];
    for (args, want) in cases {
        let out = w
            .poise()
            .args(["record", "--wait", "0.2"])
            .args(&args)
            .current_dir(w.dir.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(
            !err.contains("is poised running"),
            "{args:?}: checked too late: {err}"
        );
    }
}
