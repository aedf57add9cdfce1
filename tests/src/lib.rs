//! The harness of poise's multi-process integration tests: it builds the binaries and
//! plugins once per test process, gives every test its own instance name, iceoryx2 prefix
//! and root directory (so tests run side by side without seeing each other), runs
//! `poised` and `poise` as real processes, reads raw sample files, and cleans up.

#![forbid(unsafe_code)]

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use poise_ipc::{IpcConfig, StateSample};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The workspace packages whose artifacts the tests run.
const PACKAGES: &[&str] = &[
    "poise-daemon",
    "poise-tools",
    "poise-foxglove",
    "poise-zenoh",
    "poise-ros2",
    "poise-plugin-lqr",
    "poise-plugin-bessel",
    "poise-plugin-itae",
    "poise-plugin-dd",
    "poise-plugin-testkit",
    "poise-example-subscriber",
    "poise-example-control",
];

/// `target/<profile>/` with poised, poise and the plugins built and fresh.
pub fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = poise_plugin::testing::target_profile_dir();
        let target = dir.parent().expect("target dir");
        let profile = match dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") => "dev".to_string(),
            Some(p) => p.to_string(),
            None => panic!("{}: no profile", dir.display()),
        };
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--quiet", "--profile", &profile])
            .arg("--manifest-path")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml"))
            .arg("--target-dir")
            .arg(target);
        for p in PACKAGES {
            cmd.args(["-p", p]);
        }
        let out = cmd.output().expect("run cargo build");
        assert!(
            out.status.success(),
            "cargo build failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

/// A real-robot log of the reference study, kept in the project (`data/balboa/`).
pub fn balboa_log(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/balboa")
        .join(file)
}

/// One test's private world: instance, iceoryx2 prefix and root, a scratch directory.
pub struct World {
    /// Scratch directory, removed on drop.
    pub dir: tempfile::TempDir,
    /// Instance name, unique per test and process.
    pub instance: String,
    /// Private iceoryx2 prefix.
    pub prefix: String,
    /// Private iceoryx2 root directory (inside `dir`).
    pub root: PathBuf,
}

impl World {
    /// A fresh world; `tag` names its directory and instance.
    pub fn new(tag: &str) -> World {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let dir = tempfile::Builder::new()
            .prefix(&format!("poise-{tag}-"))
            .tempdir()
            .expect("tempdir");
        let root = dir.path().join("iox2");
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(12)
            .collect();
        World {
            instance: format!("{tag}-{pid}-{n}"),
            prefix: format!("t{pid}x{n}_"),
            root,
            dir,
        }
    }

    /// This world's iceoryx2 configuration.
    pub fn ipc(&self) -> IpcConfig {
        IpcConfig::isolated(&self.instance, &self.prefix, &self.root)
    }

    /// `name` inside the scratch directory.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Write a config: this world's instance and iceoryx2 settings, then `extra` (TOML
    /// sections other than `[ipc]`).
    pub fn config(&self, name: &str, extra: &str) -> PathBuf {
        let p = self.path(name);
        let text = format!(
            "instance = \"{}\"\n{extra}\n[ipc]\nprefix = \"{}\"\nroot = \"{}\"\n",
            self.instance,
            self.prefix,
            self.root.display()
        );
        std::fs::write(&p, text).expect("write config");
        p
    }

    /// `poised --config <config> --quiet`, logging at INFO.
    pub fn poised(&self, config: &Path) -> Command {
        let mut c = Command::new(bin_dir().join("poised"));
        c.arg("--config")
            .arg(config)
            .arg("--quiet")
            .env("POISE_LOG", "info");
        c
    }

    /// `poise --instance <this world's> …` with this world's iceoryx2 configuration.
    pub fn poise(&self) -> Command {
        let mut c = Command::new(bin_dir().join("poise"));
        c.arg("--instance")
            .arg(&self.instance)
            .env("POISE_IPC_PREFIX", &self.prefix)
            .env("POISE_IPC_ROOT", &self.root);
        c
    }

    /// Start a daemon with `extra` config and `args`; its stderr goes to a log file.
    pub fn spawn_daemon(&self, extra: &str, args: &[&str]) -> Daemon {
        let cfg = self.config("poised.toml", extra);
        let log = self.path("poised.log");
        let child = self
            .poised(&cfg)
            .args(args)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .expect("spawn poised");
        Daemon {
            child: Some(child),
            log,
        }
    }

    /// Wait until `poise status` answers with a tick past the first: the services are up
    /// and the loop runs, so a start-up arm has happened. The control service answers
    /// before the first tick (while the loop waits for its subscribers), and there a
    /// status honestly says tick 0, disarmed.
    pub fn wait_ready(&self, d: &mut Daemon) {
        let t0 = Instant::now();
        loop {
            let out = self
                .poise()
                .args(["--json", "status"])
                .output()
                .expect("poise status");
            let ticked = serde_json::from_slice::<serde_json::Value>(&out.stdout)
                .ok()
                .and_then(|v| v["tick"].as_u64())
                .is_some_and(|t| t >= 1);
            if out.status.success() && ticked {
                return;
            }
            if let Some(st) = d.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                panic!(
                    "poised exited with {st} before it was ready:\n{}",
                    d.log_text()
                );
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "poised never became ready:\n{}",
                d.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The daemon's tick now, from `poise status`.
    pub fn tick(&self) -> u64 {
        let (ok, v) = self.poise_json(&["status"]);
        assert!(ok, "{v}");
        v["tick"]
            .as_u64()
            .unwrap_or_else(|| panic!("no tick in {v}"))
    }

    /// Run `poise …` and parse its JSON stdout; panics with stderr on a non-JSON answer.
    pub fn poise_json(&self, args: &[&str]) -> (bool, serde_json::Value) {
        let out = self
            .poise()
            .arg("--json")
            .args(args)
            .output()
            .expect("run poise");
        (out.status.success(), parse_json(&out))
    }
}

/// A command's stdout as JSON; panics with stdout and stderr when it is not.
pub fn parse_json(out: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "not JSON ({e}): stdout {text:?} stderr {:?}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

impl Drop for World {
    fn drop(&mut self) {
        let _ = self.ipc().remove_private_shm();
    }
}

/// A running `poised`, stopped (SIGTERM, then SIGKILL) when dropped.
pub struct Daemon {
    /// The process, `None` once reaped.
    pub child: Option<Child>,
    /// Its stderr.
    pub log: PathBuf,
}

impl Daemon {
    /// What the daemon has logged so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Wait for the daemon to exit by itself (a `--duration` run); its exit status.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let child = self.child.as_mut().expect("running");
        let t0 = Instant::now();
        loop {
            if let Some(st) = child.try_wait().expect("try_wait") {
                self.child = None;
                return st;
            }
            assert!(
                t0.elapsed() < timeout,
                "poised did not exit within {timeout:?}:\n{}",
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM and wait.
    pub fn stop(&mut self) -> std::process::ExitStatus {
        let child = self.child.as_mut().expect("running");
        let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
        self.wait(Duration::from_secs(20))
    }

    /// Whether the process has not exited yet.
    pub fn is_running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| c.try_wait().ok().flatten().is_none())
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
            let t0 = Instant::now();
            while c.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A process of a test other than the daemon (a bridge), its stderr in a log file;
/// stopped (SIGTERM, then SIGKILL after 5 s) when dropped.
pub struct Logged {
    child: Option<Child>,
    /// Its stderr.
    pub log: PathBuf,
    name: String,
}

impl Logged {
    /// Spawn `cmd` (stdout to /dev/null, stderr to `log`), named `name` in messages.
    pub fn spawn(mut cmd: Command, log: PathBuf, name: &str) -> Logged {
        let child = cmd
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Logged {
            child: Some(child),
            log,
            name: name.to_string(),
        }
    }

    /// What it has logged so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The first line of the log containing `what`, waiting up to `timeout`; panics with
    /// the log when the process exits first or the time runs out.
    pub fn wait_log(&mut self, what: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.log_text().lines().find(|l| l.contains(what)) {
                return l.to_string();
            }
            if let Some(st) = self.child.as_mut().and_then(|c| c.try_wait().unwrap()) {
                panic!("{} exited ({st}):\n{}", self.name, self.log_text());
            }
            assert!(
                t0.elapsed() < timeout,
                "no {what:?} in the log of {}:\n{}",
                self.name,
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Whether it has not exited yet.
    pub fn is_running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| c.try_wait().ok().flatten().is_none())
    }

    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    /// SIGTERM and wait: its exit status and its whole log.
    pub fn terminate(mut self) -> (std::process::ExitStatus, String) {
        let mut c = self.child.take().expect("running");
        let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
        let st = c.wait().expect("wait");
        (st, self.log_text())
    }
}

impl Drop for Logged {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
            let t0 = Instant::now();
            while c.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Read a raw samples file written by `poised --samples-out`.
pub fn read_samples(path: &Path) -> Vec<StateSample> {
    let bytes = std::fs::read(path).expect("read samples");
    let size = std::mem::size_of::<StateSample>();
    assert_eq!(
        bytes.len() % size,
        0,
        "{}: not a whole number of samples",
        path.display()
    );
    bytes
        .chunks_exact(size)
        .map(bytemuck::pod_read_unaligned::<StateSample>)
        .collect()
}

/// Largest |θ| \[deg\] over samples from `from` on.
pub fn max_abs_theta_deg(s: &[StateSample], from: usize) -> f64 {
    s[from..]
        .iter()
        .map(|s| s.x[1].abs().to_degrees())
        .fold(0.0, f64::max)
}

/// The state stream recorded by a subscriber on its own thread of the test process (a
/// different process from the daemon), every sample copied out as published.
pub struct Recorder {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    received: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// The newest tick received, plus one (0 = none yet).
    newest: std::sync::Arc<std::sync::atomic::AtomicU64>,
    handle: Option<std::thread::JoinHandle<Result<Vec<StateSample>, String>>>,
}

impl Recorder {
    /// Subscribe to `state` and return once the first sample has arrived.
    pub fn start(w: &World) -> Recorder {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, AtomicU64};
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(AtomicU64::new(0));
        let newest = Arc::new(AtomicU64::new(0));
        let ipc = w.ipc();
        let (s, r, t) = (stop.clone(), received.clone(), newest.clone());
        let handle = std::thread::spawn(move || -> Result<Vec<StateSample>, String> {
            let node = ipc
                .open_node(&format!("recorder-{}", std::process::id()))
                .map_err(|e| e.to_string())?;
            let sub = node.state_subscriber().map_err(|e| e.to_string())?;
            let mut out = Vec::with_capacity(20_000);
            while !s.load(Ordering::Acquire) {
                sub.wait(Duration::from_millis(20))
                    .map_err(|e| e.to_string())?;
                while let Some(x) = sub.receive().map_err(|e| e.to_string())? {
                    out.push(x);
                    t.store(x.tick + 1, Ordering::Release);
                    r.fetch_add(1, Ordering::Release);
                }
            }
            // What the daemon published before the stop was asked for.
            while let Some(x) = sub.receive().map_err(|e| e.to_string())? {
                out.push(x);
            }
            Ok(out)
        });
        let rec = Recorder {
            stop,
            received,
            newest,
            handle: Some(handle),
        };
        rec.wait_for(1);
        rec
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Acquire)
    }

    /// Wait until `n` samples have arrived (at most 30 s).
    pub fn wait_for(&self, n: u64) {
        let t0 = Instant::now();
        while self.received() < n {
            if self.handle.as_ref().is_some_and(|h| h.is_finished()) {
                panic!("the recorder stopped after {} samples", self.received());
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "only {} of {n} samples arrived",
                self.received()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Wait until the stream has reached tick `tick` (at most 30 s), then stop and return
    /// every sample recorded.
    pub fn stop_after_tick(self, tick: u64) -> Vec<StateSample> {
        let t0 = Instant::now();
        while self.newest.load(Ordering::Acquire) <= tick {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "tick {tick} never arrived (newest {})",
                self.newest.load(Ordering::Acquire) as i64 - 1
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        self.stop()
    }

    /// Stop now and return every sample recorded.
    pub fn stop(mut self) -> Vec<StateSample> {
        self.stop.store(true, Ordering::Release);
        self.handle
            .take()
            .expect("running")
            .join()
            .expect("recorder thread")
            .expect("recorder")
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A control client of this world's daemon, speaking poise-ipc directly (no CLI).
pub struct Client {
    _node: poise_ipc::IpcNode,
    /// The client port.
    pub client: poise_ipc::ControlClient,
}

impl World {
    /// A control client of this world's daemon.
    pub fn client(&self) -> Client {
        let node = self
            .ipc()
            .open_node(&format!("test-client-{}", std::process::id()))
            .expect("node");
        let client = node.control_client().expect("control client");
        assert!(
            client.wait_for_server(Duration::from_secs(10)),
            "no control server"
        );
        Client {
            _node: node,
            client,
        }
    }
}

impl Client {
    /// Send a request, wait up to 5 s for the reply.
    pub fn request(&self, req: &poise_ipc::ControlRequest) -> poise_ipc::ControlReply {
        self.client
            .request(req, Duration::from_secs(5))
            .expect("control request")
    }
}

/// The samples of `s` from tick `from` to tick `to` inclusive (the stream is contiguous).
pub fn ticks(s: &[StateSample], from: u64, to: u64) -> &[StateSample] {
    let first = s.first().expect("samples").tick;
    assert!(
        from >= first,
        "tick {from} is before the recording ({first})"
    );
    let a = (from - first) as usize;
    let b = (to - first) as usize;
    assert!(b < s.len(), "tick {to} is after the recording");
    &s[a..=b]
}

/// Panics at the first gap or reorder of tick numbers.
pub fn assert_contiguous(s: &[StateSample]) {
    for w in s.windows(2) {
        assert_eq!(
            w[1].tick,
            w[0].tick + 1,
            "gap or reorder after tick {}",
            w[0].tick
        );
    }
}
