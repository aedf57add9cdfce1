//! Test plugin (cdylib `libpoise_plugin_testkit.so`): the shared [`StateFeedback`] law,
//! plus create parameters that make an entry point panic, so tests can prove a panic
//! becomes an error code and never unwinds into the host.
//!
//! - `panic_in=create|reset|step|destroy` (default `none`);
//! - `panic_at_tick=N`: with `panic_in=step`, steps before tick N run normally;
//! - every other key goes to [`StateFeedback`].
//!
//! Its `design` echoes the request as `{"echo":"<request>"}`, fails on `fail` and panics
//! on `panic`.

#![forbid(unsafe_code)]
#![deny(missing_docs)]

use poise_plugin::{BoxError, Controller, Gains, Params, StateFeedback, StepInput};

const SCHEMA: &str = r#"[
 {"name":"panic_in","type":"string","default":"none","unit":"","description":"entry point that panics: none, create, reset, step, destroy"},
 {"name":"panic_at_tick","type":"u64","default":0,"unit":"tick","description":"with panic_in=step: first tick that panics"},
 {"name":"friction","type":"bool","default":true,"unit":"","description":"as StateFeedback"},
 {"name":"friction_b","type":"f64","default":0.19,"unit":"V/(rad/s)","description":"as StateFeedback"},
 {"name":"friction_c","type":"f64","default":0.4,"unit":"V","description":"as StateFeedback"},
 {"name":"friction_deadband_rad_s","type":"f64","default":0.1,"unit":"rad/s","description":"as StateFeedback"},
 {"name":"friction_sign","type":"string","default":"command","unit":"","description":"as StateFeedback"}
]"#;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PanicIn {
    None,
    Reset,
    Step,
    Destroy,
}

/// The state-feedback law, panicking in `reset`, `step` or `destroy` when asked to.
pub struct Testkit {
    law: StateFeedback,
    panic_in: PanicIn,
    panic_at_tick: u64,
}

impl Controller for Testkit {
    fn create(params: &Params) -> Result<Self, BoxError> {
        let panic_in = match params.choice_or(
            "panic_in",
            &["none", "create", "reset", "step", "destroy"],
            "none",
        )? {
            "create" => panic!("testkit: asked to panic in create"),
            "reset" => PanicIn::Reset,
            "step" => PanicIn::Step,
            "destroy" => PanicIn::Destroy,
            _ => PanicIn::None,
        };
        let panic_at_tick = params.u64_or("panic_at_tick", 0)?;
        let rest = Params::from_pairs(params.iter().filter(|(k, _)| !k.starts_with("panic_")));
        let law = StateFeedback::from_params(&rest)?;
        Ok(Self {
            law,
            panic_in,
            panic_at_tick,
        })
    }

    fn reset(&mut self, _x: &[f64; 4], _r_rad: f64) {
        if self.panic_in == PanicIn::Reset {
            panic!("testkit: asked to panic in reset");
        }
    }

    fn accepts_gains(&self, gains: &Gains) -> bool {
        self.law.accepts_gains(gains)
    }

    fn step(&mut self, input: &StepInput, gains: &Gains) -> f64 {
        if self.panic_in == PanicIn::Step && input.tick >= self.panic_at_tick {
            panic!("testkit: asked to panic in step at tick {}", input.tick);
        }
        self.law.step(input, gains)
    }

    const HAS_DESIGN: bool = true;

    fn design(request: &str) -> Result<String, BoxError> {
        match request {
            "fail" => Err("testkit: cannot design from `fail`".into()),
            "panic" => panic!("testkit: asked to panic in design"),
            _ => Ok(format!("{{\"echo\":\"{request}\"}}")),
        }
    }
}

impl Drop for Testkit {
    fn drop(&mut self) {
        if self.panic_in == PanicIn::Destroy {
            panic!("testkit: asked to panic in destroy");
        }
    }
}

poise_plugin::export_controller!(
    Testkit,
    "testkit",
    "state feedback that panics on request (tests only)",
    SCHEMA
);
