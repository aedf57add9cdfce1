//! `poised` as a system service: the sd_notify protocol under a notify-socket harness
//! (READY, STATUS, WATCHDOG, the watchdog stopping when the tick stalls, STOPPING), SIGHUP
//! reloads (good gains at a tick boundary, bad files changing nothing, fixed keys refused),
//! `--check-config`, `poise status` telling what the daemon runs with, journal-friendly
//! logs, control access for a second Unix user, and `systemd-analyze verify` on the units.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_ipc::state_flags as flags;
use poise_tests::{Daemon, World, bin_dir, read_samples};
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn spawn_with_env(w: &World, extra: &str, args: &[&str], env: &[(&str, &str)]) -> Daemon {
    let cfg = w.config("poised.toml", extra);
    let log = w.path("poised.log");
    let mut c = w.poised(&cfg);
    c.args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    for (k, v) in env {
        c.env(k, v);
    }
    Daemon {
        child: Some(c.spawn().expect("spawn poised")),
        log,
    }
}

fn hup(d: &Daemon) {
    let pid = Pid::from_raw(d.child.as_ref().expect("running").id() as i32);
    let _ = kill(pid, Signal::SIGHUP);
}

/// Wait until the daemon's log contains `needle` `count` times.
fn wait_log(d: &Daemon, needle: &str, count: usize) -> String {
    let t0 = Instant::now();
    loop {
        let log = d.log_text();
        if log.matches(needle).count() >= count {
            return log;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no {needle:?} in the log:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn status(w: &World) -> serde_json::Value {
    let (ok, v) = w.poise_json(&["status"]);
    assert!(ok, "{v}");
    v
}

fn k_of(v: &serde_json::Value) -> Vec<f64> {
    v["k"]
        .as_array()
        .expect("k")
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn toml_list(k: &[f64]) -> String {
    let v: Vec<String> = k.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", v.join(", "))
}

#[test]
fn notify_socket_sees_ready_status_watchdog_and_the_watchdog_stop_on_a_stall() {
    let w = World::new("notify");
    let sock = w.path("notify.sock");
    let rx = UnixDatagram::bind(&sock).unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    const STALL_AT: u64 = 300;
    let mut d = spawn_with_env(
        &w,
        "",
        &[],
        &[
            ("NOTIFY_SOCKET", sock.to_str().unwrap()),
            // Pet every 500 ms.
            ("WATCHDOG_USEC", "1000000"),
            ("POISE_TEST_STALL_AT_TICK", &STALL_AT.to_string()),
        ],
    );
    let mut buf = [0u8; 4096];
    let mut recv = || -> Option<String> {
        rx.recv(&mut buf)
            .ok()
            .map(|n| String::from_utf8_lossy(&buf[..n]).into_owned())
    };
    let mut before = Vec::new();
    let t0 = Instant::now();
    // The stall on purpose leaves tick STALL_AT - 1 as the last one completed. A loaded
    // machine may starve the loop briefly before that; the daemon reports that too and
    // recovers, and those messages stay in `before`.
    let expected = format!("STATUS=loop stalled: no tick since tick {}", STALL_AT - 1);
    loop {
        if let Some(m) = recv() {
            if m == expected {
                break;
            }
            before.push(m);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60) && d.is_running(),
            "no stall reported; messages {before:?}\n{}",
            d.log_text()
        );
    }
    assert!(
        before[0].starts_with("READY=1\nSTATUS=tick "),
        "first message {:?}",
        before[0]
    );
    let pets = before.iter().filter(|m| *m == "WATCHDOG=1").count();
    let statuses: Vec<&String> = before[1..]
        .iter()
        .filter(|m| m.starts_with("STATUS=tick "))
        .collect();
    assert!(
        pets >= 3,
        "{pets} watchdog pets before the stall: {before:?}"
    );
    assert!(!statuses.is_empty(), "no STATUS refresh: {before:?}");
    assert!(
        statuses[0].contains("armed, controller lqr, gain set 1"),
        "{statuses:?}"
    );
    // Five pet intervals after the stall: not one more WATCHDOG=1.
    let t1 = Instant::now();
    let mut after = Vec::new();
    while t1.elapsed() < Duration::from_millis(2500) {
        if let Some(m) = recv() {
            after.push(m);
        }
    }
    assert!(
        !after.iter().any(|m| m.contains("WATCHDOG=1")),
        "petted while stalled: {after:?}"
    );
    let log = d.log_text();
    assert!(log.contains("no longer petting the watchdog"), "{log}");
    assert!(d.stop().success(), "{}", d.log_text());
    let mut last = Vec::new();
    while let Some(m) = recv() {
        last.push(m);
    }
    assert!(
        last.iter().any(|m| m.starts_with("STOPPING=1")),
        "no STOPPING: {last:?}"
    );
}

#[test]
fn notify_socket_may_be_abstract() {
    let w = World::new("abstract");
    let name = format!("poise-test-notify-{}", std::process::id());
    let addr =
        <std::os::unix::net::SocketAddr as std::os::linux::net::SocketAddrExt>::from_abstract_name(
            name.as_bytes(),
        )
        .unwrap();
    let rx = UnixDatagram::bind_addr(&addr).unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let at = format!("@{name}");
    let mut d = spawn_with_env(&w, "", &[], &[("NOTIFY_SOCKET", &at)]);
    let mut buf = [0u8; 4096];
    let n = rx.recv(&mut buf).expect("a notification");
    assert!(buf[..n].starts_with(b"READY=1\n"), "{:?}", &buf[..n]);
    assert!(d.stop().success());
}

#[test]
fn sighup_applies_good_gains_at_a_tick_boundary_and_a_bad_file_changes_nothing() {
    let w = World::new("hup");
    let out = w.path("s.bin");
    let mut d = w.spawn_daemon("", &["--samples-out", out.to_str().unwrap()]);
    w.wait_ready(&mut d);
    let s0 = status(&w);
    assert_eq!(s0["gain_id"], 1);
    assert_eq!(
        s0["config_source"],
        w.path("poised.toml").display().to_string()
    );
    assert_eq!(s0["driver"], "sim");
    assert_eq!(s0["rate_hz"], 100.0);
    assert_eq!(
        Path::new(s0["plugin_dir"].as_str().unwrap()),
        bin_dir(),
        "{s0}"
    );
    let k1: Vec<f64> = k_of(&s0).iter().map(|k| k * 1.05).collect();

    // A good file: new gains and limits apply, the rate is refused.
    w.config(
        "poised.toml",
        &format!(
            "[loop]\nrate_hz = 200.0\n[controller]\ngains = {}\n[safety]\nfall_deg = 40.0\n[reference]\nvalue_rad = 0.5\n",
            toml_list(&k1)
        ),
    );
    hup(&d);
    let log = wait_log(&d, "reload: gain set 2 applied at tick ", 1);
    let s1 = status(&w);
    assert_eq!(s1["gain_id"], 2, "{s1}");
    for (a, b) in k_of(&s1).iter().zip(&k1) {
        assert!((a - b).abs() < 1e-12, "{:?} vs {k1:?}", k_of(&s1));
    }
    assert_eq!(s1["rate_hz"], 100.0);
    assert_eq!(s1["reloads"], 1);
    assert!(
        log.contains(
            "reload: loop.rate_hz changed (100.0 -> 200.0) but cannot change while poised runs"
        ),
        "{log}"
    );
    assert!(log.contains("fall at 40 deg"), "{log}");
    let log = wait_log(
        &d,
        "reload: reference Hold { value_rad: 0.5 } from tick ",
        1,
    );
    let applied_tick: u64 = log
        .split("reload: gain set 2 applied at tick ")
        .nth(1)
        .and_then(|r| r.split(':').next())
        .and_then(|t| t.trim().parse().ok())
        .expect("applied tick in the log");

    // Bad files: a syntax error, then unstable gains with a limit change beside them.
    w.config("poised.toml", "[controller\n");
    hup(&d);
    wait_log(&d, "failed, nothing changed", 1);
    w.config(
        "poised.toml",
        "[controller]\ngains = [0.25, 5.3, 0.091, 0.46]\n[safety]\nfall_deg = 30.0\n",
    );
    hup(&d);
    let log = wait_log(&d, "failed, nothing changed", 2);
    assert!(
        log.contains("controller.gains [0.25, 5.3, 0.091, 0.46]"),
        "{log}"
    );
    assert!(!log.contains("fall at 30 deg"), "{log}");
    assert!(d.is_running());
    let s2 = status(&w);
    assert_eq!(s2["gain_id"], 2, "{s2}");
    assert_eq!(k_of(&s2), k_of(&s1));
    assert_eq!(s2["reloads"], 1);
    assert!(d.stop().success(), "{}", d.log_text());

    // In the samples: gain set 1 up to the boundary, 2 from the applied tick on, no gap.
    let s = read_samples(&out);
    let i = s
        .iter()
        .position(|x| x.gain_id == 2)
        .expect("gain set 2 never ran");
    assert_eq!(s[i].tick, applied_tick);
    assert!(s[i].has(flags::GAINS_CHANGED));
    assert_eq!(s[i - 1].gain_id, 1);
    assert_eq!(s[i - 1].tick + 1, s[i].tick);
    assert!(s[i..].iter().all(|x| x.gain_id == 2));
    assert!(s.iter().all(|x| x.has(flags::ARMED) || x.tick == 0));
    // The reference moved once, to the reloaded hold value.
    assert_eq!(s[0].r_rad, 0.0);
    assert_eq!(s.last().unwrap().r_rad, 0.5);
}

#[test]
fn check_config_validates_what_the_daemon_checks_at_start() {
    let w = World::new("check");
    let run = |extra: &str| {
        let p = w.config("c.toml", extra);
        let out = Command::new(bin_dir().join("poised"))
            .arg("--check-config")
            .arg(&p)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let (code, text) = run("");
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("valid") && text.contains("controller lqr"),
        "{text}"
    );
    assert!(text.contains("closed-loop |z|max"), "{text}");
    for (extra, names) in [
        (
            "[controller]\nplugin = \"nonesuch\"\nparams = {}\n",
            "controller.plugin",
        ),
        (
            "[controller]\ngains = [0.25, 5.3, 0.091, 0.46]\n",
            "controller.gains",
        ),
        ("[plugins]\ndir = \"/nonexistent/poise\"\n", "plugins.dir"),
        (
            "[control]\nallow = \"listed\"\nusers = [\"no-such-user-poise\"]\n",
            "control.users",
        ),
        ("[control]\nallow = \"some\"\n", "allow"),
        ("[safety]\nfall_deg = 300.0\n", "safety.fall_deg"),
        ("[reference]\nmode = \"zigzag\"\n", "zigzag"),
        (
            "[controller]\nplugin = \"lqr\"\nparams = { cost_factor = -1.0 }\n",
            "controller.plugin",
        ),
    ] {
        let (code, text) = run(extra);
        assert_eq!(code, Some(2), "{extra:?} passed:\n{text}");
        assert!(text.contains(names), "{extra:?}: {text}");
    }
}

#[test]
fn logs_carry_levels_without_colour_and_journal_priorities_under_systemd() {
    use std::os::unix::fs::MetadataExt;
    let w = World::new("logs");
    let mut d = w.spawn_daemon("", &["--lockstep", "--duration", "1"]);
    assert!(d.wait(Duration::from_secs(60)).success());
    let plain = d.log_text();
    assert!(plain.contains(" INFO "), "{plain}");
    assert!(!plain.contains('\x1b'), "colour in a file: {plain:?}");

    let log = w.path("journal.log");
    let file = std::fs::File::create(&log).unwrap();
    let m = file.metadata().unwrap();
    let stream = format!("{}:{}", m.dev(), m.ino());
    let cfg = w.config("j.toml", "");
    let st = w
        .poised(&cfg)
        .args(["--lockstep", "--duration", "1"])
        .env("JOURNAL_STREAM", &stream)
        .stdout(Stdio::null())
        .stderr(file)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(!lines.is_empty());
    for l in &lines {
        assert!(
            l.starts_with("<6>INFO ") || l.starts_with("<4>WARN ") || l.starts_with("<3>ERROR "),
            "not a journal line: {l:?}"
        );
    }
    assert!(
        lines.iter().any(|l| l.contains("running: 100 Hz")),
        "{text}"
    );
}

/// A second Unix user, created for the test: (name, uid, gid), or why it cannot be.
fn second_user() -> Result<(String, u32, u32), String> {
    if !nix::unistd::getuid().is_root() {
        return Err("not root: cannot create a second user or run processes as one".into());
    }
    let name = "poise-t2";
    let id = |flag: &str| -> Option<u32> {
        let o = Command::new("id").args([flag, name]).output().ok()?;
        String::from_utf8_lossy(&o.stdout).trim().parse().ok()
    };
    if id("-u").is_none() {
        let out = Command::new("useradd")
            .args([
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                "--user-group",
                name,
            ])
            .output()
            .map_err(|e| format!("cannot run useradd: {e}"))?;
        if !out.status.success() && id("-u").is_none() {
            return Err(format!(
                "useradd {name} failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
    }
    match (id("-u"), id("-g")) {
        (Some(u), Some(g)) => Ok((name.to_string(), u, g)),
        _ => Err(format!("user {name} has no uid/gid after useradd")),
    }
}

/// Let other users reach the world's iceoryx2 root (tempdirs are 0700) and create their
/// ports' sockets in it, as in the iceoryx2 root `/run/poise/iceoryx2` of a deployment
/// (created 0777 by iceoryx2 under `dev_permissions`, inside the 0750 `/run/poise`).
fn open_up(w: &World) {
    use std::os::unix::fs::PermissionsExt;
    let mode = |p: &Path, m: u32| {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(m)).unwrap();
    };
    mode(w.dir.path(), 0o755);
    std::fs::create_dir_all(&w.root).unwrap();
    mode(&w.root, 0o777);
}

#[test]
fn a_second_user_can_subscribe_to_state_but_cannot_change_gains() {
    let (user, uid, gid) = match second_user() {
        Ok(u) => u,
        Err(why) => {
            eprintln!(
                "SKIPPED a_second_user_can_subscribe_to_state_but_cannot_change_gains: {why}"
            );
            return;
        }
    };
    let w = World::new("user2");
    open_up(&w);
    let mut d = w.spawn_daemon("[control]\nallow = \"listed\"\n", &[]);
    w.wait_ready(&mut d);
    let as_user = |args: &[&str]| {
        let mut c = w.poise();
        // std drops root's supplementary groups when it sets the uid as root.
        c.arg("--json").args(args).uid(uid).gid(gid);
        c.env("HOME", "/nonexistent");
        c.output().expect("run poise as the second user")
    };
    // Watch: 30 samples through shared memory, as the other user.
    let out = as_user(&["watch", "--ticks", "30"]);
    assert!(
        out.status.success(),
        "{user} cannot watch: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ticks: Vec<u64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["tick"].as_u64())
        .collect();
    assert_eq!(ticks.len(), 30, "{ticks:?}");
    assert!(ticks.windows(2).all(|p| p[1] == p[0] + 1), "{ticks:?}");
    // Status is read-only: allowed.
    let out = as_user(&["status"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Gains: refused, and nothing changed.
    let k: Vec<String> = k_of(&status(&w))
        .iter()
        .map(|v| format!("{}", v * 1.02))
        .collect();
    let mut args = vec!["gains", "set"];
    args.extend(k.iter().map(String::as_str));
    let out = as_user(&args);
    assert!(!out.status.success(), "{user} changed the gains");
    let v = poise_tests::parse_json(&out);
    let err = v["error"].as_str().unwrap_or_default();
    assert!(
        err.contains("permission denied") && err.contains(&format!("uid {uid}")),
        "{v}"
    );
    let out = as_user(&["disarm"]);
    assert!(!out.status.success(), "{user} disarmed the robot");
    assert_eq!(status(&w)["gain_id"], 1);
    assert!(d.log_text().contains("refused: permission denied"));
    // The daemon's own user (root here) may.
    let (ok, v) = w.poise_json(
        &[
            &["gains", "set"][..],
            &k.iter().map(String::as_str).collect::<Vec<_>>(),
        ]
        .concat(),
    );
    assert!(ok, "{v}");
    assert_eq!(v["gain_id"], 2);
    assert!(d.stop().success());
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn systemd_analyze_verifies_the_units() {
    let Ok(out) = Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!(
            "SKIPPED systemd_analyze_verifies_the_units: systemd-analyze is not installed (.ci/run installs the systemd package)"
        );
        return;
    };
    assert!(out.status.success());
    // The units name the installed binaries; point them at the built ones.
    let dir = tempfile::tempdir().unwrap();
    let bins = bin_dir();
    let mut files = Vec::new();
    for (src, dst) in [
        ("poised.service", "poised.service"),
        ("poise-record@.service", "poise-record@default.service"),
    ] {
        let text = std::fs::read_to_string(repo().join("deploy").join(src)).unwrap();
        let text = text
            .replace(
                "/usr/local/bin/poised",
                bins.join("poised").to_str().unwrap(),
            )
            .replace(
                "/usr/local/bin/poise ",
                &format!("{} ", bins.join("poise").display()),
            );
        let p = dir.path().join(dst);
        std::fs::write(&p, text).unwrap();
        files.push(p);
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg("--man=no")
        .args(&files)
        .env("SYSTEMD_UNIT_PATH", format!("{}:", dir.path().display()))
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "systemd-analyze verify failed:\n{text}"
    );
    // Every line it printed is about the test machine, not the units.
    for l in text.lines().filter(|l| !l.trim().is_empty()) {
        assert!(
            !l.contains("poised.service:") && !l.contains("poise-record@default.service:"),
            "systemd-analyze objects: {l}\n{text}"
        );
    }
}

#[test]
fn install_sh_stages_binaries_plugins_units_and_configs() {
    let stage = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .arg(repo().join("deploy/install.sh"))
        .arg("--no-build")
        .env("DESTDIR", stage.path())
        .env("POISE_BIN_DIR", bin_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "install.sh failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let s = stage.path();
    for f in [
        "usr/local/bin/poised",
        "usr/local/bin/poise",
        "usr/local/lib/poise/plugins/libpoise_plugin_lqr.so",
        "usr/local/lib/poise/plugins/libpoise_plugin_bessel.so",
        "usr/local/lib/poise/plugins/libpoise_plugin_itae.so",
        "usr/local/lib/poise/plugins/libpoise_plugin_dd.so",
        "usr/local/include/poise/poise_plugin.h",
        "etc/systemd/system/poised.service",
        "etc/systemd/system/poise-record@.service",
        "etc/poise/poised.toml",
        "etc/iceoryx2/iceoryx2.toml",
    ] {
        assert!(s.join(f).is_file(), "{f} not installed");
    }
    assert!(
        !s.join("usr/local/lib/poise/plugins/libpoise_plugin_testkit.so")
            .exists(),
        "the test kit plugin was installed"
    );
    // The staged example config, pointed at the staged plugins and an existing group,
    // passes the daemon's own check with the staged daemon.
    let cfg = std::fs::read_to_string(s.join("etc/poise/poised.toml"))
        .unwrap()
        .replace(
            "/usr/local/lib/poise/plugins",
            s.join("usr/local/lib/poise/plugins").to_str().unwrap(),
        )
        .replace("\"poise-ctl\"", "\"root\"");
    let p = s.join("check.toml");
    std::fs::write(&p, cfg).unwrap();
    let out = Command::new(s.join("usr/local/bin/poised"))
        .arg("--check-config")
        .arg(&p)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("controller lqr from"), "{text}");
    assert!(text.contains("groups [root]"), "{text}");
}

#[test]
fn a_correct_start_and_a_cli_call_log_no_warning() {
    // The embedded default, on this world's private prefix and root, with HOME and the
    // working directory in the scratch directory: iceoryx2's config search (which the
    // private settings go over) finds no file, as on a fresh machine. iceoryx2's own lazy
    // lookup warned "No config file was loaded" there on every start.
    let w = World::new("quiet");
    let cfg = w.config("poised.toml", "");
    let home = w.path("");
    let log = w.path("poised.log");
    let child = w
        .poised(&cfg)
        .current_dir(&home)
        .env("HOME", &home)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log file"))
        .spawn()
        .expect("spawn poised");
    let mut d = Daemon {
        child: Some(child),
        log,
    };
    w.wait_ready(&mut d);
    let out = w
        .poise()
        .current_dir(&home)
        .env("HOME", &home)
        .arg("status")
        .output()
        .expect("poise status");
    let cli = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{cli}");
    assert!(!cli.contains(" WARN "), "poise status warned:\n{cli}");
    assert!(d.stop().success());
    let text = d.log_text();
    assert!(text.contains("running"), "{text}");
    assert!(!text.contains(" WARN "), "poised warned:\n{text}");
}
