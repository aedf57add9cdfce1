//! The message types, each with its ROS 2 names and its `.msg` definition.
//!
//! The standard ones (`builtin_interfaces`, `std_msgs`, `geometry_msgs`, `sensor_msgs`,
//! `nav_msgs`) are written out here field for field as ROS 2 Jazzy defines them, comments
//! left out; poise's own are read from `ros2/poise_msgs/msg/*.msg`, the package `colcon
//! build` turns into the C++ and Python types. The field order is the CDR order: a struct
//! here that disagreed with its `.msg` would be read wrongly by every ROS 2 node, which is
//! what `tests::every_message_decodes_by_its_definition` checks.

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A ROS 2 message type: its package, name and definition.
pub trait Message: Serialize {
    /// The package (`sensor_msgs`).
    const PACKAGE: &'static str;
    /// The type's name (`JointState`).
    const NAME: &'static str;
    /// Its `.msg` text.
    const DEFINITION: &'static str;
    /// Every type it nests, at any depth, each once: `(pkg/Name, .msg text)`.
    const NESTED: &'static [(&'static str, &'static str)];

    /// The ROS 2 name, `pkg/msg/Name`.
    fn ros_name() -> String {
        format!("{}/msg/{}", Self::PACKAGE, Self::NAME)
    }

    /// The DDS type name ROS 2 uses, `pkg::msg::dds_::Name_`.
    fn dds_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }

    /// The complete definition as a ROS 2 bag stores it (schema encoding `ros2msg`): the
    /// type's own text, then each nested type after a line of 80 `=` and `MSG: pkg/Name`.
    fn ros2msg_schema() -> String {
        let mut s = Self::DEFINITION.trim_end().to_string();
        s.push('\n');
        for (name, text) in Self::NESTED {
            s.push_str(&"=".repeat(80));
            s.push_str("\nMSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(text.trim_end());
            s.push('\n');
        }
        s
    }
}

const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const VECTOR3_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const POINT_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_MSG: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const POSE_MSG: &str = "Point position\nQuaternion orientation\n";
const POSE_COV_MSG: &str = "Pose pose\nfloat64[36] covariance\n";
const TWIST_MSG: &str = "Vector3  linear\nVector3  angular\n";
const TWIST_COV_MSG: &str = "Twist twist\nfloat64[36] covariance\n";
const TWIST_STAMPED_MSG: &str = "std_msgs/Header header\nTwist twist\n";
const JOINT_STATE_MSG: &str = "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";
const IMU_MSG: &str = "std_msgs/Header header\n\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n";
const ODOMETRY_MSG: &str = "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n";

/// `poise_msgs/msg/State`, as the repository's package defines it.
pub const STATE_MSG: &str = include_str!("../../../ros2/poise_msgs/msg/State.msg");
/// `poise_msgs/msg/Gains`.
pub const GAINS_MSG: &str = include_str!("../../../ros2/poise_msgs/msg/Gains.msg");
/// `poise_msgs/msg/LoopWindow`.
pub const LOOP_WINDOW_MSG: &str = include_str!("../../../ros2/poise_msgs/msg/LoopWindow.msg");
/// `poise_msgs/msg/Stats`.
pub const STATS_MSG: &str = include_str!("../../../ros2/poise_msgs/msg/Stats.msg");

const HEADER_NESTED: [(&str, &str); 2] = [
    ("std_msgs/Header", HEADER_MSG),
    ("builtin_interfaces/Time", TIME_MSG),
];

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second, 0..1e9.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds of a clock (poise's `time_ns`, CLOCK_MONOTONIC). Past 2³¹ s the
    /// seconds saturate.
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Back to nanoseconds (a negative time is 0).
    pub fn to_ns(self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// When the data were taken.
    pub stamp: Time,
    /// The frame they are in (REP-105).
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x \[m\].
    pub x: f64,
    /// y \[m\].
    pub y: f64,
    /// z \[m\].
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// A rotation by `pitch_rad` about y (REP-103: positive tips the x axis down, i.e.
    /// the top of a robot whose x points forward leans forward).
    pub fn from_pitch(pitch_rad: f64) -> Quaternion {
        Quaternion {
            x: 0.0,
            y: (0.5 * pitch_rad).sin(),
            z: 0.0,
            w: (0.5 * pitch_rad).cos(),
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position \[m\].
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// A 6 × 6 covariance, row-major (x, y, z, rotation about x, y, z): `float64[36]`.
/// Serde's arrays stop at 32, so this one is written out as the fixed CDR array it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance6(pub [f64; 36]);

impl Default for Covariance6 {
    fn default() -> Self {
        Covariance6([0.0; 36])
    }
}

impl Covariance6 {
    /// A diagonal covariance.
    pub fn diagonal(d: [f64; 6]) -> Covariance6 {
        let mut c = [0.0; 36];
        for i in 0..6 {
            c[i * 7] = d[i];
        }
        Covariance6(c)
    }
}

impl Serialize for Covariance6 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance6 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Covariance6;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 numbers")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance6, A::Error> {
                let mut c = [0.0; 36];
                for (i, slot) in c.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance6(c))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance.
    pub covariance: Covariance6,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity \[m/s\].
    pub linear: Vector3,
    /// Angular velocity \[rad/s\].
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Its covariance.
    pub covariance: Covariance6,
}

/// `geometry_msgs/msg/TwistStamped`: what Jazzy's diff_drive_controller takes as
/// `cmd_vel`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The command.
    pub twist: Twist,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions \[rad\].
    pub position: Vec<f64>,
    /// Velocities \[rad/s\].
    pub velocity: Vec<f64>,
    /// Efforts (here the motor voltage \[V\]).
    pub effort: Vec<f64>,
}

/// `sensor_msgs/msg/Imu`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation.
    pub orientation: Quaternion,
    /// Its covariance (about x, y, z), row-major.
    pub orientation_covariance: [f64; 9],
    /// Angular velocity \[rad/s\].
    pub angular_velocity: Vector3,
    /// Its covariance.
    pub angular_velocity_covariance: [f64; 9],
    /// Linear acceleration \[m/s²\].
    pub linear_acceleration: Vector3,
    /// Its covariance.
    pub linear_acceleration_covariance: [f64; 9],
}

/// `nav_msgs/msg/Odometry`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame (`odom`).
    pub header: Header,
    /// The twist's frame (`base_link`).
    pub child_frame_id: String,
    /// Pose in `odom`.
    pub pose: PoseWithCovariance,
    /// Twist in `base_link`.
    pub twist: TwistWithCovariance,
}

/// `poise_msgs/msg/State`: every field of a [`poise_ipc::StateSample`] (its padding
/// aside), after a header.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)] // The fields are StateSample's, documented there and in State.msg.
pub struct State {
    pub header: Header,
    pub tick: u64,
    pub time_ns: u64,
    pub x: [f64; 4],
    pub x_true: [f64; 4],
    pub r_rad: f64,
    pub u_v: f64,
    pub u_raw_v: f64,
    pub gain_id: u64,
    pub controller_id: u32,
    pub flags: u32,
    pub wake_latency_ns: i64,
    pub compute_ns: u32,
    pub excitation_v: f64,
    pub enc_counts: [i32; 2],
    pub gyro_radps: f64,
    pub accel_lsb: [i16; 2],
    pub board_time_us: u32,
    pub u_fb_v: f64,
    pub x_int: f64,
}

/// `poise_msgs/msg/Gains`: a [`poise_ipc::GainSet`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Gains {
    pub header: Header,
    pub gain_id: u64,
    pub applied_tick: u64,
    pub source: String,
    pub controller: String,
    pub values: Vec<f64>,
}

/// `poise_msgs/msg/LoopWindow`: a [`poise_ipc::LoopWindow`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct LoopWindow {
    pub ticks: u64,
    pub overruns: u64,
    pub latency_p50_ns: i64,
    pub latency_p99_ns: i64,
    pub latency_max_ns: i64,
    pub compute_max_ns: u64,
    pub histogram: [u64; 32],
}

/// `poise_msgs/msg/Stats`: a [`poise_ipc::LoopStats`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Stats {
    pub header: Header,
    pub tick: u64,
    pub time_ns: u64,
    pub period_ns: u64,
    pub window: LoopWindow,
    pub total: LoopWindow,
}

macro_rules! message {
    ($t:ty, $pkg:literal, $name:literal, $def:expr, [$($nested:expr),* $(,)?]) => {
        impl Message for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
            const DEFINITION: &'static str = $def;
            const NESTED: &'static [(&'static str, &'static str)] = &[$($nested),*];
        }
    };
}

message!(Time, "builtin_interfaces", "Time", TIME_MSG, []);
message!(
    Header,
    "std_msgs",
    "Header",
    HEADER_MSG,
    [("builtin_interfaces/Time", TIME_MSG)]
);
message!(
    TwistStamped,
    "geometry_msgs",
    "TwistStamped",
    TWIST_STAMPED_MSG,
    [
        HEADER_NESTED[0],
        HEADER_NESTED[1],
        ("geometry_msgs/Twist", TWIST_MSG),
        ("geometry_msgs/Vector3", VECTOR3_MSG),
    ]
);
message!(
    Twist,
    "geometry_msgs",
    "Twist",
    TWIST_MSG,
    [("geometry_msgs/Vector3", VECTOR3_MSG)]
);
message!(
    JointState,
    "sensor_msgs",
    "JointState",
    JOINT_STATE_MSG,
    [HEADER_NESTED[0], HEADER_NESTED[1]]
);
message!(
    Imu,
    "sensor_msgs",
    "Imu",
    IMU_MSG,
    [
        HEADER_NESTED[0],
        HEADER_NESTED[1],
        ("geometry_msgs/Quaternion", QUATERNION_MSG),
        ("geometry_msgs/Vector3", VECTOR3_MSG),
    ]
);
message!(
    Odometry,
    "nav_msgs",
    "Odometry",
    ODOMETRY_MSG,
    [
        HEADER_NESTED[0],
        HEADER_NESTED[1],
        ("geometry_msgs/PoseWithCovariance", POSE_COV_MSG),
        ("geometry_msgs/Pose", POSE_MSG),
        ("geometry_msgs/Point", POINT_MSG),
        ("geometry_msgs/Quaternion", QUATERNION_MSG),
        ("geometry_msgs/TwistWithCovariance", TWIST_COV_MSG),
        ("geometry_msgs/Twist", TWIST_MSG),
        ("geometry_msgs/Vector3", VECTOR3_MSG),
    ]
);
message!(
    State,
    "poise_msgs",
    "State",
    STATE_MSG,
    [HEADER_NESTED[0], HEADER_NESTED[1]]
);
message!(
    Gains,
    "poise_msgs",
    "Gains",
    GAINS_MSG,
    [HEADER_NESTED[0], HEADER_NESTED[1]]
);
message!(
    Stats,
    "poise_msgs",
    "Stats",
    STATS_MSG,
    [
        HEADER_NESTED[0],
        HEADER_NESTED[1],
        ("poise_msgs/LoopWindow", LOOP_WINDOW_MSG),
    ]
);
