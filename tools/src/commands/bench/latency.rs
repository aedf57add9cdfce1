//! `poise bench loop`: the daemon itself (`poised --bench` on the embedded default —
//! simulated robot, LQR plugin, shared memory) run in real time for a while, its
//! wake-up latency percentiles and overruns printed next to those of `cyclictest`
//! (rt-tests) measured over the same seconds, when it is installed.

use poise_bench::latency::{Figures, parse_cyclictest};
use poise_bench::poised_path;
use poise_engine::Config;
use serde_json::json;
use std::process::{Command, Stdio};

/// `poise bench loop`: the loop's wake-up latency over `seconds` at `rate` Hz, next to
/// cyclictest's unless `no_cyclictest`.
pub fn run(
    json_out: bool,
    seconds: f64,
    rate: f64,
    no_cyclictest: bool,
) -> Result<(), crate::error::CliError> {
    if !(seconds > 0.0 && rate > 0.0) {
        return Err("--seconds and --rate must be positive".into());
    }
    let mut cfg = Config::default();
    cfg.loop_.rate_hz = rate;
    cfg.validate()?;
    let period_us = (1e6 / rate).round() as u64;
    let cyclic = if no_cyclictest {
        None
    } else {
        Command::new("cyclictest")
            .args([
                "-q",
                "-t1",
                "-h",
                "20000",
                "-i",
                &period_us.to_string(),
                "-D",
                &format!("{}", seconds.ceil() as u64),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .ok()
    };

    // poised itself, with a private instance and iceoryx2 configuration (a running daemon
    // is not disturbed), from a config file that sets only what differs from the default.
    let pid = std::process::id();
    let root = std::env::temp_dir().join(format!("poise-bench-{pid}"));
    std::fs::create_dir_all(&root).map_err(|e| crate::error::CliError::io_at(root.display(), e))?;
    cfg.instance = format!("bench-{pid}");
    cfg.ipc.prefix = format!("pb{pid}_");
    cfg.ipc.root = root.join("iox2").display().to_string();
    let cfg_path = root.join("poised.toml");
    let text = format!(
        "instance = {:?}\n[loop]\nrate_hz = {rate:?}\nstatus_line = false\n[ipc]\nprefix = {:?}\nroot = {:?}\n",
        cfg.instance, cfg.ipc.prefix, cfg.ipc.root
    );
    std::fs::write(&cfg_path, text)
        .map_err(|e| crate::error::CliError::io_at(cfg_path.display(), e))?;
    let out = Command::new(poised_path()?)
        .arg("--config")
        .arg(&cfg_path)
        .args(["--quiet", "--bench", &seconds.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| crate::error::CliError::io_at("poised", e));
    let _ = cfg.ipc.ipc_config(&cfg.instance).remove_private_shm();
    let _ = std::fs::remove_dir_all(&root);
    let out = out?;
    if !out.status.success() {
        return Err(format!("poised --bench failed ({})", out.status).into());
    }
    let b: serde_json::Value = String::from_utf8_lossy(&out.stdout)
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .ok_or("poised --bench printed no timing")?;
    let lat = &b["wake_latency_us"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let ours = Figures {
        samples: b["ticks"].as_u64().unwrap_or(0),
        p50_us: num(&lat["p50"]),
        p99_us: num(&lat["p99"]),
        p999_us: num(&lat["p999"]),
        max_us: num(&lat["max"]),
        overruns: b["overruns"].as_u64(),
    };

    let theirs = match cyclic {
        Some(child) => {
            let out = child
                .wait_with_output()
                .map_err(|e| crate::error::CliError::io_at("cyclictest", e))?;
            parse_cyclictest(&String::from_utf8_lossy(&out.stdout))
        }
        None => None,
    };
    if json_out {
        println!(
            "{}",
            json!({"rate_hz": rate, "seconds": seconds, "poise": ours, "cyclictest": theirs})
        );
    } else {
        println!("wake-up latency over {seconds} s at {rate} Hz (µs)");
        println!(
            "{:<12} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "", "samples", "p50", "p99", "p99.9", "max", "overruns"
        );
        let row = |name: &str, f: &Figures| {
            println!(
                "{:<12} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9}",
                name,
                f.samples,
                f.p50_us,
                f.p99_us,
                f.p999_us,
                f.max_us,
                f.overruns.map_or("-".into(), |o| o.to_string())
            )
        };
        row("poise loop", &ours);
        match &theirs {
            Some(f) => row("cyclictest", f),
            None if no_cyclictest => {}
            None => println!(
                "cyclictest   not installed (apt-get install rt-tests) or gave no histogram"
            ),
        }
    }
    Ok(())
}
