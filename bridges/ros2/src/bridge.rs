//! The bridge: the daemon's shared memory read into six DDS topics, and the node's
//! parameters kept equal to what the daemon runs.

use crate::args::{DiscoveryRange, Ros2Args, Ros2Error, Settings, check_discovery_port};
use crate::control::{self, ARMED_PARAM, CONTROLLER_PARAM, Counters, GAINS_PARAM, Shared};
use poise_client::Target;
use poise_ipc::state_flags;
use poise_ros2_msgs::convert::{self, Converter};
use poise_ros2_msgs::msg::{Gains, Imu, JointState, Odometry, State, Stats};
use poise_ros2_msgs::{Message, TopicQos};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher,
    QosProfile,
    qos::{Durability, History, WhenFull},
};
use serde::Serialize;
use std::net::{IpAddr, Ipv4Addr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, LazyLock, Mutex};
use std::time::{Duration, Instant};

/// No sample for this long: the daemon is reported lost and subscribed to afresh.
pub const LOST_AFTER: Duration = Duration::from_secs(1);
/// How long a reliable write may wait for a slow reader before it gives up.
pub const RELIABLE_WAIT: Duration = Duration::from_millis(100);

/// The QoS of a topic of ours.
pub fn qos(q: TopicQos) -> QosProfile {
    match q {
        // ROS's sensor_data profile: a reader that falls behind loses old ticks, never
        // slows the writer.
        TopicQos::SensorData => {
            QosProfile::subscription_default().history(History::KeepLast { depth: 5 })
        }
        TopicQos::Latched => QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Wait(RELIABLE_WAIT))
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 }),
    }
}

/// The DDS participant of `s`: its domain, and its interfaces for localhost discovery.
pub fn context(s: &Settings) -> Result<Context, Ros2Error> {
    check_discovery_port(s.domain_id)?;
    let mut b = DomainParticipantBuilder::new(s.domain_id);
    if s.discovery == DiscoveryRange::Localhost {
        b = b.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
    }
    let p = b
        .build()
        .map_err(|e| Ros2Error::dds(format!("the participant of domain {}", s.domain_id), e))?;
    Context::from_domain_participant(p).map_err(|e| Ros2Error::dds("the ROS 2 context", e))
}

fn publisher<M: Message + Serialize>(
    node: &mut Node,
    namespace: &str,
    t: poise_ros2_msgs::Topic,
) -> Result<Publisher<M>, Ros2Error> {
    let full = poise_ros2_msgs::full_name(namespace, t.name);
    let name = Name::parse(&full).map_err(|e| Ros2Error::dds(format!("topic {full}"), e))?;
    let topic = node
        .create_topic(
            &name,
            MessageTypeName::new(M::PACKAGE, M::NAME),
            &qos(t.qos),
        )
        .map_err(|e| Ros2Error::dds(format!("topic {full}"), e))?;
    node.create_publisher::<M>(&topic, None)
        .map_err(|e| Ros2Error::dds(format!("the writer of {full}"), e))
}

/// The node and its writers.
pub struct Dds {
    /// Kept for the life of the node.
    pub context: Context,
    /// The node (`ros2 node list` shows it).
    pub node: Node,
    joint_states: Publisher<JointState>,
    imu: Publisher<Imu>,
    odom: Publisher<Odometry>,
    state: Publisher<State>,
    latched: Arc<Latched>,
}

/// The newest gains and stats, for the thread that writes them reliably: only the
/// newest of each matters to a transient-local reader, and a writer stalled by a slow
/// reader (up to [`RELIABLE_WAIT`]) must not hold up the ticks.
#[derive(Default)]
struct Latched {
    slots: Mutex<(Option<Gains>, Option<Stats>, bool)>,
    wake: Condvar,
}

impl Latched {
    fn put(&self, f: impl FnOnce(&mut (Option<Gains>, Option<Stats>, bool))) {
        if let Ok(mut s) = self.slots.lock() {
            f(&mut s);
            self.wake.notify_one();
        }
    }
}

fn spawn_latched_writer(
    latched: Arc<Latched>,
    gains: Publisher<Gains>,
    stats: Publisher<Stats>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("poise-ros2-latched".into())
        .spawn(move || {
            loop {
                let (g, s) = {
                    let Ok(mut slots) = latched.slots.lock() else {
                        return;
                    };
                    while slots.0.is_none() && slots.1.is_none() && !slots.2 {
                        slots = match latched.wake.wait(slots) {
                            Ok(s) => s,
                            Err(_) => return,
                        };
                    }
                    if slots.2 {
                        return;
                    }
                    (slots.0.take(), slots.1.take())
                };
                if let Some(g) = g
                    && let Err(e) = gains.publish(g)
                {
                    eprintln!("poise ros2: WARN the gains were not written: {e:?}");
                }
                if let Some(s) = s {
                    // A stats message lost to a stalled reader is replaced within 1 s.
                    let _ = stats.publish(s);
                }
            }
        })
}

impl Dds {
    /// The node `s` names, its six topics, and its parameters (read-only without
    /// `--allow-control`; a write goes to `jobs`).
    ///
    /// # Errors
    /// [`Ros2Error`] naming what DDS could not create.
    pub fn new(
        s: &Settings,
        jobs: control::Jobs,
    ) -> Result<(Dds, std::thread::JoinHandle<()>), Ros2Error> {
        let context = context(s)?;
        let node_name = NodeName::new(&s.node_namespace, &s.node_name)
            .map_err(|e| Ros2Error::dds(format!("node {}", s.namespace), e))?;
        let options = control::parameters(
            NodeOptions::new()
                .enable_rosout(false)
                .declare_parameter(GAINS_PARAM, ParameterValue::DoubleArray(Vec::new()))
                .declare_parameter(CONTROLLER_PARAM, ParameterValue::String(String::new()))
                .declare_parameter(ARMED_PARAM, ParameterValue::Boolean(false)),
            s.allow_control,
            jobs,
        );
        let mut node = control::as_daemon_news(|| context.new_node(node_name, options))
            .map_err(|e| Ros2Error::dds(format!("node {}", s.namespace), format!("{e:?}")))?;
        let ns = s.namespace.as_str();
        let joint_states = publisher(&mut node, ns, poise_ros2_msgs::JOINT_STATES)?;
        let imu = publisher(&mut node, ns, poise_ros2_msgs::IMU)?;
        let odom = publisher(&mut node, ns, poise_ros2_msgs::ODOM)?;
        let state = publisher(&mut node, ns, poise_ros2_msgs::STATE)?;
        let gains = publisher(&mut node, ns, poise_ros2_msgs::GAINS)?;
        let stats = publisher(&mut node, ns, poise_ros2_msgs::STATS)?;
        let latched = Arc::new(Latched::default());
        let writer = spawn_latched_writer(Arc::clone(&latched), gains, stats)
            .map_err(|e| Ros2Error::dds("the writer thread", e))?;
        Ok((
            Dds {
                context,
                node,
                joint_states,
                imu,
                odom,
                state,
                latched,
            },
            writer,
        ))
    }

    /// One tick: the four per-tick topics. Best effort: a write never waits.
    pub fn tick(&self, conv: &Converter, s: &poise_ipc::StateSample) {
        // A best-effort write fails only when the participant is going away.
        let _ = self.joint_states.publish(conv.joint_state(s));
        let _ = self.imu.publish(conv.imu(s));
        let _ = self.odom.publish(conv.odometry(s));
        let _ = self.state.publish(convert::state(s));
    }

    fn gains(&self, g: Gains) {
        self.latched.put(|s| s.0 = Some(g));
    }

    fn stats(&self, st: Stats) {
        self.latched.put(|s| s.1 = Some(st));
    }

    fn stop_writer(&self) {
        self.latched.put(|s| s.2 = true);
    }
}

static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// Serve until SIGINT or SIGTERM.
///
/// # Errors
/// A bad option or environment variable, or DDS that cannot start.
pub fn run(t: &Target, a: &Ros2Args) -> Result<(), Ros2Error> {
    let s = a.settings(&t.instance, |k| std::env::var(k).ok())?;
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&STOP));
    }
    poise_client::keep_off_loop_cpu(t);
    let shared = Arc::new(Shared::default());
    let (jobs, job_rx) = control::jobs();
    let (mut node, writer) = Dds::new(&s, jobs)?;
    let spinner = node
        .node
        .spinner()
        .map_err(|e| Ros2Error::dds("the node's spinner", e))?;
    std::thread::Builder::new()
        .name("poise-ros2-spin".into())
        .spawn(move || {
            if let Err(e) = futures::executor::block_on(spinner.spin()) {
                eprintln!("poise ros2: ERROR the node's spinner stopped: {e}");
            }
        })
        .map_err(|e| Ros2Error::dds("the spinner thread", e))?;
    let counters = Arc::new(Counters::default());
    let worker = control::spawn(
        t.clone(),
        &s,
        &mut node.node,
        Arc::clone(&shared),
        Arc::clone(&counters),
        job_rx,
        Arc::clone(&STOP),
    )?;
    eprintln!(
        "poise ros2: INFO node {} on DDS domain {} ({} discovery): topics {} under {}; {}",
        s.namespace,
        s.domain_id,
        match s.discovery {
            DiscoveryRange::Subnet => "subnet",
            DiscoveryRange::Localhost => "localhost-only",
        },
        poise_ros2_msgs::TOPICS.map(|t| t.name).join(", "),
        s.namespace,
        if s.allow_control {
            format!(
                "cmd_vel ({}) and the parameters gains, controller, armed drive the robot (--allow-control)",
                if s.cmd_vel_unstamped {
                    "Twist"
                } else {
                    "TwistStamped"
                }
            )
        } else {
            "read-only (cmd_vel and parameter writes are ignored without --allow-control)".into()
        }
    );
    forward(t, &node, &shared);
    node.stop_writer();
    let _ = writer.join();
    let _ = worker.join();
    eprintln!("poise ros2: INFO stopped; cmd_vel: {}", counters.summary());
    Ok(())
}

/// The converter at the daemon's loop period (the filter's variances depend on it).
fn converter(t: &Target) -> Converter {
    let period_s = poise_client::status_field(t, "rate_hz")
        .and_then(|r| r.parse::<f64>().ok())
        .filter(|r| r.is_finite() && *r > 0.0)
        .map_or(DEFAULT_PERIOD_S, |r| 1.0 / r);
    Converter::balboa(period_s)
        .or_else(|_| Converter::balboa(DEFAULT_PERIOD_S))
        .expect("the default filter designs at the default period")
}

/// The loop period assumed when the daemon does not say its rate \[s\].
const DEFAULT_PERIOD_S: f64 = 0.01;

/// The reader: shared memory to DDS, until a signal. A daemon that goes quiet is reported
/// and subscribed to afresh until it is back.
fn forward(t: &Target, dds: &Dds, shared: &Shared) {
    let mut waiting_reported = false;
    let mut lost_since: Option<Instant> = None;
    let mut last_gain_id: Option<u64> = None;
    let mut last_armed: Option<bool> = None;
    while !STOP.load(Ordering::Acquire) {
        // Tried every 50 ms for 0.2 s, then reported (once) and tried again.
        let node_name = format!("poise-ros2-{}", std::process::id());
        let subs = match poise_client::subscribe(t, &node_name, 0.2, &STOP) {
            Ok(s) => s,
            Err(e) => {
                if !waiting_reported {
                    eprintln!(
                        "poise ros2: INFO waiting for the daemon of instance {} ({e})",
                        t.instance
                    );
                    waiting_reported = true;
                }
                continue;
            }
        };
        let conv = converter(t);
        let mut last_rx = Instant::now();
        let mut seen = false;
        while !STOP.load(Ordering::Acquire) {
            if subs.state.wait(Duration::from_millis(100)).is_err() {
                if STOP.load(Ordering::Acquire) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let mut got = false;
            while let Ok(Some(g)) = subs.gains.receive() {
                let now = shared.time_ns();
                dds.gains(convert::gains(&g, now));
                if last_gain_id != Some(g.gain_id) {
                    last_gain_id = Some(g.gain_id);
                    control::sync_parameter(
                        &dds.node,
                        GAINS_PARAM,
                        ParameterValue::DoubleArray(g.values().unwrap_or(&[]).to_vec()),
                    );
                    control::sync_parameter(
                        &dds.node,
                        CONTROLLER_PARAM,
                        ParameterValue::String(g.controller().unwrap_or("?").to_string()),
                    );
                }
            }
            while let Ok(Some(st)) = subs.stats.receive() {
                dds.stats(convert::stats(&st));
            }
            while let Ok(Some(s)) = subs.state.receive() {
                got = true;
                dds.tick(&conv, &s);
                shared.saw(&s);
                let armed = s.flags & state_flags::ARMED != 0;
                if last_armed != Some(armed) {
                    last_armed = Some(armed);
                    control::sync_parameter(&dds.node, ARMED_PARAM, ParameterValue::Boolean(armed));
                }
                if !seen {
                    seen = true;
                    if let Some(since) = lost_since.take() {
                        eprintln!(
                            "poise ros2: INFO the daemon of instance {} is back at tick {} after {:.1} s",
                            t.instance,
                            s.tick,
                            since.elapsed().as_secs_f64()
                        );
                    } else if waiting_reported {
                        eprintln!(
                            "poise ros2: INFO the daemon of instance {} publishes, from tick {}",
                            t.instance, s.tick
                        );
                    }
                    waiting_reported = false;
                }
            }
            if got {
                last_rx = Instant::now();
            } else if last_rx.elapsed() >= LOST_AFTER {
                if seen && lost_since.is_none() {
                    eprintln!(
                        "poise ros2: WARN lost the daemon of instance {}: no sample for {} s; waiting for it to come back",
                        t.instance,
                        LOST_AFTER.as_secs_f64()
                    );
                    lost_since = Some(Instant::now());
                    last_gain_id = None;
                    last_armed = None;
                }
                // A fresh node and subscriptions: those of a killed daemon never deliver.
                break;
            }
        }
    }
}
