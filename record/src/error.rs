//! Why a recording was refused before it began, or stopped.

use crate::csv::CsvError;
use crate::mcap::McapError;
use poise_client::FeedError;

/// Why a recording was refused or stopped.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A split or keep bound that is not a positive number.
    #[error("--{flag} {value}: must be a positive number{unit}")]
    NotPositive {
        /// The flag, without dashes.
        flag: &'static str,
        /// The value as given.
        value: String,
        /// What the number counts.
        unit: &'static str,
    },
    /// A split or keep flag with `--out FILE`.
    #[error("--{flag} needs --out DIR/ (a directory for the series of files), not the file {out}")]
    NeedsDir {
        /// The flag, without dashes.
        flag: &'static str,
        /// The `--out` given.
        out: String,
    },
    /// `--out DIR/` that is not a directory and cannot be made one.
    #[error("--out {dir}: cannot create the directory: {source}")]
    CreateDir {
        /// The directory.
        dir: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// `--out DIR/` where a file cannot be created.
    #[error("--out {dir}: not writable: {source}")]
    Unwritable {
        /// The directory.
        dir: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A file of the recording could not be created.
    #[error("--out {file}: cannot create: {source}")]
    Create {
        /// The file.
        file: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// `--duration` that is not a positive number.
    #[error("--duration {0}: must be a positive number of seconds")]
    Duration(f64),
    /// `--ticks 0`.
    #[error("--ticks 0: record at least one sample")]
    ZeroTicks,
    /// The feed failed or went quiet.
    #[error(transparent)]
    Feed(#[from] FeedError),
    /// A CSV row could not be written.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// An MCAP record could not be written.
    #[error(transparent)]
    Mcap(#[from] McapError),
    /// Writing or syncing a file failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}
