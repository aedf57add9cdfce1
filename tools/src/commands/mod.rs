//! One module per command of `poise`. Each takes its parsed arguments and the target daemon,
//! prints its result (a line for people, one JSON object with `--json`) and returns a
//! [`CliError`](crate::error::CliError) on refusal. Commands use the formats and the
//! analysis below them, never one another — except where one command runs another's work
//! (a sweep runs experiments, `bench experiment` times them), always in that direction.

pub mod bench;
pub mod control;
pub mod experiment;
pub mod fakebot;
pub mod record;
pub mod report;
pub mod sweep;
pub mod tune;
pub mod watch;
