//! `poise bench experiment` and `poise bench record`: how long a lockstep experiment of
//! 40 s robot time takes, and what the recorder costs — its CPU use at a loop rate, and
//! the highest loop rate at which it still loses no tick. The recorder runs as its own
//! process (`poise record`) against a real `poised`, as in use; its CPU time comes from
//! `wait4`'s resource usage of that child.

use crate::error::CliError;
use crate::experiment::{ExperimentArgs, run_lockstep};
use nix::sys::resource::{UsageWho, getrusage};
use nix::sys::signal::{Signal, kill};
use nix::sys::time::TimeVal;
use nix::sys::wait::{WaitStatus, waitpid};
use nix::unistd::Pid;
use poise_bench::poised_path;
use poise_engine::config::PlantKind;
use poise_engine::plant::PlantArg;
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Time `runs` lockstep experiments of `seconds` robot time each.
///
/// # Errors
/// Non-positive arguments, or a run that fails or gives the wrong number of samples.
pub fn experiment(json_out: bool, runs: u32, seconds: f64) -> Result<(), CliError> {
    if runs == 0 || !(seconds.is_finite() && seconds > 0.0) {
        return Err("--runs and --seconds must be positive".into());
    }
    let a = ExperimentArgs {
        plant: vec![PlantArg::Kind(PlantKind::Linear)],
        noise_deg: Some(0.5),
        seed: Some(1),
        ..ExperimentArgs::lockstep("bessel", &["ts=0.6"], seconds)
    };
    let mut wall_s = Vec::new();
    for i in 0..runs {
        let t0 = Instant::now();
        let o = run_lockstep(&ExperimentArgs {
            seed: Some(1 + i as u64),
            ..a.clone()
        })?;
        wall_s.push(t0.elapsed().as_secs_f64());
        if o.samples.len() as f64 != (seconds / poise_control::DT_S).round() {
            return Err(format!("run {i}: {} samples", o.samples.len()).into());
        }
    }
    wall_s.sort_by(f64::total_cmp);
    let median = wall_s[wall_s.len() / 2];
    let v = json!({
        "robot_time_s": seconds, "runs": runs, "median_wall_s": median,
        "min_wall_s": wall_s[0], "max_wall_s": wall_s[wall_s.len() - 1],
        "speedup": seconds / median,
    });
    if json_out {
        println!("{v}");
    } else {
        println!(
            "lockstep experiment, {seconds} s robot time (bessel ts=0.6, linear plant, 0.5° noise): median {:.3} s wall over {runs} runs (min {:.3}, max {:.3}), {:.0}× real time",
            median,
            wall_s[0],
            wall_s[wall_s.len() - 1],
            seconds / median
        );
    }
    Ok(())
}

/// One recorder run at `rate_hz` for `seconds`: (cpu fraction of one core, lost ticks,
/// samples, daemon overruns).
fn one_rate(dir: &Path, rate_hz: f64, seconds: f64) -> Result<Value, CliError> {
    let tag = format!("{}", rate_hz.round() as u64);
    let instance = format!("bench-rec-{}-{tag}", std::process::id());
    let prefix = format!("br{}x{tag}_", std::process::id());
    let root = dir.join("iox2");
    let cfg = dir.join(format!("poised-{tag}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "instance = \"{instance}\"\n[loop]\nrate_hz = {rate_hz}\nstatus_line = false\n[ipc]\nprefix = \"{prefix}\"\nroot = \"{}\"\n",
            root.display()
        ),
    )?;
    let ticks = (rate_hz * seconds).round() as u64;
    let mut daemon = Command::new(poised_path()?)
        .arg("--config")
        .arg(&cfg)
        .arg("--quiet")
        .args(["--duration", &format!("{}", seconds + 6.0)])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start poised: {e}"))?;
    let out = dir.join(format!("rec-{tag}.csv"));
    let exe = std::env::current_exe()?;
    let rec = Command::new(exe)
        .args([
            "--json",
            "--instance",
            &instance,
            "record",
            "--ticks",
            &ticks.to_string(),
        ])
        .arg("--out")
        .arg(&out)
        .env("POISE_IPC_PREFIX", &prefix)
        .env("POISE_IPC_ROOT", &root)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start poise record: {e}"))?;
    let pid = Pid::from_raw(rec.id() as i32);
    // wait4's rusage of the one child, as the growth of RUSAGE_CHILDREN across reaping it
    // (nothing else is reaped meanwhile: the daemon is still running).
    let before = getrusage(UsageWho::RUSAGE_CHILDREN).map_err(std::io::Error::from)?;
    let t0 = Instant::now();
    let status = waitpid(pid, None);
    let after = getrusage(UsageWho::RUSAGE_CHILDREN).map_err(std::io::Error::from)?;
    let wall = t0.elapsed().as_secs_f64();
    let (mut stdout, mut stderr) = (String::new(), String::new());
    {
        use std::io::Read;
        if let Some(mut s) = rec.stdout {
            let _ = s.read_to_string(&mut stdout);
        }
        if let Some(mut s) = rec.stderr {
            let _ = s.read_to_string(&mut stderr);
        }
    }
    let _ = kill(Pid::from_raw(daemon.id() as i32), Signal::SIGTERM);
    let _ = daemon.wait();
    let _ = poise_ipc::IpcConfig::isolated(&instance, &prefix, &root).remove_private_shm();
    let _ = std::fs::remove_file(&out);
    if status != Ok(WaitStatus::Exited(pid, 0)) {
        return Err(format!(
            "poise record at {rate_hz} Hz failed: {}",
            stderr.lines().last().unwrap_or("")
        )
        .into());
    }
    let v: Value = serde_json::from_str(stdout.trim())
        .map_err(|e| format!("poise record at {rate_hz} Hz: {e}: {stdout}"))?;
    let secs = |t: TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    let cpu_s = secs(after.user_time() - before.user_time())
        + secs(after.system_time() - before.system_time());
    Ok(json!({
        "rate_hz": rate_hz, "samples": v["samples"], "lost_ticks": v["lost_ticks"],
        "gaps": v["gaps"].as_array().map_or(0, Vec::len),
        "cpu_s": cpu_s, "wall_s": wall, "cpu_percent_of_a_core": 100.0 * cpu_s / wall,
        "voluntary_switches": after.voluntary_context_switches() - before.voluntary_context_switches(),
        "involuntary_switches": after.involuntary_context_switches() - before.involuntary_context_switches(),
    }))
}

/// The recorder at each rate; the answer names the highest rate with no tick lost.
///
/// # Errors
/// Bad arguments, or a recorder run that fails.
pub fn record(json_out: bool, seconds: f64, rates: &[f64]) -> Result<(), CliError> {
    if !(seconds.is_finite() && seconds > 0.0) || rates.is_empty() {
        return Err("--seconds must be positive and --rates non-empty".into());
    }
    let dir = tempfile::Builder::new()
        .prefix("poise-bench-rec-")
        .tempdir()?;
    let mut rows = Vec::new();
    for &rate in rates {
        if !(1.0..=10_000.0).contains(&rate) {
            return Err(format!("--rates {rate}: poised runs at 1 to 10000 Hz").into());
        }
        let row = one_rate(dir.path(), rate, seconds)?;
        if !json_out {
            println!(
                "{:>7} Hz: {} samples, {} lost, recorder CPU {:.2} s over {:.1} s = {:.2} % of a core",
                rate,
                row["samples"],
                row["lost_ticks"],
                row["cpu_s"].as_f64().unwrap_or(f64::NAN),
                row["wall_s"].as_f64().unwrap_or(f64::NAN),
                row["cpu_percent_of_a_core"].as_f64().unwrap_or(f64::NAN)
            );
        }
        rows.push(row);
        std::thread::sleep(Duration::from_millis(200));
    }
    let lossless = rows
        .iter()
        .filter(|r| r["lost_ticks"].as_u64() == Some(0))
        .filter_map(|r| r["rate_hz"].as_f64())
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
    if json_out {
        println!(
            "{}",
            json!({"runs": rows, "highest_lossless_rate_hz": lossless})
        );
    } else {
        match lossless {
            Some(r) => println!("highest rate with no tick lost: {r} Hz"),
            None => println!("ticks were lost at every rate tried"),
        }
    }
    Ok(())
}
