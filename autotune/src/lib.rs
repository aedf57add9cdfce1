//! `poise-autotune`: the robot retunes itself from its own data. One state machine
//! ([`machine::Autotune`]) excites the running loop, identifies a model from what it
//! recorded, designs for a target on it, gates the design (stability on the identified
//! model and on models of resampled parts of the window, the size of the step), tries it
//! as a confirm-trial watched live, and keeps it only if the measured cost fell, else rolls
//! back. The same machine drives a live daemon ([`live::LiveRig`]: control socket, state
//! stream and the tuning lease) and the in-process lockstep engine
//! ([`lockstep::LockstepRig`]) through one trait, [`rig::Rig`].
//!
//! The lessons of PX4's and ArduPilot's autotune are built in: no untested gain is ever
//! left in place (each round's set is a confirm-trial the daemon reverts unless kept, and
//! only the final kept set is named `autotune` in the gain history); a killed tuner's
//! excitation and trial end within the lease (1 s); every refusal says why.
//!
//! ```no_run
//! use poise_autotune::{lockstep::LockstepRig, machine::{Autotune, Options}, target::Target};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use poise_engine::plant::params::PlantKey;
//! let mut cfg = poise_engine::Config::default();
//! cfg.sim.plant.overrides.set(PlantKey::MP, 0.4); // a heavier robot than the model says
//! let mut rig = LockstepRig::new(&cfg)?;
//! let nominal = poise_engine::model::Models::from_config(&cfg).d;
//! let options = Options::new(Target::parse("lqr:4", false)?, nominal);
//! let report = Autotune::new(&mut rig, options, &mut |line| eprintln!("{line}")).run()?;
//! println!("{}", report.json());
//! # Ok(())
//! # }
//! ```
//!
//! The modules: [`target`] (what to design for, its cost), [`measure`] (J and the
//! figures of a window), [`identify`] (least squares from one window), [`rig`] (the
//! trait), [`machine`] (the phases), [`lockstep`] and [`live`] (the two rigs).

#![deny(missing_docs)]

pub mod identify;
pub mod live;
pub mod lockstep;
pub mod machine;
pub mod measure;
pub mod rig;
pub mod target;
