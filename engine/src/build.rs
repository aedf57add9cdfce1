//! Putting an engine together from a configuration: the model, the first controller (the
//! configured plugin with its given or designed gains, checked against the safety bounds),
//! the driver, the supervisor limits and the starting reference. `poised` and
//! [`crate::lockstep`] both build their engine here, so a lockstep run in the daemon and
//! one in-process start from the same tick 0.

use crate::config::{Config, DriverKind};
use crate::controllers::{self, NoController, parse_pairs};
use crate::driver::Driver;
use crate::driver::serial::{SerialDriver, SerialHandle};
use crate::driver::sim::SimDriver;
use crate::engine::{ControllerSlot, Engine, EngineParts, GainSlot, Mailbox};
use crate::excite::Excitation;
use crate::model::Models;
use crate::supervisor::Limits;
use crate::validate::{GainLayout, check_gains};
use poise_ipc::GainSource;
use poise_plugin::PoiseGains;
use std::sync::Arc;

/// What to do when the configured controller cannot be loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnLoadFailure {
    /// Log it and run with no controller, disarmed, so a daemon stays up and a working
    /// controller can be switched in (`poised`).
    RunWithout,
    /// Fail the build (an experiment without its controller means nothing).
    Fail,
}

/// How to build the engine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuildOptions {
    /// Lockstep: virtual time, no wall-clock figures in the samples.
    pub virtual_clock: bool,
    /// What a controller that cannot be loaded does to the build.
    pub on_load_failure: OnLoadFailure,
}

/// Why an engine could not be built. Each message names the key or plugin at fault.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// `controller.params` is not a list of key=value pairs.
    #[error("{0}")]
    Params(#[from] poise_plugin::ParamError),
    /// The configured plugin could not be loaded, created or designed.
    #[error("controller `{plugin}`: {reason}")]
    Load {
        /// The plugin name from the configuration.
        plugin: String,
        /// What went wrong.
        reason: crate::controllers::LoadError,
    },
    /// The controller's gains fail the safety check.
    #[error("controller.gains of plugin `{plugin}`: {reason}")]
    Gains {
        /// The plugin name from the configuration.
        plugin: String,
        /// What the check found.
        reason: crate::validate::GainError,
    },
    /// The gain vector does not fit a gain set.
    #[error("{0}")]
    GainSet(#[from] poise_plugin::GainSetError),
    /// The driver could not be opened.
    #[error("{0}")]
    Driver(#[from] crate::driver::DriverError),
    /// The configured reference is invalid.
    #[error("reference: {0}")]
    Reference(#[from] poise_control::ReferenceError),
}

/// The first controller, as the engine starts with it.
#[derive(Debug, Clone, PartialEq)]
pub struct InitialController {
    /// The plugin's name, or `none` when it could not be loaded.
    pub name: String,
    /// The gains it starts with.
    pub k: Vec<f64>,
    /// The gains it takes: 4, or 5 with integral action.
    pub layout: GainLayout,
    /// The configured plugin was loaded (false: running with no controller, disarmed).
    pub loaded: bool,
}

/// An engine ready for its first tick, and what the process around it needs to know.
pub struct Built {
    /// The engine.
    pub engine: Engine,
    /// Its mailbox (the service thread's side).
    pub mailbox: Arc<Mailbox>,
    /// The serial link's handle, for a serial driver.
    pub serial: Option<SerialHandle>,
    /// The controller it starts with.
    pub controller: InitialController,
    /// The model the gains were designed and checked on.
    pub models: Models,
}

/// The supervisor limits of a configuration.
pub fn limits_of(cfg: &Config) -> Limits {
    Limits {
        arm_max_rad: cfg.safety.arm_max_deg.to_radians(),
        fall_rad: cfg.safety.fall_deg.to_radians(),
        u_max_v: cfg.safety.u_max_v,
        stale_ticks: cfg.driver.stale_ticks,
    }
}

/// Build the engine `cfg` describes.
///
/// # Errors
/// A [`BuildError`] naming the parameter, plugin, gains, driver or reference at fault.
pub fn build(cfg: &Config, opts: BuildOptions) -> Result<Built, BuildError> {
    let models = Models::from_config(cfg);
    let (slot, controller) = initial_controller(cfg, &models, opts.on_load_failure)?;
    let gains = PoiseGains::new(1, &controller.k).map_err(BuildError::GainSet)?;
    let reference = cfg.reference.to_reference();
    reference.validate()?;
    let (driver, serial) = make_driver(cfg)?;
    let mailbox = Mailbox::new();
    let engine = Engine::new(
        mailbox.clone(),
        EngineParts {
            driver,
            controller: slot,
            gains: GainSlot {
                gains,
                source: GainSource::Config,
            },
            limits: limits_of(cfg),
            arm_at_start: cfg.safety.arm_at_start && controller.loaded,
            dt_s: cfg.period_ns() as f64 * 1e-9,
            excitation: config_excitation(cfg),
            virtual_clock: opts.virtual_clock,
            reference,
        },
    );
    Ok(Built {
        engine,
        mailbox,
        serial,
        controller,
        models,
    })
}

/// The lockstep `[sim] excitation_v`: Gaussian, from tick 0 to the end, paused while
/// disarmed, through the same generator as a request's. Its σ is bounded by `[safety]
/// excite_max_v` (validated), its samples are not clipped there: a simulation input that
/// stays Gaussian (clipping σ = 0.5 V at 1.5 V moved the DD figures of `ddmeas` by half).
/// A request's excitation is clipped at the cap on the robot.
fn config_excitation(cfg: &Config) -> Option<Excitation> {
    (cfg.sim.excitation_v > 0.0).then(|| {
        Excitation::gaussian(
            cfg.sim.excitation_v,
            cfg.sim.seed,
            cfg.period_ns() as f64 * 1e-9,
            f64::INFINITY,
        )
    })
}

/// The configured driver, and for a serial one the handle on its link (status, pacing).
fn make_driver(cfg: &Config) -> Result<(Box<dyn Driver>, Option<SerialHandle>), BuildError> {
    match cfg.driver.kind {
        DriverKind::Sim => Ok((
            Box::new(SimDriver::new(cfg).map_err(BuildError::Driver)?),
            None,
        )),
        DriverKind::Serial => {
            let d = SerialDriver::new(cfg).map_err(BuildError::Driver)?;
            let h = d.handle();
            Ok((Box::new(d), Some(h)))
        }
    }
}

/// The starting controller: the configured plugin, or — when it cannot be loaded and the
/// caller allows it — no controller, disarmed.
fn initial_controller(
    cfg: &Config,
    models: &Models,
    on_failure: OnLoadFailure,
) -> Result<(Box<ControllerSlot>, InitialController), BuildError> {
    let pairs = parse_pairs(&cfg.controller.params_text()).map_err(BuildError::Params)?;
    let plugin = &cfg.controller.plugin;
    match controllers::load(
        &cfg.plugin_dir(),
        plugin,
        &pairs,
        cfg.controller.gains.as_deref(),
        models,
        cfg.safety.u_max_v,
        1,
    ) {
        Ok(l) => {
            let check = check_gains(&l.k, l.layout, models, &cfg.safety, cfg.controller.force)
                .map_err(|reason| BuildError::Gains {
                    plugin: plugin.clone(),
                    reason,
                })?;
            tracing::info!(
                "controller {} with K = {:?} ({}), closed-loop |z|max = {:.4}",
                l.slot.name,
                l.k,
                if l.designed {
                    "designed by the plugin"
                } else {
                    "from the config"
                },
                check.spectral_radius
            );
            let c = InitialController {
                name: plugin.clone(),
                k: l.k,
                layout: l.layout,
                loaded: true,
            };
            Ok((l.slot, c))
        }
        Err(reason) if on_failure == OnLoadFailure::Fail => Err(BuildError::Load {
            plugin: plugin.clone(),
            reason,
        }),
        Err(e) => {
            tracing::error!(
                "controller `{plugin}` could not be loaded: {e}; running with no controller, disarmed"
            );
            let slot = Box::new(ControllerSlot {
                stepper: Box::new(NoController),
                id: 1,
                name: "none".into(),
            });
            let c = InitialController {
                name: "none".into(),
                k: vec![0.0; 4],
                layout: GainLayout::State,
                loaded: false,
            };
            Ok((slot, c))
        }
    }
}
