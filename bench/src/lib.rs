//! `poise_bench`: what every benchmark of poise shares, whichever binary runs it (`poise
//! bench`, `poise-foxglove bench`, `poise-zenoh bench`, `poise-ros2 bench`): the latency
//! figures of a run and cyclictest's beside them ([`latency`]), the `poised` under test
//! ([`poised_path`]) and one started on a private configuration ([`BenchDaemon`]), a
//! process's CPU time ([`cpu_seconds`]), and the two gain sets a swap benchmark
//! alternates ([`two_sets`]). Benchmarks print figures;
//! nothing here asserts a deadline.
//!
//! ```
//! use poise_bench::latency::percentiles;
//!
//! let f = percentiles(vec![50.0, 52.0, 48.0, 300.0], Some(0));
//! assert_eq!((f.samples, f.max_us), (4, 300.0));
//! ```

#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod daemon;
pub mod error;
pub mod latency;
pub mod poised;
pub mod process;
pub mod sets;

pub use daemon::{DaemonNotFound, poised_path};
pub use error::BenchError;
pub use poised::BenchDaemon;
pub use process::cpu_seconds;
pub use sets::two_sets;
