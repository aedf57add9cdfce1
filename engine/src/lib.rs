//! `poise-engine` is the real-time core of poise as a library: the tick (read the driver,
//! apply what the mailbox holds at the tick boundary, step the controller under the
//! supervisor, write the motor command, hand the sample to a sink), the drivers (the
//! simulated Balboa and the serial link to the real one) with their estimator, the loop
//! statistics, the configuration types, and the runners that drive the tick — on the real
//! clock, paced by serial frames, or in lockstep on a virtual clock. It opens no shared
//! memory and writes no files: `poised` (poise-daemon) puts it in a process, and the `poise`
//! tools run it in-process for lockstep experiments.
//!
//! Dependencies point one way: this crate builds on poise-control (model, references,
//! simulation), poise-ipc (the sample types), poise-protocol (the serial wire format) and
//! poise-plugin (controller plugins); poise-daemon and poise-tools build on it.
//!
//! A lockstep run of the embedded default, as `poised --lockstep --seed 7 --duration 20`
//! makes it (the plugins are found beside the executable unless `plugins.dir` says where):
//!
//! ```no_run
//! let mut cfg = poise_engine::Config::default();
//! cfg.sim.seed = 7;
//! let samples = poise_engine::simulate(&cfg, 20.0)?;
//! assert_eq!(samples.len(), 2000);
//! # Ok::<(), poise_engine::LockstepError>(())
//! ```

#![deny(missing_docs)]

pub mod build;
pub mod config;
pub mod controllers;
pub mod driver;
pub mod engine;
pub mod excite;
pub mod lockstep;
pub mod model;
pub mod plant;
pub mod rt;
pub mod run;
pub mod stats;
pub mod supervisor;
pub mod validate;

pub use build::{BuildError, BuildOptions, Built, OnLoadFailure, build};
pub use config::Config;
pub use engine::{Engine, Mailbox, SampleSink};
pub use lockstep::{LockstepError, simulate, simulate_into};
