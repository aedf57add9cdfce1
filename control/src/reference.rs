//! Wheel-angle reference profiles r(t): hold, step, ramp, and the reference work's 40 s
//! "thesis-tracking" scenario. Pure functions of time, so the loop and offline tools agree.

/// A reference r(t) \[rad\] as a function of time since the profile started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// r = value.
    Hold {
        /// The held wheel angle \[rad\].
        value_rad: f64,
    },
    /// r = from before `at_s`, `to` after.
    Step {
        /// Angle before the step \[rad\].
        from_rad: f64,
        /// Angle after the step \[rad\].
        to_rad: f64,
        /// Time of the step \[s\].
        at_s: f64,
    },
    /// r moves from `from_rad` at `rate_radps` until it reaches `to_rad`, then holds.
    Ramp {
        /// Start angle \[rad\].
        from_rad: f64,
        /// End angle, held once reached \[rad\].
        to_rad: f64,
        /// Speed of the ramp [rad/s] (its sign is taken from the direction).
        rate_radps: f64,
    },
    /// 0 for 0–10 s, +2.5 rad/s to 12.5 rad over 10–15 s, hold 15–25 s, −2.5 rad/s over
    /// 25–30 s, 0 until 40 s and after.
    ThesisTracking,
    /// r = offset + amplitude·sin(2π t / period).
    Sine {
        /// Centre of the wave \[rad\].
        offset_rad: f64,
        /// Amplitude \[rad\].
        amplitude_rad: f64,
        /// Period \[s\].
        period_s: f64,
    },
    /// r = offset ± amplitude, starting high, switching every period/2.
    Square {
        /// Centre of the wave \[rad\].
        offset_rad: f64,
        /// Amplitude \[rad\].
        amplitude_rad: f64,
        /// Period \[s\].
        period_s: f64,
    },
}

/// Length of the thesis-tracking scenario \[s\].
pub const THESIS_TRACKING_S: f64 = 40.0;

/// Why [`Reference::validate`] refused a reference; each names the parameter and value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    /// A parameter is NaN or infinite.
    #[error("reference {name} is {value}: it must be finite")]
    NotFinite {
        /// The parameter (`value`, `from`, `to`, `at`, `rate`, `offset`, `amplitude`, `period`).
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A ramp that never moves.
    #[error("reference ramp rate is 0: it must be non-zero")]
    ZeroRate,
    /// A periodic reference with a period that is not positive \[s\].
    #[error("reference period is {0} s: it must be positive")]
    Period(f64),
}

impl Reference {
    /// r(t) \[rad\] at `t_s` seconds since the profile started.
    pub fn at(&self, t_s: f64) -> f64 {
        match *self {
            Reference::Hold { value_rad } => value_rad,
            Reference::Step {
                from_rad,
                to_rad,
                at_s,
            } => {
                if t_s < at_s {
                    from_rad
                } else {
                    to_rad
                }
            }
            Reference::Ramp {
                from_rad,
                to_rad,
                rate_radps,
            } => {
                let rate = rate_radps.abs();
                let span = to_rad - from_rad;
                let moved = (rate * t_s.max(0.0)).min(span.abs());
                from_rad + moved.copysign(span)
            }
            Reference::ThesisTracking => thesis_tracking(t_s),
            Reference::Sine {
                offset_rad,
                amplitude_rad,
                period_s,
            } => offset_rad + amplitude_rad * (std::f64::consts::TAU * t_s / period_s).sin(),
            Reference::Square {
                offset_rad,
                amplitude_rad,
                period_s,
            } => {
                let high = (t_s.max(0.0) / period_s).fract() < 0.5;
                offset_rad + if high { amplitude_rad } else { -amplitude_rad }
            }
        }
    }

    /// Every parameter finite, a ramp rate non-zero and a period positive: checked off the
    /// real-time path. The error names the first offending parameter.
    ///
    /// # Errors
    /// A [`ReferenceError`] naming the first offending parameter and its value.
    pub fn validate(&self) -> Result<(), ReferenceError> {
        let finite: &[(&str, f64)] = match self {
            Reference::Hold { value_rad } => &[("value", *value_rad)],
            Reference::Step {
                from_rad,
                to_rad,
                at_s,
            } => &[("from", *from_rad), ("to", *to_rad), ("at", *at_s)],
            Reference::Ramp {
                from_rad,
                to_rad,
                rate_radps,
            } => &[("from", *from_rad), ("to", *to_rad), ("rate", *rate_radps)],
            Reference::ThesisTracking => &[],
            Reference::Sine {
                offset_rad,
                amplitude_rad,
                period_s,
            }
            | Reference::Square {
                offset_rad,
                amplitude_rad,
                period_s,
            } => &[
                ("offset", *offset_rad),
                ("amplitude", *amplitude_rad),
                ("period", *period_s),
            ],
        };
        if let Some(&(name, value)) = finite.iter().find(|(_, v)| !v.is_finite()) {
            return Err(ReferenceError::NotFinite { name, value });
        }
        match *self {
            Reference::Ramp {
                rate_radps: 0.0, ..
            } => Err(ReferenceError::ZeroRate),
            Reference::Sine { period_s, .. } | Reference::Square { period_s, .. }
                if period_s <= 0.0 =>
            {
                Err(ReferenceError::Period(period_s))
            }
            _ => Ok(()),
        }
    }
}

/// The reference work's tracking scenario, r(t) in rad.
pub fn thesis_tracking(t_s: f64) -> f64 {
    const RATE: f64 = 2.5;
    match t_s {
        t if t < 10.0 => 0.0,
        t if t < 15.0 => RATE * (t - 10.0),
        t if t < 25.0 => 12.5,
        t if t < 30.0 => 12.5 - RATE * (t - 25.0),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_tracking_corners() {
        let r = Reference::ThesisTracking;
        for (t, want) in [
            (0.0, 0.0),
            (9.99, 0.0),
            (12.0, 5.0),
            (15.0, 12.5),
            (20.0, 12.5),
            (27.0, 7.5),
            (30.0, 0.0),
            (39.0, 0.0),
            (100.0, 0.0),
        ] {
            assert!((r.at(t) - want).abs() < 1e-12, "r({t}) = {}", r.at(t));
        }
    }

    #[test]
    fn ramp_reaches_its_target_and_holds_either_way() {
        let up = Reference::Ramp {
            from_rad: 1.0,
            to_rad: 3.0,
            rate_radps: 0.5,
        };
        assert_eq!(up.at(2.0), 2.0);
        assert_eq!(up.at(10.0), 3.0);
        let down = Reference::Ramp {
            from_rad: 1.0,
            to_rad: -1.0,
            rate_radps: 0.5,
        };
        assert_eq!(down.at(2.0), 0.0);
        assert_eq!(down.at(10.0), -1.0);
        assert!(
            Reference::Ramp {
                from_rad: 0.0,
                to_rad: 1.0,
                rate_radps: 0.0
            }
            .validate()
            .is_err()
        );
        assert!(
            Reference::Hold {
                value_rad: f64::NAN
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn periodic_references() {
        let s = Reference::Sine {
            offset_rad: 1.0,
            amplitude_rad: 2.0,
            period_s: 4.0,
        };
        assert!((s.at(1.0) - 3.0).abs() < 1e-12);
        assert!((s.at(3.0) + 1.0).abs() < 1e-12);
        let q = Reference::Square {
            offset_rad: 0.0,
            amplitude_rad: 1.0,
            period_s: 2.0,
        };
        assert_eq!((q.at(0.5), q.at(1.5), q.at(2.5)), (1.0, -1.0, 1.0));
        assert!(
            Reference::Sine {
                offset_rad: 0.0,
                amplitude_rad: 1.0,
                period_s: 0.0
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn step_switches_at_its_time() {
        let s = Reference::Step {
            from_rad: 0.0,
            to_rad: 2.0,
            at_s: 1.0,
        };
        assert_eq!(s.at(0.999), 0.0);
        assert_eq!(s.at(1.0), 2.0);
    }
}
