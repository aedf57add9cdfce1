//! A stream of a daemon's payloads, whatever carries it: the daemon's shared memory
//! ([`crate::subscribe`]), or a bridge on another transport (`poise-zenoh`'s remote feed).
//! `poise watch` and `poise record` read any [`Feed`] alike.

use crate::error::FeedError;
use clap::Args;
use poise_ipc::{GainSet, LoopStats, StateSample};
use std::path::PathBuf;
use std::time::Duration;

/// `[--instance NAME] [--json]`: the options every poise command takes, before or after
/// the command's name (`poise`, and the bridges' binaries alike).
#[derive(Args, Debug, Clone)]
pub struct Global {
    /// Daemon instance (service names are poise/<instance>/<topic>).
    #[arg(long, global = true, default_value = "default")]
    pub instance: String,
    /// Machine-readable JSON output.
    #[arg(long, global = true)]
    pub json: bool,
}

/// `--remote ENDPOINT [--robot NAME] [--zenoh-config FILE]`: read through a `poise zenoh`
/// bridge instead of shared memory (`poise` hands such a call to `poise-zenoh`).
#[derive(Args, Debug, Clone, Default)]
pub struct RemoteArgs {
    /// Read from a `poise zenoh` bridge through this Zenoh endpoint (e.g.
    /// tcp/labpc:7447) instead of shared memory.
    #[arg(long, value_name = "ENDPOINT")]
    pub remote: Option<String>,
    /// The robot (the bridge's --robot, default its host name); `*` for every robot
    /// (`record --out DIR/`, `status`).
    #[arg(long, value_name = "NAME", requires = "remote")]
    pub robot: Option<String>,
    /// Zenoh configuration (JSON5) for --remote: credentials (transport/auth/usrpwd).
    #[arg(long, value_name = "FILE", requires = "remote")]
    pub zenoh_config: Option<PathBuf>,
}

/// A stream of a daemon's payloads: its state, gains and stats topics.
pub trait Feed {
    /// Sleep until something may have arrived, or `timeout`.
    ///
    /// # Errors
    /// The source failed (a signal interrupting the wait is one).
    fn wait(&mut self, timeout: Duration) -> Result<(), FeedError>;
    /// The next state sample, if one is there.
    ///
    /// # Errors
    /// The source failed.
    fn state(&mut self) -> Result<Option<StateSample>, FeedError>;
    /// The next gain set, if one is there.
    ///
    /// # Errors
    /// The source failed.
    fn gains(&mut self) -> Result<Option<GainSet>, FeedError>;
    /// The next loop statistics, if there are.
    ///
    /// # Errors
    /// The source failed.
    fn stats(&mut self) -> Result<Option<LoopStats>, FeedError>;
    /// The state topic's name for messages: `poise/<instance>/state` or
    /// `poise/<robot>/<instance>/state`.
    fn source(&self) -> String;
}
