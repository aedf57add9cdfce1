//! Host side: resolve a plugin name inside the plugin directory, load and validate the
//! library, create instances and step them without allocating.

use std::ffi::{CStr, CString, c_char, c_void};
use std::fmt;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

use libloading::Library;
use thiserror::Error;

use crate::abi::*;

/// Size of the buffer `create` writes its error message into.
const CREATE_ERR_LEN: usize = 1024;
/// First buffer for a `design` reply; a plugin asks for more by returning the size.
const DESIGN_REPLY_LEN: usize = 64 * 1024;
/// Largest design reply the host accepts (a bogus size must not exhaust memory).
const DESIGN_REPLY_MAX: usize = 64 * 1024 * 1024;

/// Why a plugin could not be loaded, instantiated or asked for a design; every message
/// names the file (and the plugin, once its name is known).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PluginError {
    /// The dynamic loader refused the file.
    #[error("plugin {path}: cannot load: {reason}")]
    Open {
        /// The shared library.
        path: PathBuf,
        /// The loader's message.
        reason: String,
    },
    /// The library does not export `poise_controller_v1`.
    #[error("plugin {path}: missing symbol `{symbol}` ({reason})")]
    MissingSymbol {
        /// The shared library.
        path: PathBuf,
        /// The symbol looked for.
        symbol: &'static str,
        /// The loader's message.
        reason: String,
    },
    /// The entry point returned null or a misaligned vtable.
    #[error("plugin {path}: bad vtable: {reason}")]
    BadVtable {
        /// The shared library.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The plugin speaks another ABI version.
    #[error("plugin {path}: ABI version {found} but host speaks {expected}")]
    AbiVersion {
        /// The shared library.
        path: PathBuf,
        /// The plugin's version.
        found: u32,
        /// The host's version.
        expected: u32,
    },
    /// The vtable's size is none of this ABI version's.
    #[error(
        "plugin {path}: vtable is {found} bytes but host expects {POISE_CONTROLLER_V1_BASE_SIZE} (without `report`) or {expected} for ABI version 1"
    )]
    StructSize {
        /// The shared library.
        path: PathBuf,
        /// The plugin's `struct_size`.
        found: u32,
        /// `size_of::<PoiseControllerV1>()`.
        expected: u32,
    },
    /// A required vtable entry is null.
    #[error("plugin {path}: required vtable field `{field}` is null")]
    NullField {
        /// The shared library.
        path: PathBuf,
        /// The vtable field.
        field: &'static str,
    },
    /// A vtable string is not UTF-8.
    #[error("plugin {path}: `{field}` is not valid UTF-8: {reason}")]
    BadString {
        /// The shared library.
        path: PathBuf,
        /// The vtable field.
        field: &'static str,
        /// The UTF-8 error.
        reason: String,
    },
    /// The parameter schema is not a JSON array.
    #[error("plugin {path}: `param_schema` is not a JSON array: {reason}")]
    BadSchema {
        /// The shared library.
        path: PathBuf,
        /// The JSON error.
        reason: String,
    },
    /// The create parameters contain a NUL byte, which C would read as their end.
    #[error("plugin `{plugin}` ({path}): parameters contain a NUL byte")]
    ParamsNul {
        /// The plugin's name.
        plugin: String,
        /// The shared library.
        path: PathBuf,
    },
    /// `create` returned null.
    #[error("plugin `{plugin}` ({path}): create failed: {message}")]
    Create {
        /// The plugin's name.
        plugin: String,
        /// The shared library.
        path: PathBuf,
        /// The plugin's message.
        message: String,
    },
    /// The vtable's `design` is null.
    #[error("plugin `{plugin}` ({path}) has no offline design")]
    NoDesign {
        /// The plugin's name.
        plugin: String,
        /// The shared library.
        path: PathBuf,
    },
    /// `design` failed.
    #[error("plugin `{plugin}` ({path}): design failed (code {code}): {message}")]
    Design {
        /// The plugin's name.
        plugin: String,
        /// The shared library.
        path: PathBuf,
        /// The return code (`POISE_E_*`).
        code: i32,
        /// The plugin's message.
        message: String,
    },
    /// A plugin name that does not resolve to a file in the plugin directory.
    #[error("plugin name `{name}` in {dir}: {reason}")]
    Resolve {
        /// The plugin directory.
        dir: PathBuf,
        /// The name given.
        name: String,
        /// Why it does not resolve.
        reason: String,
    },
}

/// Why a `step` or `reset` did not give a usable output. `Copy`, built without allocating,
/// so the real-time thread can hand it to the supervisor as is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepFault {
    /// The plugin caught a panic (`POISE_E_PANIC`); the instance is dead.
    Panicked,
    /// Another non-zero return code (`POISE_E_*`).
    Code(i32),
    /// The call returned OK but `status` is non-zero (`POISE_STATUS_*`).
    Status(u32),
    /// The output voltage is NaN or infinite.
    NonFinite(f64),
}

impl fmt::Display for StepFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            StepFault::Panicked => write!(f, "controller panicked"),
            StepFault::Code(POISE_E_NULL) => write!(f, "controller got a null pointer"),
            StepFault::Code(POISE_E_INVALID) => write!(f, "controller rejected its arguments"),
            StepFault::Code(c) => write!(f, "controller returned error code {c}"),
            StepFault::Status(POISE_STATUS_BAD_GAINS) => {
                write!(f, "controller rejected the gain set")
            }
            StepFault::Status(s) => write!(f, "controller reported fault status {s}"),
            StepFault::NonFinite(u) => write!(f, "controller output is not finite ({u})"),
        }
    }
}

impl std::error::Error for StepFault {}

/// What stays alive while any `Plugin` handle or `Instance` exists. Field order matters:
/// the library is dropped (unloaded) last.
struct Loaded {
    vtable: PoiseControllerV1,
    path: PathBuf,
    name: String,
    description: String,
    param_schema: String,
    _lib: Library,
}

/// A loaded, validated controller plugin. Cheap to clone; instances keep it loaded.
#[derive(Clone)]
pub struct Plugin {
    loaded: Arc<Loaded>,
}

impl fmt::Debug for Plugin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Plugin")
            .field("name", &self.loaded.name)
            .field("path", &self.loaded.path)
            .finish_non_exhaustive()
    }
}

#[cfg(unix)]
unsafe fn open_library(path: &Path) -> Result<Library, libloading::Error> {
    use libloading::os::unix::{Library as UnixLibrary, RTLD_LOCAL, RTLD_NOW};
    // RTLD_NOW: an unresolved symbol fails here, not in the first step on the RT thread.
    // SAFETY: forwarded to the caller.
    unsafe { UnixLibrary::open(Some(path), RTLD_NOW | RTLD_LOCAL) }.map(Library::from)
}

#[cfg(not(unix))]
unsafe fn open_library(path: &Path) -> Result<Library, libloading::Error> {
    // SAFETY: forwarded to the caller.
    unsafe { Library::new(path) }
}

impl Plugin {
    /// Load the library at `path` and validate its vtable: the entry symbol exists, ABI
    /// version and struct size match, required pointers are non-null, strings are UTF-8
    /// and the parameter schema is a JSON array.
    ///
    /// Loading runs the library's initialisers: only load files from the plugin directory
    /// (see [`resolve_plugin`]).
    ///
    /// # Errors
    /// [`PluginError`] naming the file: it cannot be loaded, lacks the entry symbol, or its
    /// vtable is null, of another ABI version or size, has a null required entry, a
    /// non-UTF-8 string or a schema that is not a JSON array.
    pub fn load(path: impl AsRef<Path>) -> Result<Plugin, PluginError> {
        let path = path.as_ref().to_path_buf();
        // SAFETY: see above; a plugin is trusted code once it is in the plugin directory.
        let lib = unsafe { open_library(&path) }.map_err(|e| PluginError::Open {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        // SAFETY: the symbol's type is fixed by the ABI.
        let entry: EntryFn = unsafe { lib.get::<EntryFn>(b"poise_controller_v1\0") }
            .map(|sym| *sym)
            .map_err(|e| PluginError::MissingSymbol {
                path: path.clone(),
                symbol: POISE_ENTRY_SYMBOL,
                reason: e.to_string(),
            })?;
        // SAFETY: the ABI's entry point takes nothing and returns a static vtable.
        let raw = unsafe { entry() };
        let bad = |reason: &str| PluginError::BadVtable {
            path: path.clone(),
            reason: reason.to_owned(),
        };
        if raw.is_null() {
            return Err(bad("poise_controller_v1 returned null"));
        }
        if !raw.is_aligned() {
            return Err(bad("vtable pointer is misaligned"));
        }
        // Only the two leading u32 are common to every ABI version: check them before
        // reading the rest, whose layout they announce.
        // SAFETY: non-null, aligned, and every version starts with these two fields.
        let (abi_version, struct_size) = unsafe {
            let head = raw.cast::<u32>();
            (head.read(), head.add(1).read())
        };
        if abi_version != POISE_ABI_VERSION {
            return Err(PluginError::AbiVersion {
                path,
                found: abi_version,
                expected: POISE_ABI_VERSION,
            });
        }
        let expected_size = size_of::<PoiseControllerV1>() as u32;
        if struct_size != expected_size && struct_size != POISE_CONTROLLER_V1_BASE_SIZE {
            return Err(PluginError::StructSize {
                path,
                found: struct_size,
                expected: expected_size,
            });
        }
        // A vtable of the base size ends before `report`: copy only what the plugin has,
        // the rest stays zero (a null `report`).
        let mut vtable = std::mem::MaybeUninit::<PoiseControllerV1>::zeroed();
        // SAFETY: the plugin's vtable is `struct_size` bytes (checked to be one of the two
        // v1 layouts, a prefix of ours); zero is a valid `None` for every entry after it.
        let vtable = unsafe {
            std::ptr::copy_nonoverlapping(
                raw.cast::<u8>(),
                vtable.as_mut_ptr().cast::<u8>(),
                struct_size as usize,
            );
            vtable.assume_init()
        };
        let null = |field: &'static str| PluginError::NullField {
            path: path.clone(),
            field,
        };
        let required_fns = [
            ("create", vtable.create.is_none()),
            ("reset", vtable.reset.is_none()),
            ("step", vtable.step.is_none()),
            ("destroy", vtable.destroy.is_none()),
        ];
        if let Some((field, _)) = required_fns.iter().find(|(_, is_null)| *is_null) {
            return Err(null(field));
        }
        let text = |field: &'static str, ptr: *const c_char| -> Result<String, PluginError> {
            if ptr.is_null() {
                return Err(null(field));
            }
            // SAFETY: non-null, NUL-terminated static string per the ABI.
            unsafe { CStr::from_ptr(ptr) }
                .to_str()
                .map(str::to_owned)
                .map_err(|e| PluginError::BadString {
                    path: path.clone(),
                    field,
                    reason: e.to_string(),
                })
        };
        let name = text("name", vtable.name)?;
        let description = text("description", vtable.description)?;
        let param_schema = text("param_schema", vtable.param_schema)?;
        if name.is_empty() {
            return Err(bad("`name` is empty"));
        }
        match serde_json::from_str::<serde_json::Value>(&param_schema) {
            Ok(serde_json::Value::Array(_)) => {}
            Ok(_) => {
                return Err(PluginError::BadSchema {
                    path,
                    reason: "not an array".to_owned(),
                });
            }
            Err(e) => {
                return Err(PluginError::BadSchema {
                    path,
                    reason: e.to_string(),
                });
            }
        }
        Ok(Plugin {
            loaded: Arc::new(Loaded {
                vtable,
                path,
                name,
                description,
                param_schema,
                _lib: lib,
            }),
        })
    }

    /// The controller's name from the vtable (e.g. `lqr`).
    pub fn name(&self) -> &str {
        &self.loaded.name
    }

    /// The one-line description from the vtable.
    pub fn description(&self) -> &str {
        &self.loaded.description
    }

    /// The JSON array describing the create parameters.
    pub fn param_schema(&self) -> &str {
        &self.loaded.param_schema
    }

    /// The shared library this was loaded from.
    pub fn path(&self) -> &Path {
        &self.loaded.path
    }

    /// Whether the plugin offers an offline `design`.
    pub fn has_design(&self) -> bool {
        self.loaded.vtable.design.is_some()
    }

    /// Whether the plugin reports what its steps computed (`report` in the vtable).
    pub fn has_report(&self) -> bool {
        self.loaded.vtable.report.is_some()
    }

    /// Create an instance from "key=value" lines (off the real-time thread).
    ///
    /// # Errors
    /// [`PluginError::ParamsNul`] for a NUL in `params`, [`PluginError::Create`] with the
    /// plugin's message when `create` returns null (bad parameters, a panic).
    pub fn create(&self, params: &str) -> Result<Instance, PluginError> {
        let l = &*self.loaded;
        let params = CString::new(params).map_err(|_| PluginError::ParamsNul {
            plugin: l.name.clone(),
            path: l.path.clone(),
        })?;
        let mut err = vec![0u8; CREATE_ERR_LEN];
        let create = l.vtable.create.expect("checked at load");
        // SAFETY: valid NUL-terminated params and a writable buffer of the stated length.
        let inst = unsafe { create(params.as_ptr(), err.as_mut_ptr().cast(), err.len()) };
        match NonNull::new(inst) {
            Some(inst) => Ok(Instance {
                inst,
                reset: l.vtable.reset.expect("checked at load"),
                step: l.vtable.step.expect("checked at load"),
                report: l.vtable.report,
                destroy: l.vtable.destroy.expect("checked at load"),
                plugin: self.clone(),
            }),
            None => Err(PluginError::Create {
                plugin: l.name.clone(),
                path: l.path.clone(),
                message: buffer_text(&err, "(no message)"),
            }),
        }
    }

    /// Run the plugin's offline design on a JSON request; the JSON reply.
    ///
    /// # Errors
    /// [`PluginError::NoDesign`] when the plugin has none, [`PluginError::Design`] with the
    /// plugin's code and message when it fails or asks for an absurd reply size.
    pub fn design(&self, request_json: &str) -> Result<String, PluginError> {
        let l = &*self.loaded;
        let Some(design) = l.vtable.design else {
            return Err(PluginError::NoDesign {
                plugin: l.name.clone(),
                path: l.path.clone(),
            });
        };
        let failed = |code: i32, message: String| PluginError::Design {
            plugin: l.name.clone(),
            path: l.path.clone(),
            code,
            message,
        };
        let request = CString::new(request_json)
            .map_err(|_| failed(POISE_E_INVALID, "request contains a NUL byte".to_owned()))?;
        let mut out = vec![0u8; DESIGN_REPLY_LEN];
        // A plugin that needs more says how much; allow it to ask twice (request-dependent
        // sizes), then give up rather than loop.
        for _ in 0..3 {
            // SAFETY: valid request and a writable buffer of the stated length.
            let rc = unsafe { design(request.as_ptr(), out.as_mut_ptr().cast(), out.len()) };
            match rc {
                POISE_OK => {
                    return CStr::from_bytes_until_nul(&out)
                        .map_err(|_| failed(rc, "reply is not NUL-terminated".to_owned()))?
                        .to_str()
                        .map(str::to_owned)
                        .map_err(|e| failed(rc, format!("reply is not UTF-8: {e}")));
                }
                need if need > 0 && need as usize <= DESIGN_REPLY_MAX => {
                    out = vec![0u8; need as usize]
                }
                need if need > 0 => {
                    return Err(failed(
                        rc,
                        format!("reply of {need} bytes exceeds the {DESIGN_REPLY_MAX} byte limit"),
                    ));
                }
                code => return Err(failed(code, buffer_text(&out, "(no message)"))),
            }
        }
        Err(failed(POISE_E_FAILED, "reply size kept growing".to_owned()))
    }
}

/// The NUL-terminated text at the start of `buf`, lossily decoded; `empty` if none.
fn buffer_text(buf: &[u8], empty: &str) -> String {
    let bytes = match CStr::from_bytes_until_nul(buf) {
        Ok(c) => c.to_bytes(),
        Err(_) => buf,
    };
    if bytes.is_empty() {
        empty.to_owned()
    } else {
        String::from_utf8_lossy(bytes).into_owned()
    }
}

/// One controller instance. `reset` and `step` are for the real-time thread: they make
/// one indirect call and allocate nothing. Dropping it calls the plugin's `destroy`, so
/// retire instances to a non-real-time thread to drop them.
pub struct Instance {
    inst: NonNull<c_void>,
    reset: ResetFn,
    step: StepFn,
    report: Option<ReportFn>,
    destroy: DestroyFn,
    plugin: Plugin,
}

// SAFETY: the ABI lets an instance move between threads (used by one at a time), and
// `&mut self` on reset/step keeps it to one thread at a time.
unsafe impl Send for Instance {}

impl fmt::Debug for Instance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Instance")
            .field("plugin", &self.plugin.name())
            .field("inst", &self.inst)
            .finish()
    }
}

impl Instance {
    /// The plugin this instance was created from.
    pub fn plugin(&self) -> &Plugin {
        &self.plugin
    }

    /// Bumpless start from the current state and reference.
    ///
    /// # Errors
    /// [`StepFault`] when the plugin returns an error code or panicked.
    pub fn reset(&mut self, x: &[f64; 4], r_rad: f64) -> Result<(), StepFault> {
        // SAFETY: live instance, 4 doubles.
        match unsafe { (self.reset)(self.inst.as_ptr(), x.as_ptr(), r_rad) } {
            POISE_OK => Ok(()),
            POISE_E_PANIC => Err(StepFault::Panicked),
            code => Err(StepFault::Code(code)),
        }
    }

    /// One tick: the motor voltage \[V\], or the fault the supervisor must act on.
    ///
    /// # Errors
    /// [`StepFault`]: an error code, a panic, or a non-OK status.
    pub fn step(&mut self, input: &PoiseStepInput, gains: &PoiseGains) -> Result<f64, StepFault> {
        // Pre-set to a fault, so a plugin that returns OK without writing is caught.
        let mut out = PoiseStepOutput {
            u_v: f64::NAN,
            status: POISE_STATUS_FAULT,
            _reserved: 0,
        };
        // SAFETY: live instance; all pointers come from references.
        let rc = unsafe { (self.step)(self.inst.as_ptr(), input, gains, &mut out) };
        match rc {
            POISE_OK => {}
            POISE_E_PANIC => return Err(StepFault::Panicked),
            code => return Err(StepFault::Code(code)),
        }
        if out.status != POISE_STATUS_OK {
            return Err(StepFault::Status(out.status));
        }
        if !out.u_v.is_finite() {
            return Err(StepFault::NonFinite(out.u_v));
        }
        Ok(out.u_v)
    }

    /// What the last `step` computed; [`PoiseStepReport::UNKNOWN`] when the plugin has no
    /// `report` or it fails. Real-time safe, like `step`.
    pub fn report(&mut self) -> PoiseStepReport {
        let Some(report) = self.report else {
            return PoiseStepReport::UNKNOWN;
        };
        let mut out = PoiseStepReport::UNKNOWN;
        // SAFETY: live instance; `out` comes from a reference.
        match unsafe { report(self.inst.as_ptr(), &mut out) } {
            POISE_OK => out,
            _ => PoiseStepReport::UNKNOWN,
        }
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        // SAFETY: created by this plugin's `create`, destroyed exactly once; the library
        // stays loaded until `self.plugin` is dropped after this.
        unsafe { (self.destroy)(self.inst.as_ptr()) }
    }
}

/// File name of plugin `name` on this platform: `lqr` → `libpoise_plugin_lqr.so` (a `-`
/// becomes `_`, as cargo names a `poise-plugin-…` cdylib).
pub fn plugin_file_name(name: &str) -> String {
    format!(
        "{}poise_plugin_{}{}",
        std::env::consts::DLL_PREFIX,
        name.replace('-', "_"),
        std::env::consts::DLL_SUFFIX
    )
}

/// Map a plugin name to its library inside `dir`. Only plain names (ASCII letters, digits,
/// `_`, `-`) are accepted, and the file, after following symlinks, must lie inside `dir`:
/// a config can name a plugin but never point the daemon at an arbitrary library.
///
/// # Errors
/// [`PluginError::Resolve`]: a name that is not plain, no such file, or a file (after
/// symlinks) outside `dir`.
pub fn resolve_plugin(dir: impl AsRef<Path>, name: &str) -> Result<PathBuf, PluginError> {
    let dir = dir.as_ref();
    let fail = |reason: String| PluginError::Resolve {
        dir: dir.to_path_buf(),
        name: name.to_owned(),
        reason,
    };
    if name.is_empty() {
        return Err(fail("empty name".to_owned()));
    }
    if name.contains('/') || name.contains('\\') || name.contains("..") {
        return Err(fail(
            "a plugin name must not contain path separators or `..`".to_owned(),
        ));
    }
    if name.len() > 64
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(fail(
            "a plugin name is at most 64 ASCII letters, digits, `_` or `-`".to_owned(),
        ));
    }
    let dir_real = dir
        .canonicalize()
        .map_err(|e| fail(format!("plugin directory: {e}")))?;
    let file = plugin_file_name(name);
    let candidate = dir_real.join(&file);
    let real = candidate
        .canonicalize()
        .map_err(|e| fail(format!("{}: {e}", candidate.display())))?;
    if !real.starts_with(&dir_real) {
        return Err(fail(format!(
            "{file} resolves to {}, outside the plugin directory",
            real.display()
        )));
    }
    if !real.is_file() {
        return Err(fail(format!("{} is not a regular file", real.display())));
    }
    Ok(real)
}

/// Names of the plugins in `dir` (files named like [`plugin_file_name`]), sorted.
///
/// # Errors
/// An I/O error reading `dir`.
pub fn available_plugins(dir: impl AsRef<Path>) -> std::io::Result<Vec<String>> {
    let prefix = format!("{}poise_plugin_", std::env::consts::DLL_PREFIX);
    let suffix = std::env::consts::DLL_SUFFIX;
    let mut names: Vec<String> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let f = e.file_name().into_string().ok()?;
            let name = f.strip_prefix(&prefix)?.strip_suffix(suffix)?;
            (!name.is_empty()).then(|| name.to_owned())
        })
        .collect();
    names.sort();
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolve_refuses_paths_and_escapes() {
        let dir = tempfile::tempdir().unwrap();
        let outside = tempfile::tempdir().unwrap();
        let lib = dir.path().join(plugin_file_name("lqr"));
        std::fs::write(&lib, b"not really a library").unwrap();
        assert_eq!(
            resolve_plugin(dir.path(), "lqr").unwrap(),
            lib.canonicalize().unwrap()
        );
        for bad in [
            "../lqr",
            "a/b",
            "..",
            "a\\b",
            "/etc/passwd",
            "",
            "lqr.so",
            "lq r",
        ] {
            let e = resolve_plugin(dir.path(), bad).unwrap_err();
            assert!(matches!(e, PluginError::Resolve { .. }), "{bad}: {e}");
        }
        let e = resolve_plugin(dir.path(), "bessel")
            .unwrap_err()
            .to_string();
        assert!(e.contains("libpoise_plugin_bessel.so"), "{e}");

        // A symlink in the directory pointing outside it is refused.
        let target = outside.path().join("evil.so");
        std::fs::write(&target, b"x").unwrap();
        std::os::unix::fs::symlink(&target, dir.path().join(plugin_file_name("evil"))).unwrap();
        let e = resolve_plugin(dir.path(), "evil").unwrap_err().to_string();
        assert!(e.contains("outside the plugin directory"), "{e}");
        // A directory with the plugin's name is not a plugin.
        std::fs::create_dir(dir.path().join(plugin_file_name("dirplug"))).unwrap();
        let e = resolve_plugin(dir.path(), "dirplug")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");

        assert_eq!(
            available_plugins(dir.path()).unwrap(),
            ["dirplug", "evil", "lqr"]
        );
        assert_eq!(plugin_file_name("my-ctrl"), "libpoise_plugin_my_ctrl.so");
    }

    #[test]
    fn step_fault_messages() {
        assert_eq!(StepFault::Panicked.to_string(), "controller panicked");
        assert_eq!(
            StepFault::Status(POISE_STATUS_BAD_GAINS).to_string(),
            "controller rejected the gain set"
        );
        assert_eq!(
            StepFault::NonFinite(f64::NAN).to_string(),
            "controller output is not finite (NaN)"
        );
    }
}
