//! Lockstep simulation as a library call: build the engine a configuration describes (as
//! `poised` does), run it on a virtual clock for a given robot time as fast as the CPU
//! allows, and hand every sample to the caller. In-process: no iceoryx2 node, no shared
//! memory, no temporary directory, no file. Runs with the same configuration and seed are
//! byte-identical, and identical to `poised --lockstep --samples-out`.

use crate::build::{BuildError, BuildOptions, Built, InitialController, OnLoadFailure, build};
use crate::config::{Config, DriverKind};
use crate::engine::{Mailbox, SampleSink};
use crate::run::run_lockstep;
use poise_ipc::StateSample;

/// Why a lockstep simulation could not run.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    /// The configuration's driver is not the simulated robot.
    #[error("lockstep simulation needs driver.kind = \"sim\"")]
    NotSimulated,
    /// The robot time asked for is not a positive number.
    #[error("duration {0} s: must be a positive number of seconds")]
    Duration(f64),
    /// The engine could not be built (controller, gains, driver, reference).
    #[error(transparent)]
    Build(#[from] BuildError),
}

/// What a finished simulation reports besides its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    /// Ticks run.
    pub ticks: u64,
    /// The controller the run used and its gains.
    pub controller: InitialController,
    /// Engine events that found the mailbox full (0 unless something is badly wrong).
    pub events_dropped: u64,
}

/// Run `duration_s` of robot time of `cfg` in lockstep and return every sample, in order.
///
/// # Errors
/// [`LockstepError`]: a driver other than the simulation, a duration that is not
/// positive, or an engine that cannot be built (for instance a controller that does not
/// load: unlike `poised`, a simulation does not fall back to running with none).
pub fn simulate(cfg: &Config, duration_s: f64) -> Result<Vec<StateSample>, LockstepError> {
    let mut samples = Vec::with_capacity(cfg.ticks_in(duration_s.max(0.0)) as usize);
    simulate_into(cfg, duration_s, &mut samples)?;
    Ok(samples)
}

/// As [`simulate`], handing each sample to `sink` as it is made.
///
/// # Errors
/// As [`simulate`].
pub fn simulate_into(
    cfg: &Config,
    duration_s: f64,
    sink: &mut dyn SampleSink,
) -> Result<Finished, LockstepError> {
    if cfg.driver.kind != DriverKind::Sim {
        return Err(LockstepError::NotSimulated);
    }
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(LockstepError::Duration(duration_s));
    }
    let Built {
        mut engine,
        mailbox,
        controller,
        ..
    } = build(
        cfg,
        BuildOptions {
            virtual_clock: true,
            on_load_failure: OnLoadFailure::Fail,
        },
    )?;
    let ticks = cfg.ticks_in(duration_s);
    let mut draining = Draining {
        inner: sink,
        mailbox: &mailbox,
    };
    run_lockstep(&mut engine, &mailbox, cfg.period_ns(), ticks, &mut draining);
    engine.stop_motors();
    Ok(Finished {
        ticks: engine.tick_count(),
        controller,
        events_dropped: engine.events_dropped,
    })
}

impl SampleSink for Vec<StateSample> {
    fn publish(&mut self, sample: &StateSample) {
        self.push(*sample);
    }
}

/// Passes samples on and empties the engine's event queue after each tick, doing the
/// service thread's part: nobody else reads the events of an in-process run.
struct Draining<'a> {
    inner: &'a mut dyn SampleSink,
    mailbox: &'a Mailbox,
}

impl SampleSink for Draining<'_> {
    fn publish(&mut self, sample: &StateSample) {
        self.inner.publish(sample);
        while self.mailbox.events.pop().is_some() {}
    }
}
