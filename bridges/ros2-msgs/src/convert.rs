//! poise's samples as the messages: the same conversion for the live bridge and for a
//! ROS 2 bag, so both carry the same values.
//!
//! Frames (REP-103/105): `base_link` has x forward, the way the wheels roll when φ grows,
//! y left and z up; the pitch θ is a rotation about y (θ > 0 leans forward). The board's
//! accelerometer x axis points backwards in that frame (poise's θ = atan2(a_x, a_z)), so
//! its x is negated. `odom` is where the robot started, x along its heading. No `/tf` is
//! published: the IMU's data are given in `base_link` itself.

use crate::msg::{
    Covariance6, Gains, Header, Imu, JointState, LoopWindow, Odometry, Point, Pose,
    PoseWithCovariance, Quaternion, State, Stats, Time, Twist, TwistWithCovariance, Vector3,
};
use poise_control::estimator::{EstimatorConfig, kalman_design};
use poise_ipc::{GainSet, LoopStats, StateSample};

/// The robot's body frame.
pub const BASE_FRAME: &str = "base_link";
/// The odometry frame.
pub const ODOM_FRAME: &str = "odom";
/// The two wheel joints of `joint_states`, left then right (the encoders' order).
pub const WHEEL_JOINTS: [&str; 2] = ["left_wheel_joint", "right_wheel_joint"];
/// One accelerometer LSB \[m/s²\]: 0.061 mg (the LSM6DS33 at ±2 g).
pub const ACCEL_MPS2_PER_LSB: f64 = 0.061e-3 * 9.806_65;
/// A variance for what poise does not estimate (the heading, the lateral position):
/// large, as REP-145 asks, so that a fusing filter ignores it.
pub const UNKNOWN_VARIANCE: f64 = 1e6;
/// A variance for what the robot cannot do (leave the floor, roll): small, not zero.
pub const CONSTRAINED_VARIANCE: f64 = 1e-9;

/// The variances the messages carry: the steady-state Kalman filter's posterior for the
/// state, its sensor σ's for the raw IMU data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variances {
    /// φ \[rad²\].
    pub phi: f64,
    /// θ \[rad²\].
    pub theta: f64,
    /// φ̇ \[(rad/s)²\].
    pub phi_dot: f64,
    /// θ̇ \[(rad/s)²\].
    pub theta_dot: f64,
    /// One gyro reading \[(rad/s)²\].
    pub gyro: f64,
    /// One accelerometer axis \[(m/s²)²\].
    pub accel: f64,
}

/// Why the variances could not be computed (a configuration the filter refuses).
#[derive(Debug, thiserror::Error)]
#[error("the Kalman filter's covariance: {0}")]
pub struct VarianceError(#[from] poise_control::estimator::EstimatorError);

impl Variances {
    /// Those of poise's Kalman filter (`[estimator]` defaults, the nominal model) at the
    /// loop period `period_s`: the posterior P⁺ = (I − L H) P of its steady state.
    ///
    /// # Errors
    /// [`VarianceError`] for a period the filter cannot be designed at.
    pub fn kalman(period_s: f64) -> Result<Variances, VarianceError> {
        let cfg = EstimatorConfig {
            period_s,
            ..EstimatorConfig::default()
        };
        let model = poise_control::BalboaParams::default().model();
        let d = kalman_design(&model, &cfg)?;
        let n = d.p.nrows();
        let post = (nalgebra::DMatrix::identity(n, n) - &d.l * &d.h) * &d.p;
        let k = &cfg.kalman;
        Ok(Variances {
            phi: post[(0, 0)],
            theta: post[(1, 1)],
            phi_dot: post[(2, 2)],
            theta_dot: post[(3, 3)],
            gyro: k.gyro_sigma_radps.powi(2),
            accel: (k.accel_pitch_sigma_rad * k.g_mps2).powi(2),
        })
    }
}

/// The header of a sample taken at `time_ns` in `frame`.
pub fn header(time_ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(time_ns),
        frame_id: frame.to_string(),
    }
}

/// The robot's geometry and the variances: what the standard messages need beyond a
/// sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Converter {
    /// Wheel radius \[m\].
    pub wheel_radius_m: f64,
    /// Encoder counts per wheel radian.
    pub counts_per_rad: f64,
    /// The robot's top speed: its wheels' no-load speed at the battery voltage, less
    /// the Coulomb friction \[m/s\].
    pub top_speed_mps: f64,
    /// The variances.
    pub var: Variances,
}

impl Converter {
    /// The Balboa's geometry (the model's wheel radius, 161 counts per radian) and the
    /// Kalman filter's variances at `period_s`.
    ///
    /// # Errors
    /// [`VarianceError`].
    pub fn balboa(period_s: f64) -> Result<Converter, VarianceError> {
        let p = poise_control::BalboaParams::default();
        Ok(Converter {
            wheel_radius_m: p.r_m,
            top_speed_mps: (p.battery_v - p.motor_c_v) / p.motor_b_v_per_radps * p.r_m,
            counts_per_rad: EstimatorConfig::default().counts_per_rad,
            var: Variances::kalman(period_s)?,
        })
    }

    /// `sensor_msgs/JointState`: each wheel's angle from its encoder (a joint turns
    /// relative to the body), the estimated rate φ̇ and the motor voltage as effort.
    pub fn joint_state(&self, s: &StateSample) -> JointState {
        JointState {
            header: header(s.time_ns, BASE_FRAME),
            name: WHEEL_JOINTS.iter().map(|n| n.to_string()).collect(),
            position: s
                .enc_counts
                .iter()
                .map(|&c| f64::from(c) / self.counts_per_rad)
                .collect(),
            velocity: vec![s.x[2]; 2],
            effort: vec![s.u_v; 2],
        }
    }

    /// `sensor_msgs/Imu`: the raw gyro and accelerometer in SI units, the orientation from
    /// the pitch estimate.
    pub fn imu(&self, s: &StateSample) -> Imu {
        let v = &self.var;
        Imu {
            header: header(s.time_ns, BASE_FRAME),
            orientation: Quaternion::from_pitch(s.x[1]),
            orientation_covariance: [
                CONSTRAINED_VARIANCE,
                0.0,
                0.0,
                0.0,
                v.theta,
                0.0,
                0.0,
                0.0,
                UNKNOWN_VARIANCE,
            ],
            angular_velocity: Vector3 {
                x: 0.0,
                y: s.gyro_radps,
                z: 0.0,
            },
            angular_velocity_covariance: [
                UNKNOWN_VARIANCE,
                0.0,
                0.0,
                0.0,
                v.gyro,
                0.0,
                0.0,
                0.0,
                UNKNOWN_VARIANCE,
            ],
            linear_acceleration: Vector3 {
                x: -f64::from(s.accel_lsb[0]) * ACCEL_MPS2_PER_LSB,
                y: 0.0,
                z: f64::from(s.accel_lsb[1]) * ACCEL_MPS2_PER_LSB,
            },
            linear_acceleration_covariance: [
                v.accel,
                0.0,
                0.0,
                0.0,
                UNKNOWN_VARIANCE,
                0.0,
                0.0,
                0.0,
                v.accel,
            ],
        }
    }

    /// `nav_msgs/Odometry`: x = r·φ and vx = r·φ̇ along the heading, the pitch and its
    /// rate.
    pub fn odometry(&self, s: &StateSample) -> Odometry {
        let r = self.wheel_radius_m;
        let v = &self.var;
        Odometry {
            header: header(s.time_ns, ODOM_FRAME),
            child_frame_id: BASE_FRAME.to_string(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: r * s.x[0],
                        y: 0.0,
                        z: 0.0,
                    },
                    orientation: Quaternion::from_pitch(s.x[1]),
                },
                covariance: Covariance6::diagonal([
                    r * r * v.phi,
                    UNKNOWN_VARIANCE,
                    CONSTRAINED_VARIANCE,
                    CONSTRAINED_VARIANCE,
                    v.theta,
                    UNKNOWN_VARIANCE,
                ]),
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: r * s.x[2],
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: Vector3 {
                        x: 0.0,
                        y: s.x[3],
                        z: 0.0,
                    },
                },
                covariance: Covariance6::diagonal([
                    r * r * v.phi_dot,
                    UNKNOWN_VARIANCE,
                    CONSTRAINED_VARIANCE,
                    CONSTRAINED_VARIANCE,
                    v.theta_dot,
                    UNKNOWN_VARIANCE,
                ]),
            },
        }
    }
}

/// `poise_msgs/State`: the sample field for field.
pub fn state(s: &StateSample) -> State {
    State {
        header: header(s.time_ns, BASE_FRAME),
        tick: s.tick,
        time_ns: s.time_ns,
        x: s.x,
        x_true: s.x_true,
        r_rad: s.r_rad,
        u_v: s.u_v,
        u_raw_v: s.u_raw_v,
        gain_id: s.gain_id,
        controller_id: s.controller_id,
        flags: s.flags,
        wake_latency_ns: s.wake_latency_ns,
        compute_ns: s.compute_ns,
        excitation_v: s.excitation_v,
        enc_counts: s.enc_counts,
        gyro_radps: s.gyro_radps,
        accel_lsb: s.accel_lsb,
        board_time_us: s.board_time_us,
        u_fb_v: s.u_fb_v,
        x_int: s.x_int,
    }
}

/// The sample a `poise_msgs/State` carries (what a ROS 2 bag is read back into).
pub fn state_sample(m: &State) -> StateSample {
    StateSample {
        tick: m.tick,
        time_ns: m.time_ns,
        x: m.x,
        x_true: m.x_true,
        r_rad: m.r_rad,
        u_v: m.u_v,
        u_raw_v: m.u_raw_v,
        gain_id: m.gain_id,
        controller_id: m.controller_id,
        flags: m.flags,
        wake_latency_ns: m.wake_latency_ns,
        compute_ns: m.compute_ns,
        _pad0: 0,
        excitation_v: m.excitation_v,
        enc_counts: m.enc_counts,
        gyro_radps: m.gyro_radps,
        accel_lsb: m.accel_lsb,
        board_time_us: m.board_time_us,
        u_fb_v: m.u_fb_v,
        x_int: m.x_int,
    }
}

/// `poise_msgs/Gains`, stamped `time_ns` (when the bridge or the recorder saw it).
pub fn gains(g: &GainSet, time_ns: u64) -> Gains {
    Gains {
        header: header(time_ns, ""),
        gain_id: g.gain_id,
        applied_tick: g.applied_tick,
        source: poise_ipc::GainSource::try_from(g.source)
            .map_or("unknown", poise_ipc::GainSource::name)
            .to_string(),
        controller: g.controller().unwrap_or("?").to_string(),
        values: g.values().unwrap_or(&[]).to_vec(),
    }
}

fn window(w: &poise_ipc::LoopWindow) -> LoopWindow {
    LoopWindow {
        ticks: w.ticks,
        overruns: w.overruns,
        latency_p50_ns: w.latency_p50_ns,
        latency_p99_ns: w.latency_p99_ns,
        latency_max_ns: w.latency_max_ns,
        compute_max_ns: w.compute_max_ns,
        histogram: w.histogram,
    }
}

/// `poise_msgs/Stats`.
pub fn stats(s: &LoopStats) -> Stats {
    Stats {
        header: header(s.time_ns, ""),
        tick: s.tick,
        time_ns: s.time_ns,
        period_ns: s.period_ns,
        window: window(&s.window),
        total: window(&s.total),
    }
}
