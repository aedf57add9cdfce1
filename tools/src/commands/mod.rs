//! One module per command of `poise`. Each takes its parsed arguments and the target daemon,
//! prints its result (a line for people, one JSON object with `--json`) and returns a
//! [`CliError`](crate::error::CliError) on refusal. Commands use the libraries
//! (`poise-client`, `poise-record`) and the layers of this crate below them (the
//! experiment runner, the analysis); no command takes from another.

pub mod autotune;
pub mod bench;
pub mod control;
pub mod excite;
pub mod fakebot;
pub mod record;
pub mod report;
pub mod sweep;
pub mod tune;
pub mod watch;
