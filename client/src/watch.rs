//! `poise watch`: show a state stream, sleeping on its event — a table refreshed in place
//! on a terminal, one line per sample on a pipe, or one JSON object per sample with
//! `--json`. Any [`Feed`] shows alike: shared memory, or a remote bridge.

use crate::error::FeedError;
use crate::feed::{Feed, RemoteArgs};
use clap::Args;
use poise_ipc::{StateSample, state_flags};
use serde_json::json;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// `poise watch [--ticks N] [--seconds S]`.
#[derive(Args, Debug)]
pub struct WatchArgs {
    /// Stop after this many samples.
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Give up when no sample arrives for this long [s].
    #[arg(long, default_value_t = 5.0)]
    pub idle_timeout: f64,
    /// Watch a `poise zenoh` bridge instead of shared memory.
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// A sample as `poise watch --json` prints it (NaN as null).
pub fn sample_json(s: &StateSample) -> serde_json::Value {
    json!({
        "tick": s.tick, "time_ns": s.time_ns, "x": s.x, "x_true": s.x_true.map(|v| if v.is_finite() { Some(v) } else { None }),
        "r": s.r_rad, "u": s.u_v, "u_raw": if s.u_raw_v.is_finite() { Some(s.u_raw_v) } else { None },
        "gain_id": s.gain_id, "controller_id": s.controller_id, "flags": s.flags,
        "wake_latency_ns": s.wake_latency_ns, "compute_ns": s.compute_ns, "excitation_v": s.excitation_v,
        "u_fb_v": if s.u_fb_v.is_finite() { Some(s.u_fb_v) } else { None },
        "x_int": if s.x_int.is_finite() { Some(s.x_int) } else { None },
    })
}

/// Show the state of `sub` until the limit, or fail when it goes quiet.
///
/// # Errors
/// The feed fails, or no sample for `--idle-timeout` seconds.
pub fn watch_from(sub: &mut dyn Feed, json_out: bool, a: &WatchArgs) -> Result<(), FeedError> {
    let table = !json_out && std::io::stdout().is_terminal();
    let start = Instant::now();
    let mut last_rx = Instant::now();
    let mut n = 0u64;
    let mut latest: Option<StateSample> = None;
    let mut last_draw = Instant::now() - Duration::from_secs(1);
    let mut out = std::io::stdout().lock();
    let mut gaps = 0u64;
    let mut prev_tick: Option<u64> = None;
    let mut drawn = false;
    loop {
        sub.wait(Duration::from_millis(100))?;
        while let Some(s) = sub.state()? {
            last_rx = Instant::now();
            if let Some(p) = prev_tick
                && s.tick != p + 1
            {
                gaps += 1;
            }
            prev_tick = Some(s.tick);
            n += 1;
            if json_out {
                writeln!(out, "{}", sample_json(&s))?;
            } else if !table {
                writeln!(
                    out,
                    "{} {:+.4} {:+.4} {:+.3} {:+.3} {:+.3} {:+.3} {} {}",
                    s.tick,
                    s.x[0],
                    s.x[1],
                    s.x[2],
                    s.x[3],
                    s.r_rad,
                    s.u_v,
                    s.gain_id,
                    state_flags::names(s.flags)
                )?;
            }
            latest = Some(s);
            if a.ticks.is_some_and(|m| n >= m) {
                break;
            }
        }
        if table
            && let Some(s) = latest
            && last_draw.elapsed() > Duration::from_millis(100)
        {
            draw(&mut out, &mut drawn, &sub.source(), &s, n, gaps)?;
            last_draw = Instant::now();
        }
        if a.ticks.is_some_and(|m| n >= m)
            || a.seconds
                .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        if last_rx.elapsed().as_secs_f64() > a.idle_timeout {
            return Err(FeedError::Quiet {
                source_name: sub.source(),
                idle_timeout_s: a.idle_timeout,
                hint: "is poised running?",
            });
        }
    }
    out.flush()?;
    if gaps > 0 {
        eprintln!("poise watch: {gaps} gap(s) in the tick numbers");
    }
    Ok(())
}

/// Draw the table; after the first time, move the cursor back up over it first.
fn draw(
    out: &mut impl Write,
    drawn: &mut bool,
    source: &str,
    s: &StateSample,
    n: u64,
    gaps: u64,
) -> std::io::Result<()> {
    const LINES: usize = 9;
    if *drawn {
        write!(out, "\x1b[{LINES}A")?;
    }
    *drawn = true;
    let rows = [
        format!("{source}   tick {}   received {n}   gaps {gaps}", s.tick),
        format!(
            "  φ  wheel angle   {:+10.4} rad    r  {:+10.4} rad",
            s.x[0], s.r_rad
        ),
        format!("  θ  pitch         {:+10.4} °", s.x[1].to_degrees()),
        format!("  φ̇  wheel speed   {:+10.4} rad/s", s.x[2]),
        format!("  θ̇  pitch rate    {:+10.4} °/s", s.x[3].to_degrees()),
        format!(
            "  u  motor         {:+10.4} V      (controller {:+.4} V)",
            s.u_v, s.u_raw_v
        ),
        format!(
            "  gain set {}   controller instance {}",
            s.gain_id, s.controller_id
        ),
        format!(
            "  wake latency {:>8.1} µs   compute {:>6.1} µs",
            s.wake_latency_ns as f64 / 1e3,
            s.compute_ns as f64 / 1e3
        ),
        format!("  flags {}", state_flags::names(s.flags)),
    ];
    for r in rows {
        writeln!(out, "\x1b[2K{r}")?;
    }
    out.flush()
}
