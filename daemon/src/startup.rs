//! The controller `poised` starts with: the configured plugin, or — when it cannot be
//! loaded — no controller, disarmed, so the daemon stays up and a working one can be
//! switched in.

use crate::error::RunError;
use poise_engine::config::Config;
use poise_engine::controllers::{self, NoController, parse_pairs};
use poise_engine::engine::ControllerSlot;
use poise_engine::model::Models;
use poise_engine::validate::check_gains;

/// The first controller and its gains.
pub struct FirstController {
    /// Ready for the engine (instance id 1).
    pub slot: Box<ControllerSlot>,
    /// Its gains (zeros for no controller).
    pub k: Vec<f64>,
    /// The configured plugin loaded; `false`: no controller, and the daemon starts disarmed.
    pub loaded: bool,
}

impl FirstController {
    /// The name the service reports: the plugin's, or `none`.
    pub fn name(&self, cfg: &Config) -> String {
        if self.loaded {
            cfg.controller.plugin.clone()
        } else {
            "none".into()
        }
    }
}

/// Load the configured controller; a plugin that does not load degrades to no controller,
/// gains that fail the model check stop the start.
pub fn first_controller(cfg: &Config, models: &Models) -> Result<FirstController, RunError> {
    let pairs = parse_pairs(&cfg.controller.params_text()).map_err(RunError::ControllerParams)?;
    match controllers::load(
        &cfg.plugin_dir(),
        &cfg.controller.plugin,
        &pairs,
        cfg.controller.gains.as_deref(),
        models,
        1,
    ) {
        Ok(l) => {
            let check =
                check_gains(&l.k, models, &cfg.safety, cfg.controller.force).map_err(|source| {
                    RunError::InitialGains {
                        plugin: cfg.controller.plugin.clone(),
                        source,
                    }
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
            Ok(FirstController {
                slot: l.slot,
                k: l.k,
                loaded: true,
            })
        }
        Err(e) => {
            tracing::error!(
                "controller `{}` could not be loaded: {e}; running with no controller, disarmed",
                cfg.controller.plugin
            );
            Ok(FirstController {
                slot: Box::new(ControllerSlot {
                    stepper: Box::new(NoController),
                    id: 1,
                    name: "none".into(),
                }),
                k: vec![0.0; 4],
                loaded: false,
            })
        }
    }
}
