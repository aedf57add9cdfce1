//! `poise bench soak`: does anything grow when the daemon runs for a long time with clients
//! coming and going? It starts a real `poised` (simulated robot, real time, its own
//! iceoryx2 prefix and root in a temporary directory), a rotating recorder
//! (`poise record --out DIR/ --split-every … --keep-files …`), a long-lived `poise watch`,
//! and a churn of CLI calls (`poise status`, `poise gains set` of two stabilizing LQR sets
//! in turn, `poise gains history`) and of short-lived subscribers (`poise watch` and
//! `poise record` that end by themselves, and others killed with SIGKILL mid-stream).
//!
//! Every few seconds it samples, for the daemon and for the recorder, the resident set
//! (`VmRSS`) and the thread count (`Threads`) from `/proc/PID/status`, the open file
//! descriptors (entries of `/proc/PID/fd`) and the `/dev/shm` files the process maps
//! (distinct `/dev/shm/…` paths in `/proc/PID/maps`); and for the run's iceoryx2
//! configuration the files under `/dev/shm` that carry its prefix and the files under its
//! root directory.
//!
//! For each series it prints its start (the first sample after a warm-up: the first 10 %
//! of the run, at most 300 s, where the recorder subscribes, allocator arenas fill and
//! iceoryx2 ports settle), its end (the last sample) and the least-squares slope per hour
//! over the samples from the start on, with its standard error `se` from the fit's
//! residuals; the JSON adds the very first sample, the minimum and the maximum. The
//! verdict is
//!
//! - `grows` when the slope is significant (`slope > 3·se`) **and** its 24 h projection
//!   `slope × 24 h` exceeds `max(10 % of the start, 1)` (one unit: a kB of RSS, one
//!   descriptor, thread or file);
//! - `falls` for the same with a negative slope;
//! - `flat` otherwise: either the slope is within three standard errors of zero (noise,
//!   or a step that came and went) or a day of it would be too small to matter.
//!
//! At the end it prints the churn counts, every failed call with its message, the daemon's
//! tick count and overruns (from its `stats` topic), what the recorder left (files and
//! samples, read back as one recording) and what iceoryx2 left behind once every process
//! exited; then it removes the run's `/dev/shm` files and directory.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_client::Target;
use poise_ipc::{IpcConfig, IpcError, LoopStats};
use poise_record::recording::Recording;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What to run, for how long.
#[derive(Debug, Clone)]
pub struct SoakArgs {
    /// Length of the run [s].
    pub seconds: f64,
    /// Seconds between samples (default: the run / 720, between 1 and 5 s).
    pub sample_every: Option<f64>,
    /// The recorder's `--split-every` [s] (default: the run / 60, between 2 and 60 s).
    pub split_every: Option<f64>,
    /// The recorder's `--keep-files`.
    pub keep_files: u32,
    /// The daemon's `[service] history_len` (default: its own default).
    pub history_len: Option<usize>,
}

/// Why the soak stopped; each names the process, file or call at fault.
#[derive(Debug, thiserror::Error)]
pub enum SoakError {
    /// The daemon logged errors while starting (no controller found, a bad plugin…): a
    /// soak of a daemon that did not start as configured would measure the wrong thing.
    #[error("the daemon logged {count} ERROR line(s) at start, so the soak does not run: {}", first.join(" | "))]
    StartErrors {
        /// How many.
        count: u64,
        /// The first few.
        first: Vec<String>,
    },
    /// A non-positive or non-finite length, interval or bound.
    #[error("{0}")]
    BadArgs(String),
    /// The running executable's path is unknown.
    #[error("current exe: {0}")]
    CurrentExe(#[source] std::io::Error),
    /// No `poised` beside `poise`.
    #[error("{} not found: build it (cargo build --release -p poise-daemon)", .0.display())]
    NoPoised(PathBuf),
    /// A file or directory of the run could not be written or read.
    #[error("{}: {source}", path.display())]
    File {
        /// The path.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A process could not be started.
    #[error("cannot start {what}: {source}")]
    Spawn {
        /// Which process.
        what: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The daemon or the recorder exited during the run.
    #[error("{what} exited during the soak ({status}); its log ends: {log_tail}")]
    Died {
        /// Which process.
        what: &'static str,
        /// Its exit status.
        status: String,
        /// The last lines of its stderr.
        log_tail: String,
    },
    /// The soak's own iceoryx2 node or stats subscriber failed.
    #[error("soak node: {0}")]
    Ipc(#[from] IpcError),
    /// The daemon published no statistics in time.
    #[error("poised published no stats on poise/{0}/stats within 20 s")]
    NoStats(String),
    /// The LQR design of a churned gain set failed.
    #[error("design failed: {0}")]
    Design(#[source] poise_control::ControlError),
}

/// Least-squares figures of one sampled series.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Trend {
    /// First sample of the run (before the warm-up).
    pub first: f64,
    /// First sample after the warm-up: where the fitted window starts.
    pub start: f64,
    /// Last sample.
    pub end: f64,
    /// Smallest sample.
    pub min: f64,
    /// Largest sample.
    pub max: f64,
    /// Least-squares slope over the samples after the warm-up [unit/h].
    pub slope_per_h: f64,
    /// Its standard error [unit/h].
    pub slope_se_per_h: f64,
    /// `slope_per_h × 24`.
    pub drift_24h: f64,
    /// `grows`, `falls` or `flat` (see the module doc).
    pub verdict: &'static str,
}

/// Fit `(t [s], y)` from `fit_from_s` on; see the module doc for the verdict.
pub fn trend(t_s: &[f64], y: &[f64], fit_from_s: f64) -> Trend {
    let n_all = y.len();
    let first = y.first().copied().unwrap_or(f64::NAN);
    let end = y.last().copied().unwrap_or(f64::NAN);
    let min = y.iter().copied().fold(f64::INFINITY, f64::min);
    let max = y.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let pts: Vec<(f64, f64)> = t_s
        .iter()
        .zip(y)
        .filter(|(t, _)| **t >= fit_from_s)
        .map(|(t, y)| (*t / 3600.0, *y))
        .collect();
    // Too few points after the warm-up (a very short run): fit them all.
    let pts = if pts.len() < 3 {
        t_s.iter().zip(y).map(|(t, y)| (*t / 3600.0, *y)).collect()
    } else {
        pts
    };
    let start = pts.first().map_or(f64::NAN, |p| p.1);
    let n = pts.len() as f64;
    let (mut slope, mut se) = (0.0, 0.0);
    if pts.len() >= 3 && n_all >= 3 {
        let tm = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let ym = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let stt: f64 = pts.iter().map(|p| (p.0 - tm).powi(2)).sum();
        let sty: f64 = pts.iter().map(|p| (p.0 - tm) * (p.1 - ym)).sum();
        if stt > 0.0 {
            slope = sty / stt;
            let sse: f64 = pts
                .iter()
                .map(|p| (p.1 - ym - slope * (p.0 - tm)).powi(2))
                .sum();
            se = (sse / (n - 2.0) / stt).sqrt();
        }
    }
    let drift = slope * 24.0;
    let bound = (0.10 * start.abs()).max(1.0);
    let significant = slope.abs() > 3.0 * se && slope != 0.0;
    let verdict = if significant && drift > bound {
        "grows"
    } else if significant && -drift > bound {
        "falls"
    } else {
        "flat"
    };
    Trend {
        first,
        start,
        end,
        min,
        max,
        slope_per_h: slope,
        slope_se_per_h: se,
        drift_24h: drift,
        verdict,
    }
}

/// One sample of a process: rss [kB], fds, threads, /dev/shm files mapped.
fn sample_process(pid: u32) -> Option<[f64; 4]> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<f64> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
    };
    let rss_kb = field("VmRSS:")?;
    let threads = field("Threads:")?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as f64;
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).ok()?;
    let mut shm: Vec<&str> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/"))
        .collect();
    shm.sort_unstable();
    shm.dedup();
    Some([rss_kb, fds, threads, shm.len() as f64])
}

/// The per-process series, in the order [`sample_process`] returns them.
const PROCESS_SERIES: [&str; 4] = ["rss_kb", "fds", "threads", "shm_maps"];

/// Files of `prefix` in /dev/shm.
fn shm_files(prefix: &str) -> usize {
    std::fs::read_dir("/dev/shm").map_or(0, |d| {
        d.filter_map(Result::ok)
            .filter(|e| {
                e.file_name()
                    .as_encoded_bytes()
                    .starts_with(prefix.as_bytes())
            })
            .count()
    })
}

/// Files (not directories) under `dir`, recursively.
fn files_under(dir: &Path) -> usize {
    let Ok(d) = std::fs::read_dir(dir) else {
        return 0;
    };
    d.filter_map(Result::ok)
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => files_under(&e.path()),
            Ok(_) => 1,
            Err(_) => 0,
        })
        .sum()
}

/// The ERROR and WARN lines of a log: their counts and the first few of each.
fn log_problems(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut v = serde_json::Map::new();
    for level in ["ERROR", "WARN"] {
        let tag = format!(" {level} ");
        let lines: Vec<&str> = text.lines().filter(|l| l.contains(&tag)).collect();
        let first: Vec<String> = lines
            .iter()
            .take(3)
            .map(|l| l.chars().take(240).collect())
            .collect();
        v.insert(
            level.to_lowercase(),
            json!({"count": lines.len(), "first": first}),
        );
    }
    Value::Object(v)
}

/// The last lines of a log file.
fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join(" | ")
}

/// The two gain sets the churn sets in turn (`bench swap`'s: LQR at cost factors 4 and 8),
/// as `gains set` arguments.
fn two_sets() -> Result<[Vec<String>; 2], SoakError> {
    let text = |k: &[f64]| k.iter().map(|v| v.to_string()).collect::<Vec<_>>();
    let [a, b] = poise_bench::two_sets().map_err(SoakError::Design)?;
    Ok([text(&a), text(&b)])
}

/// How a `poise` child is pointed at this run's daemon.
#[derive(Clone)]
struct Env {
    exe: PathBuf,
    instance: String,
    prefix: String,
    root: PathBuf,
}

impl Env {
    fn poise(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.exe);
        c.args(["--instance", &self.instance])
            .args(args)
            .env("POISE_IPC_PREFIX", &self.prefix)
            .env("POISE_IPC_ROOT", &self.root)
            .stdin(Stdio::null());
        c
    }
}

/// What the churn did.
#[derive(Debug, Default, serde::Serialize)]
struct Churn {
    cli_calls: u64,
    cli_failed: u64,
    subscribers_started: u64,
    subscribers_killed: u64,
    subscribers_finished: u64,
    subscribers_failed: u64,
    failures: Vec<String>,
}

/// A small xorshift: random kill times without a dependency.
struct Rng(u64);

impl Rng {
    fn fraction(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Wait for a child up to `timeout`; kill it if it takes longer. Its stderr's last line
/// (or the timeout) on failure.
fn finish(mut child: Child, timeout: Duration) -> Result<(), String> {
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if t0.elapsed() > timeout => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("no answer within {} s", timeout.as_secs()));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(format!("wait: {e}")),
        }
    }
    let out = child.wait_with_output().map_err(|e| format!("wait: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        let err = String::from_utf8_lossy(&out.stderr);
        let msg = err
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("")
            .to_string();
        Err(format!("{} ({msg})", out.status))
    }
}

/// One CLI call: spawn, wait, count.
fn cli_call(env: &Env, churn: &mut Churn, args: &[&str]) {
    churn.cli_calls += 1;
    let r = env
        .poise(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| e.to_string())
        .and_then(|c| finish(c, Duration::from_secs(30)));
    if let Err(e) = r {
        churn.cli_failed += 1;
        churn
            .failures
            .push(format!("poise {}: {e}", args.join(" ")));
    }
}

/// A short-lived subscriber that either ends by itself or is killed after `kill_after`.
fn subscriber(env: &Env, churn: &mut Churn, args: &[&str], kill_after: Option<Duration>) {
    churn.subscribers_started += 1;
    let child = match env
        .poise(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => {
            churn.subscribers_failed += 1;
            churn
                .failures
                .push(format!("poise {}: {e}", args.join(" ")));
            return;
        }
    };
    let outcome = match kill_after {
        Some(after) => {
            std::thread::sleep(after);
            let mut child = child;
            match child.try_wait() {
                Ok(None) => {
                    let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGKILL);
                    let _ = child.wait();
                    churn.subscribers_killed += 1;
                    Ok(())
                }
                // It ended before the kill: that is a failure of a subscriber meant to run.
                _ => finish(child, Duration::from_secs(1)).and(Err("ended before the kill".into())),
            }
        }
        None => finish(child, Duration::from_secs(60)).map(|()| churn.subscribers_finished += 1),
    };
    if let Err(e) = outcome {
        churn.subscribers_failed += 1;
        churn
            .failures
            .push(format!("poise {}: {e}", args.join(" ")));
    }
}

/// The churn: one action after another until `stop`.
fn churn(env: Env, scratch: PathBuf, sets: [Vec<String>; 2], stop: Arc<AtomicBool>) -> Churn {
    let mut c = Churn::default();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ u64::from(std::process::id()));
    let mut i = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let kill_after = Duration::from_millis(300 + (rng.fraction() * 1200.0) as u64);
        match i % 8 {
            0 => cli_call(&env, &mut c, &["--json", "status"]),
            1 | 5 => {
                let mut args = vec!["--json", "gains", "set"];
                args.extend(sets[(i / 4 % 2) as usize].iter().map(String::as_str));
                cli_call(&env, &mut c, &args);
            }
            2 => cli_call(&env, &mut c, &["--json", "gains", "history"]),
            3 => subscriber(&env, &mut c, &["watch", "--json"], Some(kill_after)),
            4 => {
                let ext = if i % 16 == 4 { "mcap" } else { "csv" };
                let out = scratch.join(format!("killed.{ext}"));
                let out = out.to_string_lossy().into_owned();
                subscriber(&env, &mut c, &["record", "--out", &out], Some(kill_after));
                let _ = std::fs::remove_file(&out);
            }
            6 => subscriber(&env, &mut c, &["watch", "--json", "--ticks", "50"], None),
            _ => {
                let out = scratch.join("short.mcap");
                let out = out.to_string_lossy().into_owned();
                subscriber(
                    &env,
                    &mut c,
                    &["record", "--out", &out, "--duration", "0.5"],
                    None,
                );
                let _ = std::fs::remove_file(&out);
            }
        }
        i += 1;
        std::thread::sleep(Duration::from_millis(200));
    }
    c
}

/// The processes of the run, stopped (SIGTERM, then SIGKILL after 10 s) on drop.
struct Procs {
    children: Vec<(&'static str, Child)>,
}

impl Procs {
    fn pid(&self, what: &str) -> u32 {
        self.children
            .iter()
            .find(|(w, _)| *w == what)
            .map_or(0, |(_, c)| c.id())
    }

    /// Which one exited, if any, and how.
    fn exited(&mut self) -> Option<(&'static str, String)> {
        self.children
            .iter_mut()
            .find_map(|(w, c)| match c.try_wait() {
                Ok(Some(s)) => Some((*w, s.to_string())),
                _ => None,
            })
    }

    /// SIGTERM in reverse start order; the exit status of each.
    fn stop(&mut self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        while let Some((w, mut c)) = self.children.pop() {
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
            let t0 = Instant::now();
            let status = loop {
                match c.try_wait() {
                    Ok(Some(s)) => break s.to_string(),
                    Ok(None) if t0.elapsed() > Duration::from_secs(10) => {
                        let _ = c.kill();
                        let _ = c.wait();
                        break "killed after 10 s".to_string();
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                    Err(e) => break e.to_string(),
                }
            };
            out.push((w, status));
        }
        out
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Run the soak and print its figures.
///
/// # Errors
/// Bad arguments, a process that cannot start or dies during the run.
pub fn run(json_out: bool, a: &SoakArgs) -> Result<(), SoakError> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(a.seconds) {
        return Err(SoakError::BadArgs(format!(
            "--seconds {}: must be a positive number",
            a.seconds
        )));
    }
    let every = a
        .sample_every
        .unwrap_or((a.seconds / 720.0).clamp(1.0, 5.0));
    let split = a.split_every.unwrap_or((a.seconds / 60.0).clamp(2.0, 60.0));
    for (flag, v) in [("--sample-every", every), ("--split-every", split)] {
        if !positive(v) {
            return Err(SoakError::BadArgs(format!(
                "{flag} {v}: must be a positive number"
            )));
        }
    }
    if a.keep_files == 0 {
        return Err(SoakError::BadArgs(
            "--keep-files 0: must be at least 1".into(),
        ));
    }
    let exe = std::env::current_exe().map_err(SoakError::CurrentExe)?;
    let poised = exe.with_file_name("poised");
    if !poised.is_file() {
        return Err(SoakError::NoPoised(poised));
    }
    let sets = two_sets()?;
    let tmp = tempfile::Builder::new()
        .prefix("poise-bench-soak-")
        .tempdir()
        .map_err(|source| SoakError::File {
            path: std::env::temp_dir(),
            source,
        })?;
    let dir = tmp.path().to_path_buf();
    let file_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SoakError::File { path, source }
    };
    let pid = std::process::id();
    let instance = format!("soak-{pid}");
    let prefix = format!("sk{pid}_");
    let root = dir.join("iox2");
    let rec_dir = dir.join("rec");
    let scratch = dir.join("churn");
    std::fs::create_dir_all(&scratch).map_err(file_err(&scratch))?;
    let cfg = dir.join("poised.toml");
    std::fs::write(
        &cfg,
        format!(
            "instance = \"{instance}\"\n[loop]\nstatus_line = false\n[ipc]\nprefix = \"{prefix}\"\nroot = \"{}\"\n{}",
            root.display(),
            a.history_len
                .map_or(String::new(), |n| format!("[service]\nhistory_len = {n}\n"))
        ),
    )
    .map_err(file_err(&cfg))?;
    let ipc = IpcConfig::isolated(&instance, &prefix, &root);
    let env = Env {
        exe: exe.clone(),
        instance: instance.clone(),
        prefix: prefix.clone(),
        root: root.clone(),
    };
    let loadavg = || {
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
            .to_string()
    };
    let load_start = loadavg();

    let log = |name: &str| -> Result<(PathBuf, std::fs::File), SoakError> {
        let p = dir.join(name);
        let f = std::fs::File::create(&p).map_err(file_err(&p))?;
        Ok((p, f))
    };
    let (daemon_log, f) = log("poised.log")?;
    let mut procs = Procs {
        children: Vec::new(),
    };
    let daemon = Command::new(&poised)
        .arg("--config")
        .arg(&cfg)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .map_err(|source| SoakError::Spawn {
            what: poised.display().to_string(),
            source,
        })?;
    procs.children.push(("poised", daemon));

    // The soak's own node: the daemon's stats (tick count, overruns) at the end.
    let target = Target {
        instance: instance.clone(),
        ipc: ipc.clone(),
    };
    let t0 = Instant::now();
    let (_node, stats) = loop {
        let opened = target
            .node(&format!("poise-bench-soak-{pid}"))
            .map_err(|e| match e {
                poise_client::ClientError::Node(e) => SoakError::Ipc(e),
                other => SoakError::BadArgs(other.to_string()),
            })
            .and_then(|n| Ok((n.stats_subscriber()?, n)));
        match opened {
            Ok((s, n)) => break (n, s),
            Err(e) if t0.elapsed() > Duration::from_secs(20) => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
        if let Some((what, status)) = procs.exited() {
            return Err(SoakError::Died {
                what,
                status,
                log_tail: log_tail(&daemon_log, 5),
            });
        }
    };
    let mut last_stats: Option<LoopStats> = None;
    while last_stats.is_none() {
        last_stats = stats.receive()?.or(last_stats);
        if t0.elapsed() > Duration::from_secs(20) {
            return Err(SoakError::NoStats(instance));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // Its statistics flow, so its start is over: anything it said was an ERROR stops the
    // soak here, before an hour is spent on it.
    let errors = &log_problems(&daemon_log)["error"];
    if let Some(count) = errors["count"].as_u64().filter(|&n| n > 0) {
        return Err(SoakError::StartErrors {
            count,
            first: errors["first"]
                .as_array()
                .map(|v| {
                    v.iter()
                        .filter_map(|l| l.as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default(),
        });
    }

    let (rec_log, f) = log("recorder.log")?;
    let rec_out = format!("{}/", rec_dir.display());
    let split_s = format!("{split}");
    let keep = a.keep_files.to_string();
    let recorder = env
        .poise(&[
            "record",
            "--out",
            &rec_out,
            "--split-every",
            &split_s,
            "--keep-files",
            &keep,
            "--idle-timeout",
            "60",
        ])
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .map_err(|source| SoakError::Spawn {
            what: "poise record".into(),
            source,
        })?;
    procs.children.push(("recorder", recorder));
    let (watch_log, f) = log("watch.log")?;
    let watch = env
        .poise(&["watch", "--idle-timeout", "60"])
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .map_err(|source| SoakError::Spawn {
            what: "poise watch".into(),
            source,
        })?;
    procs.children.push(("watch", watch));

    let stop = Arc::new(AtomicBool::new(false));
    let churner = {
        let (env, scratch, stop) = (env.clone(), scratch.clone(), stop.clone());
        std::thread::spawn(move || churn(env, scratch, sets, stop))
    };

    // Sampling: [daemon, recorder] × PROCESS_SERIES, then shm and root files.
    let (daemon_pid, rec_pid) = (procs.pid("poised"), procs.pid("recorder"));
    let mut t_s: Vec<f64> = Vec::new();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); 2 * PROCESS_SERIES.len() + 2];
    let start = Instant::now();
    let mut died = None;
    let mut next = 0.0;
    loop {
        let now = start.elapsed().as_secs_f64();
        if now >= next {
            if let Some((what, status)) = procs.exited() {
                let path = match what {
                    "poised" => &daemon_log,
                    "recorder" => &rec_log,
                    _ => &watch_log,
                };
                died = Some(SoakError::Died {
                    what,
                    status,
                    log_tail: log_tail(path, 5),
                });
                break;
            }
            if let (Some(d), Some(r)) = (sample_process(daemon_pid), sample_process(rec_pid)) {
                t_s.push(now);
                for (i, v) in d.iter().chain(&r).enumerate() {
                    cols[i].push(*v);
                }
                cols[8].push(shm_files(&prefix) as f64);
                cols[9].push(files_under(&root) as f64);
            }
            while let Some(s) = stats.receive()? {
                last_stats = Some(s);
            }
            next += every;
        }
        if now >= a.seconds {
            break;
        }
        std::thread::sleep(Duration::from_secs_f64(
            (next.min(a.seconds) - now).clamp(0.01, 0.5),
        ));
    }
    stop.store(true, Ordering::Relaxed);
    let churn = churner.join().unwrap_or_default();
    while let Some(s) = stats.receive()? {
        last_stats = Some(s);
    }
    let exits = procs.stop();
    drop(stats);
    drop(_node);
    if let Some(e) = died {
        let _ = ipc.remove_private_shm();
        return Err(e);
    }
    let load_end = loadavg();

    // What the recorder left, read back as one recording.
    let recording = match Recording::load_all(std::slice::from_ref(&rec_dir)) {
        Ok(r) => json!({
            "files": std::fs::read_dir(&rec_dir).map_or(0, |d| d.count()),
            "samples": r.x.len(),
            "first_tick": r.samples.as_ref().and_then(|s| s.first()).map(|s| s.tick),
            "last_tick": r.samples.as_ref().and_then(|s| s.last()).map(|s| s.tick),
            "gaps": r.gaps.len(),
            "torn": r.torn.len(),
        }),
        Err(e) => json!({"error": e.to_string()}),
    };
    let logs = json!({
        "poised": log_problems(&daemon_log),
        "recorder": log_problems(&rec_log),
        "watch": log_problems(&watch_log),
    });
    let left_after_exit =
        json!({"shm_files": shm_files(&prefix), "root_files": files_under(&root)});
    let removed = ipc.remove_private_shm().unwrap_or(0);
    let _ = std::fs::remove_dir_all(&root);
    let left_after_cleanup = json!({"shm_files": shm_files(&prefix), "root_files": files_under(&root), "shm_removed": removed});

    let warmup = (0.1 * a.seconds).min(300.0);
    let mut series = serde_json::Map::new();
    let mut rows: Vec<(String, Trend)> = Vec::new();
    for (p, name) in ["daemon", "recorder"].iter().enumerate() {
        let mut m = serde_json::Map::new();
        for (j, s) in PROCESS_SERIES.iter().enumerate() {
            let tr = trend(&t_s, &cols[p * PROCESS_SERIES.len() + j], warmup);
            m.insert((*s).into(), json!(tr));
            rows.push((format!("{name} {s}"), tr));
        }
        series.insert((*name).into(), Value::Object(m));
    }
    let mut m = serde_json::Map::new();
    for (j, s) in ["shm_files", "root_files"].iter().enumerate() {
        let tr = trend(&t_s, &cols[8 + j], warmup);
        m.insert((*s).into(), json!(tr));
        rows.push((format!("iceoryx2 {s}"), tr));
    }
    series.insert("ipc".into(), Value::Object(m));
    let total = last_stats.map(|s| s.total).unwrap_or_default();
    let daemon = json!({
        "ticks": total.ticks,
        "overruns": total.overruns,
        "last_tick": last_stats.map(|s| s.tick),
        "latency_max_us": total.latency_max_ns as f64 / 1e3,
    });
    let exits: serde_json::Map<String, Value> = exits
        .into_iter()
        .map(|(w, s)| (w.to_string(), json!(s)))
        .collect();
    let v = json!({
        "seconds": a.seconds,
        "sample_every_s": every,
        "samples": t_s.len(),
        "fit_from_s": warmup,
        "split_every_s": split,
        "keep_files": a.keep_files,
        "history_len": a.history_len,
        "instance": instance,
        "prefix": prefix,
        "root": root,
        "loadavg_start": load_start,
        "loadavg_end": load_end,
        "series": series,
        "churn": churn,
        "daemon": daemon,
        "recording": recording,
        "exits": exits,
        "logs": logs,
        "left_after_exit": left_after_exit,
        "left_after_cleanup": left_after_cleanup,
    });
    if json_out {
        println!("{v}");
    } else {
        print_table(&v, &rows);
    }
    Ok(())
}

fn print_table(v: &Value, rows: &[(String, Trend)]) {
    println!(
        "soak {} s, {} samples every {} s (slope fitted from {} s), loadavg {} -> {}",
        v["seconds"],
        v["samples"],
        v["sample_every_s"],
        v["fit_from_s"],
        v["loadavg_start"].as_str().unwrap_or("?"),
        v["loadavg_end"].as_str().unwrap_or("?")
    );
    println!(
        "{:<22} {:>10} {:>10} {:>10} {:>10} {:>11} {:>11} {:>7}",
        "series", "start", "end", "min", "max", "slope/h", "±se/h", "verdict"
    );
    for (name, t) in rows {
        println!(
            "{:<22} {:>10.0} {:>10.0} {:>10.0} {:>10.0} {:>11.2} {:>11.2} {:>7}",
            name, t.start, t.end, t.min, t.max, t.slope_per_h, t.slope_se_per_h, t.verdict
        );
    }
    println!(
        "verdict: grows/falls when |slope| > 3 se and |slope| x 24 h > max(10 % of start, 1); flat otherwise"
    );
    let c = &v["churn"];
    println!(
        "churn: {} CLI calls ({} failed); {} subscribers started, {} killed with SIGKILL, {} ended by themselves, {} failed",
        c["cli_calls"],
        c["cli_failed"],
        c["subscribers_started"],
        c["subscribers_killed"],
        c["subscribers_finished"],
        c["subscribers_failed"]
    );
    for f in c["failures"].as_array().into_iter().flatten() {
        println!("  failed: {}", f.as_str().unwrap_or("?"));
    }
    let d = &v["daemon"];
    println!(
        "daemon: {} ticks, {} overruns, worst wake-up {:.0} µs",
        d["ticks"],
        d["overruns"],
        d["latency_max_us"].as_f64().unwrap_or(f64::NAN)
    );
    println!("recording: {}", v["recording"]);
    println!("exits: {}", v["exits"]);
    for (who, l) in v["logs"].as_object().into_iter().flatten() {
        for level in ["error", "warn"] {
            let n = l[level]["count"].as_u64().unwrap_or(0);
            if n > 0 {
                println!(
                    "{who} log: {n} {level} line(s), first: {}",
                    l[level]["first"]
                );
            }
        }
    }
    println!(
        "iceoryx2 files left once every process exited: {}; after clean-up: {}",
        v["left_after_exit"], v["left_after_cleanup"]
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_leak_grows_and_noise_is_flat() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 36.0).collect();
        // 100 kB/h on 10 MB: 2.4 MB a day, 24 % of the start.
        let leak: Vec<f64> = t.iter().map(|t| 10_000.0 + t / 36.0).collect();
        let tr = trend(&t, &leak, 0.0);
        assert!((tr.slope_per_h - 100.0).abs() < 1e-6, "{tr:?}");
        assert_eq!(tr.verdict, "grows");
        // ±50 kB alternating noise on a flat 10 MB.
        let noise: Vec<f64> = (0..100)
            .map(|i| 10_000.0 + if i % 2 == 0 { 50.0 } else { -50.0 })
            .collect();
        assert_eq!(trend(&t, &noise, 0.0).verdict, "flat");
        // A constant count: zero slope, zero error.
        let fds = vec![12.0; 100];
        let tr = trend(&t, &fds, 0.0);
        assert_eq!((tr.slope_per_h, tr.verdict), (0.0, "flat"));
        // Growth only in the warm-up is not fitted.
        let warm: Vec<f64> = t
            .iter()
            .map(|t| if *t < 360.0 { *t } else { 400.0 })
            .collect();
        assert_eq!(trend(&t, &warm, 360.0).verdict, "flat");
        // One more descriptor an hour on 12: 24 a day.
        let t4: Vec<f64> = (0..400).map(|i| i as f64 * 36.0).collect();
        let fd_leak: Vec<f64> = t4.iter().map(|t| 12.0 + (t / 3600.0).floor()).collect();
        assert_eq!(trend(&t4, &fd_leak, 0.0).verdict, "grows");
        // A count that went up and came back down again.
        let blip: Vec<f64> = (0..100)
            .map(|i| if i == 50 { 13.0 } else { 12.0 })
            .collect();
        assert_eq!(trend(&t, &blip, 0.0).verdict, "flat");
    }
}
