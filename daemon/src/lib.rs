//! `poise-daemon` is `poised`: the process around the real-time engine (poise-engine). It
//! loads the configuration file, opens the driver, loads the first controller plugin, runs
//! the engine's deterministic loop on its own thread, and serves the shared-memory topics
//! (`state`, `gains`, `stats`) and the `control` requests. Everything that may block or
//! allocate runs on the service thread, which talks to the tick through the engine's
//! lock-free mailbox; it also checks who may change the loop, tells systemd how the loop is
//! doing, and reloads the configuration on SIGHUP.
//!
//! The library is the binary's parts, public so `poised`'s `main` and the tests can reach
//! them: [`run()`] with [`RunOptions`], [`ConfigSource`], [`Signals`], [`check()`] for
//! `--check-config`, and the [`logging`] setup.

#![deny(missing_docs)]
#![forbid(unsafe_code)]

mod access;
mod bench;
mod check;
mod drivers;
mod error;
mod gate;
mod janitor;
pub mod logging;
mod ports;
mod publisher;
mod reload;
mod run;
mod service;
mod signals;
mod sink;
mod status;
mod systemd;

pub use access::{AccessError, ProcError, Refusal};
pub use bench::{BenchFigures, Percentiles};
pub use check::{CheckError, check};
pub use error::RunError;
pub use reload::{ConfigSource, ReloadError};
pub use run::{RunOptions, Summary, run};
pub use service::{RequestError, limits_of};
pub use signals::Signals;
pub use sink::QueueSink;
pub use systemd::{NotifyError, WatchdogError};

pub use poise_engine::Config;
