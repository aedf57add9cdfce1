//! `poise bench loop`: the daemon itself (`poise_daemon::daemon::run` on the embedded
//! default — simulated robot, LQR plugin, shared memory) run in real time for a while, its
//! wake-up latency percentiles and overruns printed next to those of `cyclictest`
//! (rt-tests) measured over the same seconds, when it is installed.
//! `poise bench swap` (in `bench_swap.rs`): the latency of a gain swap.

use clap::Subcommand;
use poise_daemon::daemon::{RunOptions, run as run_daemon};
use poise_engine::Config;
use serde_json::json;
use std::process::{Command, Stdio};

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Wake-up latency of the real-time loop, next to cyclictest.
    Loop {
        /// Length of the run [s].
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        /// Loop rate [Hz].
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Do not run cyclictest alongside.
        #[arg(long)]
        no_cyclictest: bool,
    },
    /// Latency of a gain swap: request sent -> tick applied, and the CLI round trip.
    /// Starts its own daemon (simulated robot, real time) unless --attach.
    Swap {
        /// Swaps over the control service.
        #[arg(long, default_value_t = 1000)]
        count: usize,
        /// Swaps through the CLI (`poise gains set`, one process each); default: --count.
        #[arg(long)]
        cli_count: Option<usize>,
        /// Swap the gains of the running daemon of --instance instead of starting one.
        #[arg(long)]
        attach: bool,
    },
    /// Wall time of lockstep experiments (embedded daemon, virtual clock).
    Experiment {
        /// Runs to time.
        #[arg(long, default_value_t = 5)]
        runs: u32,
        /// Robot time per run [s].
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
    },
    /// CPU use of `poise record` against a real-time poised, and the loss-free rates.
    Record {
        /// Recording length per rate [s].
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Loop rates to try [Hz].
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "100,500,1000,2000,5000,10000"
        )]
        rates: Vec<f64>,
    },
}

/// Latency figures of one run [µs].
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Figures {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub overruns: Option<u64>,
}

pub(crate) fn percentiles(mut v: Vec<f64>, overruns: Option<u64>) -> Figures {
    // The same nearest-rank rule as `poised --bench`.
    let p = poise_daemon::daemon::Percentiles::of(&mut v);
    Figures {
        samples: v.len() as u64,
        p50_us: p.p50,
        p99_us: p.p99,
        p999_us: p.p999,
        max_us: p.max,
        overruns,
    }
}

/// Parse cyclictest's `-q -h N` output: the histogram rows "µs count" and the summary.
pub fn parse_cyclictest(text: &str) -> Option<Figures> {
    let mut lat = Vec::new();
    let mut overflows = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            continue;
        }
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        let mut f = line.split_whitespace();
        if let (Some(us), Some(n), None) = (f.next(), f.next(), f.next())
            && let (Ok(us), Ok(n)) = (us.parse::<u64>(), n.parse::<u64>())
        {
            lat.extend(std::iter::repeat_n(us as f64, n as usize));
        }
    }
    let max = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("# Max Latencies:"))
        .and_then(|r| r.split_whitespace().next()?.parse::<f64>().ok());
    if lat.is_empty() {
        return None;
    }
    // Overflowing samples are beyond the histogram: count them at the reported maximum.
    let m = max.unwrap_or(f64::NAN);
    lat.extend(std::iter::repeat_n(m, overflows as usize));
    let mut f = percentiles(lat, None);
    if let Some(m) = max {
        f.max_us = m;
    }
    Some(f)
}

pub fn run(t: &crate::client::Target, json_out: bool, cmd: BenchCmd) -> Result<(), String> {
    let (seconds, rate, no_cyclictest) = match cmd {
        BenchCmd::Loop {
            seconds,
            rate,
            no_cyclictest,
        } => (seconds, rate, no_cyclictest),
        BenchCmd::Swap {
            count,
            cli_count,
            attach,
        } => {
            return crate::bench_swap::run(
                t,
                json_out,
                crate::bench_swap::SwapArgs {
                    count,
                    cli_count: cli_count.unwrap_or(count),
                    attach,
                },
            );
        }
        BenchCmd::Experiment { runs, seconds } => {
            return crate::bench_record::experiment(json_out, runs, seconds);
        }
        BenchCmd::Record { seconds, rates } => {
            return crate::bench_record::record(json_out, seconds, &rates);
        }
    };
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

    // A private instance and iceoryx2 configuration: a running daemon is not disturbed.
    cfg.instance = format!("bench-{}", std::process::id());
    cfg.ipc.prefix = format!("pb{}_", std::process::id());
    cfg.ipc.root = std::env::temp_dir()
        .join(format!("poise-bench-{}", std::process::id()))
        .display()
        .to_string();
    cfg.loop_.status_line = false;
    let summary = run_daemon(
        cfg.clone(),
        RunOptions {
            duration_s: Some(seconds),
            bench: true,
            ..RunOptions::default()
        },
    )
    .map_err(|e| e.to_string())?;
    let _ = poise_daemon::daemon::ipc_config(&cfg).remove_private_shm();
    let _ = std::fs::remove_dir_all(&cfg.ipc.root);
    let b = summary.bench.ok_or("the run kept no timing")?;
    let ours = Figures {
        samples: b.ticks,
        p50_us: b.wake_latency_us.p50,
        p99_us: b.wake_latency_us.p99,
        p999_us: b.wake_latency_us.p999,
        max_us: b.wake_latency_us.max,
        overruns: Some(b.overruns),
    };

    let theirs = match cyclic {
        Some(child) => {
            let out = child
                .wait_with_output()
                .map_err(|e| format!("cyclictest: {e}"))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histograms_parse() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000050 000090\n000100 000009\n\
                    # Total: 000000100\n# Min Latencies: 00050\n# Avg Latencies: 00055\n# Max Latencies: 01234\n\
                    # Histogram Overflows: 00001\n";
        let f = parse_cyclictest(text).unwrap();
        assert_eq!(f.samples, 100);
        assert_eq!(f.p50_us, 50.0);
        assert_eq!(f.p99_us, 100.0);
        assert_eq!(f.max_us, 1234.0);
    }
}
