//! The simulated robot's own physical parameters: `[sim.plant]` and the `--plant` /
//! `--plant-scale` flags override fields of `BalboaParams` for the simulated robot only.
//! `[model]`, every plugin's design and the estimator keep the nominal parameters
//! (`BalboaParams::default()`), as on a real robot whose parameters are not known exactly
//! (DESIGN.md, Autotune): a controller designed on the model then meets a robot that
//! differs from it.

use crate::config::{InvalidKey, PlantKind, Problem, SimPlant};
use poise_control::BalboaParams;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// A physical parameter of the Balboa, named as its `BalboaParams` field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PlantKey {
    /// `m_p_kg`: body mass \[kg\].
    MP,
    /// `m_w_kg`: mass of both wheels \[kg\].
    MW,
    /// `l_m`: axle to the body's centre of mass \[m\].
    L,
    /// `r_m`: wheel radius \[m\].
    R,
    /// `i_p_kgm2`: body inertia about the axle \[kg m²\].
    IP,
    /// `i_w_kgm2`: inertia of both wheels \[kg m²\].
    IW,
    /// `g_mps2`: gravity \[m/s²\].
    G,
    /// `motor_a_v_per_nm`: motor torque constant a \[V/Nm\].
    MotorA,
    /// `motor_b_v_per_radps`: back-EMF / viscous term b \[V/(rad/s)\].
    MotorB,
    /// `motor_c_v`: Coulomb friction c \[V\].
    MotorC,
    /// `battery_v`: battery voltage, the input saturation \[V\].
    Battery,
}

impl PlantKey {
    /// Every key, in `BalboaParams`' field order.
    pub const ALL: [PlantKey; 11] = [
        PlantKey::MP,
        PlantKey::MW,
        PlantKey::L,
        PlantKey::R,
        PlantKey::IP,
        PlantKey::IW,
        PlantKey::G,
        PlantKey::MotorA,
        PlantKey::MotorB,
        PlantKey::MotorC,
        PlantKey::Battery,
    ];

    /// The names, as in the configuration and on the command line (`ALL`'s order).
    pub const NAMES: [&'static str; 11] = [
        "m_p_kg",
        "m_w_kg",
        "l_m",
        "r_m",
        "i_p_kgm2",
        "i_w_kgm2",
        "g_mps2",
        "motor_a_v_per_nm",
        "motor_b_v_per_radps",
        "motor_c_v",
        "battery_v",
    ];

    /// The field's name.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The key of a field's name.
    pub fn from_name(name: &str) -> Option<PlantKey> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Its value in `p`.
    pub fn of(self, p: &BalboaParams) -> f64 {
        let mut p = *p;
        *self.slot(&mut p)
    }

    fn slot(self, p: &mut BalboaParams) -> &mut f64 {
        // Destructured so that a new field of BalboaParams does not compile here until it
        // has a key.
        let BalboaParams {
            m_p_kg,
            m_w_kg,
            l_m,
            r_m,
            i_p_kgm2,
            i_w_kgm2,
            g_mps2,
            motor_a_v_per_nm,
            motor_b_v_per_radps,
            motor_c_v,
            battery_v,
        } = p;
        match self {
            PlantKey::MP => m_p_kg,
            PlantKey::MW => m_w_kg,
            PlantKey::L => l_m,
            PlantKey::R => r_m,
            PlantKey::IP => i_p_kgm2,
            PlantKey::IW => i_w_kgm2,
            PlantKey::G => g_mps2,
            PlantKey::MotorA => motor_a_v_per_nm,
            PlantKey::MotorB => motor_b_v_per_radps,
            PlantKey::MotorC => motor_c_v,
            PlantKey::Battery => battery_v,
        }
    }

    /// Whether `value` is physical for this parameter: finite, and positive — except the
    /// wheels' inertia and the motor's friction terms b and c, which may be 0.
    ///
    /// # Errors
    /// The [`Problem`] the value has.
    pub fn check(self, value: f64) -> Result<(), Problem> {
        let may_be_zero = matches!(self, PlantKey::IW | PlantKey::MotorB | PlantKey::MotorC);
        match (may_be_zero, value.is_finite()) {
            (true, true) if value >= 0.0 => Ok(()),
            (true, _) => Err(Problem::Negative),
            (false, true) if value > 0.0 => Ok(()),
            (false, _) => Err(Problem::NotPositive),
        }
    }
}

impl fmt::Display for PlantKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The parameters in which the simulated robot differs from the nominal ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantOverrides(BTreeMap<PlantKey, f64>);

impl PlantOverrides {
    /// The override of `key`, if any.
    pub fn get(&self, key: PlantKey) -> Option<f64> {
        self.0.get(&key).copied()
    }

    /// Override `key` with `value` (unchecked: [`crate::Config::validate`] checks it).
    pub fn set(&mut self, key: PlantKey, value: f64) {
        self.0.insert(key, value);
    }

    /// No parameter is overridden.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The overrides, in `BalboaParams`' field order.
    pub fn iter(&self) -> impl Iterator<Item = (PlantKey, f64)> + '_ {
        self.0.iter().map(|(k, v)| (*k, *v))
    }

    /// `nominal` with the overrides applied.
    pub fn apply(&self, nominal: &BalboaParams) -> BalboaParams {
        let mut p = *nominal;
        for (k, v) in self.iter() {
            *k.slot(&mut p) = v;
        }
        p
    }

    /// The overridden parameters whose value is not the nominal one.
    pub fn differences(&self, nominal: &BalboaParams) -> Vec<Difference> {
        self.iter()
            .filter(|&(k, v)| v != k.of(nominal))
            .map(|(key, plant)| Difference {
                key,
                plant,
                nominal: key.of(nominal),
            })
            .collect()
    }
}

/// One parameter in which the simulated robot differs from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difference {
    /// Which.
    pub key: PlantKey,
    /// The simulated robot's value.
    pub plant: f64,
    /// The model's (nominal) value.
    pub nominal: f64,
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} (model {}, ×{:.4})",
            self.key,
            self.plant,
            self.nominal,
            self.plant / self.nominal
        )
    }
}

/// The differences as one line: `m_p_kg = 0.4 (model 0.316, ×1.2658), …`.
pub fn differences_text(d: &[Difference]) -> String {
    d.iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// `KEY=NUMBER`, one `--plant` or `--plant-scale` flag's parameter and number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSetting {
    /// The parameter.
    pub key: PlantKey,
    /// The value (`--plant`) or the factor on the nominal value (`--plant-scale`).
    pub value: f64,
}

/// Why a `KEY=NUMBER` does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantSettingError {
    /// No `=`.
    #[error("{0:?}: expected KEY=NUMBER")]
    NotAPair(String),
    /// The key is not a parameter of the plant.
    #[error("unknown plant parameter `{0}`, expected one of {names}", names = PlantKey::NAMES.join(", "))]
    UnknownKey(String),
    /// The number does not parse.
    #[error("{key}={text}: not a number")]
    NotANumber {
        /// The parameter.
        key: PlantKey,
        /// What was given.
        text: String,
    },
}

impl FromStr for PlantSetting {
    type Err = PlantSettingError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| PlantSettingError::NotAPair(s.to_string()))?;
        let key = PlantKey::from_name(k.trim())
            .ok_or_else(|| PlantSettingError::UnknownKey(k.trim().to_string()))?;
        let value = v
            .trim()
            .parse()
            .map_err(|_| PlantSettingError::NotANumber {
                key,
                text: v.to_string(),
            })?;
        Ok(PlantSetting { key, value })
    }
}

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
                problem,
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
