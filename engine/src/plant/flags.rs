//! The `--plant` and `--plant-scale` flags of `poised`, `poise experiment` and `poise
//! sweep`, checked and applied over a configuration's `[sim.plant]`.

use crate::config::{InvalidKey, PlantKind, SimPlant};
use crate::plant::params::{PlantKey, PlantOverrides, PlantSetting, PlantSettingError};
use poise_control::BalboaParams;
use std::str::FromStr;

/// One `--plant` flag: the plant kind (`linear`, `nonlinear`), or one parameter's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantArg {
    /// `sim.plant.kind`.
    Kind(PlantKind),
    /// `KEY=VALUE`: the parameter's value in the simulated robot.
    Set(PlantSetting),
}

impl FromStr for PlantArg {
    type Err = PlantSettingError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "linear" => Ok(PlantArg::Kind(PlantKind::Linear)),
            "nonlinear" => Ok(PlantArg::Kind(PlantKind::Nonlinear)),
            s => s.parse().map(PlantArg::Set),
        }
    }
}

/// Why a set of `--plant` / `--plant-scale` flags was refused; each names the flag.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantFlagError {
    /// Two kinds.
    #[error("--plant {0:?} and --plant {1:?}: the plant is one kind")]
    TwoKinds(PlantKind, PlantKind),
    /// The same parameter twice in one form.
    #[error("{flag} {key}: given twice")]
    Twice {
        /// `--plant` or `--plant-scale`.
        flag: &'static str,
        /// The parameter.
        key: PlantKey,
    },
    /// A value and a scale factor for the same parameter.
    #[error("--plant {key}=… and --plant-scale {key}=…: a value or a scale factor, not both")]
    ValueAndScale {
        /// The parameter.
        key: PlantKey,
    },
    /// A scale factor that is not a positive number.
    #[error("--plant-scale {key}={factor}: a scale factor must be a positive number")]
    Factor {
        /// The parameter.
        key: PlantKey,
        /// The factor given.
        factor: f64,
    },
    /// A value that is not physical (named `--plant KEY` / `--plant-scale KEY`).
    #[error(transparent)]
    Value(#[from] InvalidKey),
}

/// The `--plant` and `--plant-scale` flags of a command, checked and resolved: the kind,
/// if given, and each parameter's value in the simulated robot (a scale factor times the
/// nominal value).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantFlags {
    kind: Option<PlantKind>,
    values: PlantOverrides,
}

impl PlantFlags {
    /// `plant` (`--plant`) and `scale` (`--plant-scale`) resolved against the nominal
    /// parameters.
    ///
    /// # Errors
    /// [`PlantFlagError`]: two kinds, a parameter given twice or as a value and a scale, a
    /// scale factor that is not positive, or a value that is not physical.
    pub fn new(plant: &[PlantArg], scale: &[PlantSetting]) -> Result<PlantFlags, PlantFlagError> {
        let nominal = BalboaParams::default();
        let mut flags = PlantFlags::default();
        let mut put = |flag: &'static str, key: PlantKey, v: f64| {
            if flags.values.get(key).is_some() {
                return Err(PlantFlagError::Twice { flag, key });
            }
            key.check(v).map_err(|problem| InvalidKey {
                key: format!("{flag} {key}"),
                value: Some(v.to_string()),
                problem: problem.into(),
            })?;
            flags.values.set(key, v);
            Ok(())
        };
        for a in plant {
            match *a {
                PlantArg::Kind(_) => {}
                PlantArg::Set(s) => put("--plant", s.key, s.value)?,
            }
        }
        for s in scale {
            if plant
                .iter()
                .any(|a| matches!(a, PlantArg::Set(p) if p.key == s.key))
            {
                return Err(PlantFlagError::ValueAndScale { key: s.key });
            }
            if !(s.value.is_finite() && s.value > 0.0) {
                return Err(PlantFlagError::Factor {
                    key: s.key,
                    factor: s.value,
                });
            }
            put("--plant-scale", s.key, s.value * s.key.of(&nominal))?;
        }
        for a in plant {
            if let PlantArg::Kind(k) = *a {
                match flags.kind {
                    Some(first) if first != k => return Err(PlantFlagError::TwoKinds(first, k)),
                    _ => flags.kind = Some(k),
                }
            }
        }
        Ok(flags)
    }

    /// The kind `--plant` gave, if any.
    pub fn kind(&self) -> Option<PlantKind> {
        self.kind
    }

    /// No flag was given.
    pub fn is_empty(&self) -> bool {
        self.kind.is_none() && self.values.is_empty()
    }

    /// Lay the flags over `plant` (the configuration's `sim.plant`): a flag replaces the
    /// file's value of its parameter.
    pub fn apply(&self, plant: &mut SimPlant) {
        if let Some(k) = self.kind {
            plant.kind = k;
        }
        for (k, v) in self.values.iter() {
            plant.overrides.set(k, v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::params::*;

    fn set(s: &str) -> PlantSetting {
        s.parse().unwrap()
    }

    #[test]
    fn every_key_names_its_field() {
        let mut p = BalboaParams::default();
        for (i, k) in PlantKey::ALL.into_iter().enumerate() {
            assert_eq!(k as usize, i);
            assert_eq!(PlantKey::from_name(k.name()), Some(k));
            *k.slot(&mut p) = 100.0 + i as f64;
        }
        // Each key reaches its own field (a distinct value in each).
        assert_eq!(p.m_p_kg, 100.0);
        assert_eq!(p.l_m, 102.0);
        assert_eq!(p.i_w_kgm2, 105.0);
        assert_eq!(p.motor_a_v_per_nm, 107.0);
        assert_eq!(p.battery_v, 110.0);
        assert_eq!(PlantKey::from_name("m_q_kg"), None);
    }

    #[test]
    fn no_override_is_the_nominal_robot() {
        let nominal = BalboaParams::default();
        assert_eq!(PlantOverrides::default().apply(&nominal), nominal);
        let mut o = PlantOverrides::default();
        o.set(PlantKey::MP, 0.4);
        o.set(PlantKey::G, nominal.g_mps2);
        let p = o.apply(&nominal);
        assert_eq!(p.m_p_kg, 0.4);
        assert_eq!(
            BalboaParams {
                m_p_kg: nominal.m_p_kg,
                ..p
            },
            nominal
        );
        // Set to its nominal value is no difference.
        let d = o.differences(&nominal);
        assert_eq!(d.len(), 1);
        assert_eq!(
            (d[0].key, d[0].plant, d[0].nominal),
            (PlantKey::MP, 0.4, 0.316)
        );
    }

    #[test]
    fn settings_parse_and_name_what_is_wrong() {
        assert_eq!(
            set("m_p_kg=0.4"),
            PlantSetting {
                key: PlantKey::MP,
                value: 0.4
            }
        );
        assert_eq!(
            "linear".parse::<PlantArg>().unwrap(),
            PlantArg::Kind(PlantKind::Linear)
        );
        let e = "m_q_kg=1".parse::<PlantSetting>().unwrap_err().to_string();
        assert!(e.contains("`m_q_kg`") && e.contains("battery_v"), "{e}");
        let e = "m_p_kg=heavy".parse::<PlantSetting>().unwrap_err();
        assert_eq!(e.to_string(), "m_p_kg=heavy: not a number");
        assert!(matches!(
            "m_p_kg".parse::<PlantSetting>(),
            Err(PlantSettingError::NotAPair(_))
        ));
    }

    #[test]
    fn flags_resolve_scales_on_the_nominal_value() {
        let f = PlantFlags::new(
            &[
                PlantArg::Set(set("m_p_kg=0.4")),
                PlantArg::Kind(PlantKind::Linear),
            ],
            &[set("l_m=2"), set("motor_c_v=1")],
        )
        .unwrap();
        assert_eq!(f.kind(), Some(PlantKind::Linear));
        let mut plant = SimPlant {
            kind: PlantKind::Nonlinear,
            overrides: PlantOverrides::default(),
        };
        plant.overrides.set(PlantKey::MP, 0.5);
        plant.overrides.set(PlantKey::R, 0.05);
        f.apply(&mut plant);
        assert_eq!(plant.kind, PlantKind::Linear);
        let o = &plant.overrides;
        // The flag replaces the file's value; the file's others stay.
        assert_eq!(o.get(PlantKey::MP), Some(0.4));
        assert_eq!(o.get(PlantKey::R), Some(0.05));
        assert_eq!(o.get(PlantKey::L), Some(2.0 * 0.023));
        assert_eq!(o.get(PlantKey::MotorC), Some(0.4));
        assert_eq!(o.get(PlantKey::G), None);
        assert!(PlantFlags::new(&[], &[]).unwrap().is_empty());
    }

    #[test]
    fn flags_refuse_duplicates_conflicts_and_non_physical_values() {
        let refusal = |p: &[&str], s: &[&str]| {
            let p: Vec<PlantArg> = p.iter().map(|t| t.parse().unwrap()).collect();
            let s: Vec<PlantSetting> = s.iter().map(|t| set(t)).collect();
            PlantFlags::new(&p, &s).unwrap_err()
        };
        assert_eq!(
            refusal(&["m_p_kg=0.4", "m_p_kg=0.5"], &[]),
            PlantFlagError::Twice {
                flag: "--plant",
                key: PlantKey::MP
            }
        );
        assert_eq!(
            refusal(&[], &["l_m=1.1", "l_m=1.2"]),
            PlantFlagError::Twice {
                flag: "--plant-scale",
                key: PlantKey::L
            }
        );
        let e = refusal(&["m_p_kg=0.4"], &["m_p_kg=1.1"]);
        assert_eq!(e, PlantFlagError::ValueAndScale { key: PlantKey::MP });
        assert_eq!(
            e.to_string(),
            "--plant m_p_kg=… and --plant-scale m_p_kg=…: a value or a scale factor, not both"
        );
        assert_eq!(
            refusal(&["linear", "nonlinear"], &[]),
            PlantFlagError::TwoKinds(PlantKind::Linear, PlantKind::Nonlinear)
        );
        for f in ["0", "-1", "inf", "nan"] {
            let e = refusal(&[], &[&format!("r_m={f}")]);
            assert!(
                matches!(
                    e,
                    PlantFlagError::Factor {
                        key: PlantKey::R,
                        ..
                    }
                ),
                "{f}: {e}"
            );
        }
        assert_eq!(
            refusal(&["m_w_kg=0"], &[]).to_string(),
            "--plant m_w_kg = 0: must be a positive number"
        );
        assert_eq!(
            refusal(&["motor_b_v_per_radps=-0.1"], &[]).to_string(),
            "--plant motor_b_v_per_radps = -0.1: must be a number >= 0"
        );
        // 0 is physical for the friction terms and the wheels' inertia.
        let p: Vec<PlantArg> = ["motor_c_v=0", "i_w_kgm2=0"]
            .iter()
            .map(|t| t.parse().unwrap())
            .collect();
        assert!(PlantFlags::new(&p, &[]).is_ok());
        // A factor whose product overflows is named by its flag.
        let e = refusal(&[], &["battery_v=1e308"]).to_string();
        assert!(e.starts_with("--plant-scale battery_v = inf"), "{e}");
    }
}
