//! The supervisor: the last word on what reaches the motors. It arms only near upright,
//! disarms on a fall, a non-finite or faulting controller, or a stale sensor, and saturates
//! the command; every transition is reported so the service thread can log it.

/// Why the supervisor disarmed (or refused to arm).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisarmCause {
    /// Asked for.
    Request,
    /// |θ| passed the fall limit, or the state is not finite.
    Fall,
    /// The controller's output is NaN or infinite.
    NonFiniteOutput,
    /// The controller plugin faulted.
    PluginFault,
    /// No fresh sensor frame for too long.
    StaleSensor,
}

impl DisarmCause {
    /// The cause in words.
    pub fn as_str(self) -> &'static str {
        match self {
            DisarmCause::Request => "disarm requested",
            DisarmCause::Fall => "fall detected",
            DisarmCause::NonFiniteOutput => "controller output not finite",
            DisarmCause::PluginFault => "controller plugin fault",
            DisarmCause::StaleSensor => "sensor stale",
        }
    }
}

/// Why an arm request was refused: the first condition that failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmRefusal {
    /// No fresh sensor frame for this many ticks.
    StaleSensor {
        /// Ticks since the last fresh frame (`u32::MAX`: none yet).
        age_ticks: u32,
    },
    /// The state estimate has a NaN or infinity in it.
    NonFiniteState,
    /// The body is not near upright.
    NotUpright {
        /// The pitch at the refusal \[deg\].
        theta_deg: f64,
    },
}

impl ArmRefusal {
    /// The reason in words, for the log and the reply; `arm_max_deg` is the limit.
    pub fn describe(&self, arm_max_deg: f64) -> String {
        match *self {
            // A driver that never had a frame reports the largest age.
            ArmRefusal::StaleSensor {
                age_ticks: u32::MAX,
            } => "the sensor is stale (no frame yet)".into(),
            ArmRefusal::StaleSensor { age_ticks } => {
                format!("the sensor is stale (no fresh frame for {age_ticks} ticks)")
            }
            ArmRefusal::NonFiniteState => "the state estimate is not finite".into(),
            ArmRefusal::NotUpright { theta_deg } => format!(
                "|theta| = {:.1} deg, must be below {arm_max_deg} deg",
                theta_deg.abs()
            ),
        }
    }
}

/// A change of the supervisor's state, reported off the real-time thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transition {
    /// Armed.
    Armed {
        /// The tick it took effect.
        tick: u64,
    },
    /// Disarmed.
    Disarmed {
        /// The tick it took effect.
        tick: u64,
        /// Why.
        cause: DisarmCause,
    },
    /// An arm request was refused.
    ArmRefused {
        /// The tick of the refused request.
        tick: u64,
        /// The first condition that failed.
        why: ArmRefusal,
    },
}

/// The supervisor's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Arm only when |θ| is below this \[rad\].
    pub arm_max_rad: f64,
    /// Disarm when |θ| passes this \[rad\].
    pub fall_rad: f64,
    /// Saturation of u \[V\].
    pub u_max_v: f64,
    /// Sensor age \[ticks\] at which it counts as stale.
    pub stale_ticks: u32,
}

/// What the controller produced this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ControllerOutput {
    Voltage(f64),
    Fault,
}

/// The supervisor's verdict for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Verdict {
    /// The command written to the motors \[V\].
    pub(crate) u_v: f64,
    pub(crate) armed: bool,
    pub(crate) saturated: bool,
    pub(crate) fell: bool,
    pub(crate) nonfinite: bool,
    pub(crate) plugin_fault: bool,
    pub(crate) stale: bool,
    pub(crate) transition: Option<Transition>,
}

#[derive(Debug, Clone)]
pub(crate) struct Supervisor {
    limits: Limits,
    armed: bool,
    /// A fall latches until the robot is back near upright, so it cannot re-arm lying down.
    fallen: bool,
    arm_requested: bool,
    disarm_requested: bool,
}

impl Supervisor {
    pub(crate) fn new(limits: Limits) -> Self {
        Self {
            limits,
            armed: false,
            fallen: false,
            arm_requested: false,
            disarm_requested: false,
        }
    }

    pub(crate) fn armed(&self) -> bool {
        self.armed
    }

    pub(crate) fn limits(&self) -> Limits {
        self.limits
    }

    pub(crate) fn set_limits(&mut self, limits: Limits) {
        self.limits = limits;
    }

    /// Ask to arm at the next tick (granted only near upright with a fresh sensor).
    pub(crate) fn request_arm(&mut self) {
        self.arm_requested = true;
        self.disarm_requested = false;
    }

    pub(crate) fn request_disarm(&mut self) {
        self.disarm_requested = true;
        self.arm_requested = false;
    }

    /// Decide this tick's command from the state estimate, the sensor's age in ticks, and
    /// what the controller produced.
    pub(crate) fn check(
        &mut self,
        tick: u64,
        x: &[f64; 4],
        sensor_age_ticks: u32,
        out: ControllerOutput,
    ) -> Verdict {
        let theta = x[1];
        let stale = sensor_age_ticks >= self.limits.stale_ticks;
        let state_ok = x.iter().all(|v| v.is_finite());
        let fell = !state_ok || theta.abs() > self.limits.fall_rad;
        if fell {
            self.fallen = true;
        } else if theta.abs() < self.limits.arm_max_rad {
            self.fallen = false;
        }
        let (raw, plugin_fault) = match out {
            ControllerOutput::Voltage(u) => (u, false),
            ControllerOutput::Fault => (0.0, true),
        };
        let nonfinite = !raw.is_finite();
        let mut transition = None;

        if self.armed {
            let cause = if self.disarm_requested {
                Some(DisarmCause::Request)
            } else if plugin_fault {
                Some(DisarmCause::PluginFault)
            } else if nonfinite {
                Some(DisarmCause::NonFiniteOutput)
            } else if stale {
                Some(DisarmCause::StaleSensor)
            } else if fell {
                Some(DisarmCause::Fall)
            } else {
                None
            };
            if let Some(cause) = cause {
                self.armed = false;
                transition = Some(Transition::Disarmed { tick, cause });
            }
        } else if self.arm_requested {
            // A fall latches only until |θ| < arm_max, the arming condition itself, so
            // `fallen` needs no reason of its own here.
            let refusal = if stale {
                Some(ArmRefusal::StaleSensor {
                    age_ticks: sensor_age_ticks,
                })
            } else if !state_ok {
                Some(ArmRefusal::NonFiniteState)
            } else if self.fallen || theta.abs() >= self.limits.arm_max_rad {
                Some(ArmRefusal::NotUpright {
                    theta_deg: theta.to_degrees(),
                })
            } else {
                None
            };
            transition = Some(match refusal {
                None => {
                    self.armed = true;
                    Transition::Armed { tick }
                }
                Some(why) => Transition::ArmRefused { tick, why },
            });
        }
        self.arm_requested = false;
        self.disarm_requested = false;

        let (u_v, saturated) = if self.armed && !nonfinite && !plugin_fault {
            let u = raw.clamp(-self.limits.u_max_v, self.limits.u_max_v);
            (u, u != raw)
        } else {
            (0.0, false)
        };
        Verdict {
            u_v,
            armed: self.armed,
            saturated,
            fell,
            nonfinite,
            plugin_fault,
            stale,
            transition,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sup() -> Supervisor {
        Supervisor::new(Limits {
            arm_max_rad: 5f64.to_radians(),
            fall_rad: 45f64.to_radians(),
            u_max_v: 7.2,
            stale_ticks: 5,
        })
    }

    fn x(theta_deg: f64) -> [f64; 4] {
        [0.0, theta_deg.to_radians(), 0.0, 0.0]
    }

    const OK: ControllerOutput = ControllerOutput::Voltage(1.0);

    #[test]
    fn starts_disarmed_and_commands_nothing() {
        let mut s = sup();
        let v = s.check(0, &x(0.0), 0, OK);
        assert!(!v.armed);
        assert_eq!(v.u_v, 0.0);
        assert_eq!(v.transition, None);
    }

    #[test]
    fn arms_only_near_upright() {
        let mut s = sup();
        s.request_arm();
        let v = s.check(3, &x(6.0), 0, OK);
        assert!(!v.armed);
        assert_eq!(
            v.transition,
            Some(Transition::ArmRefused {
                tick: 3,
                why: ArmRefusal::NotUpright {
                    theta_deg: 6.000000000000001
                }
            })
        );
        s.request_arm();
        let v = s.check(4, &x(4.0), 0, OK);
        assert!(v.armed);
        assert_eq!(v.transition, Some(Transition::Armed { tick: 4 }));
        assert_eq!(v.u_v, 1.0);
    }

    #[test]
    fn disarms_on_each_cause() {
        let cases: [(f64, u32, ControllerOutput, DisarmCause); 4] = [
            (50.0, 0, OK, DisarmCause::Fall),
            (
                0.0,
                0,
                ControllerOutput::Voltage(f64::NAN),
                DisarmCause::NonFiniteOutput,
            ),
            (0.0, 0, ControllerOutput::Fault, DisarmCause::PluginFault),
            (0.0, 5, OK, DisarmCause::StaleSensor),
        ];
        for (theta, age, out, cause) in cases {
            let mut s = sup();
            s.request_arm();
            assert!(s.check(0, &x(0.0), 0, OK).armed);
            let v = s.check(1, &x(theta), age, out);
            assert!(!v.armed, "{cause:?}");
            assert_eq!(v.u_v, 0.0);
            assert_eq!(v.transition, Some(Transition::Disarmed { tick: 1, cause }));
        }
    }

    #[test]
    fn an_arm_refusal_names_the_first_failed_condition() {
        let mut s = sup();
        s.request_arm();
        // Upright but stale: the staleness is the reason, not θ.
        let v = s.check(7, &x(0.5), 6, OK);
        assert!(!v.armed);
        let Some(Transition::ArmRefused { tick: 7, why }) = v.transition else {
            panic!("{:?}", v.transition)
        };
        assert_eq!(why, ArmRefusal::StaleSensor { age_ticks: 6 });
        assert_eq!(
            why.describe(5.0),
            "the sensor is stale (no fresh frame for 6 ticks)"
        );
        let never = ArmRefusal::StaleSensor {
            age_ticks: u32::MAX,
        };
        assert_eq!(never.describe(5.0), "the sensor is stale (no frame yet)");
        s.request_arm();
        let v = s.check(8, &[f64::NAN, 0.0, 0.0, 0.0], 0, OK);
        assert!(matches!(
            v.transition,
            Some(Transition::ArmRefused {
                why: ArmRefusal::NonFiniteState,
                ..
            })
        ));
        s.request_arm();
        let v = s.check(9, &x(-7.2), 0, OK);
        let Some(Transition::ArmRefused { why, .. }) = v.transition else {
            panic!("{:?}", v.transition)
        };
        assert_eq!(why.describe(5.0), "|theta| = 7.2 deg, must be below 5 deg");
        // A request is answered once: refused, it is not kept for later.
        assert_eq!(s.check(10, &x(0.0), 0, OK).transition, None);
        assert!(!s.armed());
    }

    #[test]
    fn a_fall_latches_until_upright_again() {
        let mut s = sup();
        s.request_arm();
        s.check(0, &x(0.0), 0, OK);
        s.check(1, &x(80.0), 0, OK);
        // Back under the fall angle but not near upright: still refuses.
        s.request_arm();
        assert!(!s.check(2, &x(3.0 + 10.0), 0, OK).armed);
        s.check(3, &x(1.0), 0, OK);
        s.request_arm();
        assert!(s.check(4, &x(1.0), 0, OK).armed);
    }

    #[test]
    fn saturates_at_the_battery_voltage() {
        let mut s = sup();
        s.request_arm();
        let v = s.check(0, &x(0.0), 0, ControllerOutput::Voltage(-20.0));
        assert_eq!(v.u_v, -7.2);
        assert!(v.saturated);
        let v = s.check(1, &x(0.0), 0, ControllerOutput::Voltage(7.0));
        assert_eq!(v.u_v, 7.0);
        assert!(!v.saturated);
    }

    #[test]
    fn a_nan_state_counts_as_a_fall() {
        let mut s = sup();
        s.request_arm();
        s.check(0, &x(0.0), 0, OK);
        let v = s.check(1, &[0.0, f64::NAN, 0.0, 0.0], 0, OK);
        assert!(!v.armed && v.fell);
    }
}
