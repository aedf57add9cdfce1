//! `poise_record`: poise's recordings, written and read. The recorder loop
//! ([`recorder::record_from`]) takes any [`Feed`](poise_client::Feed) of a daemon's
//! payloads — its shared memory for `poise record`, a bridge's remote stream for
//! `poise-zenoh record` — and writes every tick to our CSV or MCAP, one file or a rotating
//! series with retention, surviving a full disk. [`recording::Recording`] reads any of them
//! back, and the reference firmware's logs, as one column-wise view for the analysis.
//!
//! ```no_run
//! use poise_record::recording::Recording;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // Our CSV or MCAP, or the reference firmware's log: recognised from the first bytes.
//! let rec = Recording::load(std::path::Path::new("run.mcap"))?;
//! println!("{}: {} samples, {} gain sets", rec.name, rec.t_s.len(), rec.gains.len());
//! # Ok(())
//! # }
//! ```
//!
//! The modules, each using only those listed before it:
//! - [`csv`] and [`mcap`]: the two formats, writers and readers;
//! - [`rotation`]: the names and retention of a recording split into many files;
//! - [`recording`]: the reader of any recording;
//! - [`error`]: why a recording was refused or stopped;
//! - [`recorder`]: the recorder loop, its options and its summary.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text, where a unit in
// brackets ("[s]", "[MB]") is what a reader of `--help` expects.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod csv;
pub mod error;
pub mod mcap;
pub mod recorder;
pub mod recording;
pub mod rotation;

pub use error::RecordError;
pub use recorder::RecordArgs;
