//! With `realtime.isolate_loop`, the daemon says which CPU its loop has to itself
//! (`loop_cpu` in `poise status --json`), and the tools that run beside it for long (here
//! a `poise watch` and a `poise record`) move off that CPU, so they are never woken on the
//! core whose timer is about to fire the tick.

use poise_tests::World;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The CPUs a process may run on, from `/proc/<pid>/status` (`Cpus_allowed_list: 0-1,3`).
fn allowed(pid: u32) -> Vec<usize> {
    allowed_at(&format!("/proc/{pid}/status"))
}

/// Each of the daemon's threads by name (`/proc/<pid>/task/<tid>/comm`), with its CPUs.
fn threads(pid: u32) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).expect("proc task") {
        let dir = t.expect("task entry").path();
        let Ok(comm) = std::fs::read_to_string(dir.join("comm")) else {
            continue; // a thread that ended meanwhile
        };
        out.push((
            comm.trim().to_string(),
            allowed_at(&dir.join("status").display().to_string()),
        ));
    }
    out
}

fn allowed_at(status: &str) -> Vec<usize> {
    let text = std::fs::read_to_string(status).expect("proc status");
    let list = text
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .expect("Cpus_allowed_list")
        .trim()
        .to_string();
    let mut cpus = Vec::new();
    for part in list.split(',') {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()),
            None => cpus.push(part.parse().unwrap()),
        }
    }
    cpus
}

/// Wait until `c`'s allowed CPUs no longer hold `cpu` (it moves once it is subscribed).
fn moves_off(c: &mut Child, cpu: usize, what: &str) -> Vec<usize> {
    let t0 = Instant::now();
    loop {
        assert!(c.try_wait().unwrap().is_none(), "{what} exited");
        let now = allowed(c.id());
        if !now.contains(&cpu) {
            return now;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{what} still allowed on the loop's CPU {cpu}: {now:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn tools_beside_the_daemon_keep_off_the_loops_cpu() {
    let mine = allowed(std::process::id());
    if mine.len() < 2 {
        eprintln!("skipped: this process may run on one CPU only ({mine:?})");
        return;
    }
    let w = World::new("cpus");
    let mut d = w.spawn_daemon("[realtime]\nisolate_loop = true\n", &[]);
    w.wait_ready(&mut d);
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    let cpu = v["loop_cpu"]
        .as_u64()
        .unwrap_or_else(|| panic!("no loop_cpu in {v}")) as usize;
    assert!(mine.contains(&cpu), "loop CPU {cpu} not among {mine:?}");
    // The loop thread is on that CPU alone, and none of the daemon's other threads is.
    let rest: Vec<usize> = mine.iter().copied().filter(|&c| c != cpu).collect();
    let ts = threads(d.child.as_ref().expect("running").id());
    assert!(ts.iter().any(|(n, _)| n == "poise-rt"), "{ts:?}");
    for (name, cpus) in &ts {
        let want = if name == "poise-rt" {
            &vec![cpu]
        } else {
            &rest
        };
        assert_eq!(cpus, want, "daemon thread {name}: {ts:?}");
    }

    let spawn = |args: &[&str]| {
        w.poise()
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn poise")
    };
    let mut watch = spawn(&["watch"]);
    let out = w.path("r.csv").display().to_string();
    let mut rec = spawn(&["record", "--out", &out]);
    for (c, what) in [(&mut watch, "poise watch"), (&mut rec, "poise record")] {
        let now = moves_off(c, cpu, what);
        assert_eq!(now, rest, "{what}");
    }
    // Without isolation there is no loop CPU.
    let _ = watch.kill();
    let _ = rec.kill();
    let _ = watch.wait();
    let _ = rec.wait();
    d.stop();

    let w2 = World::new("cpus2");
    let mut d2 = w2.spawn_daemon("", &[]);
    w2.wait_ready(&mut d2);
    let (ok, v) = w2.poise_json(&["status"]);
    assert!(ok && v.get("loop_cpu").is_none(), "{v}");
    d2.stop();
}
