//! `poise-control` is the control math of poise, with no I/O: the Balboa model from its
//! physical parameters, zero-order-hold discretization, LQR (continuous and discrete
//! Riccati solvers), pole placement with Bessel and ITAE pole tables, data-driven design
//! from recorded data, run metrics, and deterministic plant simulation. Everything is on
//! nalgebra and verified against the reference work's published numbers.
//!
//! Conventions (see DESIGN.md): state `x = [φ, θ, φ̇, θ̇]` in rad and rad/s, input the
//! motor voltage, period 10 ms, control law `u = −K x` (K negative for this robot).

pub mod c2d;
pub mod dd;
pub mod design;
pub mod error;
pub mod log;
pub mod lqr;
pub mod metrics;
pub mod model;
pub mod place;
pub mod poles;
pub mod reference;
pub mod sim;

pub use c2d::{c2d, expm};
pub use dd::{DataSet, DdResult, Excitation, Prefilter, dd_place, dd_sysid, excitation, mre};
pub use error::{ControlError, Result};
pub use log::{FirmwareLog, LogError, LogErrorKind, parse_log, read_log};
pub use lqr::{Lqr, Riccati, care, dare, dlqr, dlqr_cost_factor, lqr, lqr_cost_factor};
pub use metrics::{Metrics, Window, metrics};
pub use model::{BalboaParams, DiscreteStateSpace, StateSpace, balboa_reference};
pub use place::{place, place_continuous, place_discrete};
pub use poles::{PoleSpec, PoleTable, to_discrete};
pub use reference::Reference;
pub use sim::{
    LinearPlant, MotorModel, NonlinearPlant, NonlinearPlantConfig, Plant, PlantKind, SensorConfig,
    SensorReading, Sensors, SimConfig, SimulatedRobot,
};

/// The loop period of the reference work and of poised [s].
pub const DT_S: f64 = 0.01;
