//! `poised --check-config FILE`: everything the daemon checks at start, without starting
//! it — the file parses and every value is in range (done by loading it), the driver can
//! be built, the plugin directory exists, the plugin resolves, loads, is created with its
//! parameters and designs (or is given) gains that pass the model check, the reference is
//! valid and the users and groups of `[control]` exist. Where the daemon would degrade
//! (a plugin that does not load runs as "no controller"), the check fails instead: the file
//! asks for something that does not work.

use crate::access::Access;
use poise_engine::config::{Config, DriverKind};
use poise_engine::controllers::{self, parse_pairs};
use poise_engine::model::Models;
use poise_engine::validate::check_gains;

/// Check `cfg` (already parsed and range-checked); the lines describe what it would run.
pub fn check(cfg: &Config) -> Result<Vec<String>, String> {
    let mut notes = vec![format!(
        "instance `{}`, {} Hz",
        cfg.instance, cfg.loop_.rate_hz
    )];
    match cfg.driver.kind {
        DriverKind::Sim => {
            poise_engine::driver::sim::SimDriver::new(cfg).map_err(|e| format!("driver: {e}"))?;
            notes.push(format!(
                "driver sim ({:?} plant, seed {})",
                cfg.sim.plant, cfg.sim.seed
            ));
        }
        DriverKind::Serial => {
            if !cfg.driver.path.is_empty() && !std::path::Path::new(&cfg.driver.path).exists() {
                return Err(format!(
                    "driver.path = {:?}: no such device",
                    cfg.driver.path
                ));
            }
            notes.push(format!("driver serial {}", cfg.driver.path));
        }
    }
    let dir = cfg.plugin_dir();
    if !dir.is_dir() {
        return Err(format!(
            "plugins.dir = {:?}: {} is not a directory",
            cfg.plugins.dir,
            dir.display()
        ));
    }
    let models = Models::from_config(cfg);
    let pairs = parse_pairs(&cfg.controller.params_text())
        .map_err(|e| format!("controller.params: {e}"))?;
    let loaded = controllers::load(
        &dir,
        &cfg.controller.plugin,
        &pairs,
        cfg.controller.gains.as_deref(),
        &models,
        1,
    )
    .map_err(|e| {
        format!(
            "controller.plugin = {:?} in {}: {e}",
            cfg.controller.plugin,
            dir.display()
        )
    })?;
    let what = if loaded.designed {
        "designed by the plugin"
    } else {
        "controller.gains"
    };
    let gc = check_gains(&loaded.k, &models, &cfg.safety, cfg.controller.force)
        .map_err(|e| format!("{what} {:?}: {e}", loaded.k))?;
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
        .map_err(|e| format!("reference: {e}"))?;
    let access = Access::from_config(&cfg.control)?;
    notes.push(format!("control requests from {}", access.describe));
    Ok(notes)
}
