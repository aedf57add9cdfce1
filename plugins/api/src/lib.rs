//! poise-plugin: the C ABI of controller plugins (versioned vtable and header), the host loader, and the export macro for Rust plugins.
//!
//! - [`abi`]: the `#[repr(C)]` types, mirrored by `include/poise_plugin.h`;
//! - [`host`]: [`Plugin::load`], [`Instance::step`] (real-time safe), [`resolve_plugin`];
//! - [`Controller`] + [`export_controller!`]: write a plugin in Rust;
//! - [`StateFeedback`]: the law `u = −K·(x − x_ref) + b·φ̇ + c·sgn(φ̇)` all plugins share;
//! - [`design`] + [`state_feedback_plugin!`]: the offline design request/reply and a
//!   whole state-feedback plugin from one design function;
//! - [`testing`]: build the C test plugins and find workspace cdylibs from tests.
//!
//! # Example: write a plugin
//!
//! A plugin is a `cdylib` crate (`[lib] crate-type = ["cdylib"]`) holding a [`Controller`]
//! and one [`export_controller!`] line; `poised` then loads `libpoise_plugin_<name>.so`
//! from its plugin directory. The gains belong to the daemon and come with every `step`.
//!
//! ```
//! use poise_plugin::{BoxError, Controller, Gains, Params, StepInput};
//!
//! /// u = −K·(x − x_ref), limited to ±`limit_v`.
//! struct Clamped {
//!     limit_v: f64,
//! }
//!
//! impl Controller for Clamped {
//!     fn create(params: &Params) -> Result<Self, BoxError> {
//!         params.check_known(&["limit_v"])?;
//!         let limit_v = params.f64_or("limit_v", 6.0)?;
//!         Ok(Clamped { limit_v })
//!     }
//!
//!     fn reset(&mut self, _x: &[f64; 4], _r_rad: f64) {} // stateless: bumpless anyway
//!
//!     fn step(&mut self, input: &StepInput, gains: &Gains) -> f64 {
//!         let e = [input.x[0] - input.r_rad, input.x[1], input.x[2], input.x[3]];
//!         let u: f64 = -gains.as_slice().iter().zip(e).map(|(k, e)| k * e).sum::<f64>();
//!         u.clamp(-self.limit_v, self.limit_v)
//!     }
//!
//!     fn accepts_gains(&self, gains: &Gains) -> bool {
//!         gains.len == 4
//!     }
//! }
//!
//! const SCHEMA: &str = r#"[{"name":"limit_v","type":"f64","default":6.0,"unit":"V","description":"output limit"}]"#;
//! poise_plugin::export_controller!(Clamped, "clamped", "state feedback with an output limit", SCHEMA);
//!
//! // That is the whole plugin. The host finds the vtable through the exported symbol:
//! // SAFETY: `poise_controller_v1` returns a pointer to a static vtable.
//! let vtable = unsafe { &*poise_controller_v1() };
//! assert_eq!(vtable.abi_version, poise_plugin::abi::POISE_ABI_VERSION);
//! assert!(vtable.design.is_none());
//!
//! // What `step` computes, called directly:
//! let mut c = Clamped::create(&Params::parse("limit_v=3")?)?;
//! let gains = Gains::new(1, &[-0.25, -5.25, -0.16, -0.5])?;
//! let input = StepInput { tick: 0, dt_s: 0.01, x: [0.0, 1.0, 0.0, 0.0], r_rad: 0.0 };
//! assert_eq!(c.step(&input, &gains), 3.0);
//! # Ok::<(), BoxError>(())
//! ```
//!
//! A host loads such a library with [`resolve_plugin`] and [`Plugin::load`], then
//! [`Plugin::create`] an [`Instance`] and calls [`Instance::step`] each tick.

#![deny(missing_docs)]

pub mod abi;
pub mod design;
mod export;
pub mod host;
pub mod params;
pub mod state_feedback;
pub mod testing;

pub use abi::{
    GainSetError, Gains, PoiseGains, PoiseStepInput, PoiseStepOutput, PoiseStepReport, StepInput,
    StepOutput, StepReport,
};
pub use design::{DesignRequest, DesignRequestError, design_reply};
pub use export::{BoxError, Controller};
pub use host::{
    Instance, Plugin, PluginError, StepFault, available_plugins, plugin_file_name, resolve_plugin,
};
pub use params::{ParamError, Params, split_pair};
pub use state_feedback::{FrictionSign, Integrator, STATE_FEEDBACK_SCHEMA, StateFeedback};

/// Used by [`export_controller!`]; not a stable API.
#[doc(hidden)]
pub mod __export {
    pub use crate::export::{
        DesignFunction, create, design, design_by, design_with, destroy, nul_terminated,
        panic_message, report, reset, step, write_c_str,
    };
}
