//! `poise bench serial`: the robot path's dead time. For each clock of the serial driver —
//! paced by the frames (the default) and free-running on the daemon's own deadlines — it
//! starts `poise fakebot` on a pty and a `poised` with `[driver] kind = "serial"` on it
//! (its own instance and private iceoryx2 files), lets it balance for `--seconds`, and
//! reads the driver's frame arrival → command written latency from `poise status --json`
//! (`serial.latency`: p50/p99 exact over the last 1024 commands, mean and max since start).
//! `--fifo` runs the daemon with `[realtime] sched_fifo = true` (its loop and serial
//! reader threads SCHED_FIFO; needs the right, else the daemon warns and runs SCHED_OTHER).

use crate::error::CliError;
use poise_bench::poised_path;
use poise_ipc::IpcConfig;
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

/// A child process killed (and reaped) when dropped.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The emulated robot on a pty linked at `link`; its stdin is kept open (it quits on EOF).
fn spawn_fakebot(link: &Path) -> Result<(Killed, ChildStdin), CliError> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(["fakebot", "--seed", "1", "--theta0-deg", "1.0", "--link"])
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start poise fakebot: {e}"))?;
    let stdin = child.stdin.take().ok_or("fakebot stdin")?;
    let mut stdout = BufReader::new(child.stdout.take().ok_or("fakebot stdout")?);
    let child = Killed(child);
    let mut line = String::new();
    stdout.read_line(&mut line)?;
    if !line.starts_with("pty /dev/") {
        return Err(format!("poise fakebot said {line:?}, not its pty").into());
    }
    // Keep reading (and dropping) what it prints, so it never blocks on a full pipe.
    std::thread::spawn(move || {
        let mut sink = String::new();
        while stdout.read_line(&mut sink).is_ok_and(|n| n > 0) {
            sink.clear();
        }
    });
    Ok((child, stdin))
}

/// `poise --json status` against the isolated daemon; its JSON, if it answered.
fn status(instance: &str, prefix: &str, root: &Path) -> Option<Value> {
    let out = Command::new(std::env::current_exe().ok()?)
        .args(["--json", "--instance", instance, "status"])
        .env("POISE_IPC_PREFIX", prefix)
        .env("POISE_IPC_ROOT", root)
        .stderr(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

/// One run with `paced_by_frames = paced`: the `serial.latency` figures and the link's.
fn one_run(dir: &Path, paced: bool, seconds: f64, fifo: bool) -> Result<Value, CliError> {
    let tag = if paced { "paced" } else { "free" };
    let pid = std::process::id();
    let instance = format!("bench-serial-{pid}-{tag}");
    let prefix = format!("bz{pid}{tag}_");
    let root = dir.join(format!("iox2-{tag}"));
    let link = dir.join(format!("robot-{tag}"));
    let (_bot, mut bot_in) = spawn_fakebot(&link)?;
    let cfg = dir.join(format!("poised-{tag}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "instance = \"{instance}\"\n[loop]\nstatus_line = false\n[driver]\nkind = \"serial\"\npath = \"{}\"\npaced_by_frames = {paced}\n[realtime]\nsched_fifo = {fifo}\n[ipc]\nprefix = \"{prefix}\"\nroot = \"{}\"\n",
            link.display(),
            root.display()
        ),
    )?;
    let daemon = Killed(
        Command::new(poised_path()?)
            .arg("--config")
            .arg(&cfg)
            .arg("--quiet")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot start poised: {e}"))?,
    );
    let t0 = Instant::now();
    while status(&instance, &prefix, &root).is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            return Err(format!("poised ({tag}) did not answer status within 20 s").into());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let st = status(&instance, &prefix, &root)
        .ok_or_else(|| format!("poised ({tag}) stopped answering status"))?;
    drop(daemon);
    let _ = writeln!(bot_in, "quit");
    let _ = IpcConfig::isolated(&instance, &prefix, &root).remove_private_shm();
    let s = &st["serial"];
    let l = &s["latency"];
    if !l.is_object() {
        return Err(format!("poised ({tag}): no serial.latency in its status: {st}").into());
    }
    Ok(json!({
        "paced_by_frames": paced,
        "commands": l["count"],
        "window": l["window"],
        "p50_us": l["p50_us"],
        "p99_us": l["p99_us"],
        "max_us": l["max_us"],
        "mean_us": l["mean_us"],
        "frames_ok": s["frames_ok"],
        "late_frames": s["late_frames"],
        "armed": st["armed"],
    }))
}

/// Frame → command latency, paced and free-running, side by side.
///
/// # Errors
/// A non-positive `--seconds`, or a run that failed (its message says which).
pub fn run(json_out: bool, seconds: f64, fifo: bool) -> Result<(), CliError> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        return Err(format!("--seconds {seconds}: must be in (0, 3600]").into());
    }
    let dir = tempfile::Builder::new()
        .prefix("poise-bench-serial-")
        .tempdir()?;
    let paced = one_run(dir.path(), true, seconds, fifo)?;
    std::thread::sleep(Duration::from_millis(200));
    let free = one_run(dir.path(), false, seconds, fifo)?;
    if json_out {
        println!(
            "{}",
            json!({"seconds": seconds, "sched_fifo": fifo, "paced": paced, "free_running": free})
        );
        return Ok(());
    }
    let f = |v: &Value, k: &str| match v[k].as_f64() {
        Some(x) => format!("{x:>10.1}"),
        None => format!("{:>10}", "—"),
    };
    println!(
        "frame arrival → command written, poise fakebot on a pty, {seconds} s each{} (p50/p99 over the last {} commands):",
        if fifo { ", SCHED_FIFO" } else { "" },
        paced["window"]
    );
    println!("{:<14}{:>14}{:>14}", "µs", "paced", "free-running");
    for k in ["p50_us", "p99_us", "max_us", "mean_us"] {
        println!(
            "{:<14}{:>14}{:>14}",
            k.trim_end_matches("_us"),
            f(&paced, k),
            f(&free, k)
        );
    }
    println!(
        "{:<14}{:>14}{:>14}",
        "commands",
        paced["commands"].to_string(),
        free["commands"].to_string()
    );
    Ok(())
}
