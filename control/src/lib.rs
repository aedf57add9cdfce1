//! `poise-control` is the control math of poise, with no I/O: the Balboa model from its
//! physical parameters, zero-order-hold discretization, LQR (continuous and discrete
//! Riccati solvers), pole placement with Bessel and ITAE pole tables, data-driven design
//! from recorded data (with zero-phase Savitzky–Golay smoothing for it), run metrics, and
//! deterministic plant simulation. Everything is on
//! nalgebra and verified against the reference work's published numbers.
//!
//! Conventions (see DESIGN.md): state `x = [φ, θ, φ̇, θ̇]` in rad and rad/s, input the
//! motor voltage, period 10 ms, control law `u = −K x` (K negative for this robot).
//!
//! # Example: an LQR gain and a Bessel gain for the Balboa
//!
//! ```
//! use poise_control::{BalboaParams, PoleTable, lqr_cost_factor, place_continuous};
//!
//! // ẋ = A x + B u from the robot's masses, lengths and motor constants.
//! let sys = BalboaParams::default().model();
//!
//! // LQR with the reference work's cost factor R = 4: Q = diag(1, 0, 0, 0), R² on u.
//! let lqr = lqr_cost_factor(&sys, 4.0)?;
//! assert!((lqr.k[0] + 0.25).abs() < 1e-9); // |K₁| = 1/R
//! assert!(lqr.poles.iter().all(|p| p.re < 0.0));
//!
//! // The 4th-order Bessel pole set for a settling time of 1 s, placed on (A, B).
//! let poles = PoleTable::Bessel.poles(4, 1.0)?;
//! let k = place_continuous(&sys, &poles)?;
//! // The reference work prints K = [−0.044, −2.5, −0.023, −0.2] for t_s = 1 s.
//! assert!((k[0] + 0.044).abs() < 5e-4 && (k[1] + 2.5).abs() < 0.05);
//! assert!(sys.closed_loop_poles(&k)?.iter().all(|p| p.re < 0.0));
//! # Ok::<(), poise_control::ControlError>(())
//! ```

// The allocation-counting allocator of the tick tests needs `unsafe`: it lives in its own
// test binary, tests/alloc.rs.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod c2d;
pub mod dd;
pub mod design;
pub mod error;
pub mod estimator;
pub mod graybox;
pub mod integral;
pub mod log;
pub mod lqr;
pub mod metrics;
pub mod model;
pub mod place;
pub mod poles;
pub mod reference;
pub mod sim;
pub mod smooth;

pub use c2d::{c2d, expm};
pub use dd::{
    DataSet, DdResult, Excitation, Prefilter, dd_place, dd_sysid, excitation, excitation_as_run,
    mre,
};
pub use error::{ControlError, Result};
pub use estimator::{
    Complementary, Estimator, EstimatorConfig, EstimatorError, EstimatorKind, Kalman, KalmanConfig,
    KalmanDesign, LoopEstimator, Raw, RawMeasurement, kalman_design, reestimate,
};
pub use integral::{
    LQI_COST_FACTOR_DEFAULT, Q_INT_DEFAULT, augment_integral, augment_integral_discrete,
    c2d_integral, dlqi, lqi, place_integral, place_integral_discrete,
};
pub use log::{FirmwareLog, LogError, LogErrorKind, parse_log, read_log};
pub use lqr::{Lqr, Riccati, care, dare, dlqr, dlqr_cost_factor, lqr, lqr_cost_factor};
pub use metrics::{Metrics, Window, metrics};
pub use model::{BalboaParams, DiscreteStateSpace, StateSpace, balboa_reference};
pub use place::{place, place_continuous, place_discrete};
pub use poles::{PoleSpec, PoleTable, to_discrete};
pub use reference::{Reference, ReferenceError};
pub use sim::{
    LinearPlant, MotorModel, NonlinearPlant, NonlinearPlantConfig, Plant, PlantKind, SensorConfig,
    SensorReading, Sensors, SimConfig, SimulatedRobot,
};

/// The loop period of the reference work and of poised \[s\].
pub const DT_S: f64 = 0.01;

/// sgn with sgn(0) = 0 (`f64::signum` returns 1 for +0): no friction offset at
/// standstill, and a logged φ̇ is exactly 0 for long stretches (quantised to 1.25 rad/s).
pub fn sgn(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}
