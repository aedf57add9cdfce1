//! `poise bench daemon`: the whole daemon against the kernel's floor. Rounds alternate
//! `cyclictest -m -i <period> -D S -q` (rt-tests) and a real `poised --bench S` on the
//! embedded default (simulated robot, LQR plugin, shared memory, every thread), one after
//! the other so neither disturbs the other; the medians over rounds of p50, p99, p99.9 and
//! max of both, and their ratios, say how far the daemon is from what the machine allows.
//! `--fifo` runs both SCHED_FIFO at the same priority. poised runs as cyclictest does: memory
//! locked (`-m`) and `/dev/cpu_dma_latency` held at 0 (cyclictest's default).
//!
//! `--attach record,watch` runs each poised with its readers attached, as in use: a
//! `poise record` into an MCAP file and a `poise watch`, subscribed before the first tick
//! (poised waits for them) and stopped after the last. `--variant NAME:KEY=VALUE;…` adds
//! another poised configuration to every round (its keys over `--set`; `attach=record+watch`
//! or `attach=none` overrides `--attach`), so the effect of each candidate cause of latency
//! is measured in the same run, in alternating order. Each run's load average is kept.

use crate::error::CliError;
use crate::external;
use poise_bench::latency::{Figures, parse_cyclictest};
use poise_bench::poised_path;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::process::{Command, Stdio};

/// The SCHED_FIFO priority of `--fifo` (the embedded default's `realtime.priority`).
pub const FIFO_PRIORITY: i32 = 80;

/// What `poise bench daemon` runs.
#[derive(Debug, Clone)]
pub struct DaemonArgs {
    /// Rounds (each one cyclictest run and one poised run).
    pub rounds: u32,
    /// Length of each run [s].
    pub seconds: u64,
    /// Loop rate [Hz].
    pub rate: f64,
    /// Both SCHED_FIFO at [`FIFO_PRIORITY`].
    pub fifo: bool,
    /// Extra poised config keys, `section.key=value` (value in TOML).
    pub set: Vec<String>,
    /// Readers attached to every poised run (unless a variant says otherwise).
    pub attach: Vec<Attach>,
    /// Further poised configurations run in every round, `NAME:KEY=VALUE;…`.
    pub variants: Vec<String>,
}

/// A reader attached to the daemon during a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Attach {
    /// `poise record --out <tmp>/rec.mcap` (zstd chunks, as by default).
    Record,
    /// `poise watch`, its lines to /dev/null.
    Watch,
    /// `poise-foxglove attach`: the bridge, and one WebSocket client subscribed to the
    /// state channel.
    Foxglove,
    /// `poise-zenoh attach`: the bridge, and three remote subscribers (`poise-zenoh watch
    /// --remote`) on loopback.
    Zenoh,
    /// `poise-ros2 attach`: the bridge, and two Cyclone DDS readers of `joint_states`.
    Ros2,
}

impl Attach {
    fn name(self) -> &'static str {
        match self {
            Attach::Record => "record",
            Attach::Watch => "watch",
            Attach::Foxglove => "foxglove",
            Attach::Zenoh => "zenoh",
            Attach::Ros2 => "ros2",
        }
    }
}

/// One poised configuration of the rounds.
#[derive(Debug, Clone, PartialEq)]
struct Variant {
    name: String,
    set: Vec<String>,
    attach: Vec<Attach>,
}

/// `--variant NAME:KEY=VALUE;KEY=VALUE…` on top of the base run's `--set` and `--attach`.
fn parse_variant(text: &str, base: &Variant) -> Result<Variant, CliError> {
    let bad = |why: &str| -> CliError { format!("--variant {text:?}: {why}").into() };
    let (name, keys) = text
        .split_once(':')
        .ok_or_else(|| bad("expected NAME:KEY=VALUE;…"))?;
    let name = name.trim();
    if name.is_empty() {
        return Err(bad("empty name"));
    }
    let mut v = Variant {
        name: name.to_string(),
        ..base.clone()
    };
    for kv in keys.split(';').map(str::trim).filter(|k| !k.is_empty()) {
        let (key, value) = kv
            .split_once('=')
            .ok_or_else(|| bad(&format!("{kv:?} is not KEY=VALUE")))?;
        if key.trim() == "attach" {
            v.attach = Vec::new();
            for a in value.split('+').map(str::trim) {
                match a {
                    "none" => {}
                    "record" => v.attach.push(Attach::Record),
                    "watch" => v.attach.push(Attach::Watch),
                    "foxglove" => v.attach.push(Attach::Foxglove),
                    "zenoh" => v.attach.push(Attach::Zenoh),
                    "ros2" => v.attach.push(Attach::Ros2),
                    other => {
                        return Err(bad(&format!(
                            "attach={other}: expected record, watch, foxglove, zenoh, ros2 or none"
                        )));
                    }
                }
            }
        } else if key.contains('.') {
            v.set.push(kv.to_string());
        } else {
            return Err(bad(&format!("{key:?}: expected section.key or attach")));
        }
    }
    Ok(v)
}

/// The 1-minute load average now (NaN when /proc does not say).
fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

/// The median of each figure over rounds.
fn median_figures(runs: &[Figures]) -> Option<Figures> {
    if runs.is_empty() {
        return None;
    }
    let med = |f: &dyn Fn(&Figures) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    let overruns = runs
        .iter()
        .map(|r| r.overruns)
        .collect::<Option<Vec<u64>>>()
        .map(|mut o| {
            o.sort_unstable();
            o[o.len() / 2]
        });
    Some(Figures {
        samples: runs.iter().map(|r| r.samples).sum::<u64>() / runs.len() as u64,
        p50_us: med(&|f| f.p50_us),
        p99_us: med(&|f| f.p99_us),
        p999_us: med(&|f| f.p999_us),
        max_us: med(&|f| f.max_us),
        overruns,
    })
}

/// The poised config of one run: a private instance and iceoryx2 configuration, the rate,
/// and `--fifo` / `--set` on top of the embedded default.
fn poised_toml(
    instance: &str,
    prefix: &str,
    root: &str,
    a: &DaemonArgs,
    set: &[String],
) -> Result<String, CliError> {
    let mut sections: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut put =
        |section: &str, line: String| sections.entry(section.to_string()).or_default().push(line);
    put("loop", format!("rate_hz = {:?}", a.rate));
    put("loop", "status_line = false".into());
    put("ipc", format!("prefix = {prefix:?}"));
    put("ipc", format!("root = {root:?}"));
    // cyclictest -m locks its memory and holds /dev/cpu_dma_latency at 0 while it runs:
    // the daemon does both too, for the same run conditions.
    put("realtime", "mlockall = true".into());
    put("realtime", "cpu_dma_latency_us = 0".into());
    if a.fifo {
        put("realtime", "sched_fifo = true".into());
        put("realtime", format!("priority = {FIFO_PRIORITY}"));
    }
    for kv in set {
        let bad = || format!("--set {kv:?}: expected section.key=value");
        let (key, value) = kv.split_once('=').ok_or_else(bad)?;
        let (section, key) = key.trim().split_once('.').ok_or_else(bad)?;
        let lines = sections.entry(section.to_string()).or_default();
        // A later --set replaces what was there.
        lines.retain(|l| l.split('=').next().map(str::trim) != Some(key));
        lines.push(format!("{key} = {}", value.trim()));
    }
    let mut text = format!("instance = {instance:?}\n");
    for (section, lines) in sections {
        text.push_str(&format!("[{section}]\n{}\n", lines.join("\n")));
    }
    Ok(text)
}

/// What one poised run measured.
struct PoisedRun {
    figures: Figures,
    /// Minor page faults of the loop thread per tick.
    faults_per_tick: f64,
    /// Samples each attached reader got, by name.
    attached: Vec<(&'static str, u64)>,
}

/// Start the attached readers of a run on `instance`, each a process of its own: `poise
/// record` and `poise watch`, and the bridges' loads (`poise-foxglove attach`, `poise-zenoh
/// attach`), which wait for the daemon's services and start their own clients.
fn start_readers(
    v: &Variant,
    instance: &str,
    prefix: &str,
    root: &str,
    dir: &std::path::Path,
) -> Result<Readers, CliError> {
    let exe = std::env::current_exe()?;
    let mut readers = Readers::default();
    for &a in &v.attach {
        let mut cmd = match a {
            Attach::Record | Attach::Watch => Command::new(&exe),
            Attach::Foxglove => Command::new(external::find("foxglove")?),
            Attach::Zenoh => Command::new(external::find("zenoh")?),
            Attach::Ros2 => Command::new(external::find("ros2")?),
        };
        cmd.args(["--instance", instance])
            .env("POISE_IPC_PREFIX", prefix)
            .env("POISE_IPC_ROOT", root)
            .env("POISE_LOG", "warn")
            .stdin(Stdio::null())
            .stderr(Stdio::piped());
        match a {
            Attach::Record => {
                cmd.args(["--json", "record", "--idle-timeout", "60", "--wait", "20"])
                    .arg("--out")
                    .arg(dir.join("rec.mcap"))
                    .stdout(Stdio::piped());
            }
            Attach::Watch => {
                cmd.args(["watch", "--idle-timeout", "60"])
                    .stdout(Stdio::null());
            }
            Attach::Foxglove | Attach::Zenoh | Attach::Ros2 => {
                cmd.args(["attach", "--prefix", prefix, "--root", root])
                    .stdout(Stdio::piped());
            }
        }
        let child = cmd
            .spawn()
            .map_err(|e| CliError::io_at(format!("starting the {} reader", a.name()), e))?;
        readers.children.push((a, child));
    }
    Ok(readers)
}

/// The readers of one run: processes stopped by SIGINT.
#[derive(Default)]
struct Readers {
    children: Vec<(Attach, std::process::Child)>,
}

/// Stop the readers (SIGINT: the recorder closes its file) and say how many samples each
/// got (the recorder's summary, the Foxglove client's count; the watchers' counts are not
/// printed, so 0 means "ran").
fn stop_readers(readers: Readers) -> Vec<(&'static str, u64)> {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for (_, c) in &readers.children {
        let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGINT);
    }
    let mut got = Vec::new();
    for (a, c) in readers.children {
        let key = match a {
            Attach::Record => Some("samples"),
            Attach::Foxglove | Attach::Ros2 => Some("received"),
            Attach::Watch | Attach::Zenoh => None,
        };
        let samples = match (c.wait_with_output(), key) {
            (Ok(o), Some(key)) => String::from_utf8_lossy(&o.stdout)
                .lines()
                .rev()
                .find_map(|l| serde_json::from_str::<Value>(l).ok())
                .and_then(|v| v[key].as_u64())
                .unwrap_or(0),
            _ => 0,
        };
        got.push((a.name(), samples));
    }
    got
}

/// One `poised --bench` run of variant `v`.
fn poised_round(
    a: &DaemonArgs,
    v: &Variant,
    round: u32,
    index: usize,
) -> Result<PoisedRun, CliError> {
    let pid = std::process::id();
    let dir = tempfile::Builder::new()
        .prefix("poise-bench-daemon-")
        .tempdir()?;
    let instance = format!("bench-d{pid}-{round}-{index}");
    let prefix = format!("bd{pid}x{round}v{index}_");
    let root = dir.path().join("iox2").display().to_string();
    let cfg_path = dir.path().join("poised.toml");
    std::fs::write(
        &cfg_path,
        poised_toml(&instance, &prefix, &root, a, &v.set)?,
    )?;
    let daemon = Command::new(poised_path()?)
        .arg("--config")
        .arg(&cfg_path)
        .args(["--quiet", "--bench", &a.seconds.to_string()])
        // The readers subscribe before the first tick: every timed tick has them attached.
        .args(["--wait-subscribers", &v.attach.len().to_string()])
        .env("POISE_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("poised: {e}"))?;
    let readers = start_readers(v, &instance, &prefix, &root, dir.path());
    let out = daemon.wait_with_output();
    let attached = readers.map(stop_readers);
    let _ = poise_ipc::IpcConfig::isolated(&instance, &prefix, &root).remove_private_shm();
    let attached = attached?;
    let out = out.map_err(|e| format!("poised: {e}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if a.fifo && stderr.contains("sched_setscheduler failed") {
        return Err(format!(
            "--fifo: poised was refused SCHED_FIFO (needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO): {}",
            stderr.trim()
        )
        .into());
    }
    if !out.status.success() {
        return Err(format!("poised --bench failed ({}): {}", out.status, stderr.trim()).into());
    }
    eprint!("{stderr}");
    let b: Value = String::from_utf8_lossy(&out.stdout)
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .ok_or("poised --bench printed no timing")?;
    let lat = &b["wake_latency_us"];
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    Ok(PoisedRun {
        figures: Figures {
            samples: b["ticks"].as_u64().unwrap_or(0),
            p50_us: num(&lat["p50"]),
            p99_us: num(&lat["p99"]),
            p999_us: num(&lat["p999"]),
            max_us: num(&lat["max"]),
            overruns: b["overruns"].as_u64(),
        },
        faults_per_tick: num(&b["minor_faults_per_tick"]),
        attached,
    })
}

/// One cyclictest run, or why there is none (`Ok(Err(reason))`).
fn cyclictest_round(a: &DaemonArgs) -> Result<Result<Figures, String>, CliError> {
    let period_us = (1e6 / a.rate).round() as u64;
    let mut cmd = Command::new("cyclictest");
    cmd.args(["-m", "-t1", "-q", "-h", "20000"]).args([
        "-i",
        &period_us.to_string(),
        "-D",
        &a.seconds.to_string(),
    ]);
    if a.fifo {
        cmd.args(["-p", &FIFO_PRIORITY.to_string()]);
    }
    let out = match cmd.output() {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(Err(
                "cyclictest is not installed (apt-get install rt-tests)".into(),
            ));
        }
        Err(e) => return Err(format!("cyclictest: {e}").into()),
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        let why = format!("cyclictest failed ({}): {}", out.status, stderr.trim());
        if a.fifo {
            return Err(format!("--fifo: {why} (SCHED_FIFO needs root or CAP_SYS_NICE)").into());
        }
        return Err(why.into());
    }
    Ok(parse_cyclictest(&stdout).ok_or_else(|| "cyclictest gave no histogram".to_string()))
}

fn figures_json(f: &Figures) -> Value {
    json!({"p50_us": f.p50_us, "p99_us": f.p99_us, "p999_us": f.p999_us,
           "max_us": f.max_us, "overruns": f.overruns, "samples": f.samples})
}

/// The median of `v` (NaN for none).
fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| !x.is_nan());
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// What the rounds gave for one poised variant.
struct VariantRuns {
    variant: Variant,
    runs: Vec<Figures>,
    faults_per_tick: Vec<f64>,
    load: Vec<f64>,
}

/// `poise bench daemon`.
///
/// # Errors
/// Bad arguments, a poised or cyclictest run that failed, `--fifo` refused.
pub fn run(json_out: bool, a: &DaemonArgs) -> Result<(), CliError> {
    if a.rounds == 0 || a.seconds == 0 || a.rate.is_nan() || a.rate <= 0.0 {
        return Err("--rounds, --seconds and --rate must be positive".into());
    }
    let base = Variant {
        name: "poised".into(),
        set: a.set.clone(),
        attach: a.attach.clone(),
    };
    let mut variants = vec![VariantRuns {
        variant: base.clone(),
        runs: Vec::new(),
        faults_per_tick: Vec::new(),
        load: Vec::new(),
    }];
    for text in &a.variants {
        let v = parse_variant(text, &base)?;
        if variants.iter().any(|r| r.variant.name == v.name) {
            return Err(format!("--variant {text:?}: the name {:?} is taken", v.name).into());
        }
        variants.push(VariantRuns {
            variant: v,
            runs: Vec::new(),
            faults_per_tick: Vec::new(),
            load: Vec::new(),
        });
    }
    // Every config is checked before the first round, so a typo fails at once.
    for (i, v) in variants.iter().enumerate() {
        poised_toml("i", "p_", "/tmp/r", a, &v.variant.set)
            .map_err(|e| CliError::Message(format!("variant {} ({i}): {e}", v.variant.name)))?;
    }
    let mut theirs = Vec::new();
    let mut their_load = Vec::new();
    let mut skipped: Option<String> = None;
    let mut per_round = Vec::new();
    let slots = variants.len() + 1;
    for round in 0..a.rounds {
        let mut row = serde_json::Map::new();
        // Rotate who goes first, so a drift in the machine's load hits every run alike;
        // slot 0 is cyclictest, slot i the (i-1)th variant.
        for k in 0..slots {
            let slot = (k + round as usize) % slots;
            let load = load_average();
            if slot == 0 {
                let c = cyclictest_round(a)?;
                match c {
                    Ok(f) => {
                        row.insert(
                            "cyclictest".into(),
                            json!({"figures": figures_json(&f), "load_average": load}),
                        );
                        theirs.push(f);
                        their_load.push(load);
                    }
                    Err(why) => skipped = Some(why),
                }
            } else {
                let v = &mut variants[slot - 1];
                let p = poised_round(a, &v.variant, round, slot)?;
                if !json_out {
                    eprintln!(
                        "round {}/{}: {} p50 {:.1} p99 {:.1} µs, {} overruns, {:.4} faults/tick{} (load {load:.2})",
                        round + 1,
                        a.rounds,
                        v.variant.name,
                        p.figures.p50_us,
                        p.figures.p99_us,
                        p.figures.overruns.unwrap_or(0),
                        p.faults_per_tick,
                        p.attached
                            .iter()
                            .map(|(n, s)| format!(", {n} {s} samples"))
                            .collect::<String>()
                    );
                }
                let attached: serde_json::Map<String, Value> = p
                    .attached
                    .iter()
                    .map(|(n, s)| (n.to_string(), json!(s)))
                    .collect();
                row.insert(
                    v.variant.name.clone(),
                    json!({"figures": figures_json(&p.figures), "minor_faults_per_tick": p.faults_per_tick,
                           "attached_samples": attached, "load_average": load}),
                );
                v.runs.push(p.figures);
                v.faults_per_tick.push(p.faults_per_tick);
                v.load.push(load);
            }
        }
        if !json_out && let Some(c) = theirs.last().filter(|_| row.contains_key("cyclictest")) {
            eprintln!(
                "round {}/{}: cyclictest p50 {:.1} p99 {:.1} µs",
                round + 1,
                a.rounds,
                c.p50_us,
                c.p99_us
            );
        }
        per_round.push(Value::Object(row));
    }
    let theirs = if skipped.is_some() {
        None
    } else {
        median_figures(&theirs)
    };
    let summary: Vec<(Figures, f64, f64)> = variants
        .iter()
        .map(|v| {
            (
                median_figures(&v.runs).expect("every round runs every variant"),
                median(v.faults_per_tick.clone()),
                median(v.load.clone()),
            )
        })
        .collect();
    let ratio_of = |f: &Figures| theirs.map(|t| (f.p50_us / t.p50_us, f.p99_us / t.p99_us));
    let ours = summary[0].0;
    let ratio = ratio_of(&ours);
    let attach_names = |v: &Variant| v.attach.iter().map(|a| a.name()).collect::<Vec<_>>();
    if json_out {
        let variants_json: Vec<Value> = variants
            .iter()
            .zip(&summary)
            .map(|(v, (f, faults, load))| {
                json!({
                    "name": v.variant.name,
                    "set": v.variant.set,
                    "attach": attach_names(&v.variant),
                    "poised": figures_json(f),
                    "minor_faults_per_tick": faults,
                    "load_average": load,
                    "ratio": ratio_of(f).map(|(p50, p99)| json!({"p50": p50, "p99": p99})),
                    "vs_base": {"p50": f.p50_us / ours.p50_us, "p99": f.p99_us / ours.p99_us},
                })
            })
            .collect();
        println!(
            "{}",
            json!({
                "rounds": a.rounds,
                "seconds": a.seconds,
                "rate_hz": a.rate,
                "fifo": a.fifo,
                "set": a.set,
                "attach": attach_names(&base),
                "poised": figures_json(&ours),
                "minor_faults_per_tick": summary[0].1,
                "cyclictest": theirs.as_ref().map(figures_json),
                "cyclictest_load_average": median(their_load),
                "cyclictest_skipped": skipped,
                "ratio": ratio.map(|(p50, p99)| json!({"p50": p50, "p99": p99})),
                "variants": variants_json,
                "per_round": per_round,
            })
        );
        return Ok(());
    }
    println!(
        "wake-up latency, medians over {} rounds of {} s at {} Hz, {}{} (µs)",
        a.rounds,
        a.seconds,
        a.rate,
        if a.fifo { "SCHED_FIFO" } else { "SCHED_OTHER" },
        if base.attach.is_empty() {
            String::new()
        } else {
            format!(", with {} attached", attach_names(&base).join(" and "))
        }
    );
    println!(
        "{:<22} {:>8} {:>8} {:>8} {:>8} {:>8} {:>11} {:>9} {:>9} {:>6}",
        "", "p50", "p99", "p99.9", "max", "overruns", "faults/tick", "×cyc p50", "×cyc p99", "load"
    );
    let row = |name: &str, f: &Figures, faults: Option<f64>, load: f64| {
        let r = ratio_of(f);
        println!(
            "{:<22} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8} {:>11} {:>9} {:>9} {:>6.2}",
            name,
            f.p50_us,
            f.p99_us,
            f.p999_us,
            f.max_us,
            f.overruns.map_or("-".into(), |o| o.to_string()),
            faults.map_or("-".into(), |x| format!("{x:.4}")),
            r.map_or("-".into(), |r| format!("{:.2}×", r.0)),
            r.map_or("-".into(), |r| format!("{:.2}×", r.1)),
            load
        )
    };
    for (v, (f, faults, load)) in variants.iter().zip(&summary) {
        row(&v.variant.name, f, Some(*faults), *load);
    }
    match (&theirs, &skipped) {
        (Some(t), _) => row("cyclictest", t, None, median(their_load)),
        (None, Some(why)) => println!("cyclictest   skipped: {why}"),
        (None, None) => {}
    }
    if variants.len() > 1 {
        println!("variants (their keys over the first row's):");
        for v in &variants[1..] {
            let mut keys: Vec<String> = v.variant.set[base.set.len()..].to_vec();
            if v.variant.attach != base.attach {
                let names = attach_names(&v.variant);
                keys.push(format!(
                    "attach={}",
                    if names.is_empty() {
                        "none".to_string()
                    } else {
                        names.join("+")
                    }
                ));
            }
            println!("  {}: {}", v.variant.name, keys.join(", "));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(p50: f64, over: Option<u64>) -> Figures {
        Figures {
            samples: 10,
            p50_us: p50,
            p99_us: 2.0 * p50,
            p999_us: 3.0 * p50,
            max_us: 4.0 * p50,
            overruns: over,
        }
    }

    #[test]
    fn medians_over_rounds() {
        let m = median_figures(&[f(3.0, Some(1)), f(1.0, Some(0)), f(2.0, Some(5))]).unwrap();
        assert_eq!((m.p50_us, m.p99_us, m.overruns), (2.0, 4.0, Some(1)));
        let m = median_figures(&[f(1.0, None), f(3.0, None)]).unwrap();
        assert_eq!((m.p50_us, m.overruns), (2.0, None));
        assert!(median_figures(&[]).is_none());
    }

    #[test]
    fn set_keys_land_in_their_sections() {
        let a = DaemonArgs {
            rounds: 1,
            seconds: 1,
            rate: 100.0,
            fifo: false,
            set: vec!["realtime.cpu=1".into(), "realtime.mlockall = false".into()],
            attach: vec![],
            variants: vec![],
        };
        let t = poised_toml("i", "p_", "/tmp/r", &a, &a.set).unwrap();
        assert!(
            t.contains("[realtime]\ncpu_dma_latency_us = 0\ncpu = 1\nmlockall = false\n"),
            "{t}"
        );
        assert!(poised_toml("i", "p_", "/tmp/r", &a, &["nodot=1".into()]).is_err());
    }

    #[test]
    fn variants_add_keys_and_override_the_readers() {
        let base = Variant {
            name: "poised".into(),
            set: vec!["realtime.cpu=1".into()],
            attach: vec![Attach::Record, Attach::Watch],
        };
        let v = parse_variant("slack:realtime.timer_slack_ns=0; realtime.cpu=0", &base).unwrap();
        assert_eq!(v.name, "slack");
        assert_eq!(
            v.set,
            [
                "realtime.cpu=1",
                "realtime.timer_slack_ns=0",
                "realtime.cpu=0"
            ]
        );
        assert_eq!(v.attach, base.attach);
        assert!(
            parse_variant("idle:attach=none", &base)
                .unwrap()
                .attach
                .is_empty()
        );
        assert_eq!(
            parse_variant("rec:attach=record", &base).unwrap().attach,
            [Attach::Record]
        );
        for bad in ["noname", ":a.b=1", "x:attach=zenohx", "x:nodot=1", "x:a.b"] {
            let e = parse_variant(bad, &base).unwrap_err().to_string();
            assert!(e.starts_with("--variant"), "{bad}: {e}");
        }
    }
}
