//! Reloading the configuration file on SIGHUP, on the service thread. The new file is read
//! and validated in full first; what it changes is split into what can change while the
//! loop runs (gains, supervisor limits, validation and trial bounds, the reference, control
//! access) and what cannot (driver, rate, instance, plugin, model, real-time setup…), which
//! is refused with a log line. Any error — the file does not parse, a value is out of range,
//! the new gains fail the model check — is logged and changes nothing: the loop runs on.

use crate::access::{Access, AccessError};
use crate::service::{RequestError, Service, limits_of};
use poise_engine::config::{Config, ConfigError};
use poise_engine::plant::PlantFlags;
use poise_engine::validate::{GainError, check_gains};
use std::path::{Path, PathBuf};

/// Where the configuration comes from, with the command-line overrides laid over it, so a
/// reload reads it exactly as the start did.
#[derive(Debug, Clone, Default)]
pub struct ConfigSource {
    /// The configuration file; `None`: the embedded default.
    pub path: Option<PathBuf>,
    /// `--instance`.
    pub instance: Option<String>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--estimator`.
    pub estimator: Option<poise_control::EstimatorKind>,
    /// `--plant` and `--plant-scale`.
    pub plant: PlantFlags,
}

impl ConfigSource {
    /// The file's path, or `embedded default`.
    pub fn describe(&self) -> String {
        self.path
            .as_ref()
            .map_or("embedded default".into(), |p| p.display().to_string())
    }

    /// The file (or the embedded default) with the overrides, validated.
    pub fn load(&self) -> Result<Config, ConfigError> {
        let mut cfg = match &self.path {
            Some(p) => Config::load(p)?,
            None => Config::default(),
        };
        if let Some(i) = &self.instance {
            cfg.instance = i.clone();
        }
        if let Some(s) = self.seed {
            cfg.sim.seed = s;
        }
        if let Some(k) = self.estimator {
            cfg.estimator.kind = k;
        }
        self.plant.apply(&mut cfg.sim.plant);
        cfg.validate().map_err(|error| ConfigError::Invalid {
            origin: self.describe(),
            error,
        })?;
        Ok(cfg)
    }
}

/// One key whose value differs between two configurations.
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    /// The dotted key, e.g. `safety.fall_deg`.
    pub key: String,
    /// The running value (TOML), or `(unset)`.
    pub old: String,
    /// The file's value (TOML), or `(unset)`.
    pub new: String,
}

/// Every leaf key that differs (`controller.params` counts as one leaf).
pub fn diff(old: &Config, new: &Config) -> Vec<Change> {
    fn walk(path: &str, a: Option<&toml::Value>, b: Option<&toml::Value>, out: &mut Vec<Change>) {
        match (a, b) {
            (Some(toml::Value::Table(ta)), Some(toml::Value::Table(tb)))
                if path != "controller.params" =>
            {
                let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(&p, ta.get(k), tb.get(k), out);
                }
            }
            (a, b) if a != b => {
                let show = |v: Option<&toml::Value>| v.map_or("(unset)".into(), |v| v.to_string());
                out.push(Change {
                    key: path.to_string(),
                    old: show(a),
                    new: show(b),
                });
            }
            _ => {}
        }
    }
    let a = toml::Value::try_from(old).expect("config serializes");
    let b = toml::Value::try_from(new).expect("config serializes");
    let mut out = Vec::new();
    walk("", Some(&a), Some(&b), &mut out);
    out
}

/// Keys a running daemon takes from a reload.
fn applies_at_run_time(key: &str) -> bool {
    const KEYS: &[&str] = &[
        "controller.gains",
        "controller.force",
        "safety.arm_max_deg",
        "safety.fall_deg",
        "safety.u_max_v",
        "safety.gain_bound",
        "safety.min_decay_per_s",
        "safety.bumpless_v",
        "driver.stale_ticks",
    ];
    KEYS.contains(&key)
        || ["trial.", "reference.", "control."]
            .iter()
            .any(|p| key.starts_with(p))
}

/// Why a reload changed nothing.
#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    /// The file does not parse, or a value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The new gains fail the model check.
    #[error("controller.gains {gains:?}: {source}")]
    Gains {
        /// The file's gains.
        gains: Vec<f64>,
        /// Why the check refused them.
        source: GainError,
    },
    /// The new reference is invalid.
    #[error("reference: {0}")]
    Reference(poise_control::ReferenceError),
    /// `[control]` names a user or group that does not resolve.
    #[error(transparent)]
    Access(#[from] AccessError),
    /// The tick did not take the new supervisor limits.
    #[error("the loop did not take the new limits: {0}")]
    Limits(RequestError),
}

/// What a reload did, for the log and systemd's STATUS.
#[derive(Debug)]
pub enum Outcome {
    /// Nothing to do, or nothing applicable.
    Unchanged,
    /// These keys took effect (some others may have been refused).
    Applied(Vec<String>),
    /// The file was bad: nothing changed.
    Failed(ReloadError),
}

/// `text` on one line: under systemd every line is its own journal entry.
fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

impl Outcome {
    /// One line for systemd's `STATUS=`.
    pub fn summary(&self) -> String {
        match self {
            Outcome::Unchanged => "reload: nothing applied".into(),
            Outcome::Applied(keys) => format!("reload: applied {}", keys.join(", ")),
            Outcome::Failed(e) => {
                format!(
                    "reload failed, nothing changed: {}",
                    one_line(&e.to_string())
                )
            }
        }
    }
}

/// Reload `source` into the running daemon.
pub fn reload(source: &ConfigSource, service: &mut Service, access: &mut Access) -> Outcome {
    let Some(path) = &source.path else {
        tracing::warn!(
            "SIGHUP: poised runs on the embedded default (no --config); nothing to reload"
        );
        return Outcome::Unchanged;
    };
    tracing::info!("SIGHUP: reloading {}", path.display());
    match try_reload(source, path, service, access) {
        Ok(outcome) => outcome,
        Err(e) => {
            tracing::error!(
                "reload of {} failed, nothing changed: {}",
                path.display(),
                one_line(&e.to_string())
            );
            Outcome::Failed(e)
        }
    }
}

fn try_reload(
    source: &ConfigSource,
    path: &Path,
    service: &mut Service,
    access: &mut Access,
) -> Result<Outcome, ReloadError> {
    let mut new = source.load()?;
    let old = service.config().clone();
    // Display-only, and forced off by --quiet: never a reason to complain.
    new.loop_.status_line = old.loop_.status_line;
    let changes = diff(&old, &new);
    if changes.is_empty() {
        tracing::info!("reload: {} is unchanged", path.display());
        return Ok(Outcome::Unchanged);
    }
    let (apply, refuse): (Vec<Change>, Vec<Change>) = changes
        .into_iter()
        .partition(|c| applies_at_run_time(&c.key));
    for c in &refuse {
        tracing::warn!(
            "reload: {} changed ({} -> {}) but cannot change while poised runs; it takes effect at the next start",
            c.key,
            c.old,
            c.new
        );
    }
    let changed = |prefix: &str| apply.iter().any(|c| c.key.starts_with(prefix));

    // Validate everything before touching anything.
    let gains = match (&new.controller.gains, changed("controller.gains")) {
        (Some(k), true) => {
            check_gains(
                k,
                service.layout(),
                service.models(),
                &new.safety,
                new.controller.force,
            )
            .map_err(|source| ReloadError::Gains {
                gains: k.clone(),
                source,
            })?;
            Some(k.clone())
        }
        (None, true) => {
            tracing::warn!(
                "reload: controller.gains removed; the running gains stay (a reload does not re-design, use `poise controller switch`)"
            );
            None
        }
        _ => None,
    };
    let reference = new.reference.to_reference();
    if changed("reference.") {
        reference.validate().map_err(ReloadError::Reference)?;
    }
    let new_access = Access::from_config(&new.control)?;

    let limit_keys = [
        "safety.arm_max_deg",
        "safety.fall_deg",
        "safety.u_max_v",
        "driver.stale_ticks",
    ];
    if limit_keys.iter().any(|k| changed(k)) {
        let tick = service
            .set_limits(limits_of(&new))
            .map_err(ReloadError::Limits)?;
        tracing::info!(
            "reload: supervisor limits from tick {tick}: arm below {} deg, fall at {} deg, |u| <= {} V, stale after {} ticks",
            new.safety.arm_max_deg,
            new.safety.fall_deg,
            new.safety.u_max_v,
            new.driver.stale_ticks
        );
    }
    // The limits are in; what the service thread checks with follows them.
    service.adopt_checks(
        &new.safety,
        new.driver.stale_ticks,
        &new.trial,
        new.controller.force,
    );
    if let Some(k) = gains {
        match service.apply_reloaded_gains(k.clone()) {
            Ok((id, tick)) => {
                tracing::info!("reload: gain set {id} applied at tick {tick}: K = {k:?}")
            }
            Err(e) => tracing::error!("reload: the new gains were not applied: {e}"),
        }
    }
    if changed("reference.") {
        match service.set_reference(reference, &new.reference) {
            Ok(tick) => tracing::info!("reload: reference {reference:?} from tick {tick}"),
            Err(e) => tracing::error!("reload: the new reference was not applied: {e}"),
        }
    }
    if changed("control.") {
        tracing::info!(
            "reload: control requests now from {}",
            new_access.describe()
        );
        *access = new_access;
        service.adopt_control(&new.control);
    }
    let mut applied = Vec::new();
    for c in &apply {
        tracing::info!("reload: {} = {} (was {})", c.key, c.new, c.old);
        applied.push(c.key.clone());
    }
    if applied.is_empty() {
        return Ok(Outcome::Unchanged);
    }
    service.count_reload();
    Ok(Outcome::Applied(applied))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diff_names_leaf_keys_and_params_whole() {
        let a = Config::default();
        let mut b = a.clone();
        assert!(diff(&a, &b).is_empty());
        b.loop_.rate_hz = 200.0;
        b.controller.gains = Some(vec![1.0, 2.0, 3.0, 4.0]);
        b.controller.params.insert(
            "cost_factor".into(),
            poise_engine::config::ParamValue::Float(2.0),
        );
        let keys: Vec<String> = diff(&a, &b).into_iter().map(|c| c.key).collect();
        assert_eq!(
            keys,
            ["controller.gains", "controller.params", "loop.rate_hz"]
        );
        let c = &diff(&a, &b)[2];
        assert_eq!((c.old.as_str(), c.new.as_str()), ("100.0", "200.0"));
    }

    #[test]
    fn only_run_time_keys_apply() {
        for k in [
            "controller.gains",
            "safety.fall_deg",
            "driver.stale_ticks",
            "trial.u_max_v",
            "reference.value_rad",
            "control.users",
        ] {
            assert!(applies_at_run_time(k), "{k}");
        }
        for k in [
            "loop.rate_hz",
            "driver.kind",
            "driver.path",
            "instance",
            "plugins.dir",
            "controller.plugin",
            "controller.params",
            "realtime.priority",
            "ipc.prefix",
            "safety.arm_at_start",
            "sim.seed",
        ] {
            assert!(!applies_at_run_time(k), "{k}");
        }
    }
}
