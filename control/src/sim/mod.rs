//! Deterministic plant simulation: a linear discrete plant, the nonlinear wheel–pendulum,
//! the robot's sensors, and [`SimulatedRobot`] which ties them together for the daemon's
//! simulated driver.
//!
//! Every random draw comes from a `ChaCha8Rng` seeded by the caller, so one seed gives a
//! bit-identical trajectory on every run and platform. The per-tick calls (`step`,
//! `measure`, `read`) allocate nothing, take no lock and do not block: all state is in
//! fixed-size arrays and nalgebra's stack matrices, and any `DMatrix` is converted once at
//! construction (tests/alloc.rs counts the allocations of `step`).

mod linear;
mod motor;
mod noise;
mod nonlinear;
mod robot;
mod sensors;

pub use linear::LinearPlant;
pub use motor::MotorModel;
pub use nonlinear::{NonlinearPlant, NonlinearPlantConfig};
pub use robot::{Estimate, Plant, PlantKind, SimConfig, SimulatedRobot};
pub use sensors::{
    ACCEL_G_PER_LSB, DEFAULT_ACCEL_SIGMA_G, GYRO_DPS_PER_LSB, SensorConfig, SensorReading, Sensors,
};
