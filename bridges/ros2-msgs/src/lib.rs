//! `poise_ros2_msgs`: poise's samples as ROS 2 messages, for the DDS bridge (`poise ros2`)
//! and for ROS 2 bags (`poise record --format ros2`), so a live topic and a recording
//! carry the same bytes. It holds the message types ([`msg`]) with their ROS 2 names and
//! complete `.msg` definitions, the conversion from the daemon's payloads ([`convert`]),
//! and CDR with its encapsulation header ([`cdr`]). It links no DDS: `poise` itself uses
//! it for bags without growing by a middleware.
//!
//! ```
//! use poise_ipc::StateSample;
//! use poise_ros2_msgs::{Message, cdr, convert::Converter, msg::JointState};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let conv = Converter::balboa(0.01)?;
//! let s = StateSample { time_ns: 1_500_000_000, enc_counts: [161, -161], ..Default::default() };
//! let js = conv.joint_state(&s);
//! assert_eq!(js.name, ["left_wheel_joint", "right_wheel_joint"]);
//! assert_eq!(js.position, [1.0, -1.0]); // rad
//! assert_eq!((js.header.stamp.sec, js.header.stamp.nanosec), (1, 500_000_000));
//!
//! // What goes on the wire, and what a ROS 2 node calls it.
//! let bytes = cdr::to_vec(&js)?;
//! assert_eq!(&bytes[..4], &cdr::CDR_LE);
//! assert_eq!(JointState::dds_name(), "sensor_msgs::msg::dds_::JointState_");
//! assert_eq!(cdr::from_slice::<JointState>(&bytes)?, js);
//! # Ok(())
//! # }
//! ```
//!
//! The topics both use, under the namespace `/poise/<instance>`: [`TOPICS`].

#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod cdr;
pub mod convert;
pub mod msg;

pub use msg::Message;

/// A topic of the bridge and of a ROS 2 bag: its name under the namespace, and its type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// The name under the namespace (`joint_states`).
    pub name: &'static str,
    /// `pkg/msg/Type`.
    pub ros_type: &'static str,
    /// Sensor data (best effort, keep last 5) or state (reliable, transient local).
    pub qos: TopicQos,
}

/// The two QoS profiles poise offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicQos {
    /// ROS's `sensor_data`: best effort, volatile, keep last 5. Every tick.
    SensorData,
    /// Reliable, transient local, keep last 1: a late subscriber gets the current value.
    Latched,
}

/// `joint_states`.
pub const JOINT_STATES: Topic = Topic {
    name: "joint_states",
    ros_type: "sensor_msgs/msg/JointState",
    qos: TopicQos::SensorData,
};
/// `imu/data`.
pub const IMU: Topic = Topic {
    name: "imu/data",
    ros_type: "sensor_msgs/msg/Imu",
    qos: TopicQos::SensorData,
};
/// `odom`.
pub const ODOM: Topic = Topic {
    name: "odom",
    ros_type: "nav_msgs/msg/Odometry",
    qos: TopicQos::SensorData,
};
/// `poise/state`.
pub const STATE: Topic = Topic {
    name: "poise/state",
    ros_type: "poise_msgs/msg/State",
    qos: TopicQos::SensorData,
};
/// `poise/gains`.
pub const GAINS: Topic = Topic {
    name: "poise/gains",
    ros_type: "poise_msgs/msg/Gains",
    qos: TopicQos::Latched,
};
/// `poise/stats`.
pub const STATS: Topic = Topic {
    name: "poise/stats",
    ros_type: "poise_msgs/msg/Stats",
    qos: TopicQos::Latched,
};
/// Every topic poise publishes, in this order.
pub const TOPICS: [Topic; 6] = [JOINT_STATES, IMU, ODOM, STATE, GAINS, STATS];

/// The namespace of an instance by default, `/poise/<instance>`, the instance's name made
/// a ROS 2 name: a character ROS 2 does not allow (`-`, `.`) becomes `_`, runs of `_`
/// become one, and a leading digit gets a `_` before it.
///
/// ```
/// assert_eq!(poise_ros2_msgs::default_namespace("balboa-2"), "/poise/balboa_2");
/// assert_eq!(poise_ros2_msgs::default_namespace("7"), "/poise/_7");
/// ```
pub fn default_namespace(instance: &str) -> String {
    let mut name = String::new();
    for c in instance.chars() {
        let c = if c.is_ascii_alphanumeric() { c } else { '_' };
        if !(c == '_' && name.ends_with('_')) {
            name.push(c);
        }
    }
    if name.is_empty() || name.starts_with(|c: char| c.is_ascii_digit()) {
        name.insert(0, '_');
    }
    format!("/poise/{name}")
}

/// A topic's full name under `namespace` (`/poise/default/joint_states`).
pub fn full_name(namespace: &str, topic: &str) -> String {
    format!("{}/{topic}", namespace.trim_end_matches('/'))
}

/// The `offered_qos_profiles` a ROS 2 bag's channel carries (rosbag2's YAML) for `qos`.
pub fn offered_qos_yaml(qos: TopicQos) -> String {
    let (reliability, durability, depth) = match qos {
        TopicQos::SensorData => (2, 2, 5),
        TopicQos::Latched => (1, 1, 1),
    };
    // rosbag2's encoding: history 1 = keep last; reliability 1 reliable, 2 best effort;
    // durability 1 transient local, 2 volatile; liveliness 1 automatic; durations
    // {sec: 9223372036, nsec: 854775807} are "infinite".
    let inf = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false"
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::Converter;
    use crate::msg::*;
    use poise_ipc::{GainSet, GainSource, LoopStats, StateSample};
    use serde_json::{Value, json};

    /// The fields of a `.msg` text: (type, name), comments, blank lines and defaults off.
    fn fields(text: &str) -> Vec<(String, String)> {
        text.lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty())
            .map(|l| {
                let mut it = l.split_whitespace();
                let t = it.next().unwrap().to_string();
                let n = it.next().expect("a field name").to_string();
                (t, n)
            })
            .collect()
    }

    /// A plain-CDR reader driven by `.msg` definitions only: what any ROS 2 node does with
    /// our bytes.
    struct Reader<'a> {
        body: &'a [u8],
        at: usize,
        defs: Vec<(String, String)>,
    }

    impl Reader<'_> {
        fn align(&mut self, n: usize) {
            self.at = self.at.div_ceil(n) * n;
        }
        fn take(&mut self, n: usize) -> &[u8] {
            self.align(n.min(8));
            let s = &self.body[self.at..self.at + n];
            self.at += n;
            s
        }
        fn def(&self, pkg: &str, t: &str) -> (String, String) {
            let full = if t.contains('/') {
                t.to_string()
            } else {
                format!("{pkg}/{t}")
            };
            let text = self
                .defs
                .iter()
                .find(|(n, _)| *n == full)
                .unwrap_or_else(|| panic!("no definition of {full}"))
                .1
                .clone();
            (full.split('/').next().unwrap().to_string(), text)
        }
        fn primitive(&mut self, t: &str) -> Option<Value> {
            let b = |s: &[u8]| s.to_vec();
            Some(match t {
                "float64" => json!(f64::from_le_bytes(b(self.take(8)).try_into().unwrap())),
                "float32" => json!(f32::from_le_bytes(b(self.take(4)).try_into().unwrap())),
                "uint64" => json!(u64::from_le_bytes(b(self.take(8)).try_into().unwrap())),
                "int64" => json!(i64::from_le_bytes(b(self.take(8)).try_into().unwrap())),
                "uint32" => json!(u32::from_le_bytes(b(self.take(4)).try_into().unwrap())),
                "int32" => json!(i32::from_le_bytes(b(self.take(4)).try_into().unwrap())),
                "int16" => json!(i16::from_le_bytes(b(self.take(2)).try_into().unwrap())),
                "string" => {
                    let n = u32::from_le_bytes(b(self.take(4)).try_into().unwrap()) as usize;
                    let s = self.body[self.at..self.at + n].to_vec();
                    self.at += n;
                    assert_eq!(s.last(), Some(&0), "a CDR string ends in NUL");
                    json!(String::from_utf8(s[..n - 1].to_vec()).unwrap())
                }
                _ => return None,
            })
        }
        fn value(&mut self, pkg: &str, t: &str) -> Value {
            if let Some((elem, len)) = t.split_once('[') {
                let len = len.trim_end_matches(']');
                let n = if len.is_empty() {
                    u32::from_le_bytes(self.take(4).try_into().unwrap()) as usize
                } else {
                    len.parse().unwrap()
                };
                return Value::Array((0..n).map(|_| self.value(pkg, elem)).collect());
            }
            if let Some(v) = self.primitive(t) {
                return v;
            }
            let (pkg, text) = self.def(pkg, t);
            self.message(&pkg, &text)
        }
        fn message(&mut self, pkg: &str, text: &str) -> Value {
            let mut m = serde_json::Map::new();
            for (t, n) in fields(text) {
                let v = self.value(pkg, &t);
                m.insert(n, v);
            }
            Value::Object(m)
        }
    }

    fn decodes_by_definition<M: Message>(m: &M) {
        let bytes = cdr::to_vec(m).unwrap();
        let mut defs: Vec<(String, String)> = M::NESTED
            .iter()
            .map(|(n, t)| (n.to_string(), t.to_string()))
            .collect();
        defs.push((format!("{}/{}", M::PACKAGE, M::NAME), M::DEFINITION.into()));
        let mut r = Reader {
            body: &bytes[4..],
            at: 0,
            defs,
        };
        let read = r.message(M::PACKAGE, M::DEFINITION);
        assert_eq!(r.at, bytes.len() - 4, "{}: bytes left over", M::NAME);
        let ours = serde_json::to_value(m).unwrap();
        assert_eq!(read, ours, "{} read by its .msg", M::ros_name());
    }

    fn sample() -> StateSample {
        StateSample {
            tick: 7,
            time_ns: 12_345_678_901,
            x: [0.1, -0.02, 0.3, -0.4],
            x_true: [0.11, -0.021, 0.31, -0.41],
            r_rad: 0.5,
            u_v: -1.25,
            u_raw_v: -1.5,
            gain_id: 3,
            controller_id: 2,
            flags: 0b1001,
            wake_latency_ns: -1234,
            compute_ns: 5678,
            _pad0: 0,
            excitation_v: 0.125,
            enc_counts: [1610, -16100],
            gyro_radps: 0.0625,
            accel_lsb: [-300, 16000],
            board_time_us: 99,
            u_fb_v: -1.4,
            x_int: 0.01,
        }
    }

    #[test]
    fn every_message_decodes_by_its_definition() {
        let c = Converter::balboa(0.01).unwrap();
        let s = sample();
        decodes_by_definition(&c.joint_state(&s));
        decodes_by_definition(&c.imu(&s));
        decodes_by_definition(&c.odometry(&s));
        decodes_by_definition(&convert::state(&s));
        let g = GainSet::new(
            4,
            9,
            GainSource::Autotune,
            "lqr",
            &[-0.3, -5.3, -0.1, -0.4, 4.0],
        )
        .unwrap();
        decodes_by_definition(&convert::gains(&g, 77));
        let mut st = LoopStats {
            tick: 100,
            time_ns: 5,
            period_ns: 10_000_000,
            ..Default::default()
        };
        st.window.histogram[3] = 9;
        st.total.latency_p99_ns = 42;
        decodes_by_definition(&convert::stats(&st));
        decodes_by_definition(&TwistStamped {
            header: convert::header(1, "base_link"),
            twist: Twist {
                linear: Vector3 {
                    x: 0.2,
                    ..Default::default()
                },
                ..Default::default()
            },
        });
    }

    #[test]
    fn poise_msgs_have_every_field_of_the_payloads() {
        // Every StateSample field but its padding is a State field, by name.
        let s = serde_json::to_value(convert::state(&sample())).unwrap();
        let names: Vec<String> = fields(STATE_MSG).into_iter().map(|f| f.1).collect();
        for want in [
            "tick",
            "time_ns",
            "x",
            "x_true",
            "r_rad",
            "u_v",
            "u_raw_v",
            "gain_id",
            "controller_id",
            "flags",
            "wake_latency_ns",
            "compute_ns",
            "excitation_v",
            "enc_counts",
            "gyro_radps",
            "accel_lsb",
            "board_time_us",
            "u_fb_v",
            "x_int",
        ] {
            assert!(names.iter().any(|n| n == want), "State.msg lacks {want}");
            assert!(s.get(want).is_some(), "State lacks {want}");
        }
        // And the round trip loses nothing.
        assert_eq!(convert::state_sample(&convert::state(&sample())), sample());
    }

    #[test]
    fn the_schema_of_a_bag_nests_each_type_once_after_a_separator() {
        let s = Odometry::ros2msg_schema();
        assert!(s.starts_with("std_msgs/Header header\n"));
        assert_eq!(s.matches("\nMSG: geometry_msgs/Vector3\n").count(), 1);
        assert_eq!(s.matches(&"=".repeat(80)).count(), 9);
        assert_eq!(State::dds_name(), "poise_msgs::msg::dds_::State_");
    }

    #[test]
    fn a_cdr_message_with_a_bad_header_or_body_is_refused_by_name() {
        let e = cdr::from_slice::<TwistStamped>(&[0, 1]).unwrap_err();
        assert!(e.to_string().contains("4-byte encapsulation header"), "{e}");
        let e = cdr::from_slice::<TwistStamped>(&[0, 6, 0, 0, 1, 2]).unwrap_err();
        assert!(
            e.to_string()
                .contains("0006 is not plain little-endian CDR"),
            "{e}"
        );
        let e = cdr::from_slice::<TwistStamped>(&[0, 1, 0, 0, 1, 2, 3]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("the body ends at byte 3, but i32"),
            "{e}"
        );
        // A string whose length runs past the body, and one without its NUL.
        let mut b = cdr::to_vec(&Header::default()).unwrap();
        b[12] = 200;
        let e = cdr::from_slice::<Header>(&b).unwrap_err();
        assert!(e.to_string().contains("a string's length"), "{e}");
        let mut b = cdr::to_vec(&Header::default()).unwrap();
        b[16] = b'x';
        let e = cdr::from_slice::<Header>(&b).unwrap_err();
        assert!(e.to_string().contains("not NUL-terminated"), "{e}");
        // Two messages back to back are not one.
        let mut b = cdr::to_vec(&Time::default()).unwrap();
        b.extend([0; 8]);
        let e = cdr::from_slice::<Time>(&b).unwrap_err();
        assert!(e.to_string().starts_with("8 byte(s) after"), "{e}");
    }

    #[test]
    fn the_imu_is_in_base_link_with_si_units() {
        let c = Converter::balboa(0.01).unwrap();
        let s = sample();
        let imu = c.imu(&s);
        // 16000 LSB on z is 0.976 g.
        assert!((imu.linear_acceleration.z - 16000.0 * 0.061e-3 * 9.80665).abs() < 1e-12);
        assert!(imu.linear_acceleration.x > 0.0, "the board's −x is forward");
        assert_eq!(imu.angular_velocity.y, s.gyro_radps);
        // The quaternion's pitch is θ.
        let q = imu.orientation;
        let pitch = 2.0 * q.y.atan2(q.w);
        assert!((pitch - s.x[1]).abs() < 1e-12);
        // The filter's θ variance: positive and well under a degree².
        assert!(c.var.theta > 0.0 && c.var.theta < (1f64.to_radians()).powi(2));
        let odom = c.odometry(&s);
        assert!((odom.pose.pose.position.x - 0.04 * 0.1).abs() < 1e-12);
        assert_eq!(odom.child_frame_id, "base_link");
    }

    #[test]
    fn the_bag_qos_says_what_the_bridge_offers() {
        let y = offered_qos_yaml(TopicQos::Latched);
        assert!(
            y.contains("durability: 1") && y.contains("reliability: 1"),
            "{y}"
        );
        let y = offered_qos_yaml(TopicQos::SensorData);
        assert!(
            y.contains("depth: 5") && y.contains("reliability: 2"),
            "{y}"
        );
    }
}
