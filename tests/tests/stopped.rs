//! Processes stopped and continued (Ctrl-Z then `fg`, a debugger or profiler attaching)
//! keep going. On Linux a socket wait with a timeout returns EINTR after SIGSTOP/SIGCONT
//! even without a handler; iceoryx2's listener reports it as `InterruptSignal`, on which
//! the recorder exited. Now the recorder loses no tick, the watch stays up, and the daemon
//! still answers and ticks.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_tests::World;
use std::process::{Child, Stdio};
use std::time::Duration;

fn signal(c: &Child, s: Signal) {
    kill(Pid::from_raw(c.id() as i32), s).expect("kill");
}

/// Three stops of 200 ms each, well inside the state buffer (512 ticks).
fn stop_and_continue(children: &[&Child]) {
    for _ in 0..3 {
        children.iter().for_each(|c| signal(c, Signal::SIGSTOP));
        std::thread::sleep(Duration::from_millis(200));
        children.iter().for_each(|c| signal(c, Signal::SIGCONT));
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[test]
fn stopped_and_continued_processes_keep_going() {
    let w = World::new("stopped");
    let mut d = w.spawn_daemon("", &[]);
    w.wait_ready(&mut d);

    let mut rec = w
        .poise()
        .args(["--json", "record", "--out"])
        .arg(w.path("r.csv"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("poise record");
    let mut watch = w
        .poise()
        .args(["watch"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("poise watch");
    std::thread::sleep(Duration::from_millis(500));
    stop_and_continue(&[&rec, &watch]);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        rec.try_wait().unwrap().is_none(),
        "the recorder exited after SIGSTOP/SIGCONT"
    );
    assert!(
        watch.try_wait().unwrap().is_none(),
        "the watch exited after SIGSTOP/SIGCONT"
    );

    // The daemon itself, stopped and continued, answers and ticks on.
    let child = d.child.as_ref().expect("daemon child");
    let before = w.tick();
    stop_and_continue(&[child]);
    std::thread::sleep(Duration::from_millis(300));
    assert!(d.is_running(), "poised exited:\n{}", d.log_text());
    let after = w.tick();
    assert!(after > before + 50, "ticks {before} → {after}");

    signal(&rec, Signal::SIGTERM);
    signal(&watch, Signal::SIGTERM);
    let out = rec.wait_with_output().expect("wait recorder");
    assert!(
        out.status.success(),
        "poise record: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = poise_tests::parse_json(&out);
    // The recorder's own stops lost nothing; the daemon's stops are not gaps either (the
    // loop resumes at its next tick number, it does not skip numbers).
    assert!(v["samples"].as_u64().unwrap() > 200, "{v}");
    assert_eq!(v["lost_ticks"].as_u64(), Some(0), "{v}");
    // The watch has no handler: SIGTERM ends it, which it must still have been alive for.
    use std::os::unix::process::ExitStatusExt;
    let st = watch.wait().expect("wait watch");
    assert_eq!(
        st.signal(),
        Some(Signal::SIGTERM as i32),
        "poise watch: {st}"
    );
    d.stop();
}
