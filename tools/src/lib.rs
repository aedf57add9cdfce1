//! `poise_tools`: the `poise` command line as a library, so the binary is a thin `main` and
//! each command can be tested on its own. The CLI talks to a running daemon through
//! `poise-client` and writes and reads recordings with `poise-record`; it never links the
//! daemon, and the bridges are separate binaries it runs ([`external`]).
//!
//! The modules form layers, each using only those below it (and the libraries):
//! - [`cli`]: the argument grammar (clap) and the dispatch of one command;
//! - [`commands`]: one module per command (status, gains, controller, arm, reference,
//!   watch, record, tune, sweep, report, fakebot, bench); a command never takes from a
//!   sibling command, only from the layers below;
//! - [`experiment`]: scenarios run on the simulated robot, lockstep or against a live
//!   daemon (the `experiment` command, and what `sweep` and the benchmarks run);
//! - [`external`]: `poise NAME` as `poise-NAME` (the bridges);
//! - [`analysis`]: the reference work's metrics tables, sweep tables and plots;
//! - [`error`]: the one error type the commands return.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text, where a unit in
// brackets ("[s]", "[Hz]") and a placeholder ("poise/<instance>/<topic>") are what a reader
// of `--help` expects; rustdoc would take them for a link and an HTML tag.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

pub mod analysis;
pub mod cli;
pub mod commands;
pub mod error;
pub mod experiment;
pub mod external;

pub use cli::Cli;
pub use error::CliError;
