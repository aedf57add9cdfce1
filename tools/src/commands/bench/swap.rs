//! `poise bench swap`: how long a gain swap takes. Against a daemon running in real time on
//! the simulated robot (its own, started and stopped here, or a running one with
//! `--attach`), it measures over many swaps between two stabilizing LQR sets, sent in turn
//! over the control socket and the iceoryx2 `control` service: request sent → start of
//! the tick that applied it (from the reply's `applied_tick` and that sample's
//! CLOCK_MONOTONIC `time_ns`), request sent → reply received, and the daemon's part from
//! the reply's stamps (sent → taken by its service thread, taken → in the tick's mailbox).
//! Beside them, in the same rounds, the machine's floor: a datagram to a thread asleep in
//! `recv`. Then the full CLI round trip (spawning `poise gains set … --json` and waiting
//! for it to exit), and the same through one `poise shell` (a line written, its reply line
//! read). Requests go out at a random phase of the tick, so the figures cover every phase.

use poise_bench::latency::{Figures, percentiles};
use poise_bench::two_sets;
use poise_client::{ClientError, Control, Target};
use poise_engine::rt::now_ns;
use poise_ipc::socket::SocketError;
use poise_ipc::{ControlRequest, IpcConfig, IpcError, StateSubscriber};
use serde_json::json;
use std::collections::HashMap;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What to measure and against which daemon.
#[derive(Debug, Clone)]
pub struct SwapArgs {
    /// Swaps over the control service.
    pub count: usize,
    /// Swaps through the CLI.
    pub cli_count: usize,
    /// Use the running daemon of the target instead of starting one.
    pub attach: bool,
    /// Run the own daemon's loop SCHED_FIFO at 80 and its service thread at 79, and the
    /// bench's direct client at 78.
    pub fifo: bool,
    /// Another `poise` whose CLI round trips are measured beside this one's.
    pub compare_cli: Option<PathBuf>,
}

/// Why the swap benchmark stopped; each names the file, program, swap or tick at fault.
#[derive(Debug, thiserror::Error)]
pub enum SwapError {
    /// The persistent `poise shell` failed a swap (the message names the swap).
    #[error("{0}")]
    Shell(String),
    /// `--fifo` refused for the bench's own client thread.
    #[error("--fifo: cannot run the client SCHED_FIFO (needs root or CAP_SYS_NICE): {0}")]
    Fifo(#[source] std::io::Error),
    /// `--count 0`.
    #[error("--count must be at least 1")]
    NoSwaps,
    /// The running executable's path is unknown.
    #[error("current exe: {0}")]
    CurrentExe(#[source] std::io::Error),
    /// No `poised` beside `poise`.
    #[error(
        "{} not found: build it (cargo build --release -p poise-daemon) or use --attach",
        .0.display()
    )]
    NoPoised(PathBuf),
    /// The daemon's directory or configuration could not be written.
    #[error("{}: {source}", path.display())]
    File {
        /// The path.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A program (the daemon, or `poise` for a CLI swap) could not be started.
    #[error("cannot {verb} {}: {source}", exe.display())]
    Spawn {
        /// `start` (the daemon) or `run` (the CLI).
        verb: &'static str,
        /// The program.
        exe: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The LQR design of a swapped set failed.
    #[error("design failed: {0}")]
    Design(#[source] poise_control::ControlError),
    /// The node, or a control connection (socket or iceoryx2 service, 10 s for the
    /// daemon), could not be opened.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The state stream could not be subscribed to.
    #[error("cannot subscribe to poise/{instance}/state: {source}")]
    Subscribe {
        /// The instance.
        instance: String,
        /// What iceoryx2 said.
        source: IpcError,
    },
    /// Receiving a sample or building a request failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The sample of the tick that applied a swap never came.
    #[error("the sample of tick {0} never arrived")]
    SampleMissing(u64),
    /// The floor measurement's socket pair or echo thread failed.
    #[error("floor datagrams: {0}")]
    Floor(#[source] std::io::Error),
    /// A swap request failed.
    #[error("swap {index}: {source}")]
    Swap {
        /// Which swap (of its way in).
        index: usize,
        /// What the request saw.
        source: ClientError,
    },
    /// The daemon refused a swap.
    #[error("swap {index} refused: {reason}")]
    Refused {
        /// Which swap.
        index: usize,
        /// The daemon's reply.
        reason: String,
    },
    /// `poise gains set` exited with failure.
    #[error("CLI swap {index} failed: {output}")]
    CliFailed {
        /// Which swap.
        index: usize,
        /// Its stdout and stderr.
        output: String,
    },
}

/// A daemon this benchmark started: its own instance, private iceoryx2 files, a temp dir.
struct OwnDaemon {
    child: Child,
    dir: PathBuf,
    /// iceoryx2's root (on tmpfs where there is one).
    root: PathBuf,
    ipc: IpcConfig,
}

impl OwnDaemon {
    fn start(fifo: bool) -> Result<(OwnDaemon, Target), SwapError> {
        let exe = std::env::current_exe().map_err(SwapError::CurrentExe)?;
        let poised = exe.with_file_name("poised");
        if !poised.is_file() {
            return Err(SwapError::NoPoised(poised));
        }
        let pid = std::process::id();
        let dir = std::env::temp_dir().join(format!("poise-bench-swap-{pid}"));
        std::fs::create_dir_all(&dir).map_err(|source| SwapError::File {
            path: dir.clone(),
            source,
        })?;
        let instance = format!("benchswap-{pid}");
        let prefix = format!("bs{pid}_");
        // iceoryx2 fsyncs each file it creates for a node, service or port (five per CLI
        // call): on a disk that is milliseconds under load, on tmpfs nothing. The deployed
        // root is on tmpfs (/run/poise/iceoryx2, deploy/iceoryx2.toml): so is this one.
        let shm = Path::new("/dev/shm");
        let root = if shm.is_dir() {
            shm.join(format!("poise-bench-swap-{pid}"))
        } else {
            dir.join("iox2")
        };
        let cfg = dir.join("poised.toml");
        std::fs::write(
            &cfg,
            format!(
                "instance = \"{instance}\"\n[loop]\nstatus_line = false\n[ipc]\nprefix = \"{prefix}\"\nroot = \"{}\"\n{}",
                root.display(),
                if fifo {
                    "[realtime]\nsched_fifo = true\npriority = 80\nservice_priority = 79\n"
                } else {
                    ""
                }
            ),
        )
        .map_err(|source| SwapError::File {
            path: cfg.clone(),
            source,
        })?;
        let child = Command::new(&poised)
            .arg("--config")
            .arg(&cfg)
            .arg("--quiet")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|source| SwapError::Spawn {
                verb: "start",
                exe: poised.clone(),
                source,
            })?;
        let ipc = IpcConfig::isolated(&instance, &prefix, &root);
        let target = Target {
            instance,
            ipc: ipc.clone(),
        };
        Ok((
            OwnDaemon {
                child,
                dir,
                root,
                ipc,
            },
            target,
        ))
    }

    /// Environment that points a `poise` child at this daemon.
    fn env(&self) -> Vec<(&'static str, String)> {
        vec![
            (
                "POISE_IPC_PREFIX",
                self.ipc.prefix.clone().unwrap_or_default(),
            ),
            (
                "POISE_IPC_ROOT",
                self.ipc
                    .root
                    .as_ref()
                    .map(|r| r.display().to_string())
                    .unwrap_or_default(),
            ),
        ]
    }
}

impl Drop for OwnDaemon {
    fn drop(&mut self) {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let t0 = Instant::now();
        while self.child.try_wait().ok().flatten().is_none() && t0.elapsed().as_secs() < 10 {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = self.ipc.remove_private_shm();
        let _ = std::fs::remove_dir_all(&self.root);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The 1-minute load average now (NaN when /proc does not say).
fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

/// A small xorshift: random request phases without a dependency.
struct Phase(u64);

impl Phase {
    /// The pause before the next CLI or shell swap: a period, so the set before has
    /// been applied (the loop takes one set per tick, and sets sent faster queue for the
    /// ticks after: back to back, the round trip would measure the loop's pace), then a
    /// random phase of the next.
    fn pause_after_swap(&mut self, period_ns: u64) -> Duration {
        Duration::from_nanos(((1.0 + self.next_fraction()) * period_ns as f64) as u64)
    }

    fn next_fraction(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A tick's start (its wake, the sample's `time_ns`) and its boundary (the deadline it
/// woke for: `time_ns − wake_latency_ns`), CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy)]
struct TickTimes {
    start_ns: u64,
    boundary_ns: u64,
}

/// Sample times by tick, kept from the stream as it goes by.
struct Times {
    sub: StateSubscriber,
    by_tick: HashMap<u64, TickTimes>,
}

impl Times {
    fn drain(&mut self) -> Result<(), SwapError> {
        while let Some(s) = self.sub.receive()? {
            let t = TickTimes {
                start_ns: s.time_ns,
                boundary_ns: s.time_ns.saturating_add_signed(-s.wake_latency_ns),
            };
            self.by_tick.insert(s.tick, t);
        }
        Ok(())
    }

    /// Wait (up to 1 s) for the sample of `tick`.
    fn time_of(&mut self, tick: u64) -> Result<TickTimes, SwapError> {
        let t0 = Instant::now();
        loop {
            self.drain()?;
            if let Some(t) = self.by_tick.get(&tick) {
                return Ok(*t);
            }
            if t0.elapsed() > Duration::from_secs(1) {
                return Err(SwapError::SampleMissing(tick));
            }
            let _ = self.sub.wait(Duration::from_millis(5));
        }
    }

    /// The first tick whose `at` time is at or after `ns`.
    fn first_after(&self, ns: u64, at: fn(&TickTimes) -> u64) -> Option<u64> {
        self.by_tick
            .iter()
            .filter(|(_, t)| at(t) >= ns)
            .map(|(k, _)| *k)
            .min()
    }
}

/// The machine's floor under `sent → taken by the daemon`: one datagram to a thread asleep
/// in `recv`, at the same random phases and idle gaps as the swaps (an idle vCPU pays its
/// wake-up, and its cold caches, on every request that comes after a quiet period).
struct Floor {
    near: UnixDatagram,
    echo: Option<std::thread::JoinHandle<()>>,
    one_way_us: Vec<f64>,
}

impl Floor {
    fn start(count: usize) -> Result<Floor, SwapError> {
        let (near, far) = UnixDatagram::pair().map_err(SwapError::Floor)?;
        let echo = std::thread::Builder::new()
            .name("floor-echo".into())
            .spawn(move || {
                let mut buf = [0u8; 8];
                while let Ok(8) = far.recv(&mut buf) {
                    // The time it woke with the datagram, back to the sender.
                    let _ = far.send(&now_ns().to_ne_bytes());
                }
            })
            .map_err(SwapError::Floor)?;
        Ok(Floor {
            near,
            echo: Some(echo),
            one_way_us: Vec::with_capacity(count),
        })
    }

    fn measure(&mut self) -> Result<(), SwapError> {
        let sent = now_ns();
        self.near
            .send(&sent.to_ne_bytes())
            .map_err(SwapError::Floor)?;
        let mut buf = [0u8; 8];
        self.near.recv(&mut buf).map_err(SwapError::Floor)?;
        let woke = u64::from_ne_bytes(buf);
        self.one_way_us.push(us_between(sent, woke));
        Ok(())
    }

    fn finish(mut self) -> Vec<f64> {
        // An empty datagram ends the echo's loop.
        let _ = self.near.send(&[]);
        if let Some(e) = self.echo.take() {
            let _ = e.join();
        }
        std::mem::take(&mut self.one_way_us)
    }
}

/// The direct swaps of one channel.
#[derive(Default)]
struct Direct {
    to_applied_us: Vec<f64>,
    round_trip_us: Vec<f64>,
    /// Swaps applied at the first tick that started (woke) after the request was sent,
    /// the second, and later.
    first_tick: usize,
    second_tick: usize,
    later: usize,
    /// Swaps applied at the first tick whose boundary (deadline) came after the request
    /// was sent: the tick a periodic loop owes a request. A tick wakes some µs after its
    /// boundary, and a request sent in between may make it or not.
    first_boundary: usize,
    /// Swaps that missed the first tick to start after them: how long before that start
    /// they were sent. The daemon's time from request to mailbox is at least this.
    missed_lead_us: Vec<f64>,
    /// Of the swaps that missed, those the daemon took only after that tick had started:
    /// lost to the wake-up of its service thread, before any of its own work.
    missed_before_taken: usize,
    /// Request sent → the daemon's service thread took it (the reply's `received_ns`).
    to_received_us: Vec<f64>,
    /// Taken → its gain set in the tick's mailbox (`queued_ns`).
    received_to_queued_us: Vec<f64>,
}

impl Direct {
    fn with_capacity(count: usize) -> Direct {
        Direct {
            to_applied_us: Vec::with_capacity(count),
            round_trip_us: Vec::with_capacity(count),
            missed_lead_us: Vec::with_capacity(count),
            to_received_us: Vec::with_capacity(count),
            received_to_queued_us: Vec::with_capacity(count),
            ..Direct::default()
        }
    }
}

/// µs from `from` to `to`, CLOCK_MONOTONIC ns stamps of this process or the daemon (signed:
/// a stamp of another process may precede one taken here).
fn us_between(from: u64, to: u64) -> f64 {
    (to as f64 - from as f64) / 1e3
}

/// The direct swaps and the floor under them.
struct Directs {
    socket: Direct,
    shm: Direct,
    /// One datagram between two threads of this process, µs (`Floor`).
    floor_us: Vec<f64>,
}

/// `count` swaps over each channel and `count` floor datagrams, in turn (the same load for
/// all three), at random phases of the tick.
fn direct(
    t: &Target,
    sets: &[Vec<f64>; 2],
    count: usize,
    period_ns: u64,
) -> Result<Directs, SwapError> {
    let node = t.node(&format!("poise-bench-swap-{}", std::process::id()))?;
    let shm = Control::connect_shm(t, Duration::from_secs(10))?;
    // The daemon binds its socket just after the control server: it may not be there yet.
    let t0 = Instant::now();
    let socket = loop {
        match Control::connect_socket(t) {
            Ok(c) => break c,
            Err(ClientError::Socket(SocketError::NotServing { .. }))
                if t0.elapsed() < Duration::from_secs(10) =>
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(e.into()),
        }
    };
    let channels = [socket, shm];
    let sub = node
        .state_subscriber()
        .map_err(|source| SwapError::Subscribe {
            instance: t.instance.clone(),
            source,
        })?;
    let mut times = Times {
        sub,
        by_tick: HashMap::new(),
    };
    let mut phase = Phase(0x9e37_79b9_7f4a_7c15 ^ std::process::id() as u64);
    let mut ds = [Direct::with_capacity(count), Direct::with_capacity(count)];
    // Let the stream start, so every applied tick's sample is seen.
    times.time_of(0).ok();
    times.drain()?;
    let mut floor = Floor::start(count)?;
    for i in 0..3 * count {
        std::thread::sleep(Duration::from_nanos(
            (phase.next_fraction() * period_ns as f64) as u64,
        ));
        if i % 3 == 2 {
            floor.measure()?;
            continue;
        }
        let (channel, d) = (&channels[i % 3], &mut ds[i % 3]);
        // The set alternates every round of three, so each channel swaps too.
        let req = ControlRequest::set_gains(&sets[(i / 3) % 2], 0, false)?;
        let sent = now_ns();
        let reply = channel.request(&req).map_err(|source| SwapError::Swap {
            index: i / 3,
            source,
        })?;
        let replied = now_ns();
        if !reply.is_ok() {
            return Err(SwapError::Refused {
                index: i,
                reason: reply.error().unwrap_or("?").to_string(),
            });
        }
        let applied = times.time_of(reply.applied_tick)?;
        d.to_applied_us.push(us_between(sent, applied.start_ns));
        d.round_trip_us.push(us_between(sent, replied));
        // The daemon's stamps, on the same clock: where the time before the mailbox went.
        d.to_received_us.push(us_between(sent, reply.received_ns));
        d.received_to_queued_us
            .push(us_between(reply.received_ns, reply.queued_ns));
        let by_start = times
            .first_after(sent, |t| t.start_ns)
            .unwrap_or(reply.applied_tick);
        match reply.applied_tick.saturating_sub(by_start) {
            0 => d.first_tick += 1,
            1 => d.second_tick += 1,
            _ => d.later += 1,
        }
        if reply.applied_tick > by_start
            && let Some(missed) = times.by_tick.get(&by_start)
        {
            d.missed_lead_us.push(us_between(sent, missed.start_ns));
            if reply.received_ns >= missed.start_ns {
                d.missed_before_taken += 1;
            }
        }
        let by_boundary = times
            .first_after(sent, |t| t.boundary_ns)
            .unwrap_or(reply.applied_tick);
        if reply.applied_tick <= by_boundary {
            d.first_boundary += 1;
        }
        // Keep the map small: only recent ticks matter.
        let keep_from = reply.applied_tick.saturating_sub(4);
        times.by_tick.retain(|k, _| *k >= keep_from);
    }
    let [socket, shm] = ds;
    Ok(Directs {
        socket,
        shm,
        floor_us: floor.finish(),
    })
}

/// The words of the `i`th CLI call: a swap between the two sets, or a status query.
fn call_words(sets: Option<&[Vec<f64>; 2]>, i: usize) -> Vec<String> {
    match sets {
        Some(sets) => ["gains", "set", "--"]
            .into_iter()
            .map(String::from)
            .chain(sets[i % 2].iter().map(|v| v.to_string()))
            .collect(),
        None => vec!["status".into()],
    }
}

/// The loop's period \[ns\], from the `rate_hz` of the daemon's status.
fn loop_period_ns(t: &Target) -> Option<u64> {
    let rate: f64 = poise_client::status_field(t, "rate_hz")?.parse().ok()?;
    (rate.is_finite() && rate > 0.0).then(|| (1e9 / rate).round() as u64)
}

/// `count` CLI processes (`poise --json gains set …`, or `poise --json status` without
/// `sets`), each timed from spawn to exit.
fn cli_round_trips(
    exe: &Path,
    t: &Target,
    env: &[(&'static str, String)],
    sets: Option<&[Vec<f64>; 2]>,
    count: usize,
    period_ns: u64,
) -> Result<Vec<f64>, SwapError> {
    let mut out = Vec::with_capacity(count);
    // Swaps at random phases of the tick, a period apart (`Phase::pause_after_swap`).
    let mut phase = Phase(0x6a09_e667_f3bc_c909 ^ std::process::id() as u64);
    for i in 0..count {
        if sets.is_some() {
            std::thread::sleep(phase.pause_after_swap(period_ns));
        }
        let mut cmd = Command::new(exe);
        cmd.args(["--instance", &t.instance, "--json"]);
        cmd.args(call_words(sets, i));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let t0 = Instant::now();
        let o = cmd
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .output()
            .map_err(|source| SwapError::Spawn {
                verb: "run",
                exe: exe.to_path_buf(),
                source,
            })?;
        let dt = t0.elapsed();
        if !o.status.success() {
            return Err(SwapError::CliFailed {
                index: i,
                output: format!(
                    "{}{}",
                    String::from_utf8_lossy(&o.stdout),
                    String::from_utf8_lossy(&o.stderr)
                ),
            });
        }
        out.push(dt.as_secs_f64() * 1e6);
    }
    Ok(out)
}

/// Swaps (or status queries, without `sets`) through one `poise shell` process: a line
/// written, its reply line read.
fn shell_round_trips(
    exe: &Path,
    t: &Target,
    env: &[(&'static str, String)],
    sets: Option<&[Vec<f64>; 2]>,
    count: usize,
    period_ns: u64,
) -> Result<Vec<f64>, String> {
    use std::io::{BufRead, Write};
    let mut cmd = Command::new(exe);
    cmd.args(["--instance", &t.instance, "--json", "shell"]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| format!("cannot run {} shell: {e}", exe.display()))?;
    let mut input = child.stdin.take().ok_or("shell stdin")?;
    let mut replies = std::io::BufReader::new(child.stdout.take().ok_or("shell stdout")?);
    let mut out = Vec::with_capacity(count);
    let mut reply = String::new();
    // At random phases of the tick, a period apart (`Phase::pause_after_swap`).
    let mut phase = Phase(0x2545_f491_4f6c_dd1d ^ std::process::id() as u64);
    for i in 0..count {
        if sets.is_some() {
            std::thread::sleep(phase.pause_after_swap(period_ns));
        }
        let line = format!("{}\n", call_words(sets, i).join(" "));
        let t0 = Instant::now();
        input
            .write_all(line.as_bytes())
            .and_then(|()| input.flush())
            .map_err(|e| format!("shell swap {i}: {e}"))?;
        reply.clear();
        replies
            .read_line(&mut reply)
            .map_err(|e| format!("shell swap {i}: {e}"))?;
        let dt = t0.elapsed();
        let ok = match sets {
            Some(_) => reply.contains("\"accepted\":true"),
            None => reply.contains("\"tick\""),
        };
        if !ok {
            return Err(format!(
                "shell line {i} ({}) failed: {}",
                line.trim(),
                reply.trim()
            ));
        }
        out.push(dt.as_secs_f64() * 1e6);
    }
    drop(input);
    let _ = child.wait();
    Ok(out)
}

/// One channel's direct swaps, summed up.
struct Way {
    name: &'static str,
    applied: Figures,
    reply: Figures,
    received: Figures,
    queued: Figures,
    missed_lead: Option<Figures>,
    first_percent: f64,
    first_boundary_percent: f64,
    d: Direct,
}

impl Way {
    fn of(name: &'static str, mut d: Direct, count: usize) -> Way {
        let percent = |n: usize| 100.0 * n as f64 / count as f64;
        Way {
            name,
            applied: percentiles(std::mem::take(&mut d.to_applied_us), None),
            reply: percentiles(std::mem::take(&mut d.round_trip_us), None),
            received: percentiles(std::mem::take(&mut d.to_received_us), None),
            queued: percentiles(std::mem::take(&mut d.received_to_queued_us), None),
            missed_lead: (!d.missed_lead_us.is_empty())
                .then(|| percentiles(std::mem::take(&mut d.missed_lead_us), None)),
            first_percent: percent(d.first_tick),
            first_boundary_percent: percent(d.first_boundary),
            d,
        }
    }

    fn json(&self) -> serde_json::Value {
        json!({
            "sent_to_applied_us": self.applied,
            "sent_to_reply_us": self.reply,
            "sent_to_received_us": self.received,
            "received_to_queued_us": self.queued,
            "missed_tick_start_after_send_us": self.missed_lead,
            "applied_at_tick_after_send": {
                "first": self.d.first_tick, "second": self.d.second_tick, "later": self.d.later
            },
            "first_tick_percent": self.first_percent,
            "first_boundary": self.d.first_boundary,
            "first_boundary_percent": self.first_boundary_percent,
            "missed_before_taken": self.d.missed_before_taken,
        })
    }
}

/// Measure and print the swap latencies.
pub fn run(t: &Target, json_out: bool, a: SwapArgs) -> Result<(), SwapError> {
    if a.count == 0 {
        return Err(SwapError::NoSwaps);
    }
    let sets = two_sets().map_err(SwapError::Design)?;
    let (own, target, env) = if a.attach {
        let env = ["POISE_IPC_PREFIX", "POISE_IPC_ROOT"]
            .into_iter()
            .filter_map(|k| std::env::var(k).ok().map(|v| (k, v)))
            .collect();
        (None, t.clone(), env)
    } else {
        let (d, target) = OwnDaemon::start(a.fifo)?;
        let env = d.env();
        (Some(d), target, env)
    };
    // The loop's period, from its status (`rate_hz`); 100 Hz if it does not say.
    let period_ns = loop_period_ns(&target).unwrap_or(10_000_000);
    if a.fifo {
        // The requests' own sender must not be preempted between taking `sent` and
        // notifying the daemon, or a loaded machine's delay here is charged to the daemon.
        poise_engine::rt::set_sched_fifo(78).map_err(SwapError::Fifo)?;
    }
    let Directs {
        socket,
        shm,
        floor_us,
    } = direct(&target, &sets, a.count, period_ns)?;
    let exe = std::env::current_exe().map_err(SwapError::CurrentExe)?;
    // With --compare-cli, both binaries in alternating rounds, so the machine's drift in
    // load falls on both alike.
    let mut cli = Vec::new();
    let mut cli_status = Vec::new();
    let mut other = (Vec::new(), Vec::new());
    match &a.compare_cli {
        None => {
            cli = cli_round_trips(&exe, &target, &env, Some(&sets), a.cli_count, period_ns)?;
            cli_status = cli_round_trips(&exe, &target, &env, None, a.cli_count, period_ns)?;
        }
        Some(second) => {
            const ROUND: usize = 20;
            let mut done = 0;
            let mut round = 0;
            while done < a.cli_count {
                let n = ROUND.min(a.cli_count - done);
                let pair = [(exe.as_path(), 0), (second.as_path(), 1)];
                let order = if round % 2 == 0 {
                    pair
                } else {
                    [pair[1], pair[0]]
                };
                for (bin, which) in order {
                    let s = cli_round_trips(bin, &target, &env, None, n, period_ns)?;
                    let g = cli_round_trips(bin, &target, &env, Some(&sets), n, period_ns)?;
                    if which == 0 {
                        cli_status.extend(s);
                        cli.extend(g);
                    } else {
                        other.0.extend(s);
                        other.1.extend(g);
                    }
                }
                done += n;
                round += 1;
            }
        }
    }
    let shell = shell_round_trips(&exe, &target, &env, Some(&sets), a.cli_count, period_ns)
        .map_err(SwapError::Shell)?;
    let shell_status = shell_round_trips(&exe, &target, &env, None, a.cli_count, period_ns)
        .map_err(SwapError::Shell)?;
    drop(own);

    let ways = [("socket", socket), ("shm", shm)].map(|(name, d)| Way::of(name, d, a.count));
    let floor = percentiles(floor_us, None);
    let cli = percentiles(cli, None);
    let cli_status = percentiles(cli_status, None);
    let compared = a.compare_cli.as_ref().map(|p| {
        (
            p.display().to_string(),
            percentiles(std::mem::take(&mut other.0), None),
            percentiles(std::mem::take(&mut other.1), None),
        )
    });
    let shell = percentiles(shell, None);
    let shell_status = percentiles(shell_status, None);
    if json_out {
        let mut v = json!({
            "swaps": a.count,
            "cli_round_trip_us": cli,
            "cli_status_round_trip_us": cli_status,
            "shell_round_trip_us": shell,
            "shell_status_round_trip_us": shell_status,
            "floor_one_way_us": floor,
            "load_average": load_average(),
        });
        for w in &ways {
            v[w.name] = w.json();
        }
        if let Some((path, status, set)) = &compared {
            v["compare_cli"] = json!({
                "exe": path,
                "cli_status_round_trip_us": status,
                "cli_round_trip_us": set,
                "status_p50_ratio": cli_status.p50_us / status.p50_us,
            });
        }
        // The socket's figures also at the top level: the channel the CLI uses.
        for (k, x) in ways[0].json().as_object().into_iter().flatten() {
            v[k] = x.clone();
        }
        println!("{v}");
    } else {
        println!(
            "gain swap latency, {} swaps per channel at random phases of the 10 ms tick{} (µs)",
            a.count,
            if a.fifo {
                ", loop and service thread SCHED_FIFO"
            } else {
                ""
            }
        );
        println!(
            "{:<44} {:>8} {:>9} {:>9} {:>9} {:>9}",
            "", "samples", "p50", "p99", "p99.9", "max"
        );
        let row = |name: &str, f: &Figures| {
            println!(
                "{:<44} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                name, f.samples, f.p50_us, f.p99_us, f.p999_us, f.max_us
            )
        };
        for w in &ways {
            let missed = w
                .missed_lead
                .as_ref()
                .map(|m| ("missed tick's start - sent", m));
            for (what, f) in [
                ("request sent -> tick applied", &w.applied),
                ("request sent -> reply received", &w.reply),
                ("sent -> taken by the daemon", &w.received),
                ("taken -> in the tick's mailbox", &w.queued),
            ]
            .into_iter()
            .chain(missed)
            {
                row(&format!("{}: {what}", w.name), f);
            }
        }
        row("floor: a datagram to a sleeping thread", &floor);
        row("CLI round trip, poise status", &cli_status);
        row("CLI round trip, poise gains set", &cli);
        if let Some((path, status, set)) = &compared {
            println!("{path}, in alternating rounds with the above:");
            row("  CLI round trip, poise status", status);
            row("  CLI round trip, poise gains set", set);
            println!(
                "  status p50: this poise / that one = {:.3}",
                cli_status.p50_us / status.p50_us
            );
        }
        row("shell round trip, status", &shell_status);
        row("shell round trip, gains set", &shell);
        for w in &ways {
            println!(
                "{}: applied at the first tick to start after the request: {} ({:.1} %), the second: {}, later: {}; at the first tick boundary after it: {} ({:.1} %)",
                w.name,
                w.d.first_tick,
                w.first_percent,
                w.d.second_tick,
                w.d.later,
                w.d.first_boundary,
                w.first_boundary_percent
            );
            println!(
                "{}: of the {} that missed the first tick, {} reached the daemon's service thread only after it had started",
                w.name,
                w.d.second_tick + w.d.later,
                w.d.missed_before_taken
            );
        }
        println!(
            "a swap's reply names the tick that applies it and leaves before it runs, unless the request met the tick taking its commands"
        );
        println!("load average (1 min) at the end: {:.2}", load_average());
    }
    Ok(())
}
