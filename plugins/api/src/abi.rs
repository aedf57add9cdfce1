//! The C ABI, version 1: plain `#[repr(C)]` types mirrored one-to-one by
//! `include/poise_plugin.h` (a test compiles the header and compares every size, offset
//! and constant).

use std::ffi::{c_char, c_void};

/// ABI version this crate speaks, as host and as plugin.
pub const POISE_ABI_VERSION: u32 = 1;
/// Name of the one function a plugin exports.
pub const POISE_ENTRY_SYMBOL: &str = "poise_controller_v1";
/// Length of the state `x = [φ, θ, φ̇, θ̇]`.
pub const POISE_STATE_DIM: usize = 4;
/// Capacity of a gain set.
pub const POISE_MAX_GAINS: usize = 16;

/// Return code of `reset`, `step` and `design`: success (the other `POISE_E_*` codes are
/// negative; a positive `design` return is the reply size it needs).
pub const POISE_OK: i32 = 0;
/// A required pointer argument was null.
pub const POISE_E_NULL: i32 = -1;
/// An argument is malformed (e.g. `gains.len > 16`).
pub const POISE_E_INVALID: i32 = -2;
/// The plugin caught a panic; the instance is dead and only `destroy` is valid.
pub const POISE_E_PANIC: i32 = -3;
/// `design` failed; the output buffer holds the message.
pub const POISE_E_FAILED: i32 = -4;

/// `PoiseStepOutput::status` of a valid output; anything else is a fault.
pub const POISE_STATUS_OK: u32 = 0;
/// The controller cannot produce a valid output.
pub const POISE_STATUS_FAULT: u32 = 1;
/// The gain set does not fit this controller (length, non-finite entries).
pub const POISE_STATUS_BAD_GAINS: u32 = 2;

/// What `step` is given each tick besides the gains.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoiseStepInput {
    /// Tick index k.
    pub tick: u64,
    /// Period of this tick \[s\].
    pub dt_s: f64,
    /// State `[φ, θ, φ̇, θ̇]` [rad, rad, rad/s, rad/s].
    pub x: [f64; 4],
    /// Wheel-angle reference r(t) \[rad\].
    pub r_rad: f64,
}

/// A gain set, owned by the host and valid for one `step` call.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoiseGains {
    /// The host's id of this gain set (as published on `gains`).
    pub id: u64,
    /// Number of valid entries in `values`.
    pub len: u32,
    /// Zero; explicit padding so C and Rust agree byte for byte.
    pub _reserved: u32,
    /// K (then any extra entries the controller takes), `len` of them valid.
    pub values: [f64; POISE_MAX_GAINS],
}

/// What `step` writes back.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoiseStepOutput {
    /// Motor voltage command \[V\].
    pub u_v: f64,
    /// `POISE_STATUS_*`.
    pub status: u32,
    /// Zero; explicit padding.
    pub _reserved: u32,
}

/// What `report` writes about the last `step`: the law's own output and the integral state
/// it used, for a diagnostic that regresses what the controller did on what it saw.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoiseStepReport {
    /// The controller's output before its own compensation (friction, …): the feedback
    /// part, −K·(x − x_ref) − K₅·x₅ for state feedback \[V\]; NaN if unknown.
    pub u_fb_v: f64,
    /// The integral state x₅ = ∫(φ − r) dt the last step used \[rad·s\]; NaN without
    /// integral action.
    pub x_int: f64,
}

impl PoiseStepReport {
    /// Nothing known: both NaN (a plugin without `report`, or before the first step).
    pub const UNKNOWN: Self = Self {
        u_fb_v: f64::NAN,
        x_int: f64::NAN,
    };
}

impl Default for PoiseStepReport {
    fn default() -> Self {
        Self::UNKNOWN
    }
}

/// `create(params, err, err_len)`: a new instance from `key=value` lines, or null with a
/// message in `err`.
pub type CreateFn =
    unsafe extern "C" fn(params: *const c_char, err: *mut c_char, err_len: usize) -> *mut c_void;
/// `reset(inst, x, r)`: bumpless start from the current state and reference.
pub type ResetFn = unsafe extern "C" fn(inst: *mut c_void, x: *const f64, r: f64) -> i32;
/// `step(inst, input, gains, out)`: one tick, real time.
pub type StepFn = unsafe extern "C" fn(
    inst: *mut c_void,
    input: *const PoiseStepInput,
    gains: *const PoiseGains,
    out: *mut PoiseStepOutput,
) -> i32;
/// `destroy(inst)`: free an instance.
pub type DestroyFn = unsafe extern "C" fn(inst: *mut c_void);
/// `design(request_json, out, out_len)`: offline design, JSON in, JSON out.
pub type DesignFn =
    unsafe extern "C" fn(request_json: *const c_char, out: *mut c_char, out_len: usize) -> i32;
/// `report(inst, out)`: what the last `step` computed (real time, like `step`).
pub type ReportFn = unsafe extern "C" fn(inst: *mut c_void, out: *mut PoiseStepReport) -> i32;
/// Signature of the exported `poise_controller_v1`.
pub type EntryFn = unsafe extern "C" fn() -> *const PoiseControllerV1;

/// The vtable a plugin returns. Function pointers are `Option` so a null from C is
/// representable (same layout as a nullable pointer); the loader rejects null required ones.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PoiseControllerV1 {
    /// [`POISE_ABI_VERSION`] as the plugin was built.
    pub abi_version: u32,
    /// `size_of::<PoiseControllerV1>()` as the plugin was built.
    pub struct_size: u32,
    /// UTF-8, NUL-terminated, static.
    pub name: *const c_char,
    /// One line for `poise controller list`; UTF-8, NUL-terminated, static.
    pub description: *const c_char,
    /// JSON array of `{name, type, default, unit, description}` objects.
    pub param_schema: *const c_char,
    /// Required: [`CreateFn`].
    pub create: Option<CreateFn>,
    /// Required: [`ResetFn`].
    pub reset: Option<ResetFn>,
    /// Required: [`StepFn`].
    pub step: Option<StepFn>,
    /// Required: [`DestroyFn`].
    pub destroy: Option<DestroyFn>,
    /// Optional: offline design.
    pub design: Option<DesignFn>,
    /// Optional, and absent from a vtable of [`POISE_CONTROLLER_V1_BASE_SIZE`] bytes (a
    /// plugin built before it existed): the report of the last step.
    pub report: Option<ReportFn>,
}

/// `struct_size` of a version-1 vtable without the trailing `report` (the first v1
/// layout); the host accepts it and this full `size_of::<PoiseControllerV1>()`.
pub const POISE_CONTROLLER_V1_BASE_SIZE: u32 = 72;

const _: () = assert!(
    std::mem::offset_of!(PoiseControllerV1, report) == POISE_CONTROLLER_V1_BASE_SIZE as usize
);

// SAFETY: the vtable is immutable static data (pointers to static strings and functions),
// so a plugin can keep it in a `static` and the host can share it between threads.
unsafe impl Sync for PoiseControllerV1 {}
// SAFETY: as for `Sync`: nothing behind the pointers is ever written.
unsafe impl Send for PoiseControllerV1 {}

/// Why [`PoiseGains::new`] refused the values; each names the set.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GainSetError {
    /// More values than a gain set holds.
    #[error("gain set {id}: {given} values, at most {POISE_MAX_GAINS} fit")]
    TooMany {
        /// The set's id.
        id: u64,
        /// How many values were given.
        given: usize,
    },
    /// A value is NaN or infinite.
    #[error("gain set {id}: value {index} is {value}")]
    NotFinite {
        /// The set's id.
        id: u64,
        /// Which value.
        index: usize,
        /// The value.
        value: f64,
    },
}

impl PoiseGains {
    /// A gain set from `values` (at most `POISE_MAX_GAINS`, all finite).
    ///
    /// # Errors
    /// A [`GainSetError`] naming the set when there are too many values or one is not
    /// finite.
    pub fn new(id: u64, values: &[f64]) -> Result<Self, GainSetError> {
        if values.len() > POISE_MAX_GAINS {
            return Err(GainSetError::TooMany {
                id,
                given: values.len(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(GainSetError::NotFinite {
                id,
                index,
                value: values[index],
            });
        }
        let mut g = Self::zeroed(id);
        g.values[..values.len()].copy_from_slice(values);
        g.len = values.len() as u32;
        Ok(g)
    }

    /// An empty gain set.
    pub const fn zeroed(id: u64) -> Self {
        Self {
            id,
            len: 0,
            _reserved: 0,
            values: [0.0; POISE_MAX_GAINS],
        }
    }

    /// The valid entries; a `len` beyond capacity (from a broken C host) is clamped.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..(self.len as usize).min(POISE_MAX_GAINS)]
    }
}

/// Rust-side name of [`PoiseStepInput`].
pub type StepInput = PoiseStepInput;
/// Rust-side name of [`PoiseGains`].
pub type Gains = PoiseGains;
/// Rust-side name of [`PoiseStepOutput`].
pub type StepOutput = PoiseStepOutput;
/// Rust-side name of [`PoiseStepReport`].
pub type StepReport = PoiseStepReport;
