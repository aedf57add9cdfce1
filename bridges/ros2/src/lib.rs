//! `poise_ros2`, the `poise-ros2` binary (`poise ros2`): one daemon instance as a ROS 2
//! node on DDS, without ROS installed (`ros2-client` on RustDDS). A ROS 2 user sees it in
//! `ros2 node list`, echoes its topics with the standard messages, records them with
//! `ros2 bag`, and with `--allow-control` drives the robot with `cmd_vel` and tunes it
//! with `ros2 param set`.
//!
//! - Topics under `/poise/<instance>` (`--namespace`), DDS names `rt/<name>`, types
//!   `pkg::msg::dds_::Type_` ([`poise_ros2_msgs::TOPICS`]): `joint_states`
//!   (sensor_msgs/JointState), `imu/data` (sensor_msgs/Imu), `odom` (nav_msgs/Odometry)
//!   and `poise/state` (poise_msgs/State) every tick, best effort, keep last 5 (ROS's
//!   `sensor_data`); `poise/gains` and `poise/stats` (poise_msgs/Gains, Stats) reliable
//!   and transient local, so a late subscriber gets the current gains. The messages and
//!   their conversion are [`poise_ros2_msgs`]'s, shared with `poise record --format ros2`.
//! - The bridge is a subscriber like `poise record`: it never sits in the loop's path. The
//!   per-tick topics are best effort (a write never waits); the reliable ones are written
//!   by a thread of their own, which a stalled reader may hold for up to
//!   [`bridge::RELIABLE_WAIT`] while the ticks go on.
//! - Control ([`control`]), only with `--allow-control`: `cmd_vel` moves the wheel-angle
//!   reference, and the node's parameters `gains`, `controller` and `armed` (ROS 2's own
//!   parameter services, which `ros2-client` serves) write through the daemon's control
//!   service, so its validation applies; a refusal is the answer `ros2 param set` prints.
//!
//! ```text
//! poise ros2 --allow-control                       # poise runs poise-ros2
//! ROS_DOMAIN_ID=7 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST poise ros2
//! poise ros2 param set gains "[-0.3, -5.3, -0.09, -0.46]"   # as `ros2 param set` would
//! poise bench ros2                                 # poise-ros2 bench
//! ```
//!
//! The modules, each using only those listed before it: [`args`] (options, environment,
//! errors), [`control`] (`cmd_vel` and parameter writes), [`bridge`] (the node and the
//! reader), [`param`] (`param set`, a parameter client), [`bench`] (`bench ros2`, and the
//! load of `bench daemon --attach ros2`). What a
//! bridge may depend on: `poise-client` to reach the daemon and `poise-ros2-msgs` for the
//! messages, never the CLI (`poise-tools`) or another bridge.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod args;
pub mod bench;
pub mod bridge;
pub mod control;
pub mod param;

pub use args::{Ros2Args, Ros2Error};
pub use bridge::run;
