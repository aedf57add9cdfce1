//! `run` wires the parts of `poised` together: the model, the first controller, the driver
//! and the engine; the publisher thread; the real-time thread; and the service thread (the
//! caller's) with the control server, the gains and stats publishers, systemd, reloads and
//! the status line.

use crate::access::Access;
use crate::bench::BenchFigures;
use crate::drivers::{make_driver, wait_first_frame};
use crate::error::RunError;
use crate::gate::answer;
use crate::publisher::{Publisher, PublisherSetup, SamplesFile};
use crate::reload::ConfigSource;
use crate::service::{Service, limits_of};
use crate::signals::Signals;
use crate::sink::{QueueSink, SAMPLE_QUEUE};
use crate::startup::first_controller;
use crate::status::{LatestValues, StatusSnapshot};
use crate::systemd::Systemd;
use crossbeam_queue::ArrayQueue;
use poise_engine::config::Config;
use poise_engine::driver::serial::SerialHandle;
use poise_engine::engine::{Engine, EngineParts, GainSlot, Mailbox};
use poise_engine::model::Models;
use poise_ipc::{
    ControlServer, GainSource, GainsPublisher, IpcConfig, IpcNode, StateSample, StatsPublisher,
};
use poise_plugin::PoiseGains;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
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
    pub source: ConfigSource,
    /// The stop and reload flags (the default never fires: no handler behind it).
    pub signals: Signals,
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Ticks run.
    pub ticks: u64,
    /// The last tick's state, reference, command and flags.
    pub last: Option<StateSample>,
    /// Events the tick could not queue to the service thread.
    pub events_dropped: u64,
    /// The newest loop statistics.
    pub last_stats: Option<poise_ipc::LoopStats>,
    /// `RunOptions::bench`: the loop timing.
    pub bench: Option<BenchFigures>,
}

/// The iceoryx2 configuration of `cfg`: the deployed global one, or a private one (prefix,
/// root) when `[ipc]` sets either.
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

/// The service thread's shared-memory ports.
struct Ports {
    _node: IpcNode,
    gains: GainsPublisher,
    stats: StatsPublisher,
    server: ControlServer,
    last_update: Instant,
}

impl Ports {
    fn open(ipc: &IpcConfig) -> Result<Ports, RunError> {
        let node = ipc.open_node("poised-svc").map_err(RunError::Node)?;
        // iceoryx2 also does this when a node is created; say what an earlier crash left.
        let cleaned = node.cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            tracing::info!(
                "cleaned up {} dead iceoryx2 node(s) of an earlier run ({} could not be cleaned)",
                cleaned.cleanups,
                cleaned.failed_cleanups
            );
        }
        let service = |what| move |source| RunError::Service { what, source };
        Ok(Ports {
            gains: node.gains_publisher().map_err(service("gains"))?,
            stats: node.stats_publisher().map_err(service("stats"))?,
            server: node.control_server().map_err(service("control"))?,
            _node: node,
            last_update: Instant::now(),
        })
    }

    fn serve(&self, access: &Access, service: &mut Service) {
        if let Err(e) = self
            .server
            .serve_with_origin(|req, pid| answer(access, service, req, pid))
        {
            tracing::warn!("control service: {e}");
        }
    }

    /// Publish what the service queued: gain sets, and statistics unless `gains_only`.
    fn publish(&mut self, service: &mut Service, gains_only: bool) {
        for g in service.take_gain_sets() {
            let _ = self.gains.publish(&g);
        }
        if gains_only {
            return;
        }
        for s in service.take_stats() {
            let _ = self.stats.publish(&s);
        }
        if self.last_update.elapsed() > Duration::from_millis(10) {
            let _ = self.gains.update_connections();
            let _ = self.stats.update_connections();
            self.last_update = Instant::now();
        }
    }
}

/// What the real-time thread hands back.
struct LoopEnd {
    ticks: u64,
    events_dropped: u64,
    queue_dropped: u64,
    bench: Option<BenchFigures>,
}

/// Start the real-time thread: the runner `paced`, lockstep or real time picks.
fn spawn_loop(
    mut engine: Engine,
    mut sink: QueueSink,
    mailbox: Arc<Mailbox>,
    cfg: &Config,
    paced: Option<SerialHandle>,
    lockstep: bool,
    max_ticks: Option<u64>,
) -> Result<JoinHandle<LoopEnd>, RunError> {
    let rt_cfg = cfg.realtime.clone();
    let period_ns = cfg.period_ns();
    std::thread::Builder::new()
        .name("poise-rt".into())
        .spawn(move || {
            for w in poise_engine::rt::setup_thread(&rt_cfg) {
                tracing::warn!("{w}");
            }
            use poise_engine::run::{run_lockstep, run_paced, run_realtime};
            if let Some(link) = paced {
                run_paced(
                    &mut engine,
                    &mailbox,
                    period_ns,
                    max_ticks,
                    &mut sink,
                    &link,
                );
            } else if lockstep {
                let n = max_ticks.unwrap_or(u64::MAX);
                run_lockstep(&mut engine, &mailbox, period_ns, n, &mut sink);
            } else {
                run_realtime(&mut engine, &mailbox, period_ns, max_ticks, &mut sink);
            }
            sink.wake_publisher();
            LoopEnd {
                ticks: engine.tick_count(),
                events_dropped: engine.events_dropped,
                queue_dropped: sink.dropped(),
                bench: sink.take_bench(),
            }
        })
        .map_err(|source| RunError::Thread {
            which: "loop",
            source,
        })
}

/// Run the daemon until `opts.duration_s` elapses or a stop signal arrives.
pub fn run(cfg: Config, opts: RunOptions) -> Result<Summary, RunError> {
    let models = Models::from_config(&cfg);
    let ipc = ipc_config(&cfg);
    for w in poise_engine::rt::setup_process(&cfg.realtime) {
        tracing::warn!("{w}");
    }
    let first = first_controller(&cfg, &models)?;
    let controller_name = first.name(&cfg);
    let gains = PoiseGains::new(1, &first.k).map_err(RunError::Gains)?;
    let mailbox = Mailbox::new();
    let dt_s = cfg.period_ns() as f64 * 1e-9;
    let (driver, serial) = make_driver(&cfg)?;
    if let Some(h) = &serial {
        wait_first_frame(h);
    }
    let engine = Engine::new(
        mailbox.clone(),
        EngineParts {
            driver,
            controller: first.slot,
            gains: GainSlot {
                gains,
                source: GainSource::Config,
            },
            limits: limits_of(&cfg),
            arm_at_start: cfg.safety.arm_at_start && first.loaded,
            dt_s,
            excitation: Some((cfg.sim.excitation_v, cfg.sim.seed)),
            virtual_clock: opts.lockstep,
        },
    );
    let mut service = Service::new(
        cfg.clone(),
        mailbox.clone(),
        models,
        &controller_name,
        &first.k,
    );
    service.set_config_source(opts.source.describe());
    let mut access = Access::from_config(&cfg.control)?;
    let reference = cfg.reference.to_reference();
    reference.validate().map_err(RunError::Reference)?;
    if reference != (poise_control::Reference::Hold { value_rad: 0.0 }) {
        service.queue_reference(reference)?;
    }
    service.set_serial(serial.clone());
    let paced = serial.filter(|_| cfg.driver.paced_by_frames && !opts.lockstep);
    let max_ticks = opts.duration_s.map(|d| (d / dt_s).round() as u64);

    // The state service first (a lossless one must exist before any reader opens it), then
    // control, which answers while the loop waits for its subscribers.
    let queue = Arc::new(ArrayQueue::new(SAMPLE_QUEUE));
    let publisher = Publisher::spawn(PublisherSetup {
        ipc: ipc.clone(),
        queue: queue.clone(),
        lossless: opts.lockstep,
        wait_subscribers: opts.wait_subscribers,
        file: opts
            .samples_out
            .as_deref()
            .map(SamplesFile::create)
            .transpose()?,
    })?;
    let mut ports = Ports::open(&ipc)?;
    while !publisher.may_start()? {
        ports.serve(&access, &mut service);
        std::thread::sleep(Duration::from_millis(1));
    }

    let mut sink = QueueSink::new(queue, publisher.thread().clone(), opts.lockstep);
    if opts.bench {
        sink = sink.with_timing(max_ticks.unwrap_or(0) as usize);
    }
    let rt = spawn_loop(
        engine,
        sink,
        mailbox.clone(),
        &cfg,
        paced,
        opts.lockstep,
        max_ticks,
    )?;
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
    let mut sd = Systemd::from_env(cfg.period_ns());
    let mut stopping = false;
    while !rt.is_finished() {
        if opts.signals.stop_requested() && !stopping {
            stopping = true;
            sd.stopping();
            mailbox.shutdown.store(true, Ordering::Release);
        }
        if opts.signals.take_reload() {
            sd.reloading();
            let outcome = crate::reload::reload(&opts.source, &mut service, &mut access);
            sd.reloaded(&outcome.summary());
        }
        sd.poll(&mailbox, || {
            StatusSnapshot::take(&mailbox, &service).systemd_text()
        });
        service.drain_events();
        ports.publish(&mut service, false);
        ports.serve(&access, &mut service);
        if status_line && last_status.elapsed() > Duration::from_millis(250) {
            print!(
                "{}",
                StatusSnapshot::take(&mailbox, &service).terminal_line()
            );
            let _ = std::io::stdout().flush();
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
    let end = rt.join().map_err(|_| RunError::Panicked("loop"))?;
    let sink_errors = publisher.join()?;
    if end.queue_dropped > 0 {
        tracing::warn!(
            "{} samples were dropped: the publisher thread fell behind",
            end.queue_dropped
        );
    }
    service.drain_events();
    ports.publish(&mut service, true);
    if sink_errors > 0 {
        tracing::warn!("{sink_errors} samples could not be published or written");
    }
    Ok(Summary {
        ticks: end.ticks,
        last: Some(LatestValues::of(&mailbox).to_sample(end.ticks.saturating_sub(1))),
        events_dropped: end.events_dropped,
        last_stats: service.last_stats(),
        bench: end.bench,
    })
}
