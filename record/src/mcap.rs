//! The MCAP recording format of `poise record`: chunks compressed with zstd (or lz4, or
//! none: [`Compression`]), JSON messages with a JSON Schema per channel, one channel per topic — `/poise/state` (every tick),
//! `/poise/gains` (each gain set as it took effect) and `/poise/stats` (loop statistics,
//! about 1 Hz) — so Foxglove and PlotJuggler open it as it is. Message fields are flat
//! numbers with their unit in the name; a NaN (no plant truth on hardware, no controller
//! output on a fault) is written as `null`. `log_time` is the daemon's sample clock.

use poise_ipc::{GainSet, LoopStats, LoopWindow, StateSample};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// The channel of every tick's sample.
pub const STATE_TOPIC: &str = "/poise/state";
/// The channel of the gain sets, each as it took effect.
pub const GAINS_TOPIC: &str = "/poise/gains";
/// The channel of the loop statistics.
pub const STATS_TOPIC: &str = "/poise/stats";

/// Why an MCAP recording could not be written or read; a reader's message names the file
/// and the message.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// A ROS 2 message could not be encoded or decoded (CDR).
    #[error("{what}: {source}")]
    Cdr {
        /// The message (file, topic, index), or the type written.
        what: String,
        /// What CDR said.
        #[source]
        source: poise_ros2_msgs::cdr::CdrError,
    },
    /// The variances a ROS 2 bag's IMU and odometry carry.
    #[error(transparent)]
    Variances(#[from] poise_ros2_msgs::convert::VarianceError),
    /// The MCAP writer failed.
    #[error("MCAP: {0}")]
    Write(#[source] mcap::McapError),
    /// The file is not an MCAP file.
    #[error("{file}: {source}")]
    Open {
        /// The file.
        file: String,
        /// What the MCAP reader said.
        #[source]
        source: mcap::McapError,
    },
    /// A message could not be read.
    #[error("{file}: message {index}: {source}")]
    Message {
        /// The file.
        file: String,
        /// The message's index in the file.
        index: usize,
        /// What the MCAP reader said.
        #[source]
        source: mcap::McapError,
    },
    /// A message is not JSON.
    #[error("{what}: {source}")]
    Json {
        /// `file: topic message i`.
        what: String,
        /// What the JSON parser said.
        #[source]
        source: serde_json::Error,
    },
    /// A message lacks a field or has one of the wrong type.
    #[error("{what}: {problem}")]
    Field {
        /// `file: topic message i`.
        what: String,
        /// Which field and what is wrong with it.
        problem: FieldProblem,
    },
    /// The MCAP reader panicked on a message of a file that has a summary.
    #[error("{file}: message {index}: the MCAP reader failed on it (a damaged chunk)")]
    Panicked {
        /// The file.
        file: String,
        /// The message's index in the file.
        index: usize,
    },
    /// No `/poise/state` message at all.
    #[error("{file}: no {STATE_TOPIC} messages")]
    NoState {
        /// The file.
        file: String,
    },
}

/// What is wrong with a field of a message.
#[derive(Debug, thiserror::Error)]
pub enum FieldProblem {
    /// The field is absent.
    #[error("no field {0:?}")]
    Missing(String),
    /// A field that must be a number (or null) is not.
    #[error("field {key:?} is not a number: {value}")]
    NotANumber {
        /// The field.
        key: String,
        /// Its JSON.
        value: Value,
    },
    /// A field that must be a non-negative integer is not.
    #[error("field {key:?} is not a non-negative integer: {value}")]
    NotUnsigned {
        /// The field.
        key: String,
        /// Its JSON.
        value: Value,
    },
    /// A field that must be an integer is not.
    #[error("field {key:?} is not an integer: {value}")]
    NotAnInteger {
        /// The field.
        key: String,
        /// Its JSON.
        value: Value,
    },
    /// An integer beyond u32.
    #[error("field {0:?} exceeds u32")]
    ExceedsU32(String),
    /// An integer outside its field's type.
    #[error("field {key:?} = {value} is outside [{lo}, {hi}]")]
    OutOfRange {
        /// The field.
        key: String,
        /// Its value.
        value: i64,
        /// Lowest allowed.
        lo: i64,
        /// Highest allowed.
        hi: i64,
    },
    /// `values` of a gains message is not an array.
    #[error("values is not an array")]
    ValuesNotAnArray,
    /// A gain value is not a number.
    #[error("a gain value is not a number: {0}")]
    GainNotANumber(Value),
}

fn num_schema(desc: &str) -> Value {
    json!({"type": "number", "description": desc})
}
fn opt_num_schema(desc: &str) -> Value {
    json!({"type": ["number", "null"], "description": desc})
}
fn int_schema(desc: &str) -> Value {
    json!({"type": "integer", "description": desc})
}

/// The JSON Schema of a `/poise/state` message.
pub fn state_schema() -> Value {
    json!({
        "title": "poise.StateSample",
        "description": "One tick of the poise control loop",
        "type": "object",
        "properties": {
            "tick": int_schema("tick number since the loop started"),
            "time_ns": int_schema("CLOCK_MONOTONIC at the tick's start [ns] (virtual in lockstep)"),
            "phi_rad": num_schema("wheel angle estimate [rad]"),
            "theta_rad": num_schema("body pitch estimate [rad]"),
            "phi_dot_radps": num_schema("wheel speed estimate [rad/s]"),
            "theta_dot_radps": num_schema("pitch rate estimate [rad/s]"),
            "phi_true_rad": opt_num_schema("plant truth in simulation [rad]"),
            "theta_true_rad": opt_num_schema("plant truth in simulation [rad]"),
            "phi_dot_true_radps": opt_num_schema("plant truth in simulation [rad/s]"),
            "theta_dot_true_radps": opt_num_schema("plant truth in simulation [rad/s]"),
            "r_rad": num_schema("wheel-angle reference [rad]"),
            "u_v": num_schema("motor voltage after the supervisor [V]"),
            "u_raw_v": opt_num_schema("controller output before the supervisor [V]"),
            "excitation_v": num_schema("excitation added to u [V]"),
            "gain_id": int_schema("gain set in use"),
            "controller_id": int_schema("controller instance in use"),
            "flags": int_schema("supervisor and loop flag bits"),
            "flag_names": {"type": "string", "description": "the set flags, |-separated"},
            "wake_latency_ns": int_schema("wake time minus deadline [ns]"),
            "compute_ns": int_schema("wake to publish of the previous tick [ns]"),
            "enc_left_counts": int_schema("raw measurement: left encoder count, wrapping i32 [counts, 161 per wheel rad]"),
            "enc_right_counts": int_schema("raw measurement: right encoder count, wrapping i32 [counts, 161 per wheel rad]"),
            "gyro_radps": num_schema("raw measurement: gyro pitch rate, bias and noise included [rad/s]"),
            "accel_x_lsb": int_schema("raw measurement: accelerometer x, body frame [LSB, 0.061 mg]"),
            "accel_z_lsb": int_schema("raw measurement: accelerometer z, body frame [LSB, 0.061 mg]"),
            "board_time_us": int_schema("raw measurement: board time at sampling, wrapping u32 [us]"),
            "u_fb_v": opt_num_schema("controller output before its compensation, excitation, transfer and limits [V]; null if the controller does not report it"),
            "x_int": opt_num_schema("integral state x5 = integral of (phi - r) dt the controller used [rad s]; null without integral action"),
        },
        "required": ["tick", "time_ns", "phi_rad", "theta_rad", "phi_dot_radps",
                     "theta_dot_radps", "r_rad", "u_v", "gain_id", "flags"],
    })
}

/// The JSON Schema of a `/poise/gains` message.
pub fn gains_schema() -> Value {
    json!({
        "title": "poise.GainSet",
        "description": "A gain set of the poise control loop, as it took effect",
        "type": "object",
        "properties": {
            "gain_id": int_schema("monotonic id of the gain set"),
            "applied_tick": int_schema("tick at which it took effect"),
            "source": {"type": "string", "description": "config, cli, tune, revert, trial_revert, reload"},
            "controller": {"type": "string", "description": "controller plugin name"},
            "k": {"type": "array", "items": {"type": "number"}, "description": "K1..K4 (u = -K (x - x_ref))"},
            "values": {"type": "array", "items": {"type": "number"}, "description": "K then the controller's extra parameters"},
        },
        "required": ["gain_id", "applied_tick", "values"],
    })
}

fn window_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "ticks": int_schema("ticks in the span"),
            "overruns": int_schema("ticks that missed their deadline"),
            "latency_p50_ns": int_schema("median wake latency [ns]"),
            "latency_p99_ns": int_schema("99th percentile wake latency [ns]"),
            "latency_max_ns": int_schema("worst wake latency [ns]"),
            "compute_max_ns": int_schema("worst compute time [ns]"),
            "histogram": {"type": "array", "items": {"type": "integer"}, "description": "wake-latency histogram, two buckets per octave from 1 us"},
        },
    })
}

/// The JSON Schema of a `/poise/stats` message.
pub fn stats_schema() -> Value {
    json!({
        "title": "poise.LoopStats",
        "description": "Loop timing statistics, about once a second",
        "type": "object",
        "properties": {
            "tick": int_schema("last tick counted"),
            "time_ns": int_schema("CLOCK_MONOTONIC when published [ns]"),
            "period_ns": int_schema("loop period [ns]"),
            "window": window_schema(),
            "total": window_schema(),
        },
        "required": ["tick", "time_ns", "window", "total"],
    })
}

fn opt(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// A `/poise/state` message.
pub fn state_json(s: &StateSample) -> Value {
    json!({
        "tick": s.tick, "time_ns": s.time_ns,
        "phi_rad": s.x[0], "theta_rad": s.x[1], "phi_dot_radps": s.x[2], "theta_dot_radps": s.x[3],
        "phi_true_rad": opt(s.x_true[0]), "theta_true_rad": opt(s.x_true[1]),
        "phi_dot_true_radps": opt(s.x_true[2]), "theta_dot_true_radps": opt(s.x_true[3]),
        "r_rad": s.r_rad, "u_v": s.u_v, "u_raw_v": opt(s.u_raw_v), "excitation_v": s.excitation_v,
        "gain_id": s.gain_id, "controller_id": s.controller_id, "flags": s.flags,
        "flag_names": poise_ipc::state_flags::names(s.flags),
        "wake_latency_ns": s.wake_latency_ns, "compute_ns": s.compute_ns,
        "enc_left_counts": s.enc_counts[0], "enc_right_counts": s.enc_counts[1],
        "gyro_radps": s.gyro_radps, "accel_x_lsb": s.accel_lsb[0], "accel_z_lsb": s.accel_lsb[1],
        "board_time_us": s.board_time_us,
        "u_fb_v": opt(s.u_fb_v), "x_int": opt(s.x_int),
    })
}

/// The name of a gain set's source (`GainSet::source`), as the messages and the CLI say it.
pub fn source_name(source: u32) -> &'static str {
    poise_ipc::GainSource::try_from(source).map_or("unknown", poise_ipc::GainSource::name)
}

/// A `/poise/gains` message.
pub fn gains_json(g: &GainSet) -> Value {
    let values = g.values().unwrap_or(&[]);
    json!({
        "gain_id": g.gain_id, "applied_tick": g.applied_tick,
        "source": source_name(g.source), "controller": g.controller().unwrap_or("?"),
        "k": values.iter().take(4).collect::<Vec<_>>(), "values": values,
    })
}

fn window_json(w: &LoopWindow) -> Value {
    json!({
        "ticks": w.ticks, "overruns": w.overruns, "latency_p50_ns": w.latency_p50_ns,
        "latency_p99_ns": w.latency_p99_ns, "latency_max_ns": w.latency_max_ns,
        "compute_max_ns": w.compute_max_ns, "histogram": w.histogram,
    })
}

/// A `/poise/stats` message.
pub fn stats_json(s: &LoopStats) -> Value {
    json!({
        "tick": s.tick, "time_ns": s.time_ns, "period_ns": s.period_ns,
        "window": window_json(&s.window), "total": window_json(&s.total),
    })
}

/// How the chunks of a file are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Stored as they are.
    None,
    /// zstd at its default level: the smallest files.
    #[default]
    Zstd,
    /// lz4: faster, larger.
    Lz4,
}

impl Compression {
    /// The name the MCAP chunk records (and our messages) use.
    pub fn name(self) -> &'static str {
        match self {
            Compression::None => "none",
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
        }
    }
}

/// What an MCAP file is written as.
#[derive(Debug, Clone, PartialEq)]
pub enum McapProfile {
    /// poise's own: JSON messages with JSON Schemas on `/poise/state|gains|stats`.
    Poise,
    /// A ROS 2 bag (profile `ros2`): CDR messages with their complete `.msg` schemas
    /// (`ros2msg`) and `offered_qos_profiles`, on the topics of `poise ros2` under
    /// `namespace` (`/poise/<instance>`).
    Ros2 {
        /// The topics' namespace.
        namespace: String,
    },
}

enum Channels {
    Poise {
        state: u16,
        gains: u16,
        stats: u16,
    },
    Ros2 {
        joint_states: u16,
        imu: u16,
        odom: u16,
        state: u16,
        gains: u16,
        stats: u16,
        conv: Box<poise_ros2_msgs::convert::Converter>,
    },
}

/// An MCAP file being written.
pub struct McapOut<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: Channels,
    /// Channel ids by topic, for [`McapOut::copy`].
    by_topic: Vec<(String, u16)>,
    seq: u32,
}

fn err(e: mcap::McapError) -> McapError {
    McapError::Write(e)
}

impl<W: Write + Seek> McapOut<W> {
    /// Start an uncompressed file: the header, the three schemas and channels.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn new(w: W) -> Result<Self, McapError> {
        Self::with_compression(w, Compression::None)
    }

    /// Start a file whose chunks are compressed with `c`.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn with_compression(w: W, c: Compression) -> Result<Self, McapError> {
        Self::with_profile(w, c, &McapProfile::Poise)
    }

    /// Start a file of `profile` whose chunks are compressed with `c`.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn with_profile(w: W, c: Compression, profile: &McapProfile) -> Result<Self, McapError> {
        let compression = match c {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
        };
        // One thread: at 100 Hz a chunk is seconds of data, and a recorder that runs for
        // months should not keep a compression thread pool per core.
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .compression_threads(0)
            .profile(match profile {
                McapProfile::Poise => "",
                McapProfile::Ros2 { .. } => "ros2",
            })
            .create(w)
            .map_err(err)?;
        let mut by_topic = Vec::new();
        let channels = match profile {
            McapProfile::Poise => {
                let meta = BTreeMap::new();
                let mut channel =
                    |topic: &str, name: &str, schema: Value| -> Result<u16, McapError> {
                        let id = writer
                            .add_schema(name, "jsonschema", schema.to_string().as_bytes())
                            .map_err(err)?;
                        let ch = writer.add_channel(id, topic, "json", &meta).map_err(err)?;
                        by_topic.push((topic.to_string(), ch));
                        Ok(ch)
                    };
                Channels::Poise {
                    state: channel(STATE_TOPIC, "poise.StateSample", state_schema())?,
                    gains: channel(GAINS_TOPIC, "poise.GainSet", gains_schema())?,
                    stats: channel(STATS_TOPIC, "poise.LoopStats", stats_schema())?,
                }
            }
            McapProfile::Ros2 { namespace } => {
                use poise_ros2_msgs::msg::{Gains, Imu, JointState, Odometry, State, Stats};
                use poise_ros2_msgs::{Message, Topic, offered_qos_yaml};
                fn channel<W: Write + Seek, M: Message>(
                    writer: &mut mcap::Writer<W>,
                    by_topic: &mut Vec<(String, u16)>,
                    namespace: &str,
                    t: Topic,
                ) -> Result<u16, McapError> {
                    let id = writer
                        .add_schema(&M::ros_name(), "ros2msg", M::ros2msg_schema().as_bytes())
                        .map_err(err)?;
                    let topic = poise_ros2_msgs::full_name(namespace, t.name);
                    let meta = BTreeMap::from([(
                        "offered_qos_profiles".to_string(),
                        offered_qos_yaml(t.qos),
                    )]);
                    let ch = writer.add_channel(id, &topic, "cdr", &meta).map_err(err)?;
                    by_topic.push((topic, ch));
                    Ok(ch)
                }
                let (w, b, ns) = (&mut writer, &mut by_topic, namespace.as_str());
                Channels::Ros2 {
                    joint_states: channel::<W, JointState>(
                        w,
                        b,
                        ns,
                        poise_ros2_msgs::JOINT_STATES,
                    )?,
                    imu: channel::<W, Imu>(w, b, ns, poise_ros2_msgs::IMU)?,
                    odom: channel::<W, Odometry>(w, b, ns, poise_ros2_msgs::ODOM)?,
                    state: channel::<W, State>(w, b, ns, poise_ros2_msgs::STATE)?,
                    gains: channel::<W, Gains>(w, b, ns, poise_ros2_msgs::GAINS)?,
                    stats: channel::<W, Stats>(w, b, ns, poise_ros2_msgs::STATS)?,
                    // The recorder does not know the loop's rate when it opens a file: the
                    // variances are the filter's at the default 100 Hz.
                    conv: Box::new(poise_ros2_msgs::convert::Converter::balboa(
                        poise_control::DT_S,
                    )?),
                }
            }
        };
        Ok(McapOut {
            writer,
            channels,
            by_topic,
            seq: 0,
        })
    }

    fn put_bytes(&mut self, channel_id: u16, time_ns: u64, data: &[u8]) -> Result<(), McapError> {
        self.seq = self.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.seq,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(err)
    }

    fn put_cdr<M: serde::Serialize>(
        &mut self,
        channel_id: u16,
        time_ns: u64,
        m: &M,
    ) -> Result<(), McapError> {
        let bytes = poise_ros2_msgs::cdr::to_vec(m).map_err(|source| McapError::Cdr {
            what: format!("a message on channel {channel_id}"),
            source,
        })?;
        self.put_bytes(channel_id, time_ns, &bytes)
    }

    fn put(&mut self, channel_id: u16, time_ns: u64, v: &Value) -> Result<(), McapError> {
        self.put_bytes(channel_id, time_ns, v.to_string().as_bytes())
    }

    /// Write one sample, at its sample time.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn state(&mut self, s: &StateSample) -> Result<(), McapError> {
        use poise_ros2_msgs::convert;
        match &self.channels {
            Channels::Poise { state, .. } => self.put(*state, s.time_ns, &state_json(s)),
            Channels::Ros2 {
                joint_states,
                imu,
                odom,
                state,
                conv,
                ..
            } => {
                let (j, i, o, st) = (*joint_states, *imu, *odom, *state);
                let (js, im, od) = (conv.joint_state(s), conv.imu(s), conv.odometry(s));
                self.put_cdr(j, s.time_ns, &js)?;
                self.put_cdr(i, s.time_ns, &im)?;
                self.put_cdr(o, s.time_ns, &od)?;
                self.put_cdr(st, s.time_ns, &convert::state(s))
            }
        }
    }

    /// A gain set, stamped with the sample time of the tick it took effect at.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn gains(&mut self, g: &GainSet, time_ns: u64) -> Result<(), McapError> {
        match &self.channels {
            Channels::Poise { gains, .. } => self.put(*gains, time_ns, &gains_json(g)),
            Channels::Ros2 { gains, .. } => {
                let id = *gains;
                self.put_cdr(id, time_ns, &poise_ros2_msgs::convert::gains(g, time_ns))
            }
        }
    }

    /// Write one statistics message, at its publication time.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn stats(&mut self, s: &LoopStats) -> Result<(), McapError> {
        match &self.channels {
            Channels::Poise { stats, .. } => self.put(*stats, s.time_ns, &stats_json(s)),
            Channels::Ros2 { stats, .. } => {
                let id = *stats;
                self.put_cdr(id, s.time_ns, &poise_ros2_msgs::convert::stats(s))
            }
        }
    }

    /// Write a message read from another poise MCAP file, on our channel of its topic
    /// (other topics are skipped).
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn copy(&mut self, topic: &str, log_time: u64, data: &[u8]) -> Result<(), McapError> {
        match self.by_topic.iter().find(|(t, _)| t == topic) {
            Some(&(_, id)) => self.put_bytes(id, log_time, data),
            None => Ok(()),
        }
    }

    /// End the current chunk and flush it to the writer.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn flush(&mut self) -> Result<(), McapError> {
        self.writer.flush().map_err(err)
    }

    /// Write the summary and footer: the file is complete.
    ///
    /// # Errors
    /// [`McapError::Write`] when the writer fails.
    pub fn finish(mut self) -> Result<W, McapError> {
        self.writer.finish().map_err(err)?;
        Ok(self.writer.into_inner())
    }
}

/// A gain set as a recording knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct GainInfo {
    /// The gain set's id.
    pub gain_id: u64,
    /// The tick it took effect at.
    pub applied_tick: u64,
    /// Who set it (`config`, `cli`, …; empty when the file does not say).
    pub source: String,
    /// The controller plugin (empty when the file does not say).
    pub controller: String,
    /// K, then the controller's extra parameters.
    pub values: Vec<f64>,
}

/// What an MCAP recording holds.
pub struct McapRecording {
    /// Every `/poise/state` sample, in file order.
    pub samples: Vec<StateSample>,
    /// Every state message carried the raw measurement.
    pub has_raw: bool,
    /// Every `/poise/gains` message, in file order.
    pub gains: Vec<GainInfo>,
    /// How many `/poise/stats` messages there are.
    pub stats: usize,
    /// (topic, schema name, schema encoding, message encoding) per channel seen.
    pub channels: Vec<(String, String, String, String)>,
    /// Why the file was read only in part: it has no summary (the recorder was killed,
    /// or the power cut, before it closed the file) and its records end early or torn.
    /// The messages before the torn record are kept; what is lost is at most the chunk
    /// being written (the recorder ends a chunk every second).
    pub torn: Option<String>,
}

fn bad(what: &str, problem: FieldProblem) -> McapError {
    McapError::Field {
        what: what.to_string(),
        problem,
    }
}
fn field<'a>(v: &'a Value, key: &str, what: &str) -> Result<&'a Value, McapError> {
    v.get(key)
        .ok_or_else(|| bad(what, FieldProblem::Missing(key.to_string())))
}
fn f64_of(v: &Value, key: &str, what: &str) -> Result<f64, McapError> {
    let x = field(v, key, what)?;
    if x.is_null() {
        return Ok(f64::NAN);
    }
    x.as_f64().ok_or_else(|| {
        bad(
            what,
            FieldProblem::NotANumber {
                key: key.to_string(),
                value: x.clone(),
            },
        )
    })
}
fn u64_of(v: &Value, key: &str, what: &str) -> Result<u64, McapError> {
    let x = field(v, key, what)?;
    x.as_u64().ok_or_else(|| {
        bad(
            what,
            FieldProblem::NotUnsigned {
                key: key.to_string(),
                value: x.clone(),
            },
        )
    })
}
fn i64_of(v: &Value, key: &str, what: &str) -> Result<i64, McapError> {
    let x = field(v, key, what)?;
    x.as_i64().ok_or_else(|| {
        bad(
            what,
            FieldProblem::NotAnInteger {
                key: key.to_string(),
                value: x.clone(),
            },
        )
    })
}
fn u32_of(v: &Value, key: &str, what: &str) -> Result<u32, McapError> {
    u32::try_from(u64_of(v, key, what)?)
        .map_err(|_| bad(what, FieldProblem::ExceedsU32(key.to_string())))
}

/// The raw measurement's fields of a `/poise/state` message (absent in files written
/// before them).
pub const RAW_FIELDS: [&str; 6] = [
    "enc_left_counts",
    "enc_right_counts",
    "gyro_radps",
    "accel_x_lsb",
    "accel_z_lsb",
    "board_time_us",
];

/// The controller's report in a `/poise/state` message (absent in files written before
/// it; null when the controller did not report): read as NaN either way.
pub const REPORT_FIELDS: [&str; 2] = ["u_fb_v", "x_int"];

/// A field that may be absent (an older file) or null: NaN.
fn f64_or_nan(v: &Value, key: &str, what: &str) -> Result<f64, McapError> {
    match v.get(key) {
        None => Ok(f64::NAN),
        Some(_) => f64_of(v, key, what),
    }
}

/// True when a `/poise/state` message carries the raw measurement.
pub fn has_raw_fields(v: &Value) -> bool {
    v.get(RAW_FIELDS[0]).is_some()
}

fn int_in(v: &Value, key: &str, what: &str, lo: i64, hi: i64) -> Result<i64, McapError> {
    let x = i64_of(v, key, what)?;
    if (lo..=hi).contains(&x) {
        Ok(x)
    } else {
        Err(bad(
            what,
            FieldProblem::OutOfRange {
                key: key.to_string(),
                value: x,
                lo,
                hi,
            },
        ))
    }
}

/// A sample from a `/poise/state` message; `what` names the message in errors. The raw
/// measurement's fields are read when the message has them ([`has_raw_fields`]), else left
/// zero.
///
/// # Errors
/// [`McapError::Field`] for a missing or mistyped field.
pub fn state_from_json(v: &Value, what: &str) -> Result<StateSample, McapError> {
    let (i32_lo, i32_hi) = (i32::MIN as i64, i32::MAX as i64);
    let (i16_lo, i16_hi) = (i16::MIN as i64, i16::MAX as i64);
    let raw = has_raw_fields(v);
    Ok(StateSample {
        enc_counts: if raw {
            [
                int_in(v, "enc_left_counts", what, i32_lo, i32_hi)? as i32,
                int_in(v, "enc_right_counts", what, i32_lo, i32_hi)? as i32,
            ]
        } else {
            [0; 2]
        },
        gyro_radps: if raw {
            f64_of(v, "gyro_radps", what)?
        } else {
            0.0
        },
        accel_lsb: if raw {
            [
                int_in(v, "accel_x_lsb", what, i16_lo, i16_hi)? as i16,
                int_in(v, "accel_z_lsb", what, i16_lo, i16_hi)? as i16,
            ]
        } else {
            [0; 2]
        },
        board_time_us: if raw {
            u32_of(v, "board_time_us", what)?
        } else {
            0
        },
        tick: u64_of(v, "tick", what)?,
        time_ns: u64_of(v, "time_ns", what)?,
        x: [
            f64_of(v, "phi_rad", what)?,
            f64_of(v, "theta_rad", what)?,
            f64_of(v, "phi_dot_radps", what)?,
            f64_of(v, "theta_dot_radps", what)?,
        ],
        x_true: [
            f64_of(v, "phi_true_rad", what)?,
            f64_of(v, "theta_true_rad", what)?,
            f64_of(v, "phi_dot_true_radps", what)?,
            f64_of(v, "theta_dot_true_radps", what)?,
        ],
        r_rad: f64_of(v, "r_rad", what)?,
        u_v: f64_of(v, "u_v", what)?,
        u_raw_v: f64_of(v, "u_raw_v", what)?,
        excitation_v: f64_of(v, "excitation_v", what)?,
        gain_id: u64_of(v, "gain_id", what)?,
        controller_id: u32_of(v, "controller_id", what)?,
        flags: u32_of(v, "flags", what)?,
        wake_latency_ns: i64_of(v, "wake_latency_ns", what)?,
        compute_ns: u32_of(v, "compute_ns", what)?,
        _pad0: 0,
        u_fb_v: f64_or_nan(v, "u_fb_v", what)?,
        x_int: f64_or_nan(v, "x_int", what)?,
    })
}

fn gains_from_json(v: &Value, what: &str) -> Result<GainInfo, McapError> {
    let values = field(v, "values", what)?
        .as_array()
        .ok_or_else(|| bad(what, FieldProblem::ValuesNotAnArray))?
        .iter()
        .map(|x| {
            x.as_f64()
                .ok_or_else(|| bad(what, FieldProblem::GainNotANumber(x.clone())))
        })
        .collect::<Result<Vec<f64>, McapError>>()?;
    let text = |k: &str| v.get(k).and_then(Value::as_str).unwrap_or("").to_string();
    Ok(GainInfo {
        gain_id: u64_of(v, "gain_id", what)?,
        applied_tick: u64_of(v, "applied_tick", what)?,
        source: text("source"),
        controller: text("controller"),
        values,
    })
}

/// `f` on a file that may be torn: the mcap crate's reader can panic on one (an
/// overflow in `sans_io::linear_reader`, mcap 0.26), which must not end a recording or
/// a report; a panic is a torn record here.
pub(crate) fn torn_safe<T>(f: impl FnOnce() -> T) -> Option<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok()
}

/// Read an MCAP recording written by `poise record` (messages in file order).
///
/// A file without a summary (not closed: the recorder was killed, or the power cut) is
/// read up to its first torn record: every message of its complete chunks is kept and
/// [`McapRecording::torn`] says where it stopped; it may then hold no sample at all. A
/// record that fails in a file *with* a summary is damage, and an error.
///
/// # Errors
/// A [`McapError`] naming the file and the message.
pub fn parse(bytes: &[u8], name: &str) -> Result<McapRecording, McapError> {
    let mut rec = McapRecording {
        samples: Vec::new(),
        has_raw: true,
        gains: Vec::new(),
        stats: 0,
        channels: Vec::new(),
        torn: None,
    };
    // Torn only if it is an MCAP file at all, and one that was never closed.
    let strict = !bytes.starts_with(b"\x89MCAP0\r\n")
        || torn_safe(|| matches!(mcap::Summary::read(bytes), Ok(Some(_)))).unwrap_or(false);
    let mut stream = match mcap::MessageStream::new(bytes) {
        Ok(s) => s,
        Err(source) if !strict => {
            rec.torn = Some(format!("no summary, and its header is torn ({source})"));
            return Ok(rec);
        }
        Err(source) => {
            return Err(McapError::Open {
                file: name.to_string(),
                source,
            });
        }
    };
    for i in 0.. {
        let next = match torn_safe(|| stream.next()) {
            Some(Some(m)) => m,
            Some(None) => break,
            None if !strict => {
                rec.torn = Some(format!("no summary, and message {i} is torn"));
                break;
            }
            None => {
                return Err(McapError::Panicked {
                    file: name.to_string(),
                    index: i,
                });
            }
        };
        let m = match next {
            Ok(m) => m,
            Err(source) if !strict => {
                rec.torn = Some(format!("no summary, and message {i} is torn ({source})"));
                break;
            }
            Err(source) => {
                return Err(McapError::Message {
                    file: name.to_string(),
                    index: i,
                    source,
                });
            }
        };
        let ch = &m.channel;
        if !rec.channels.iter().any(|c| c.0 == ch.topic) {
            let (sname, senc) = ch
                .schema
                .as_ref()
                .map_or((String::new(), String::new()), |s| {
                    (s.name.clone(), s.encoding.clone())
                });
            rec.channels
                .push((ch.topic.clone(), sname, senc, ch.message_encoding.clone()));
        }
        if ch.message_encoding == "cdr" {
            // A ROS 2 bag (`--format ros2`): poise's own messages carry every field.
            use poise_ros2_msgs::{cdr, msg};
            let what = format!("{name}: {} message {i}", ch.topic);
            let cdr_err = |source| McapError::Cdr {
                what: what.clone(),
                source,
            };
            match ch.schema.as_ref().map_or("", |s| s.name.as_str()) {
                "poise_msgs/msg/State" => {
                    let st: msg::State = cdr::from_slice(&m.data).map_err(cdr_err)?;
                    rec.samples
                        .push(poise_ros2_msgs::convert::state_sample(&st));
                }
                "poise_msgs/msg/Gains" => {
                    let g: msg::Gains = cdr::from_slice(&m.data).map_err(cdr_err)?;
                    rec.gains.push(GainInfo {
                        gain_id: g.gain_id,
                        applied_tick: g.applied_tick,
                        source: g.source,
                        controller: g.controller,
                        values: g.values,
                    });
                }
                "poise_msgs/msg/Stats" => rec.stats += 1,
                _ => {}
            }
            continue;
        }
        if ch.message_encoding != "json" {
            continue;
        }
        let what = format!("{name}: {} message {i}", ch.topic);
        let v: Value = serde_json::from_slice(&m.data).map_err(|source| McapError::Json {
            what: what.clone(),
            source,
        })?;
        match ch.topic.as_str() {
            STATE_TOPIC => {
                rec.has_raw &= has_raw_fields(&v);
                rec.samples.push(state_from_json(&v, &what)?)
            }
            GAINS_TOPIC => rec.gains.push(gains_from_json(&v, &what)?),
            STATS_TOPIC => rec.stats += 1,
            _ => {}
        }
    }
    if !strict && rec.torn.is_none() {
        // Killed between two chunks: every record whole, but no summary.
        rec.torn = Some("no summary (the file was never closed)".into());
    }
    if rec.samples.is_empty() && rec.torn.is_none() {
        return Err(McapError::NoState {
            file: name.to_string(),
        });
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use poise_ipc::GainSource;

    #[test]
    fn a_written_file_reads_back_with_its_schemas() {
        for c in [Compression::None, Compression::Zstd, Compression::Lz4] {
            reads_back(c);
        }
    }

    fn reads_back(c: Compression) {
        let mut out = McapOut::with_compression(std::io::Cursor::new(Vec::new()), c).unwrap();
        let samples: Vec<StateSample> = (0..5)
            .map(|t| StateSample {
                tick: t,
                time_ns: t * 10_000_000,
                x: [0.1 * t as f64, 1.0 / 3.0, -2.5, 1e-300],
                r_rad: 0.5,
                u_v: -1.25,
                u_raw_v: f64::NAN,
                gain_id: 1 + t / 3,
                enc_counts: [i32::MIN + t as i32, 161 * t as i32],
                gyro_radps: -1.0 / 7.0,
                accel_lsb: [i16::MIN, 16_393],
                board_time_us: u32::MAX - t as u32,
                u_fb_v: -1.0 / 3.0 + t as f64,
                x_int: if t == 2 { f64::NAN } else { 1e-3 * t as f64 },
                ..StateSample::default()
            })
            .collect();
        let g = GainSet::new(2, 3, GainSource::Cli, "lqr", &[-0.25, -5.3, -0.09, -0.46]).unwrap();
        for s in &samples {
            out.state(s).unwrap();
            if s.tick == 3 {
                out.gains(&g, s.time_ns).unwrap();
            }
        }
        out.stats(&LoopStats::default()).unwrap();
        let bytes = out.finish().unwrap().into_inner();
        let rec = parse(&bytes, "t.mcap").unwrap();
        assert_eq!(rec.samples.len(), 5);
        for (a, b) in rec.samples.iter().zip(&samples) {
            assert_eq!(a.x, b.x);
            assert!(a.u_raw_v.is_nan() && a.x_true[0].is_nan());
            assert_eq!((a.tick, a.gain_id, a.u_v), (b.tick, b.gain_id, b.u_v));
            assert_eq!(
                (a.enc_counts, a.accel_lsb, a.board_time_us),
                (b.enc_counts, b.accel_lsb, b.board_time_us)
            );
            assert_eq!(a.gyro_radps.to_bits(), b.gyro_radps.to_bits());
            assert_eq!(a.u_fb_v.to_bits(), b.u_fb_v.to_bits());
            assert_eq!(a.x_int.is_nan(), b.x_int.is_nan());
            if b.x_int.is_finite() {
                assert_eq!(a.x_int.to_bits(), b.x_int.to_bits());
            }
        }
        assert!(rec.has_raw);
        assert_eq!(rec.gains.len(), 1);
        assert_eq!(rec.gains[0].values, vec![-0.25, -5.3, -0.09, -0.46]);
        assert_eq!(rec.gains[0].source, "cli");
        assert_eq!(rec.stats, 1);
        let names: Vec<_> = rec.channels.iter().map(|c| c.1.as_str()).collect();
        assert_eq!(
            names,
            ["poise.StateSample", "poise.GainSet", "poise.LoopStats"]
        );
        assert!(
            rec.channels
                .iter()
                .all(|c| c.2 == "jsonschema" && c.3 == "json")
        );
        let e = parse(b"not an mcap", "x.mcap").err().unwrap().to_string();
        assert!(e.starts_with("x.mcap: "), "{e}");
    }

    #[test]
    fn state_messages_without_the_raw_fields_still_read() {
        let mut v = state_json(&StateSample {
            tick: 3,
            enc_counts: [5, 6],
            ..StateSample::default()
        });
        let s = state_from_json(&v, "m").unwrap();
        assert_eq!(s.enc_counts, [5, 6]);
        for f in RAW_FIELDS {
            v.as_object_mut().unwrap().remove(f);
        }
        assert!(!has_raw_fields(&v));
        let s = state_from_json(&v, "m").unwrap();
        assert_eq!((s.tick, s.enc_counts, s.board_time_us), (3, [0, 0], 0));
        // Nor the controller's report (a file of before it): NaN.
        let mut v = state_json(&StateSample {
            tick: 4,
            u_fb_v: 1.5,
            x_int: -0.25,
            ..StateSample::default()
        });
        let s = state_from_json(&v, "m").unwrap();
        assert_eq!((s.u_fb_v, s.x_int), (1.5, -0.25));
        for f in REPORT_FIELDS {
            v.as_object_mut().unwrap().remove(f);
        }
        let s = state_from_json(&v, "m").unwrap();
        assert!(s.u_fb_v.is_nan() && s.x_int.is_nan(), "{s:?}");
        assert_eq!(s.tick, 4);
        // Every raw field is in the schema, with its unit.
        let schema = state_schema();
        for f in RAW_FIELDS {
            let d = schema["properties"][f]["description"].as_str().unwrap();
            assert!(d.contains('['), "{f}: {d}");
        }
        let mut v = state_json(&StateSample::default());
        v["accel_x_lsb"] = json!(40_000);
        let e = state_from_json(&v, "m").unwrap_err().to_string();
        assert_eq!(
            e,
            "m: field \"accel_x_lsb\" = 40000 is outside [-32768, 32767]"
        );
    }
}
