//! The one error type of the commands. The libraries below them (`poise-client`,
//! `poise-record`, the analysis, `poise-control`, `poise-ipc`, `poise-plugin`) have their
//! own typed errors; a command adds what it knows (which flag, which daemon) and hands one
//! of these to `main`. It sits below every command: a command's own error type (a
//! benchmark's) comes here boxed, as [`CliError::Command`].

use crate::analysis::metrics::MetricsError;
use crate::analysis::plot::PlotError;
use crate::analysis::sweep_table::SweepCsvError;
use poise_client::{ClientError, FeedError, RequestError, SubscribeError};
use poise_plugin::ParamError;
use poise_record::csv::CsvError;
use poise_record::mcap::McapError;
use poise_record::recording::RecordingError;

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
    Record(#[from] poise_record::RecordError),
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
    /// The daemon could not be reached.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The daemon's topics could not be subscribed to.
    #[error(transparent)]
    Subscribe(#[from] SubscribeError),
    /// A stream failed or went quiet.
    #[error(transparent)]
    Feed(#[from] FeedError),
    /// A request could not be built from the command's words.
    #[error(transparent)]
    BadRequest(#[from] RequestError),
    /// The daemon under test of a benchmark is not there.
    #[error(transparent)]
    Daemon(#[from] poise_bench::DaemonNotFound),
    /// A benchmark's run failed.
    #[error(transparent)]
    Bench(#[from] poise_bench::BenchError),
    /// A command's own error (`bench swap`, `bench soak`, `sweep --vary`), boxed here so
    /// this module needs no command.
    #[error(transparent)]
    Command(Box<dyn std::error::Error + Send + Sync>),
    /// `poise NAME` for an external command that is not built.
    #[error("{}", external_missing(name, beside.as_deref(), *package))]
    External {
        /// NAME.
        name: String,
        /// The directory of the running poise.
        beside: Option<String>,
        /// The package that builds it, when known.
        package: Option<&'static str>,
    },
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
    /// A command's own typed error.
    pub fn command(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        CliError::Command(Box::new(e))
    }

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

/// The message of [`CliError::External`].
fn external_missing(name: &str, beside: Option<&str>, package: Option<&str>) -> String {
    let place = beside.map(|d| format!(" (in {d})")).unwrap_or_default();
    match package {
        Some(p) => format!(
            "`poise {name}` runs poise-{name}, found neither beside poise{place} nor on PATH: build it with `cargo build --release -p {p}` (or `cargo build --release --workspace`)"
        ),
        None => format!(
            "`{name}` is not a poise command, and there is no poise-{name} beside poise{place} or on PATH (poise --help lists the commands)"
        ),
    }
}
