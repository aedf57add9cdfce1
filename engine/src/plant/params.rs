//! The physical parameters of the plant by name, and a set of overrides of them: what
//! `[sim.plant]` holds (below the configuration, which parses it).

use poise_control::BalboaParams;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// What is wrong with a parameter's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueProblem {
    /// Negative or not finite, where 0 is allowed.
    Negative,
    /// Not a finite positive number.
    NotPositive,
}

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

    pub(crate) fn slot(self, p: &mut BalboaParams) -> &mut f64 {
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
    /// The [`ValueProblem`] the value has.
    pub fn check(self, value: f64) -> Result<(), ValueProblem> {
        let may_be_zero = matches!(self, PlantKey::IW | PlantKey::MotorB | PlantKey::MotorC);
        match (may_be_zero, value.is_finite()) {
            (true, true) if value >= 0.0 => Ok(()),
            (true, _) => Err(ValueProblem::Negative),
            (false, true) if value > 0.0 => Ok(()),
            (false, _) => Err(ValueProblem::NotPositive),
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
