//! `poise record`: a separate process that subscribes to a daemon's state, gains and stats
//! topics, sleeps on the state event (no polling), and writes every tick to CSV or MCAP.
//! It reports gaps in the tick numbers and every gain change at its tick, shows a progress
//! line, and on SIGINT/SIGTERM finishes the file so a stopped recording is complete.

use crate::client::Target;
use crate::error::CliError;
use crate::formats::csv as csvrec;
use crate::formats::mcap::{McapOut, source_name};
use clap::{Args, ValueEnum};
use poise_ipc::{GainSet, GainsSubscriber, IpcNode, StateSample, StateSubscriber, StatsSubscriber};
use serde_json::json;
use std::collections::{HashMap, VecDeque};
use std::io::{BufWriter, IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};
use std::time::{Duration, Instant};

/// `poise record --out FILE [--format csv|mcap] [--duration S | --ticks N]`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// File to write.
    #[arg(long)]
    pub out: PathBuf,
    /// csv or mcap (default: from the file extension, else csv).
    #[arg(long, value_enum)]
    pub format: Option<OutFormat>,
    /// Stop after this much loop time [s]: duration / period samples.
    #[arg(long, conflicts_with = "ticks")]
    pub duration: Option<f64>,
    /// Stop after this many samples.
    #[arg(long)]
    pub ticks: Option<u64>,
    /// How long to wait for the daemon's services to appear [s].
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Give up when no sample arrives for this long [s].
    #[arg(long, default_value_t = 5.0)]
    pub idle_timeout: f64,
}

/// The file format of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutFormat {
    /// Our CSV, the firmware's columns first.
    Csv,
    /// MCAP with JSON messages (Foxglove, PlotJuggler).
    Mcap,
}

/// The format asked for, or the one the file extension names (`.mcap`), else CSV.
pub fn out_format(a: &RecordArgs) -> OutFormat {
    match a.format {
        Some(f) => f,
        None if a.out.extension().is_some_and(|e| e == "mcap") => OutFormat::Mcap,
        None => OutFormat::Csv,
    }
}

/// Set by SIGINT or SIGTERM: finish the file and exit.
static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

fn install_signal_handlers() {
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&STOP));
    }
}

/// The three subscriptions, opened on a fresh node per attempt until the daemon has
/// created all three services (it creates state first, then gains and stats).
struct Subs {
    _node: IpcNode,
    state: StateSubscriber,
    gains: GainsSubscriber,
    stats: StatsSubscriber,
}

fn subscribe(t: &Target, timeout_s: f64) -> Result<Subs, CliError> {
    let t0 = Instant::now();
    let name = format!("poise-record-{}", std::process::id());
    loop {
        let node = t.node(&name)?;
        let opened = node.state_subscriber().and_then(|state| {
            let gains = node.gains_subscriber()?;
            let stats = node.stats_subscriber()?;
            Ok((state, gains, stats))
        });
        match opened {
            Ok((state, gains, stats)) => {
                return Ok(Subs {
                    _node: node,
                    state,
                    gains,
                    stats,
                });
            }
            Err(e) if t0.elapsed().as_secs_f64() >= timeout_s => {
                return Err(CliError::Message(format!(
                    "cannot subscribe to poise/{}/{{state,gains,stats}} within {timeout_s} s: {e} (is poised running with instance `{}`?)",
                    t.instance, t.instance
                )));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
        if STOP.load(Ordering::Acquire) {
            return Err("stopped before the daemon appeared".into());
        }
    }
}

enum Sink {
    Csv(BufWriter<std::fs::File>),
    Mcap(Box<McapOut<BufWriter<std::fs::File>>>),
}

impl Sink {
    fn state(&mut self, s: &StateSample, k: &[f64; 4]) -> Result<(), CliError> {
        match self {
            Sink::Csv(w) => csvrec::write_row(w, s, k)?,
            Sink::Mcap(m) => m.state(s)?,
        }
        Ok(())
    }
}

/// A gain change seen in the sample stream.
#[derive(Debug, Clone)]
pub struct GainChange {
    /// The first tick with the new gain set.
    pub tick: u64,
    /// The new gain set.
    pub gain_id: u64,
    /// Whether that tick's sample carries `GAINS_CHANGED`.
    pub flagged: bool,
    /// Its values, once the gains topic named them.
    pub k: Option<Vec<f64>>,
    /// Who set it, once the gains topic named it.
    pub source: Option<&'static str>,
}

/// What a recording saw.
#[derive(Debug, Default)]
pub struct Tally {
    /// Samples written.
    pub samples: u64,
    /// The first tick written.
    pub first_tick: Option<u64>,
    /// The last tick written.
    pub last_tick: Option<u64>,
    /// (last tick before, first tick after) of each gap.
    pub gaps: Vec<(u64, u64)>,
    /// Ticks missing in all gaps together.
    pub lost_ticks: u64,
    /// The gain set of the first sample, then every change.
    pub changes: Vec<GainChange>,
    /// Stats messages received.
    pub stats_messages: u64,
}

impl Tally {
    fn sample(&mut self, s: &StateSample, prev_gain: Option<u64>) {
        if let Some(p) = self.last_tick
            && s.tick != p + 1
        {
            self.gaps.push((p, s.tick));
            self.lost_ticks += s.tick.saturating_sub(p + 1);
        }
        self.first_tick.get_or_insert(s.tick);
        self.last_tick = Some(s.tick);
        self.samples += 1;
        if prev_gain != Some(s.gain_id) {
            self.changes.push(GainChange {
                tick: s.tick,
                gain_id: s.gain_id,
                flagged: s.has(poise_ipc::state_flags::GAINS_CHANGED),
                k: None,
                source: None,
            });
        }
    }
}

fn median(v: &[u64]) -> Option<u64> {
    if v.is_empty() {
        return None;
    }
    let mut v = v.to_vec();
    v.sort_unstable();
    Some(v[v.len() / 2])
}

/// How long a sample waits for the gains message naming its gain set [samples]: the
/// daemon publishes a new set on its service thread a few ms after the tick that applied it.
const GAIN_WAIT_SAMPLES: usize = 200;

/// Record until the limit, a signal or an idle stream, then print the summary.
///
/// # Errors
/// Bad limits, an uncreatable file, no daemon, or a write that fails.
pub fn run(t: &Target, json_out: bool, a: RecordArgs) -> Result<(), CliError> {
    let format = out_format(&a);
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(CliError::Message(format!(
            "--duration {d}: must be a positive number of seconds"
        )));
    }
    if a.ticks == Some(0) {
        return Err("--ticks 0: record at least one sample".into());
    }
    install_signal_handlers();
    let file = std::fs::File::create(&a.out)
        .map_err(|e| format!("--out {}: cannot create: {e}", a.out.display()))?;
    let mut sink = match format {
        OutFormat::Csv => {
            let mut w = BufWriter::new(file);
            writeln!(w, "{}", csvrec::header())?;
            Sink::Csv(w)
        }
        OutFormat::Mcap => Sink::Mcap(Box::new(McapOut::new(BufWriter::new(file))?)),
    };
    let subs = subscribe(t, a.wait)?;
    let progress_tty = std::io::stderr().is_terminal();
    let mut tally = Tally::default();
    let mut gains: HashMap<u64, GainSet> = HashMap::new();
    let mut pending: VecDeque<StateSample> = VecDeque::new();
    let mut prev_gain: Option<u64> = None;
    let mut last_time_ns: Option<u64> = None;
    let mut diffs_ns: Vec<u64> = Vec::new();
    // The loop period, from the stats topic (history 1, so a running daemon's is there at
    // once); until then the median spacing of the first samples.
    let mut period_ns: Option<u64> = None;
    let mut last_rx = Instant::now();
    let mut last_progress = Instant::now();
    let mut last_flush = Instant::now();
    let mut ended_by = "signal";
    // Gain sets seen on the gains topic but not yet written (MCAP stamps them at their tick).
    let mut gains_to_write: Vec<GainSet> = Vec::new();
    'outer: loop {
        if STOP.load(Ordering::Acquire) {
            break;
        }
        if let Err(e) = subs.state.wait(Duration::from_millis(100)) {
            // SIGINT/SIGTERM interrupt the wait: that is the stop, not a failure.
            if STOP.load(Ordering::Acquire) {
                break;
            }
            return Err(e.into());
        }
        while let Some(g) = subs.gains.receive()? {
            if gains.insert(g.gain_id, g).is_none() {
                gains_to_write.push(g);
            }
        }
        while let Some(s) = subs.stats.receive()? {
            tally.stats_messages += 1;
            if s.period_ns > 0 {
                period_ns = Some(s.period_ns);
            }
            if let Sink::Mcap(m) = &mut sink {
                m.stats(&s)?;
            }
        }
        while let Some(s) = subs.state.receive()? {
            last_rx = Instant::now();
            tally.sample(&s, prev_gain);
            prev_gain = Some(s.gain_id);
            if let Some(prev) = last_time_ns
                && diffs_ns.len() < 64
            {
                diffs_ns.push(s.time_ns.saturating_sub(prev));
            }
            last_time_ns = Some(s.time_ns);
            pending.push_back(s);
            let done_ticks = a.ticks.is_some_and(|n| tally.samples >= n);
            // The duration is loop time: duration / period ticks, so overruns (a skipped
            // deadline) do not shorten the recording.
            let done_time = a.duration.is_some_and(|d| {
                let period = period_ns.or_else(|| median(&diffs_ns)).unwrap_or(0);
                period > 0 && tally.samples >= (d * 1e9 / period as f64).round() as u64
            });
            if done_ticks || done_time {
                ended_by = "limit";
                break 'outer;
            }
        }
        write_ready(&mut sink, &mut pending, &gains, &mut gains_to_write, false)?;
        if last_flush.elapsed() > Duration::from_secs(1) {
            if let Sink::Csv(w) = &mut sink {
                w.flush()?;
            }
            last_flush = Instant::now();
        }
        if last_progress.elapsed() > Duration::from_millis(if progress_tty { 250 } else { 10_000 })
        {
            progress(&tally, progress_tty);
            last_progress = Instant::now();
        }
        if last_rx.elapsed().as_secs_f64() > a.idle_timeout {
            if tally.samples == 0 {
                return Err(CliError::Message(format!(
                    "no sample on poise/{}/state for {} s (is poised running, or waiting for --wait-subscribers?)",
                    t.instance, a.idle_timeout
                )));
            }
            ended_by = "idle";
            break;
        }
    }
    // Whatever is still in flight: the last gain sets, then every pending sample.
    std::thread::sleep(Duration::from_millis(20));
    while let Ok(Some(g)) = subs.gains.receive() {
        if gains.insert(g.gain_id, g).is_none() {
            gains_to_write.push(g);
        }
    }
    write_ready(&mut sink, &mut pending, &gains, &mut gains_to_write, true)?;
    match sink {
        Sink::Csv(mut w) => w.flush()?,
        Sink::Mcap(m) => {
            let mut w = m.finish()?;
            w.flush()?;
        }
    }
    if progress_tty {
        eprint!("\r\x1b[2K");
    }
    for c in &mut tally.changes {
        if let Some(g) = gains.get(&c.gain_id) {
            c.k = Some(g.values().unwrap_or(&[]).to_vec());
            c.source = Some(source_name(g.source));
        }
    }
    summary(&tally, &a, format, ended_by, json_out);
    Ok(())
}

/// Write the pending samples whose gain set is known (or that waited long enough, or all
/// of them when `all`), in order; gain sets go to MCAP at the first sample that uses them.
fn write_ready(
    sink: &mut Sink,
    pending: &mut VecDeque<StateSample>,
    gains: &HashMap<u64, GainSet>,
    gains_to_write: &mut Vec<GainSet>,
    all: bool,
) -> Result<(), CliError> {
    while let Some(s) = pending.front() {
        let known = gains.get(&s.gain_id);
        if known.is_none() && !all && pending.len() < GAIN_WAIT_SAMPLES {
            break;
        }
        let s = pending.pop_front().expect("front exists");
        let mut k = [f64::NAN; 4];
        if let Some(g) = known {
            for (d, v) in k.iter_mut().zip(g.values().unwrap_or(&[])) {
                *d = *v;
            }
        }
        if let Sink::Mcap(m) = sink
            && let Some(i) = gains_to_write.iter().position(|g| g.applied_tick <= s.tick)
        {
            let g = gains_to_write.remove(i);
            m.gains(&g, s.time_ns)?;
        }
        sink.state(&s, &k)?;
    }
    Ok(())
}

fn progress(t: &Tally, tty: bool) {
    let line = format!(
        "poise record: {} samples, tick {}, {} gap(s), {} gain change(s)",
        t.samples,
        t.last_tick.map_or("-".into(), |v| v.to_string()),
        t.gaps.len(),
        t.changes.len().saturating_sub(1)
    );
    if tty {
        eprint!("\r\x1b[2K{line}");
    } else {
        eprintln!("{line}");
    }
}

fn summary(t: &Tally, a: &RecordArgs, format: OutFormat, ended_by: &str, json_out: bool) {
    let changes: Vec<_> = t
        .changes
        .iter()
        .skip(1)
        .map(|c| json!({"tick": c.tick, "gain_id": c.gain_id, "flagged": c.flagged, "k": c.k, "source": c.source}))
        .collect();
    if json_out {
        println!(
            "{}",
            json!({
                "file": a.out.display().to_string(),
                "format": if format == OutFormat::Csv { "csv" } else { "mcap" },
                "samples": t.samples, "first_tick": t.first_tick, "last_tick": t.last_tick,
                "gaps": t.gaps, "lost_ticks": t.lost_ticks,
                "initial_gain_id": t.changes.first().map(|c| c.gain_id),
                "gain_changes": changes, "stats_messages": t.stats_messages,
                "ended_by": ended_by,
            })
        );
        return;
    }
    println!(
        "recorded {} samples (ticks {}..{}) to {} [{}]",
        t.samples,
        t.first_tick.map_or("-".into(), |v| v.to_string()),
        t.last_tick.map_or("-".into(), |v| v.to_string()),
        a.out.display(),
        if format == OutFormat::Csv {
            "csv"
        } else {
            "mcap"
        }
    );
    if t.gaps.is_empty() {
        println!("gaps: none");
    } else {
        println!("gaps: {} ({} ticks lost)", t.gaps.len(), t.lost_ticks);
        for (a, b) in &t.gaps {
            println!("  after tick {a}, next tick {b}");
        }
    }
    for c in t.changes.iter().skip(1) {
        println!(
            "gain change at tick {}: gain set {}{}{}",
            c.tick,
            c.gain_id,
            c.source.map_or(String::new(), |s| format!(" ({s})")),
            c.k.as_ref().map_or(String::new(), |k| format!(
                " K = [{}]",
                k.iter()
                    .map(|v| format!("{v:.4}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            ))
        );
    }
}
