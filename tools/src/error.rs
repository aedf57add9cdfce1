//! The one error type of the commands. The libraries below them (formats, analysis,
//! `poise-control`, `poise-ipc`, `poise-plugin`) have their own typed errors; a command
//! adds what it knows (which flag, which daemon) and hands one of these to `main`.

use crate::analysis::metrics::MetricsError;
use crate::analysis::plot::PlotError;
use crate::analysis::sweep_table::SweepCsvError;
use crate::formats::csv::CsvError;
use crate::formats::mcap::McapError;
use crate::formats::recording::RecordingError;
use poise_plugin::ParamError;

/// Why a command failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// A CSV recording could not be read.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// An MCAP recording could not be written or read.
    #[error(transparent)]
    Mcap(#[from] McapError),
    /// `poise record` refused its output options.
    #[error(transparent)]
    Record(#[from] crate::commands::record::RecordError),
    /// A recording of any format could not be read.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// A sweep CSV could not be written or read.
    #[error(transparent)]
    Sweep(#[from] SweepCsvError),
    /// Metrics could not be computed over the window.
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// A `--param KEY=VALUE` is not a pair.
    #[error("--param {item:?}: expected KEY=VALUE, e.g. ts=0.6")]
    Param {
        /// The item as given.
        item: String,
        /// What the shared parser said.
        #[source]
        source: ParamError,
    },
    /// A configuration file could not be loaded.
    #[error(transparent)]
    Config(#[from] poise_engine::config::ConfigError),
    /// A configuration value (or the flag that set it) is out of range.
    #[error(transparent)]
    InvalidConfig(#[from] poise_engine::config::InvalidKey),
    /// The `--plant` / `--plant-scale` flags were refused.
    #[error(transparent)]
    Plant(#[from] poise_engine::plant::PlantFlagError),
    /// A Zenoh bridge or remote reader refused or failed.
    #[cfg(feature = "zenoh")]
    #[error(transparent)]
    Zenoh(#[from] crate::bridges::zenoh::ZenohError),
    /// The daemon could not be reached.
    #[error(transparent)]
    Client(#[from] crate::client::ClientError),
    /// `poise foxglove` could not start.
    #[cfg(feature = "foxglove")]
    #[error(transparent)]
    Foxglove(#[from] crate::bridges::foxglove::FoxgloveError),
    /// `poise bench swap` stopped.
    #[error(transparent)]
    Swap(#[from] crate::commands::bench::swap::SwapError),
    /// `poise bench soak` stopped.
    #[error(transparent)]
    Soak(#[from] crate::commands::bench::soak::SoakError),
    /// A `--vary` that is not `NAME=FROM:TO:COUNT`.
    #[error(transparent)]
    Vary(#[from] crate::commands::sweep::VaryError),
    /// One run of a sweep failed.
    #[error("{name} = {value}, seed {seed}: {source}")]
    SweepRun {
        /// The swept parameter.
        name: String,
        /// Its value in the failed run.
        value: f64,
        /// The run's seed.
        seed: u64,
        /// Why the run failed.
        source: Box<CliError>,
    },
    /// A computation of `poise-control` refused its input.
    #[error(transparent)]
    Control(#[from] poise_control::ControlError),
    /// A request could not be built (a value the message format cannot carry).
    #[error(transparent)]
    Request(#[from] poise_ipc::IpcError),
    /// Writing the output failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// An I/O operation on a named file or program failed.
    #[error("{what}: {source}")]
    IoAt {
        /// The file or program, and what was being done with it.
        what: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The daemon refused, and the refusal has already been printed as JSON on stdout.
    #[error("{0}")]
    Printed(String),
    /// Any other refusal, said in full.
    #[error("{0}")]
    Message(String),
}

impl CliError {
    /// An I/O error on `what` (a file or program, and what was being done with it).
    pub fn io_at(what: impl std::fmt::Display, source: std::io::Error) -> Self {
        CliError::IoAt {
            what: what.to_string(),
            source,
        }
    }

    /// True when the failure has already been printed (as JSON on stdout).
    pub fn is_printed(&self) -> bool {
        matches!(self, CliError::Printed(_))
    }
}

impl From<String> for CliError {
    fn from(message: String) -> Self {
        CliError::Message(message)
    }
}

impl From<&str> for CliError {
    fn from(message: &str) -> Self {
        CliError::Message(message.to_string())
    }
}
