//! The plant model a design is made or judged on: `--model reference|physical`.

use clap::ValueEnum;
use poise_control::{BalboaParams, StateSpace, balboa_reference};

/// Which continuous model of the Balboa.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Model {
    /// The reference work's rounded A, B.
    Reference,
    /// A, B from the physical parameters.
    Physical,
}

impl Model {
    /// The model's (A, B).
    pub fn state_space(self) -> StateSpace {
        match self {
            Model::Reference => balboa_reference(),
            Model::Physical => BalboaParams::default().model(),
        }
    }

    /// The name as given on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Model::Reference => "reference",
            Model::Physical => "physical",
        }
    }
}
