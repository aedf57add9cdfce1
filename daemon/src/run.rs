//! `run` wires the parts of `poised` together: the model, the first controller, the driver
//! and the engine; the publisher thread; the real-time thread; and the service thread (the
//! caller's) with the control server, the gains and stats publishers, systemd, reloads and
//! the status line.

use crate::access::Access;
use crate::bench::BenchFigures;
use crate::drivers::wait_first_frame;
use crate::error::RunError;
use crate::ports::Ports;
use crate::publisher::{Publisher, PublisherSetup, SamplesFile};
use crate::reload::ConfigSource;
use crate::service::Service;
use crate::signals::Signals;
use crate::sink::{QueueSink, SAMPLE_QUEUE};
use crate::status::StatusSnapshot;
use crate::systemd::Systemd;
use crossbeam_queue::ArrayQueue;
use poise_engine::build::{BuildOptions, Built, OnLoadFailure};
use poise_engine::config::Config;
use poise_engine::driver::serial::SerialHandle;
use poise_engine::engine::{Engine, Mailbox};
use poise_ipc::StateSample;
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

/// What the real-time thread hands back.
struct LoopEnd {
    ticks: u64,
    events_dropped: u64,
    queue_dropped: u64,
    bench: Option<BenchFigures>,
}

/// How the loop thread runs.
struct LoopPlan {
    /// Paced by this serial link's frames.
    paced: Option<SerialHandle>,
    /// On a virtual clock (when not paced).
    lockstep: bool,
    /// Stop after this many ticks.
    max_ticks: Option<u64>,
    /// The CPU it has to itself (`realtime.isolate_loop`), found before the spawning
    /// thread moved off it.
    loop_cpu: Option<usize>,
}

/// Start the real-time thread: the runner `paced`, lockstep or real time picks.
fn spawn_loop(
    mut engine: Engine,
    mut sink: QueueSink,
    mailbox: Arc<Mailbox>,
    cfg: &Config,
    plan: LoopPlan,
) -> Result<JoinHandle<LoopEnd>, RunError> {
    let LoopPlan {
        paced,
        lockstep,
        max_ticks,
        loop_cpu,
    } = plan;
    let rt_cfg = cfg.realtime.clone();
    let period_ns = cfg.period_ns();
    std::thread::Builder::new()
        .name("poise-rt".into())
        .spawn(move || {
            for w in poise_engine::rt::setup_thread(&rt_cfg, loop_cpu) {
                tracing::warn!("{w}");
            }
            use poise_engine::run::{run_lockstep, run_paced, run_realtime};
            let faults_before = poise_engine::rt::thread_minor_faults();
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
            let minor_faults = poise_engine::rt::thread_minor_faults() - faults_before;
            sink.wake_publisher();
            LoopEnd {
                ticks: engine.tick_count(),
                events_dropped: engine.events_dropped,
                queue_dropped: sink.dropped(),
                bench: sink.take_bench().map(|b| BenchFigures {
                    loop_minor_faults: minor_faults,
                    ..b
                }),
            }
        })
        .map_err(|source| RunError::Thread {
            which: "loop",
            source,
        })
}

/// The service thread's side of a running daemon.
struct ServiceSide {
    mailbox: Arc<Mailbox>,
    service: Service,
    access: Access,
    ports: Ports,
    /// The longest sleep (`[service] idle_ms`): a control request wakes the thread at once
    /// (its client notifies `control-event`).
    idle: Duration,
}

impl ServiceSide {
    /// Answer control requests while the publisher waits for its subscribers.
    fn serve_until_start(&mut self, publisher: &Publisher) -> Result<(), RunError> {
        while !publisher.may_start()? {
            self.ports.serve(&self.access, &mut self.service);
            self.ports.wait_request(self.idle);
        }
        Ok(())
    }

    /// Serve until the loop thread ends: signals, reloads, systemd, the tick's events, the
    /// gains and stats topics, control requests, the status line.
    fn serve_until_finished(&mut self, rt: &JoinHandle<LoopEnd>, opts: &RunOptions, cfg: &Config) {
        let status_line = cfg.loop_.status_line && std::io::stdout().is_terminal();
        let mut last_status = Instant::now();
        let mut sd = Systemd::from_env(cfg.period_ns());
        let mut stopping = false;
        while !rt.is_finished() {
            if opts.signals.stop_requested() && !stopping {
                stopping = true;
                sd.stopping();
                self.mailbox.shutdown.store(true, Ordering::Release);
            }
            if opts.signals.take_reload() {
                sd.reloading();
                let outcome =
                    crate::reload::reload(&opts.source, &mut self.service, &mut self.access);
                sd.reloaded(&outcome.summary());
            }
            sd.poll(&self.mailbox, || self.snapshot().systemd_text());
            self.service.drain_events();
            self.ports.publish(&mut self.service, false);
            if status_line && last_status.elapsed() > Duration::from_millis(250) {
                print!("{}", self.snapshot().terminal_line());
                let _ = std::io::stdout().flush();
                last_status = Instant::now();
            }
            self.ports.wait_request(self.idle);
            // A request first, right after the wake-up: a swap that reaches the mailbox
            // before the next tick starts is applied by it (publishing, systemd and the
            // status line can wait the few µs).
            self.ports.serve(&self.access, &mut self.service);
        }
        if !stopping {
            sd.stopping();
        }
        if status_line {
            println!();
        }
    }

    fn snapshot(&self) -> StatusSnapshot {
        StatusSnapshot::take(&self.mailbox, &self.service)
    }
}

/// Run the daemon until `opts.duration_s` elapses or a stop signal arrives.
pub fn run(cfg: Config, opts: RunOptions) -> Result<Summary, RunError> {
    let ipc = cfg.ipc.ipc_config(&cfg.instance);
    // Before this thread leaves it: afterwards its own set no longer holds the loop's CPU.
    let loop_cpu = poise_engine::rt::loop_cpu(&cfg.realtime);
    for w in poise_engine::rt::setup_process(&cfg.realtime)
        .into_iter()
        .chain(poise_engine::rt::keep_off_loop_cpu(&cfg.realtime))
    {
        tracing::warn!("{w}");
    }
    // The same build as an in-process lockstep run (`poise_engine::lockstep`), so
    // `poised --lockstep --samples-out` gives the same bytes.
    let Built {
        engine,
        mailbox,
        serial,
        controller,
        models,
    } = poise_engine::build::build(
        &cfg,
        BuildOptions {
            virtual_clock: opts.lockstep,
            on_load_failure: OnLoadFailure::RunWithout,
        },
    )?;
    let controller_name = controller.name.clone();
    let differs = cfg.plant_differences();
    if !differs.is_empty() {
        tracing::info!(
            "the simulated robot differs from the model ([sim.plant], the designs and the estimator keep the model's values): {}",
            poise_engine::plant::differences_text(&differs)
        );
    }
    if let Some(h) = &serial {
        wait_first_frame(h);
    }
    let mut service = Service::new(
        cfg.clone(),
        mailbox.clone(),
        models,
        &controller_name,
        controller.layout,
        &controller.k,
    );
    service.set_config_source(opts.source.describe());
    service.set_serial(serial.clone());
    service.set_loop_cpu(loop_cpu);
    let access = Access::from_config(&cfg.control)?;

    // The state service first (a lossless one must exist before any reader opens it), then
    // control, which answers while the loop waits for its subscribers.
    let queue = Arc::new(ArrayQueue::new(SAMPLE_QUEUE));
    let samples_file = opts.samples_out.as_deref().map(SamplesFile::create);
    let publisher = Publisher::spawn(PublisherSetup {
        ipc: ipc.clone(),
        queue: queue.clone(),
        lossless: opts.lockstep,
        wait_subscribers: opts.wait_subscribers,
        file: samples_file.transpose()?,
    })?;
    let mut side = ServiceSide {
        ports: Ports::open(&ipc)?,
        mailbox: mailbox.clone(),
        service,
        access,
        idle: Duration::from_millis(cfg.service.idle_ms),
    };
    side.serve_until_start(&publisher)?;
    // Before this thread may turn SCHED_FIFO below: the janitor must not inherit it.
    let janitor = crate::janitor::Janitor::spawn(&ipc)?;

    let max_ticks = opts.duration_s.map(|d| cfg.ticks_in(d));
    let mut sink = QueueSink::new(queue, publisher.thread().clone(), opts.lockstep)
        .waking_every(cfg.loop_.publisher_wake_ticks);
    if opts.bench {
        let prefault = cfg.realtime.mlockall && cfg.realtime.prefault;
        sink = sink.with_timing(max_ticks.unwrap_or(0) as usize, prefault);
    }
    let paced = serial.filter(|_| cfg.driver.paced_by_frames && !opts.lockstep);
    let rt = spawn_loop(
        engine,
        sink,
        mailbox.clone(),
        &cfg,
        LoopPlan {
            paced,
            lockstep: opts.lockstep,
            max_ticks,
            loop_cpu,
        },
    )?;
    // After the other threads are spawned: they would inherit the class.
    if cfg.realtime.service_priority > 0
        && let Err(e) = poise_engine::rt::set_sched_fifo(cfg.realtime.service_priority)
    {
        tracing::warn!(
            "realtime.service_priority = {}: sched_setscheduler failed: {e} (needs CAP_SYS_NICE or LimitRTPRIO); the service thread runs SCHED_OTHER",
            cfg.realtime.service_priority
        );
    }
    tracing::info!(
        "poised instance `{}` running: {} Hz, driver {:?}, controller {}{}",
        cfg.instance,
        cfg.loop_.rate_hz,
        cfg.driver.kind,
        controller_name,
        if opts.lockstep { ", lockstep" } else { "" }
    );
    side.serve_until_finished(&rt, &opts, &cfg);

    let end = rt.join().map_err(|_| RunError::Panicked("loop"))?;
    drop(janitor);
    let sink_errors = publisher.join()?;
    if end.queue_dropped > 0 {
        tracing::warn!(
            "{} samples were dropped: the publisher thread fell behind",
            end.queue_dropped
        );
    }
    side.service.drain_events();
    side.ports.publish(&mut side.service, true);
    if sink_errors > 0 {
        tracing::warn!("{sink_errors} samples could not be published or written");
    }
    Ok(Summary {
        ticks: end.ticks,
        last: Some({
            // The fields the mailbox does not keep stay zero.
            let l = mailbox.latest.snapshot();
            StateSample {
                tick: end.ticks.saturating_sub(1),
                x: l.x,
                r_rad: l.r_rad,
                u_v: l.u_v,
                flags: l.flags,
                ..Default::default()
            }
        }),
        events_dropped: end.events_dropped,
        last_stats: side.service.last_stats(),
        bench: end.bench,
    })
}
