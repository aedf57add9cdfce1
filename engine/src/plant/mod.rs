//! The simulated robot's own physical parameters: `[sim.plant]` and the `--plant` /
//! `--plant-scale` flags override fields of `BalboaParams` for the simulated robot only.
//! `[model]`, every plugin's design and the estimator keep the nominal parameters
//! (`BalboaParams::default()`), as on a real robot whose parameters are not known exactly
//! (DESIGN.md, Autotune): a controller designed on the model then meets a robot that
//! differs from it.
//!
//! [`params`] names the parameters and holds a set of overrides (the configuration parses
//! them); [`flags`] reads the command-line flags and applies them over a configuration.

pub mod flags;
pub mod params;

pub use flags::{PlantArg, PlantFlagError, PlantFlags};
pub use params::{
    Difference, PlantKey, PlantOverrides, PlantSetting, PlantSettingError, ValueProblem,
    differences_text,
};
