//! One module per command of `poise`. Each takes its parsed arguments and the target daemon,
//! prints its result (a line for people, one JSON object with `--json`) and returns a
//! [`CliError`](crate::error::CliError) on refusal. Commands use the formats and the
//! analysis below them; one command uses another only to run its work, always in one
//! direction: a sweep runs experiments, `bench experiment` times them, and an experiment
//! against a running daemon subscribes to its state as `watch` does.

pub mod bench;
pub mod control;
pub mod experiment;
pub mod fakebot;
pub mod record;
pub mod report;
pub mod sweep;
pub mod tune;
pub mod watch;
