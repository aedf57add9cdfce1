//! Putting `poised` together: the model, the controller, the driver and the engine; the
//! real-time thread with its state publisher; and the service thread (this one) with the
//! control server, the gains and stats publishers and the status line.

use crate::access::Access;
use crate::service::{Service, limits_of};
use crate::systemd::Systemd;
use crossbeam_queue::ArrayQueue;
use poise_engine::config::{Config, DriverKind};
use poise_engine::controllers::{self, NoController, parse_pairs};
use poise_engine::driver::Driver;
use poise_engine::engine::{ControllerSlot, Engine, EngineParts, GainSlot, Mailbox, SampleSink};
use poise_engine::model::Models;
use poise_engine::validate::check_gains;
use poise_ipc::{GainSource, IpcConfig, StateSample};
use poise_plugin::PoiseGains;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How `run` drives the loop.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Virtual clock, as fast as the CPU allows.
    pub lockstep: bool,
    /// Stop after this much (robot) time; `None` = until a signal.
    pub duration_s: Option<f64>,
    /// Write every sample's raw bytes here (`#[repr(C)]` StateSample, native endian).
    pub samples_out: Option<PathBuf>,
    /// Before the first tick, wait (up to 10 s) for this many state subscribers.
    pub wait_subscribers: usize,
    /// Keep every tick's timing and report it in `Summary::bench`.
    pub bench: bool,
    /// Where the configuration came from: what SIGHUP reloads.
    pub source: crate::reload::ConfigSource,
}

/// Loop timing of a `--bench` run [µs].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `v` (sorted in place).
    pub fn of(v: &mut [f64]) -> Percentiles {
        v.sort_by(f64::total_cmp);
        let q = |q: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
            }
        };
        Percentiles {
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: q(1.0),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchFigures {
    pub ticks: u64,
    pub overruns: u64,
    pub wake_latency_us: Percentiles,
    pub compute_us: Percentiles,
}

impl BenchFigures {
    /// The JSON `poised --bench` prints.
    pub fn to_json(&self) -> serde_json::Value {
        let c = self.compute_us;
        serde_json::json!({
            "ticks": self.ticks,
            "overruns": self.overruns,
            "wake_latency_us": self.wake_latency_us,
            "compute_us": {"p50": c.p50, "p99": c.p99, "max": c.max},
        })
    }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Summary {
    pub ticks: u64,
    pub last: Option<StateSample>,
    pub events_dropped: u64,
    pub last_stats: Option<poise_ipc::LoopStats>,
    pub bench: Option<BenchFigures>,
}

/// Set by the signal handler; `run` turns it into an orderly shutdown.
pub static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Release);
}

/// Set by SIGHUP; the service loop reloads the configuration file.
pub static RELOAD: AtomicBool = AtomicBool::new(false);

extern "C" fn on_hangup(_: libc::c_int) {
    RELOAD.store(true, Ordering::Release);
}

/// Route SIGINT and SIGTERM to [`STOP`], SIGHUP to [`RELOAD`].
pub fn install_signal_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
    // SAFETY: as above.
    unsafe { libc::signal(libc::SIGHUP, on_hangup as *const () as libc::sighandler_t) };
}

/// Answer a control request if the sender may make it (see `access.rs`).
fn answer(
    access: &Access,
    service: &mut Service,
    req: &poise_ipc::ControlRequest,
    pid: Option<u32>,
) -> poise_ipc::ControlReply {
    match access.check(req, pid) {
        Ok(()) => service.handle(req),
        Err(e) => {
            tracing::warn!("control request (kind {}) refused: {e}", req.kind);
            poise_ipc::ControlReply::failure(req.kind, &e)
        }
    }
}

/// The one-line summary systemd shows (`systemctl status`).
fn status_summary(m: &Mailbox, s: &Service) -> String {
    let stats = s.last_stats.map_or(String::new(), |st| {
        format!(
            ", wake p99 {:.0} us, overruns {}",
            st.window.latency_p99_ns as f64 / 1e3,
            st.total.overruns
        )
    });
    format!(
        "tick {}, {}, controller {}, gain set {}{}",
        m.last_tick.load(Ordering::Acquire),
        if s.armed() { "armed" } else { "disarmed" },
        s.active().controller,
        s.active().gain_id,
        stats
    )
}

pub fn ipc_config(cfg: &Config) -> IpcConfig {
    if cfg.ipc.prefix.is_empty() && cfg.ipc.root.is_empty() {
        IpcConfig::deployed(&cfg.instance)
    } else {
        let root = if cfg.ipc.root.is_empty() {
            std::env::temp_dir().join("poise-iox2")
        } else {
            PathBuf::from(&cfg.ipc.root)
        };
        let prefix = if cfg.ipc.prefix.is_empty() {
            "poise_"
        } else {
            &cfg.ipc.prefix
        };
        IpcConfig::isolated(&cfg.instance, prefix, root)
    }
}

/// The configured driver, and for a serial one the handle on its link (status, pacing).
fn make_driver(
    cfg: &Config,
) -> Result<
    (
        Box<dyn Driver>,
        Option<poise_engine::driver::serial::SerialHandle>,
    ),
    String,
> {
    match cfg.driver.kind {
        DriverKind::Sim => Ok((
            Box::new(poise_engine::driver::sim::SimDriver::new(cfg)?),
            None,
        )),
        DriverKind::Serial => {
            let d = poise_engine::driver::serial::SerialDriver::new(cfg)?;
            let h = d.handle();
            Ok((Box::new(d), Some(h)))
        }
    }
}

/// Give the robot's link a moment before the first tick, so arming at start does not meet
/// an empty sensor slot (the supervisor would refuse it as stale).
fn wait_first_frame(serial: &poise_engine::driver::serial::SerialHandle) {
    let t0 = Instant::now();
    while serial.frames_ok() == 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    if serial.frames_ok() == 0 {
        tracing::warn!("serial: no sensor frame within 5 s; starting disarmed and stale");
    }
}

/// The tick's sample sink: a preallocated queue to the publisher thread. iceoryx2 0.10
/// allocates on every loan, so the tick itself never touches shared memory; it pushes the
/// 144-byte sample and wakes the publisher (a futex wake: no allocation, no lock).
pub struct QueueSink {
    queue: Arc<ArrayQueue<StateSample>>,
    publisher: std::thread::Thread,
    /// Lockstep may outrun the publisher: wait for room instead of dropping.
    lossless: bool,
    dropped: u64,
    /// Ticks flagged OVERRUN.
    overruns: u64,
    /// `--bench`: every tick's wake latency and compute time, in buffers reserved up front.
    timing: Option<(Vec<i64>, Vec<u32>)>,
}

impl QueueSink {
    pub fn new(
        queue: Arc<ArrayQueue<StateSample>>,
        publisher: std::thread::Thread,
        lossless: bool,
    ) -> Self {
        QueueSink {
            queue,
            publisher,
            lossless,
            dropped: 0,
            overruns: 0,
            timing: None,
        }
    }

    /// Also keep the timing of up to `ticks` ticks (for `poised --bench`).
    pub fn with_timing(mut self, ticks: usize) -> Self {
        self.timing = Some((Vec::with_capacity(ticks), Vec::with_capacity(ticks)));
        self
    }

    /// The timing kept with `with_timing`, as figures.
    pub fn take_bench(&mut self) -> Option<BenchFigures> {
        let (lat, comp) = self.timing.take()?;
        let mut l: Vec<f64> = lat.iter().map(|&v| v as f64 / 1e3).collect();
        let mut c: Vec<f64> = comp.iter().map(|&v| v as f64 / 1e3).collect();
        Some(BenchFigures {
            ticks: lat.len() as u64,
            overruns: self.overruns,
            wake_latency_us: Percentiles::of(&mut l),
            compute_us: Percentiles::of(&mut c),
        })
    }

    /// Samples that found the queue full (never in lossless mode).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

impl SampleSink for QueueSink {
    fn publish(&mut self, sample: &StateSample) {
        if let Some((lat, comp)) = &mut self.timing
            && lat.len() < lat.capacity()
        {
            lat.push(sample.wake_latency_ns);
            comp.push(sample.compute_ns);
        }
        if sample.flags & poise_ipc::state_flags::OVERRUN != 0 {
            self.overruns += 1;
        }
        let mut s = *sample;
        loop {
            match self.queue.push(s) {
                Ok(()) => break,
                Err(back) if self.lossless => {
                    s = back;
                    self.publisher.unpark();
                    std::thread::yield_now();
                }
                Err(_) => {
                    self.dropped += 1;
                    break;
                }
            }
        }
        self.publisher.unpark();
    }
}

/// Samples the queue holds: 10 s at 100 Hz.
const SAMPLE_QUEUE: usize = 1024;

/// The publisher thread: moves samples from the tick's queue to shared memory (and the raw
/// samples file), in order, one event notification per sample.
struct PublisherArgs {
    ipc: IpcConfig,
    queue: Arc<ArrayQueue<StateSample>>,
    lossless: bool,
    wait_subscribers: usize,
    file: Option<std::io::BufWriter<std::fs::File>>,
    /// The state service exists (or could not be opened).
    opened: std::sync::mpsc::Sender<Result<(), String>>,
    /// The subscribers waited for are there: the loop may start.
    start: std::sync::mpsc::Sender<()>,
    /// The loop has ended: drain the queue and stop.
    done: Arc<AtomicBool>,
}

fn publisher_thread(args: PublisherArgs) -> Result<u64, String> {
    let PublisherArgs {
        ipc,
        queue,
        lossless,
        wait_subscribers,
        mut file,
        opened,
        start,
        done,
    } = args;
    let open_result = ipc
        .open_node("poised-pub")
        .and_then(|n| {
            if lossless {
                n.state_publisher_lossless()
            } else {
                n.state_publisher()
            }
            .map(|p| (n, p))
        })
        .map_err(|e| format!("cannot open the state service: {e}"));
    let (_node, publisher) = match open_result {
        Ok(v) => v,
        Err(e) => {
            let _ = opened.send(Err(e.clone()));
            return Err(e);
        }
    };
    let _ = opened.send(Ok(()));
    let t0 = Instant::now();
    while (publisher.subscriber_count() < wait_subscribers
        || publisher.listener_count() < wait_subscribers)
        && t0.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = publisher.update_connections();
    let _ = start.send(());
    let mut errors = 0u64;
    loop {
        let finished = done.load(Ordering::Acquire);
        while let Some(s) = queue.pop() {
            if publisher.publish(&s).is_err() {
                errors += 1;
            }
            if let Some(f) = &mut file {
                // SAFETY: StateSample is #[repr(C)], Copy, with explicit padding fields only.
                let bytes = unsafe {
                    std::slice::from_raw_parts(
                        (&s as *const StateSample).cast::<u8>(),
                        std::mem::size_of::<StateSample>(),
                    )
                };
                if f.write_all(bytes).is_err() {
                    errors += 1;
                }
            }
        }
        if finished && queue.is_empty() {
            break;
        }
        std::thread::park_timeout(Duration::from_millis(20));
    }
    if let Some(f) = &mut file {
        f.flush().map_err(|e| format!("samples file: {e}"))?;
    }
    Ok(errors)
}

/// The starting controller: the configured plugin, or — when it cannot be loaded — no
/// controller, disarmed, so the daemon stays up and a working one can be switched in.
fn initial_controller(
    cfg: &Config,
    models: &Models,
) -> Result<(Box<ControllerSlot>, Vec<f64>, bool), String> {
    let pairs: Vec<(String, String)> = parse_pairs(&cfg.controller.params_text())?;
    match controllers::load(
        &cfg.plugin_dir(),
        &cfg.controller.plugin,
        &pairs,
        cfg.controller.gains.as_deref(),
        models,
        1,
    ) {
        Ok(l) => {
            let check =
                check_gains(&l.k, models, &cfg.safety, cfg.controller.force).map_err(|e| {
                    format!(
                        "controller.gains of plugin `{}`: {e}",
                        cfg.controller.plugin
                    )
                })?;
            tracing::info!(
                "controller {} with K = {:?} ({}), closed-loop |z|max = {:.4}",
                l.slot.name,
                l.k,
                if l.designed {
                    "designed by the plugin"
                } else {
                    "from the config"
                },
                check.spectral_radius
            );
            Ok((l.slot, l.k, true))
        }
        Err(e) => {
            tracing::error!(
                "controller `{}` could not be loaded: {e}; running with no controller, disarmed",
                cfg.controller.plugin
            );
            Ok((
                Box::new(ControllerSlot {
                    stepper: Box::new(NoController),
                    id: 1,
                    name: "none".into(),
                }),
                vec![0.0; 4],
                false,
            ))
        }
    }
}

/// Run the daemon until `opts.duration_s` elapses or a signal arrives.
pub fn run(cfg: Config, opts: RunOptions) -> Result<Summary, String> {
    let models = Models::from_config(&cfg);
    let ipc = ipc_config(&cfg);
    for w in poise_engine::rt::setup_process(&cfg.realtime) {
        tracing::warn!("{w}");
    }
    let (controller, k, controller_ok) = initial_controller(&cfg, &models)?;
    let gains = PoiseGains::new(1, &k)?;
    let mailbox = Mailbox::new();
    let period_ns = cfg.period_ns();
    let dt_s = period_ns as f64 * 1e-9;
    let (driver, serial) = make_driver(&cfg)?;
    if let Some(h) = &serial {
        wait_first_frame(h);
    }
    let mut engine = Engine::new(
        mailbox.clone(),
        EngineParts {
            driver,
            controller,
            gains: GainSlot {
                gains,
                source: GainSource::Config,
            },
            limits: limits_of(&cfg),
            arm_at_start: cfg.safety.arm_at_start && controller_ok,
            dt_s,
            excitation: Some((cfg.sim.excitation_v, cfg.sim.seed)),
            virtual_clock: opts.lockstep,
        },
    );
    let controller_name = if controller_ok {
        cfg.controller.plugin.clone()
    } else {
        "none".into()
    };
    let mut service = Service::new(cfg.clone(), mailbox.clone(), models, &controller_name, &k);
    service.config_source = opts.source.describe();
    let mut access = Access::from_config(&cfg.control)?;
    let reference = cfg.reference.to_reference();
    reference
        .validate()
        .map_err(|e| format!("reference: {e}"))?;
    if reference != (poise_control::Reference::Hold { value_rad: 0.0 }) {
        service.queue_reference(reference)?;
    }
    service.serial = serial.clone();
    let paced = serial.filter(|_| cfg.driver.paced_by_frames && !opts.lockstep);

    let max_ticks = opts.duration_s.map(|d| (d / dt_s).round() as u64);
    let file = match &opts.samples_out {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| format!("{}: {e}", p.display()))?,
        )),
        None => None,
    };
    // The state service first (a lossless one must exist before any reader opens it), then
    // control, which answers while the loop waits for its subscribers.
    let queue = Arc::new(ArrayQueue::new(SAMPLE_QUEUE));
    let done = Arc::new(AtomicBool::new(false));
    let (opened_tx, opened_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let (start_tx, start_rx) = std::sync::mpsc::channel::<()>();
    let lossless = opts.lockstep;
    let publisher = {
        let (ipc, queue, done, wait) = (
            ipc.clone(),
            queue.clone(),
            done.clone(),
            opts.wait_subscribers,
        );
        std::thread::Builder::new()
            .name("poise-pub".into())
            .spawn(move || {
                publisher_thread(PublisherArgs {
                    ipc,
                    queue,
                    lossless,
                    wait_subscribers: wait,
                    file,
                    opened: opened_tx,
                    start: start_tx,
                    done,
                })
            })
            .map_err(|e| format!("cannot start the publisher thread: {e}"))?
    };
    opened_rx
        .recv()
        .map_err(|_| "the publisher thread died at start".to_string())??;
    let node = ipc
        .open_node("poised-svc")
        .map_err(|e| format!("cannot open iceoryx2 node: {e}"))?;
    // iceoryx2 also does this when a node is created; say what an earlier crash left.
    let cleaned = node.cleanup_dead_nodes();
    if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
        tracing::info!(
            "cleaned up {} dead iceoryx2 node(s) of an earlier run ({} could not be cleaned)",
            cleaned.cleanups,
            cleaned.failed_cleanups
        );
    }
    let gains_pub = node
        .gains_publisher()
        .map_err(|e| format!("cannot open the gains service: {e}"))?;
    let stats_pub = node
        .stats_publisher()
        .map_err(|e| format!("cannot open the stats service: {e}"))?;
    let server = node
        .control_server()
        .map_err(|e| format!("cannot open the control service: {e}"))?;

    loop {
        match start_rx.try_recv() {
            Ok(()) => break,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                return Err("the publisher thread died at start".into());
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
        }
        if let Err(e) = server.serve_with_origin(|req, pid| answer(&access, &mut service, req, pid))
        {
            tracing::warn!("control service: {e}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let rt_cfg = cfg.realtime.clone();
    let rt_mailbox = mailbox.clone();
    let mut sink = QueueSink::new(queue, publisher.thread().clone(), lossless);
    if opts.bench {
        sink = sink.with_timing(max_ticks.unwrap_or(0) as usize);
    }
    let rt_done = done.clone();
    let rt = std::thread::Builder::new()
        .name("poise-rt".into())
        .spawn(move || -> (u64, u64, u64, Option<BenchFigures>) {
            for w in poise_engine::rt::setup_thread(&rt_cfg) {
                tracing::warn!("{w}");
            }
            if let Some(link) = paced {
                poise_engine::run::run_paced(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks,
                    &mut sink,
                    &link,
                );
            } else if lossless {
                poise_engine::run::run_lockstep(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks.unwrap_or(u64::MAX),
                    &mut sink,
                );
            } else {
                poise_engine::run::run_realtime(
                    &mut engine,
                    &rt_mailbox,
                    period_ns,
                    max_ticks,
                    &mut sink,
                );
            }
            rt_done.store(true, Ordering::Release);
            sink.publisher.unpark();
            (
                engine.tick_count(),
                engine.events_dropped,
                sink.dropped,
                sink.take_bench(),
            )
        })
        .map_err(|e| format!("cannot start the loop thread: {e}"))?;
    tracing::info!(
        "poised instance `{}` running: {} Hz, driver {:?}, controller {}{}",
        cfg.instance,
        cfg.loop_.rate_hz,
        cfg.driver.kind,
        controller_name,
        if opts.lockstep { ", lockstep" } else { "" }
    );

    let status_line = cfg.loop_.status_line && std::io::stdout().is_terminal();
    let mut last_status = Instant::now();
    let mut last_update = Instant::now();
    let mut sd = Systemd::from_env(period_ns);
    let mut stopping = false;
    while !rt.is_finished() {
        if STOP.load(Ordering::Acquire) && !stopping {
            stopping = true;
            sd.stopping();
            mailbox.shutdown.store(true, Ordering::Release);
        }
        if RELOAD.swap(false, Ordering::AcqRel) {
            sd.reloading();
            let outcome = crate::reload::reload(&opts.source, &mut service, &mut access);
            sd.reloaded(&outcome.summary());
        }
        sd.poll(&mailbox, || status_summary(&mailbox, &service));
        service.drain_events();
        for g in service.to_publish.drain(..) {
            let _ = gains_pub.publish(&g);
        }
        for s in service.stats_to_publish.drain(..) {
            let _ = stats_pub.publish(&s);
        }
        if let Err(e) = server.serve_with_origin(|req, pid| answer(&access, &mut service, req, pid))
        {
            tracing::warn!("control service: {e}");
        }
        if last_update.elapsed() > Duration::from_millis(10) {
            let _ = gains_pub.update_connections();
            let _ = stats_pub.update_connections();
            last_update = Instant::now();
        }
        if status_line && last_status.elapsed() > Duration::from_millis(250) {
            print_status(&mailbox, &service);
            last_status = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if !stopping {
        sd.stopping();
    }
    if status_line {
        println!();
    }
    let (ticks, events_dropped, queue_dropped, bench) = rt
        .join()
        .map_err(|_| "the loop thread panicked".to_string())?;
    let sink_errors = publisher
        .join()
        .map_err(|_| "the publisher thread panicked".to_string())??;
    if queue_dropped > 0 {
        tracing::warn!("{queue_dropped} samples were dropped: the publisher thread fell behind");
    }
    service.drain_events();
    for g in service.to_publish.drain(..) {
        let _ = gains_pub.publish(&g);
    }
    if sink_errors > 0 {
        tracing::warn!("{sink_errors} samples could not be published or written");
    }
    let last = Some(latest_sample(&mailbox, ticks));
    Ok(Summary {
        ticks,
        last,
        events_dropped,
        last_stats: service.last_stats,
        bench,
    })
}

fn latest_sample(m: &Mailbox, ticks: u64) -> StateSample {
    let f = |i: usize| f64::from_bits(m.latest[i].load(Ordering::Acquire));
    StateSample {
        tick: ticks.saturating_sub(1),
        x: [f(0), f(1), f(2), f(3)],
        r_rad: f(4),
        u_v: f(5),
        flags: m.latest[6].load(Ordering::Acquire) as u32,
        ..Default::default()
    }
}

fn print_status(m: &Mailbox, s: &Service) {
    let f = |i: usize| f64::from_bits(m.latest[i].load(Ordering::Acquire));
    let stats = s.last_stats.map_or(String::new(), |st| {
        format!(
            " | wake p99 {:.0} µs, overruns {}",
            st.window.latency_p99_ns as f64 / 1e3,
            st.total.overruns
        )
    });
    print!(
        "\r\x1b[2Ktick {:>7} {} {} | φ {:+7.2} rad  θ {:+6.2}°  u {:+5.2} V  r {:+6.2} | gains #{} {:?}{}",
        m.last_tick.load(Ordering::Acquire),
        if s.armed() { "ARMED   " } else { "disarmed" },
        s.active().controller,
        f(0),
        f(1).to_degrees(),
        f(5),
        f(4),
        s.active().gain_id,
        s.active()
            .values
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        stats
    );
    let _ = std::io::stdout().flush();
}
