//! Plugin side in Rust: the [`Controller`] trait and the [`export_controller!`] macro that
//! turns an implementation into the C vtable. Every shim catches panics: a panic becomes
//! an error code (or a null instance), never an unwind into C.
//!
//! [`export_controller!`]: crate::export_controller

use std::any::Any;
use std::ffi::{CStr, c_char, c_void};
use std::panic::{AssertUnwindSafe, catch_unwind};

use crate::abi::*;
use crate::params::Params;

/// The error of a plugin's `create` or `design`: any error (a [`crate::ParamError`], a
/// design library's error, or a `String`), so a plugin can use `?` on all of them. It
/// crosses the C boundary as its message.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A controller a Rust plugin exports. `reset` and `step` run on the real-time thread:
/// no allocation, no locks, no I/O.
pub trait Controller: Sized + Send + 'static {
    /// Build an instance from the create parameters (off the real-time thread).
    ///
    /// # Errors
    /// Any error naming the parameter at fault; the host reports its message.
    fn create(params: &Params) -> Result<Self, BoxError>;

    /// Bumpless start from the current state and reference.
    fn reset(&mut self, x: &[f64; 4], r_rad: f64);

    /// One tick: the motor voltage \[V\].
    fn step(&mut self, input: &StepInput, gains: &Gains) -> f64;

    /// Checked before every `step`; `false` makes the step report
    /// `POISE_STATUS_BAD_GAINS` (and u = 0) instead of running on gains it cannot use.
    fn accepts_gains(&self, gains: &Gains) -> bool {
        let _ = gains;
        true
    }

    /// What the last `step` computed (its output before its own compensation, the
    /// integral state it used), for the host's recordings. Unknown (NaN) unless the
    /// controller says.
    fn report(&self) -> StepReport {
        StepReport::UNKNOWN
    }

    /// Set to `true` when `design` is implemented, so the vtable's `design` is non-null.
    const HAS_DESIGN: bool = false;

    /// Offline design: a JSON request (model or recorded data) to a JSON reply (gains).
    ///
    /// # Errors
    /// Any error naming what the request lacks; the host reports its message.
    fn design(request: &str) -> Result<String, BoxError> {
        let _ = request;
        Err("this controller has no offline design".into())
    }
}

/// A live instance behind the C `void *`. `dead` after a panic: the state may be torn,
/// so every later call fails until `destroy`.
struct Slot<T> {
    ctrl: T,
    dead: bool,
}

/// The message of a panic payload (`&str` or `String`), for the error buffer.
pub fn panic_message(payload: &(dyn Any + Send)) -> &str {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s
    } else {
        "non-string panic payload"
    }
}

/// Copy `msg` into `buf[..len]`, NUL-terminated, cut at a char boundary if it does not fit.
/// Returns whether all of it fit.
///
/// # Safety
/// `buf` is null or valid for `len` bytes of writes.
pub unsafe fn write_c_str(buf: *mut c_char, len: usize, msg: &str) -> bool {
    if buf.is_null() || len == 0 {
        return false;
    }
    let mut n = msg.len().min(len - 1);
    while !msg.is_char_boundary(n) {
        n -= 1;
    }
    // Interior NULs would silently cut the message on the C side; stop at the first.
    if let Some(nul) = msg.as_bytes()[..n].iter().position(|&b| b == 0) {
        n = nul;
    }
    // SAFETY: n + 1 <= len bytes are writable per the contract.
    unsafe {
        std::ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), n);
        *buf.add(n) = 0;
    }
    n == msg.len()
}

/// `create` for `T`.
///
/// # Safety
/// `params` is null or a NUL-terminated string; `err` is null or valid for `err_len` bytes.
pub unsafe extern "C" fn create<T: Controller>(
    params: *const c_char,
    err: *mut c_char,
    err_len: usize,
) -> *mut c_void {
    let built = catch_unwind(AssertUnwindSafe(|| -> Result<Box<Slot<T>>, String> {
        let text = if params.is_null() {
            ""
        } else {
            // SAFETY: NUL-terminated per the contract.
            unsafe { CStr::from_ptr(params) }
                .to_str()
                .map_err(|e| format!("parameters are not UTF-8: {e}"))?
        };
        let params = Params::parse(text).map_err(|e| e.to_string())?;
        // The C side takes the message only.
        let ctrl = T::create(&params).map_err(|e| e.to_string())?;
        Ok(Box::new(Slot { ctrl, dead: false }))
    }));
    let msg = match built {
        Ok(Ok(slot)) => return Box::into_raw(slot).cast(),
        Ok(Err(msg)) => msg,
        Err(payload) => format!("panic in create: {}", panic_message(&*payload)),
    };
    // SAFETY: per the contract.
    unsafe { write_c_str(err, err_len, &msg) };
    std::ptr::null_mut()
}

/// `reset` for `T`.
///
/// # Safety
/// `inst` came from `create::<T>` and is not destroyed; `x` points to 4 doubles.
pub unsafe extern "C" fn reset<T: Controller>(inst: *mut c_void, x: *const f64, r: f64) -> i32 {
    if inst.is_null() || x.is_null() {
        return POISE_E_NULL;
    }
    // SAFETY: per the contract; the host uses an instance from one thread at a time.
    let slot = unsafe { &mut *inst.cast::<Slot<T>>() };
    if slot.dead {
        return POISE_E_PANIC;
    }
    // SAFETY: 4 doubles, aligned as f64.
    let x = unsafe { &*x.cast::<[f64; 4]>() };
    let ctrl = &mut slot.ctrl;
    match catch_unwind(AssertUnwindSafe(|| ctrl.reset(x, r))) {
        Ok(()) => POISE_OK,
        Err(_) => {
            slot.dead = true;
            POISE_E_PANIC
        }
    }
}

/// `step` for `T`.
///
/// # Safety
/// `inst` came from `create::<T>` and is not destroyed; the other pointers are valid.
pub unsafe extern "C" fn step<T: Controller>(
    inst: *mut c_void,
    input: *const PoiseStepInput,
    gains: *const PoiseGains,
    out: *mut PoiseStepOutput,
) -> i32 {
    if inst.is_null() || input.is_null() || gains.is_null() || out.is_null() {
        return POISE_E_NULL;
    }
    // SAFETY: per the contract.
    let (slot, input, gains, out) =
        unsafe { (&mut *inst.cast::<Slot<T>>(), &*input, &*gains, &mut *out) };
    *out = PoiseStepOutput {
        u_v: 0.0,
        status: POISE_STATUS_FAULT,
        _reserved: 0,
    };
    if slot.dead {
        return POISE_E_PANIC;
    }
    if gains.len as usize > POISE_MAX_GAINS {
        return POISE_E_INVALID;
    }
    let ctrl = &mut slot.ctrl;
    let result = catch_unwind(AssertUnwindSafe(|| {
        if ctrl.accepts_gains(gains) {
            (ctrl.step(input, gains), POISE_STATUS_OK)
        } else {
            (0.0, POISE_STATUS_BAD_GAINS)
        }
    }));
    match result {
        Ok((u_v, status)) => {
            out.u_v = u_v;
            out.status = status;
            POISE_OK
        }
        Err(_) => {
            slot.dead = true;
            POISE_E_PANIC
        }
    }
}

/// `report` for `T`.
///
/// # Safety
/// `inst` came from `create::<T>` and is not destroyed; `out` is valid for a write.
pub unsafe extern "C" fn report<T: Controller>(
    inst: *mut c_void,
    out: *mut PoiseStepReport,
) -> i32 {
    if inst.is_null() || out.is_null() {
        return POISE_E_NULL;
    }
    // SAFETY: per the contract.
    let (slot, out) = unsafe { (&mut *inst.cast::<Slot<T>>(), &mut *out) };
    *out = PoiseStepReport::UNKNOWN;
    if slot.dead {
        return POISE_E_PANIC;
    }
    let ctrl = &slot.ctrl;
    match catch_unwind(AssertUnwindSafe(|| ctrl.report())) {
        Ok(r) => {
            *out = r;
            POISE_OK
        }
        Err(_) => {
            slot.dead = true;
            POISE_E_PANIC
        }
    }
}

/// `destroy` for `T`.
///
/// # Safety
/// `inst` is null or came from `create::<T>` and is destroyed once.
pub unsafe extern "C" fn destroy<T: Controller>(inst: *mut c_void) {
    if inst.is_null() {
        return;
    }
    // SAFETY: per the contract, ownership returns to us exactly once.
    let slot = unsafe { Box::from_raw(inst.cast::<Slot<T>>()) };
    // A panicking Drop leaks nothing we could still free; just do not unwind into C.
    let _ = catch_unwind(AssertUnwindSafe(move || drop(slot)));
}

/// The `design` protocol around a Rust function: reply into `out` (0), message into `out`
/// (`POISE_E_FAILED` / `POISE_E_PANIC`), or the needed size (> 0) when `out_len` is short.
///
/// # Safety
/// `request` is a NUL-terminated string; `out` is null or valid for `out_len` bytes.
pub unsafe fn design_with(
    request: *const c_char,
    out: *mut c_char,
    out_len: usize,
    design: impl FnOnce(&str) -> Result<String, BoxError>,
) -> i32 {
    if request.is_null() || (out.is_null() && out_len > 0) {
        return POISE_E_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: NUL-terminated per the contract.
        let request = unsafe { CStr::from_ptr(request) }
            .to_str()
            .map_err(|e| format!("request is not UTF-8: {e}"))?;
        design(request).map_err(|e| e.to_string())
    }));
    let (code, msg) = match result {
        Ok(Ok(reply)) => {
            if reply.as_bytes().contains(&0) {
                (
                    POISE_E_FAILED,
                    "design reply contains a NUL byte".to_owned(),
                )
            } else if reply.len() + 1 > out_len {
                return i32::try_from(reply.len() + 1).unwrap_or(POISE_E_FAILED);
            } else {
                // SAFETY: it fits, checked above.
                unsafe { write_c_str(out, out_len, &reply) };
                return POISE_OK;
            }
        }
        Ok(Err(msg)) => (POISE_E_FAILED, msg),
        Err(payload) => (
            POISE_E_PANIC,
            format!("panic in design: {}", panic_message(&*payload)),
        ),
    };
    // SAFETY: per the contract.
    unsafe { write_c_str(out, out_len, &msg) };
    code
}

/// `design` for `T` (used when `T::HAS_DESIGN`).
///
/// # Safety
/// As [`design_with`].
pub unsafe extern "C" fn design<T: Controller>(
    request: *const c_char,
    out: *mut c_char,
    out_len: usize,
) -> i32 {
    // SAFETY: forwarded contract.
    unsafe { design_with(request, out, out_len, T::design) }
}

/// A free design function as a type, for [`design_by`] (the `design = …` form of
/// [`export_controller!`](crate::export_controller)).
pub trait DesignFunction {
    /// The design: a JSON request to a JSON reply, or a message.
    ///
    /// # Errors
    /// Any error naming what the request lacks; the host reports its message.
    fn design(request: &str) -> Result<String, BoxError>;
}

/// `design` for a [`DesignFunction`].
///
/// # Safety
/// As [`design_with`].
pub unsafe extern "C" fn design_by<D: DesignFunction>(
    request: *const c_char,
    out: *mut c_char,
    out_len: usize,
) -> i32 {
    // SAFETY: forwarded contract.
    unsafe { design_with(request, out, out_len, D::design) }
}

/// `s` with a NUL appended, checked at compile time (no interior NUL, `N == s.len() + 1`).
pub const fn nul_terminated<const N: usize>(s: &str) -> [u8; N] {
    let b = s.as_bytes();
    assert!(b.len() + 1 == N, "nul_terminated: N must be s.len() + 1");
    let mut out = [0u8; N];
    let mut i = 0;
    while i < b.len() {
        assert!(b[i] != 0, "plugin strings must not contain NUL");
        out[i] = b[i];
        i += 1;
    }
    out
}

/// Export a [`Controller`] as this library's `poise_controller_v1`.
///
/// ```text
/// poise_plugin::export_controller!(StateFeedback, "lqr", "LQR state feedback", SCHEMA);
/// // or with a free design function `fn(&str) -> Result<String, E>`, `E: Into<BoxError>`:
/// poise_plugin::export_controller!(StateFeedback, "lqr", "…", SCHEMA, design = lqr_design);
/// ```
/// `name`, `description` and `schema` are `&'static str` constant expressions. Without
/// `design = …`, the vtable's `design` is `T::design` if `T::HAS_DESIGN`, else null.
/// Use it once per cdylib.
///
/// A plugin crate may `#![forbid(unsafe_code)]` (the four shipped plugins do): the
/// expansion's one unsafe token is the `#[unsafe(no_mangle)]` a C entry point cannot do
/// without, and rustc attributes it to this crate's macro, not to the plugin (as for any
/// foreign macro); every `unsafe` block of the shims lives in this crate, with its
/// `SAFETY` comment. The plugin's own code stays checked: an `unsafe` block written in it
/// is still refused.
#[macro_export]
macro_rules! export_controller {
    ($ty:ty, $name:expr, $description:expr, $schema:expr $(,)?) => {
        $crate::export_controller!(@emit $ty, $name, $description, $schema,
            if <$ty as $crate::Controller>::HAS_DESIGN {
                Some($crate::__export::design::<$ty> as $crate::abi::DesignFn)
            } else {
                None
            });
    };
    ($ty:ty, $name:expr, $description:expr, $schema:expr, design = $design:expr $(,)?) => {
        $crate::export_controller!(@emit $ty, $name, $description, $schema, {
            // A type carries the function, so the C shim is a generic of this crate and
            // the expansion holds no `unsafe` block (plugin crates forbid `unsafe_code`).
            struct __PoiseDesign;
            impl $crate::__export::DesignFunction for __PoiseDesign {
                fn design(request: &str) -> ::std::result::Result<::std::string::String, $crate::BoxError> {
                    ($design)(request).map_err(::std::convert::Into::into)
                }
            }
            Some($crate::__export::design_by::<__PoiseDesign> as $crate::abi::DesignFn)
        });
    };
    (@emit $ty:ty, $name:expr, $description:expr, $schema:expr, $design:expr) => {
        /// The poise controller plugin entry point (ABI v1).
        #[unsafe(no_mangle)]
        pub extern "C" fn poise_controller_v1() -> *const $crate::abi::PoiseControllerV1 {
            // Odd names: macro_rules items are not hygienic, and `$schema` may well be a
            // user constant called `SCHEMA`.
            const __POISE_NAME: &str = $name;
            const __POISE_DESCRIPTION: &str = $description;
            const __POISE_SCHEMA: &str = $schema;
            static __POISE_NAME_Z: [u8; __POISE_NAME.len() + 1] =
                $crate::__export::nul_terminated(__POISE_NAME);
            static __POISE_DESCRIPTION_Z: [u8; __POISE_DESCRIPTION.len() + 1] =
                $crate::__export::nul_terminated(__POISE_DESCRIPTION);
            static __POISE_SCHEMA_Z: [u8; __POISE_SCHEMA.len() + 1] =
                $crate::__export::nul_terminated(__POISE_SCHEMA);
            static __POISE_VTABLE: $crate::abi::PoiseControllerV1 = $crate::abi::PoiseControllerV1 {
                abi_version: $crate::abi::POISE_ABI_VERSION,
                struct_size: ::std::mem::size_of::<$crate::abi::PoiseControllerV1>() as u32,
                name: __POISE_NAME_Z.as_ptr().cast(),
                description: __POISE_DESCRIPTION_Z.as_ptr().cast(),
                param_schema: __POISE_SCHEMA_Z.as_ptr().cast(),
                create: Some($crate::__export::create::<$ty> as $crate::abi::CreateFn),
                reset: Some($crate::__export::reset::<$ty> as $crate::abi::ResetFn),
                step: Some($crate::__export::step::<$ty> as $crate::abi::StepFn),
                destroy: Some($crate::__export::destroy::<$ty> as $crate::abi::DestroyFn),
                design: $design,
                report: Some($crate::__export::report::<$ty> as $crate::abi::ReportFn),
            };
            &__POISE_VTABLE
        }
    };
}
