//! `poise-daemon` is `poised`: the process around the engine (poise-engine). It loads the
//! configuration file, opens the driver, loads the controller plugin, runs the engine's
//! deterministic loop on its own thread, and serves the shared-memory topics and control
//! requests. Everything that may block or allocate runs on a separate service thread that
//! talks to the tick through lock-free queues.

pub mod access;
pub mod check;
pub mod daemon;
pub mod logging;
pub mod reload;
pub mod service;
pub mod systemd;

pub use poise_engine::Config;
