//! `poised --check-config FILE`: everything the daemon checks at start, without starting
//! it — the file parses and every value is in range (done by loading it), the driver can
//! be built, the plugin directory exists, the plugin resolves, loads, is created with its
//! parameters and designs (or is given) gains that pass the model check, the reference is
//! valid and the users and groups of `[control]` exist. Where the daemon would degrade
//! (a plugin that does not load runs as "no controller"), the check fails instead: the file
//! asks for something that does not work.

use crate::access::{Access, AccessError};
use poise_engine::config::{Config, DriverKind};
use poise_engine::controllers::{self, LoadError, parse_pairs};
use poise_engine::model::Models;
use poise_engine::validate::{GainError, check_gains};
use std::path::PathBuf;

/// What makes a configuration one the daemon would not run as asked; each names the key.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// The simulated driver cannot be built.
    #[error("driver: {0}")]
    Driver(poise_engine::driver::DriverError),
    /// The serial device does not exist.
    #[error("driver.path = {0:?}: no such device")]
    NoDevice(String),
    /// The plugin directory does not exist.
    #[error("plugins.dir = {configured:?}: {} is not a directory", resolved.display())]
    PluginDir {
        /// As configured.
        configured: String,
        /// As resolved.
        resolved: PathBuf,
    },
    /// `controller.params` is not `key=value` pairs.
    #[error("controller.params: {0}")]
    Params(poise_plugin::ParamError),
    /// The plugin does not resolve, load, create or design.
    #[error("controller.plugin = {plugin:?} in {}: {source}", dir.display())]
    Plugin {
        /// The configured plugin.
        plugin: String,
        /// The plugin directory.
        dir: PathBuf,
        /// Why (boxed: a plugin error is large next to the others).
        source: Box<LoadError>,
    },
    /// The gains fail the model check.
    #[error("{what} {gains:?}: {source}")]
    Gains {
        /// `controller.gains`, or `designed by the plugin`.
        what: &'static str,
        /// The gains.
        gains: Vec<f64>,
        /// Why the check refused them.
        source: GainError,
    },
    /// The reference is invalid.
    #[error("reference: {0}")]
    Reference(poise_control::ReferenceError),
    /// A `[control]` name does not resolve.
    #[error(transparent)]
    Access(#[from] AccessError),
}

/// Check `cfg` (already parsed and range-checked); the lines describe what it would run.
pub fn check(cfg: &Config) -> Result<Vec<String>, CheckError> {
    let mut notes = vec![format!(
        "instance `{}`, {} Hz",
        cfg.instance, cfg.loop_.rate_hz
    )];
    match cfg.driver.kind {
        DriverKind::Sim => {
            poise_engine::driver::sim::SimDriver::new(cfg).map_err(CheckError::Driver)?;
            notes.push(format!(
                "driver sim ({:?} plant, seed {})",
                cfg.sim.plant.kind, cfg.sim.seed
            ));
            let differs = cfg.plant_differences();
            if !differs.is_empty() {
                notes.push(format!(
                    "simulated robot differs from the model: {}",
                    poise_engine::plant::differences_text(&differs)
                ));
            }
        }
        DriverKind::Serial => {
            if !cfg.driver.path.is_empty() && !std::path::Path::new(&cfg.driver.path).exists() {
                return Err(CheckError::NoDevice(cfg.driver.path.clone()));
            }
            notes.push(format!("driver serial {}", cfg.driver.path));
        }
    }
    let dir = cfg.plugin_dir();
    if !dir.is_dir() {
        return Err(CheckError::PluginDir {
            configured: cfg.plugins.dir.clone(),
            resolved: dir,
        });
    }
    let models = Models::from_config(cfg);
    let pairs = parse_pairs(&cfg.controller.params_text()).map_err(CheckError::Params)?;
    let loaded = controllers::load(
        &dir,
        &cfg.controller.plugin,
        &pairs,
        cfg.controller.gains.as_deref(),
        &models,
        cfg.safety.u_max_v,
        1,
    )
    .map_err(|source| CheckError::Plugin {
        plugin: cfg.controller.plugin.clone(),
        dir: dir.clone(),
        source: Box::new(source),
    })?;
    let what = if loaded.designed {
        "designed by the plugin"
    } else {
        "controller.gains"
    };
    let gc = check_gains(
        &loaded.k,
        loaded.layout,
        &models,
        &cfg.safety,
        cfg.controller.force,
    )
    .map_err(|source| CheckError::Gains {
        what,
        gains: loaded.k.clone(),
        source,
    })?;
    notes.push(format!(
        "controller {} from {}, K = {:?} ({what}), closed-loop |z|max = {:.4}",
        loaded.slot.name,
        dir.display(),
        loaded.k,
        gc.spectral_radius
    ));
    cfg.reference
        .to_reference()
        .validate()
        .map_err(CheckError::Reference)?;
    let access = Access::from_config(&cfg.control)?;
    notes.push(format!("control requests from {}", access.describe()));
    Ok(notes)
}
