//! Control from ROS: `cmd_vel`, and writes of the node's parameters, each sent to the
//! daemon's control service by one worker thread, so the daemon's validation and access
//! rule apply exactly as to the CLI.
//!
//! `cmd_vel`'s linear.x becomes a ramp of the wheel-angle reference at v / r that ends
//! [`CMD_VEL_TIMEOUT_S`] ahead: each command extends it, and with none for that long the
//! ramp has ended and the robot holds where it is, also when this bridge dies.

use crate::args::{CMD_VEL_TIMEOUT_S, Ros2Error, Settings};
use poise_client::reply::error_of;
use poise_client::{ClientError, Control, Target};
use poise_ipc::{
    ControlKind, ControlReply, ControlRequest, ReferenceCommand, ReferenceMode, StateSample,
    request_flags,
};
use poise_ros2_msgs::msg::{Twist, TwistStamped};
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::{
    MessageTypeName, Name, Node, NodeOptions, ParameterValue, QosProfile, Subscription,
    qos::History,
};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The parameter with the gain set in use (K1..K4, then the controller's extras).
pub const GAINS_PARAM: &str = "gains";
/// The parameter with the controller plugin's name.
pub const CONTROLLER_PARAM: &str = "controller";
/// The parameter that arms (true) or disarms the supervisor.
pub const ARMED_PARAM: &str = "armed";

/// Parameter writes waiting for the daemon; past this ROS is told the bridge is busy.
const QUEUE: usize = 16;
/// How long a parameter write waits for the daemon's answer.
const ANSWER_WITHIN: Duration = Duration::from_secs(3);

/// What the reader knows of the newest sample, for the worker.
#[derive(Default)]
pub struct Shared {
    newest: Mutex<Option<(f64, u64)>>,
}

impl Shared {
    /// The reader saw `s`.
    pub fn saw(&self, s: &StateSample) {
        if let Ok(mut n) = self.newest.lock() {
            *n = Some((s.r_rad, s.time_ns));
        }
    }

    fn reference_rad(&self) -> Option<f64> {
        self.newest.lock().ok().and_then(|n| n.map(|(r, _)| r))
    }

    /// The daemon's clock at the newest sample \[ns\] (0 before the first).
    pub fn time_ns(&self) -> u64 {
        self.newest
            .lock()
            .ok()
            .and_then(|n| n.map(|(_, t)| t))
            .unwrap_or(0)
    }
}

/// What became of the `cmd_vel` messages.
#[derive(Default)]
pub struct Counters {
    /// Sent to the daemon and applied.
    pub applied: AtomicU64,
    /// Dropped: a non-finite or out-of-range value.
    pub dropped: AtomicU64,
    /// Not decodable as the type.
    pub garbage: AtomicU64,
    /// Ignored: no `--allow-control`.
    pub ignored: AtomicU64,
    /// Refused by the daemon (disarmed is not a refusal; a bad reference is).
    pub refused: AtomicU64,
}

impl Counters {
    /// `applied N, dropped N, garbage N, ignored N, refused N`.
    pub fn summary(&self) -> String {
        let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
        format!(
            "applied {}, dropped {}, garbage {}, ignored {}, refused {}",
            n(&self.applied),
            n(&self.dropped),
            n(&self.garbage),
            n(&self.ignored),
            n(&self.refused)
        )
    }
}

/// A parameter write from ROS, for the worker.
pub struct Job {
    name: String,
    value: ParameterValue,
    answer: SyncSender<Result<(), String>>,
}

/// Where the node's parameter callbacks queue writes.
pub type Jobs = SyncSender<Job>;

/// The queue of parameter writes.
pub fn jobs() -> (Jobs, Receiver<Job>) {
    sync_channel(QUEUE)
}

thread_local! {
    /// Set while the reader copies the daemon's values into the node's parameters: such
    /// a write is the daemon's own news, not a request to send it.
    static SYNCING: Cell<bool> = const { Cell::new(false) };
}

/// Run `f` with the parameter callbacks standing aside: what it sets is the daemon's own
/// news (or the node's declaration), not a write to send it.
pub fn as_daemon_news<T>(f: impl FnOnce() -> T) -> T {
    SYNCING.set(true);
    let out = f();
    SYNCING.set(false);
    out
}

/// Set `name` on the node to what the daemon runs (no request goes out).
pub fn sync_parameter(node: &Node, name: &str, value: ParameterValue) {
    if let Err(e) = as_daemon_news(|| node.set_parameter(name, value)) {
        eprintln!("poise ros2: WARN parameter {name} could not show the daemon's value: {e}");
    }
}

fn check(name: &str, value: &ParameterValue) -> Result<(), String> {
    match (name, value) {
        (GAINS_PARAM, ParameterValue::DoubleArray(k)) if k.is_empty() => {
            Err("gains: an empty array; give K1..K4 (and the controller's extras)".into())
        }
        (GAINS_PARAM, ParameterValue::DoubleArray(_))
        | (CONTROLLER_PARAM, ParameterValue::String(_))
        | (ARMED_PARAM, ParameterValue::Boolean(_)) => Ok(()),
        (GAINS_PARAM, v) => Err(format!("gains: expected an array of doubles, got {v:?}")),
        (CONTROLLER_PARAM, v) => Err(format!("controller: expected a string, got {v:?}")),
        (ARMED_PARAM, v) => Err(format!("armed: expected a boolean, got {v:?}")),
        (other, _) => Err(format!(
            "unknown parameter {other:?}: poise ros2 has gains, controller and armed"
        )),
    }
}

/// The node's options with the parameter callbacks: read-only without
/// `allow_control`; otherwise each write is queued for the worker and answered with the
/// daemon's verdict (`ros2 param set` prints a refusal's reason).
pub fn parameters(opts: NodeOptions, allow_control: bool, jobs: Jobs) -> NodeOptions {
    opts.parameter_validator(Box::new(move |name, value| {
        if SYNCING.get() {
            return Ok(());
        }
        check(name, value)?;
        if !allow_control {
            return Err(format!(
                "{name} is read-only: poise ros2 runs without --allow-control"
            ));
        }
        Ok(())
    }))
    .parameter_set_action(Box::new(move |name, value| {
        if SYNCING.get() {
            return Ok(());
        }
        let (answer, answered) = sync_channel(1);
        jobs.try_send(Job {
            name: name.to_string(),
            value: value.clone(),
            answer,
        })
        .map_err(|_| {
            "poise ros2 is busy: too many parameter writes waiting for the daemon".to_string()
        })?;
        answered
            .recv_timeout(ANSWER_WITHIN)
            .unwrap_or_else(|_| Err("the daemon did not answer within 3 s".into()))
    }))
}

enum CmdVel {
    Stamped(Subscription<TwistStamped>),
    Plain(Subscription<Twist>),
}

impl CmdVel {
    fn take(&self) -> Result<Option<Twist>, String> {
        match self {
            CmdVel::Stamped(s) => s
                .take()
                .map(|m| m.map(|(t, _)| t.twist))
                .map_err(|e| format!("{e:?}")),
            CmdVel::Plain(s) => s
                .take()
                .map(|m| m.map(|(t, _)| t))
                .map_err(|e| format!("{e:?}")),
        }
    }

    fn register(&mut self, poll: &Poll) -> std::io::Result<()> {
        let r = poll.registry();
        match self {
            CmdVel::Stamped(s) => r.register(s, Token(0), Interest::READABLE),
            CmdVel::Plain(s) => r.register(s, Token(0), Interest::READABLE),
        }
    }
}

fn subscribe_cmd_vel(node: &mut Node, s: &Settings) -> Result<CmdVel, Ros2Error> {
    let full = poise_ros2_msgs::full_name(&s.namespace, "cmd_vel");
    let err = |detail: String| Ros2Error::dds(format!("the reader of {full}"), detail);
    let name = Name::parse(&full).map_err(|e| err(e.to_string()))?;
    // Best effort matches every writer, reliable or not; ROS's teleop writes reliably.
    let qos = QosProfile::subscription_default().history(History::KeepLast { depth: 10 });
    let ty = if s.cmd_vel_unstamped {
        MessageTypeName::new("geometry_msgs", "Twist")
    } else {
        MessageTypeName::new("geometry_msgs", "TwistStamped")
    };
    let topic = node
        .create_topic(&name, ty, &qos)
        .map_err(|e| err(e.to_string()))?;
    Ok(if s.cmd_vel_unstamped {
        CmdVel::Plain(
            node.create_subscription(&topic, None)
                .map_err(|e| err(e.to_string()))?,
        )
    } else {
        CmdVel::Stamped(
            node.create_subscription(&topic, None)
                .map_err(|e| err(e.to_string()))?,
        )
    })
}

struct Worker {
    target: Target,
    allow_control: bool,
    max_speed_mps: f64,
    top_speed_mps: f64,
    wheel_radius_m: f64,
    shared: Arc<Shared>,
    counters: Arc<Counters>,
    told_ignored: bool,
    told_turn: bool,
}

/// Start the worker: the `cmd_vel` reader and the parameter writes, until `stop`.
///
/// # Errors
/// [`Ros2Error::Dds`] when the `cmd_vel` reader cannot be created.
pub fn spawn(
    target: Target,
    s: &Settings,
    node: &mut Node,
    shared: Arc<Shared>,
    counters: Arc<Counters>,
    jobs: Receiver<Job>,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, Ros2Error> {
    let mut sub = subscribe_cmd_vel(node, s)?;
    let geometry = poise_ros2_msgs::convert::Converter::balboa(0.01)?;
    let (allow_control, max_speed_mps) = (s.allow_control, s.max_speed_mps);
    std::thread::Builder::new()
        .name("poise-ros2-control".into())
        .spawn(move || {
            // The control connection is not `Send`: it lives on this thread only, kept
            // between requests (and opened afresh for a restarted daemon).
            poise_client::keep_connections();
            let mut w = Worker {
                target,
                allow_control,
                max_speed_mps,
                top_speed_mps: geometry.top_speed_mps,
                wheel_radius_m: geometry.wheel_radius_m,
                shared,
                counters,
                told_ignored: false,
                told_turn: false,
            };
            let poll = match Poll::new().and_then(|p| sub.register(&p).map(|()| p)) {
                Ok(p) => Some(p),
                Err(e) => {
                    eprintln!(
                        "poise ros2: ERROR cmd_vel cannot be waited on ({e}); it is read every 10 ms instead"
                    );
                    None
                }
            };
            let mut poll = poll;
            let mut events = Events::with_capacity(8);
            while !stop.load(Ordering::Acquire) {
                match poll.as_mut() {
                    Some(p) => {
                        let _ = p.poll(&mut events, Some(Duration::from_millis(10)));
                    }
                    None => std::thread::sleep(Duration::from_millis(10)),
                }
                loop {
                    match sub.take() {
                        Ok(Some(t)) => w.cmd_vel(&t),
                        Ok(None) => break,
                        Err(e) => {
                            let n = w.counters.garbage.fetch_add(1, Ordering::Relaxed) + 1;
                            if n.is_power_of_two() {
                                eprintln!(
                                    "poise ros2: WARN a cmd_vel message does not decode ({e}); {n} so far, dropped"
                                );
                            }
                            break;
                        }
                    }
                }
                while let Ok(job) = jobs.try_recv() {
                    let answer = w.parameter(&job.name, &job.value);
                    let _ = job.answer.try_send(answer);
                }
            }
        })
        .map_err(|e| Ros2Error::dds("the control thread", e))
}

/// What a `cmd_vel` linear speed asks of the reference, or why it is dropped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Hold r where it is (v = 0).
    Hold,
    /// Move r at this rate [rad/s] for [`CMD_VEL_TIMEOUT_S`].
    Rate(f64),
    /// Not finite.
    NotFinite,
    /// Faster than the robot can go [m/s].
    OutOfRange(f64),
}

/// `twist` as a command: clamped to `max_speed_mps`, dropped past `top_speed_mps`.
pub fn command(twist: &Twist, max_speed_mps: f64, top_speed_mps: f64, radius_m: f64) -> Command {
    let all = [
        twist.linear.x,
        twist.linear.y,
        twist.linear.z,
        twist.angular.x,
        twist.angular.y,
        twist.angular.z,
    ];
    if all.iter().any(|v| !v.is_finite()) {
        return Command::NotFinite;
    }
    let v = twist.linear.x;
    if v.abs() > top_speed_mps {
        return Command::OutOfRange(v);
    }
    let v = v.clamp(-max_speed_mps, max_speed_mps);
    if v == 0.0 {
        Command::Hold
    } else {
        Command::Rate(v / radius_m)
    }
}

impl Worker {
    /// One request to the daemon, on the connection this thread keeps.
    fn request(&self, req: &ControlRequest) -> Result<ControlReply, ClientError> {
        Control::connect(&self.target)?.request(req)
    }

    fn cmd_vel(&mut self, t: &Twist) {
        if !self.allow_control {
            self.counters.ignored.fetch_add(1, Ordering::Relaxed);
            if !self.told_ignored {
                self.told_ignored = true;
                eprintln!(
                    "poise ros2: INFO cmd_vel ignored: poise ros2 runs without --allow-control (said once)"
                );
            }
            return;
        }
        let r_now = self.shared.reference_rad().unwrap_or(0.0);
        let cmd = command(
            t,
            self.max_speed_mps,
            self.top_speed_mps,
            self.wheel_radius_m,
        );
        let reference = match cmd {
            Command::NotFinite | Command::OutOfRange(_) => {
                let n = self.counters.dropped.fetch_add(1, Ordering::Relaxed) + 1;
                if n.is_power_of_two() {
                    let why = match cmd {
                        Command::OutOfRange(v) => format!(
                            "linear.x = {v} m/s is beyond the robot's top speed of {:.2} m/s",
                            self.top_speed_mps
                        ),
                        _ => "a field is not finite".into(),
                    };
                    eprintln!("poise ros2: WARN cmd_vel dropped: {why} ({n} dropped so far)");
                }
                return;
            }
            Command::Hold => ReferenceCommand {
                mode: ReferenceMode::Hold,
                value_rad: r_now,
                rate_rad_s: 0.0,
                amplitude_rad: 0.0,
                period_s: 0.0,
            },
            Command::Rate(rate) => ReferenceCommand {
                mode: ReferenceMode::Ramp,
                value_rad: r_now + rate * CMD_VEL_TIMEOUT_S,
                rate_rad_s: rate,
                amplitude_rad: 0.0,
                period_s: 0.0,
            },
        };
        if (t.angular.z != 0.0 || t.linear.y != 0.0) && !self.told_turn {
            self.told_turn = true;
            eprintln!(
                "poise ros2: INFO cmd_vel: poise drives straight; angular.z and linear.y are not used (said once)"
            );
        }
        let mut req = match ControlRequest::set_reference(reference, "") {
            Ok(r) => r,
            Err(e) => {
                eprintln!("poise ros2: WARN cmd_vel: {e}");
                return;
            }
        };
        req.flags |= request_flags::STREAM;
        match self.request(&req) {
            Ok(reply) if reply.is_ok() => {
                self.counters.applied.fetch_add(1, Ordering::Relaxed);
            }
            Ok(reply) => {
                let n = self.counters.refused.fetch_add(1, Ordering::Relaxed) + 1;
                if n.is_power_of_two() {
                    eprintln!(
                        "poise ros2: WARN cmd_vel refused by the daemon: {} ({n} so far)",
                        error_of(&reply)
                    );
                }
            }
            Err(e) => {
                let n = self.counters.refused.fetch_add(1, Ordering::Relaxed) + 1;
                if n.is_power_of_two() {
                    eprintln!("poise ros2: WARN cmd_vel not applied: {e} ({n} so far)");
                }
            }
        }
    }

    fn parameter(&mut self, name: &str, value: &ParameterValue) -> Result<(), String> {
        let req = match (name, value) {
            (GAINS_PARAM, ParameterValue::DoubleArray(k)) => ControlRequest::set_gains(k, 0, false),
            (CONTROLLER_PARAM, ParameterValue::String(c)) => {
                ControlRequest::switch_controller(c, "")
            }
            (ARMED_PARAM, ParameterValue::Boolean(true)) => {
                Ok(ControlRequest::new(ControlKind::Arm))
            }
            (ARMED_PARAM, ParameterValue::Boolean(false)) => {
                Ok(ControlRequest::new(ControlKind::Disarm))
            }
            _ => return check(name, value),
        }
        .map_err(|e| format!("{name}: {e}"))?;
        match self.request(&req) {
            Ok(reply) if reply.is_ok() => {
                eprintln!(
                    "poise ros2: INFO parameter {name} set from ROS (applied at tick {})",
                    reply.applied_tick
                );
                Ok(())
            }
            Ok(reply) => Err(format!("{name}: the daemon refused: {}", error_of(&reply))),
            Err(e) => Err(format!("{name}: not applied: {e}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use poise_ros2_msgs::msg::Vector3;

    fn twist(vx: f64) -> Twist {
        Twist {
            linear: Vector3 {
                x: vx,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn a_speed_becomes_a_wheel_rate_clamped_and_a_bad_one_is_dropped() {
        let (max, top, r) = (0.5, 1.43, 0.04);
        assert_eq!(command(&twist(0.2), max, top, r), Command::Rate(0.2 / 0.04));
        assert_eq!(
            command(&twist(-0.9), max, top, r),
            Command::Rate(-0.5 / 0.04)
        );
        assert_eq!(command(&twist(0.0), max, top, r), Command::Hold);
        assert_eq!(command(&twist(f64::NAN), max, top, r), Command::NotFinite);
        assert_eq!(command(&twist(3.0), max, top, r), Command::OutOfRange(3.0));
        let mut t = twist(0.1);
        t.angular.z = f64::INFINITY;
        assert_eq!(command(&t, max, top, r), Command::NotFinite);
    }

    #[test]
    fn parameters_are_checked_by_name_and_type() {
        assert!(check(GAINS_PARAM, &ParameterValue::DoubleArray(vec![1.0])).is_ok());
        let e = check(GAINS_PARAM, &ParameterValue::DoubleArray(vec![])).unwrap_err();
        assert!(e.contains("empty"), "{e}");
        let e = check(ARMED_PARAM, &ParameterValue::Integer(1)).unwrap_err();
        assert!(e.starts_with("armed: expected a boolean"), "{e}");
        let e = check("kp", &ParameterValue::Double(1.0)).unwrap_err();
        assert!(e.contains("unknown parameter \"kp\""), "{e}");
    }
}
