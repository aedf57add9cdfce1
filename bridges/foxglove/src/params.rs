//! The parameters `poise foxglove` shows in Foxglove's Parameters panel, what the daemon's
//! status says they are, and what a write of one asks the daemon's control service.

use foxglove::websocket::{Parameter, ParameterType, ParameterValue};
use poise_ipc::{ControlKind, ControlReply, ControlRequest, ReferenceCommand, ReferenceMode};

/// The gain set in use: K1..K4, then the controller's extra values (array of numbers).
pub const GAINS: &str = "poise.gains";
/// The controller plugin in use (string); a write switches to the named plugin.
pub const CONTROLLER: &str = "poise.controller";
/// Whether the supervisor drives the motors (bool); a write arms or disarms.
pub const ARMED: &str = "poise.armed";
/// The wheel-angle reference r [rad] (number); a write holds r at the value.
pub const REFERENCE: &str = "poise.reference_rad";
/// Every parameter, in the order a `getParameters` of all of them lists them.
pub const NAMES: [&str; 4] = [GAINS, CONTROLLER, ARMED, REFERENCE];

/// What the daemon runs with, as the parameters show it.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// The active gain set's values.
    pub gains: Vec<f64>,
    /// The controller plugin's name.
    pub controller: String,
    /// Armed.
    pub armed: bool,
    /// r of the newest sample, none before the first one.
    pub reference_rad: Option<f64>,
}

impl Snapshot {
    /// From a status reply, with r from the newest sample.
    pub fn from_status(reply: &ControlReply, reference_rad: Option<f64>) -> Snapshot {
        let s = &reply.status;
        Snapshot {
            gains: s.k().unwrap_or(&[]).to_vec(),
            controller: s.controller().unwrap_or("?").to_string(),
            armed: s.armed(),
            reference_rad,
        }
    }

    /// The parameter `name`, or none for a name that is not ours (or r before any sample).
    pub fn parameter(&self, name: &str) -> Option<Parameter> {
        match name {
            GAINS => Some(Parameter::float64_array(GAINS, self.gains.iter().copied())),
            CONTROLLER => Some(Parameter::string(CONTROLLER, self.controller.clone())),
            ARMED => Some(Parameter::bool(ARMED, self.armed)),
            REFERENCE => self.reference_rad.map(|r| Parameter::float64(REFERENCE, r)),
            _ => None,
        }
    }

    /// The parameters named (all of them for none), and the names that are not ours.
    pub fn parameters(&self, names: &[String]) -> (Vec<Parameter>, Vec<String>) {
        if names.is_empty() {
            return (
                NAMES.iter().filter_map(|n| self.parameter(n)).collect(),
                Vec::new(),
            );
        }
        let mut unknown = Vec::new();
        let mut found = Vec::new();
        for n in names {
            if NAMES.contains(&n.as_str()) {
                found.extend(self.parameter(n));
            } else {
                unknown.push(n.clone());
            }
        }
        (found, unknown)
    }
}

/// Why a parameter write was not sent to the daemon.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// A name that is not one of [`NAMES`].
    #[error(
        "unknown parameter {0:?}: poise foxglove has poise.gains, poise.controller, poise.armed and poise.reference_rad"
    )]
    Unknown(String),
    /// A value of the wrong type.
    #[error("{name}: expected {expected}, got {got}")]
    WrongType {
        /// The parameter.
        name: String,
        /// What it takes.
        expected: &'static str,
        /// What came.
        got: String,
    },
    /// A write without a value (an unset parameter).
    #[error("{0}: no value given (poise parameters cannot be unset)")]
    NoValue(String),
    /// A write while the bridge runs without `--allow-control`.
    #[error("{0} is read-only: poise foxglove runs without --allow-control")]
    ReadOnly(String),
    /// The request could not be built (a name or a gain set too long for it).
    #[error("{name}: {source}")]
    Request {
        /// The parameter.
        name: String,
        /// What the request builder said.
        #[source]
        source: poise_ipc::IpcError,
    },
}

/// A parameter write, checked for its name and type.
#[derive(Debug, Clone, PartialEq)]
pub enum Write {
    /// `poise gains set K…` (validated by the daemon).
    Gains(Vec<f64>),
    /// `poise controller switch NAME`.
    Controller(String),
    /// `poise arm` (true) or `poise disarm` (false).
    Armed(bool),
    /// `poise reference hold R`.
    Reference(f64),
}

fn describe(v: &ParameterValue) -> String {
    match v {
        ParameterValue::Integer(i) => format!("the integer {i}"),
        ParameterValue::Float64(x) => format!("the number {x}"),
        ParameterValue::Bool(b) => format!("the boolean {b}"),
        ParameterValue::String(s) => format!("the string {s:?}"),
        ParameterValue::Array(a) => format!("an array of {} value(s)", a.len()),
        ParameterValue::Dict(_) => "a dict".to_string(),
    }
}

fn number(v: &ParameterValue) -> Option<f64> {
    match v {
        ParameterValue::Float64(x) => Some(*x),
        // JSON has one number type: 1 arrives as an integer.
        ParameterValue::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

impl Write {
    /// The write a `setParameters` entry asks for.
    ///
    /// # Errors
    /// [`ParamError::Unknown`], [`ParamError::NoValue`] or [`ParamError::WrongType`].
    pub fn parse(p: &Parameter) -> Result<Write, ParamError> {
        if !NAMES.contains(&p.name.as_str()) {
            return Err(ParamError::Unknown(p.name.clone()));
        }
        let v = p
            .value
            .as_ref()
            .ok_or_else(|| ParamError::NoValue(p.name.clone()))?;
        let wrong = |expected: &'static str, got: String| ParamError::WrongType {
            name: p.name.clone(),
            expected,
            got,
        };
        // A byte array arrives as a base64 string: never a name or a number.
        if p.r#type == Some(ParameterType::ByteArray) {
            return Err(wrong(Self::expected(&p.name), "a byte array".into()));
        }
        match (p.name.as_str(), v) {
            (GAINS, ParameterValue::Array(items)) => items
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    number(x).ok_or_else(|| {
                        wrong(
                            "an array of numbers",
                            format!("{} as value {}", describe(x), i + 1),
                        )
                    })
                })
                .collect::<Result<Vec<f64>, _>>()
                .map(Write::Gains),
            (CONTROLLER, ParameterValue::String(s)) => Ok(Write::Controller(s.clone())),
            (ARMED, ParameterValue::Bool(b)) => Ok(Write::Armed(*b)),
            (REFERENCE, x) if number(x).is_some() => Ok(Write::Reference(number(x).unwrap_or(0.0))),
            (name, x) => Err(wrong(Self::expected(name), describe(x))),
        }
    }

    fn expected(name: &str) -> &'static str {
        match name {
            GAINS => "an array of numbers",
            CONTROLLER => "a string (a controller plugin's name)",
            ARMED => "a boolean",
            _ => "a number [rad]",
        }
    }

    /// The parameter written.
    pub fn name(&self) -> &'static str {
        match self {
            Write::Gains(_) => GAINS,
            Write::Controller(_) => CONTROLLER,
            Write::Armed(_) => ARMED,
            Write::Reference(_) => REFERENCE,
        }
    }

    /// The control request the CLI command of the same write sends.
    ///
    /// # Errors
    /// [`ParamError::Request`] when the values do not fit a request.
    pub fn request(&self) -> Result<ControlRequest, ParamError> {
        let req = match self {
            Write::Gains(k) => ControlRequest::set_gains(k, 0, false),
            Write::Controller(name) => ControlRequest::switch_controller(name, ""),
            Write::Armed(true) => Ok(ControlRequest::new(ControlKind::Arm)),
            Write::Armed(false) => Ok(ControlRequest::new(ControlKind::Disarm)),
            Write::Reference(r) => ControlRequest::set_reference(
                ReferenceCommand {
                    mode: ReferenceMode::Hold,
                    value_rad: *r,
                    rate_rad_s: 0.0,
                    amplitude_rad: 0.0,
                    period_s: 0.0,
                },
                "",
            ),
        };
        req.map_err(|source| ParamError::Request {
            name: self.name().to_string(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str, value: ParameterValue) -> Parameter {
        Parameter {
            name: name.into(),
            value: Some(value),
            r#type: None,
        }
    }

    #[test]
    fn writes_of_each_parameter_become_the_cli_requests() {
        use ParameterValue as V;
        let w = Write::parse(&p(GAINS, V::Array(vec![V::Float64(-0.5), V::Integer(-5)]))).unwrap();
        assert_eq!(w, Write::Gains(vec![-0.5, -5.0]));
        let r = w.request().unwrap();
        assert_eq!(r.kind().unwrap(), ControlKind::SetGains);
        assert_eq!(r.values().unwrap(), &[-0.5, -5.0]);
        assert!(!r.force());
        let r = Write::parse(&p(ARMED, V::Bool(false)))
            .unwrap()
            .request()
            .unwrap();
        assert_eq!(r.kind().unwrap(), ControlKind::Disarm);
        let r = Write::parse(&p(CONTROLLER, V::String("bessel".into())))
            .unwrap()
            .request()
            .unwrap();
        assert_eq!(r.name().unwrap(), "bessel");
        let r = Write::parse(&p(REFERENCE, V::Integer(2)))
            .unwrap()
            .request()
            .unwrap();
        let cmd = r.reference().unwrap();
        assert_eq!((cmd.mode, cmd.value_rad), (ReferenceMode::Hold, 2.0));
    }

    #[test]
    fn a_wrong_name_type_or_missing_value_is_named() {
        use ParameterValue as V;
        let e = |p: &Parameter| Write::parse(p).unwrap_err().to_string();
        assert!(e(&p("poise.kp", V::Float64(1.0))).starts_with("unknown parameter \"poise.kp\""));
        assert_eq!(
            e(&p(GAINS, V::String("1 2 3 4".into()))),
            "poise.gains: expected an array of numbers, got the string \"1 2 3 4\""
        );
        assert_eq!(
            e(&p(GAINS, V::Array(vec![V::Float64(1.0), V::Bool(true)]))),
            "poise.gains: expected an array of numbers, got the boolean true as value 2"
        );
        assert_eq!(
            e(&p(ARMED, V::Integer(1))),
            "poise.armed: expected a boolean, got the integer 1"
        );
        assert_eq!(
            e(&p(REFERENCE, V::String("x".into()))),
            "poise.reference_rad: expected a number [rad], got the string \"x\""
        );
        let unset = Parameter {
            name: CONTROLLER.into(),
            value: None,
            r#type: None,
        };
        assert!(e(&unset).contains("no value given"));
        let bytes = Parameter {
            name: CONTROLLER.into(),
            value: Some(V::String("AAEC".into())),
            r#type: Some(ParameterType::ByteArray),
        };
        assert!(e(&bytes).contains("got a byte array"));
    }

    #[test]
    fn a_snapshot_lists_what_is_asked_and_names_the_rest() {
        let s = Snapshot {
            gains: vec![1.0, 2.0, 3.0, 4.0],
            controller: "lqr".into(),
            armed: true,
            reference_rad: None,
        };
        let (all, unknown) = s.parameters(&[]);
        // No sample yet: no r.
        assert_eq!(all.len(), 3);
        assert!(unknown.is_empty());
        let (some, unknown) = s.parameters(&[ARMED.into(), "nope".into()]);
        assert_eq!(some, vec![Parameter::bool(ARMED, true)]);
        assert_eq!(unknown, vec!["nope".to_string()]);
    }
}
