//! poise-plugin: the C ABI of controller plugins (versioned vtable and header), the host loader, and the export macro for Rust plugins.
//!
//! - [`abi`]: the `#[repr(C)]` types, mirrored by `include/poise_plugin.h`;
//! - [`host`]: [`Plugin::load`], [`Instance::step`] (real-time safe), [`resolve_plugin`];
//! - [`Controller`] + [`export_controller!`]: write a plugin in Rust;
//! - [`StateFeedback`]: the law `u = −K·(x − x_ref) + b·φ̇ + c·sgn(φ̇)` all plugins share;
//! - [`design`] + [`state_feedback_plugin!`]: the offline design request/reply and a
//!   whole state-feedback plugin from one design function;
//! - [`testing`]: build the C test plugins and find workspace cdylibs from tests.

pub mod abi;
pub mod design;
mod export;
pub mod host;
pub mod params;
pub mod state_feedback;
pub mod testing;

pub use abi::{Gains, PoiseGains, PoiseStepInput, PoiseStepOutput, StepInput, StepOutput};
pub use design::{DesignRequest, design_reply};
pub use export::Controller;
pub use host::{
    Instance, Plugin, PluginError, StepFault, available_plugins, plugin_file_name, resolve_plugin,
};
pub use params::{ParamError, Params, split_pair};
pub use state_feedback::{FrictionSign, STATE_FEEDBACK_SCHEMA, StateFeedback};

/// Used by [`export_controller!`]; not a stable API.
#[doc(hidden)]
pub mod __export {
    pub use crate::export::{
        create, design, design_with, destroy, nul_terminated, panic_message, reset, step,
        write_c_str,
    };
}
