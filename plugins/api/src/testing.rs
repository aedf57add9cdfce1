//! Test support for this crate and the daemon's fault tests: build the C test plugins
//! (`tests/c/*.c`) with `cc`, and find (building if needed) cdylib plugins of this
//! workspace next to the running test executable.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex, OnceLock};

use crate::host::plugin_file_name;

/// The C test plugins under `tests/c/`: a good fixed-gain one, then one fault each.
pub const C_TEST_PLUGINS: [&str; 8] = [
    "fixed_gain",
    "missing_symbol",
    "wrong_abi",
    "nan_step",
    "error_status",
    "short_vtable",
    "null_step",
    "v1_base",
];

/// The fixed gain the `fixed_gain` C plugin applies: `u = −K·(x − [r,0,0,0])`.
pub const FIXED_GAIN_K: [f64; 4] = [-1.0, -20.0, -0.5, -1.5];

/// Why a test plugin could not be built; each names the program, file or package.
#[derive(Debug, Clone, thiserror::Error)]
pub enum BuildPluginError {
    /// The source path has no file stem to name the library by.
    #[error("{}: no usable file stem", .0.display())]
    NoStem(PathBuf),
    /// The compiler or cargo could not be started.
    #[error("cannot run `{program}`: {source}")]
    CannotRun {
        /// `$CC` or `$CARGO`.
        program: String,
        /// What the OS said (shared: results are cached per package).
        source: Arc<std::io::Error>,
    },
    /// The C compiler refused the source.
    #[error("`{cc}` failed on {}: {stderr}", src.display())]
    Compile {
        /// The compiler.
        cc: String,
        /// The source.
        src: PathBuf,
        /// Its diagnostics.
        stderr: String,
    },
    /// The running test is not under `target/<profile>/`.
    #[error("{}: {what}", dir.display())]
    Layout {
        /// The directory.
        dir: PathBuf,
        /// `no target dir above it` or `no profile name`.
        what: &'static str,
    },
    /// `cargo build -p` failed.
    #[error("`cargo build -p {package} --profile {profile}` failed: {stderr}")]
    Cargo {
        /// The package.
        package: String,
        /// The profile.
        profile: String,
        /// Cargo's diagnostics.
        stderr: String,
    },
    /// The build succeeded but the library is not where it should be.
    #[error("built {package} but {} is missing", path.display())]
    Missing {
        /// The package.
        package: String,
        /// Where the library should be.
        path: PathBuf,
    },
}

/// Directory holding `poise_plugin.h`.
pub fn include_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("include")
}

/// Source of C test plugin `name` (one of [`C_TEST_PLUGINS`]).
pub fn c_test_plugin_source(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/c")
        .join(format!("{name}.c"))
}

/// Compile a C plugin with `$CC` (default `cc`) `-shared -fPIC`, warnings as errors, the
/// header on the include path, into `out_dir/libpoise_plugin_<stem>.so`, so that
/// `resolve_plugin(out_dir, stem)` finds it.
///
/// # Errors
/// A [`BuildPluginError`] with the compiler's output when it fails or cannot be run.
pub fn build_c_plugin(
    src: impl AsRef<Path>,
    out_dir: impl AsRef<Path>,
) -> Result<PathBuf, BuildPluginError> {
    let src = src.as_ref();
    let stem = src
        .file_stem()
        .and_then(|s| s.to_str())
        .ok_or_else(|| BuildPluginError::NoStem(src.to_path_buf()))?;
    let out = out_dir.as_ref().join(plugin_file_name(stem));
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_owned());
    let output = Command::new(&cc)
        .args([
            "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
        ])
        .arg("-I")
        .arg(include_dir())
        .arg("-o")
        .arg(&out)
        .arg(src)
        .output()
        .map_err(|e| BuildPluginError::CannotRun {
            program: cc.clone(),
            source: Arc::new(e),
        })?;
    if !output.status.success() {
        return Err(BuildPluginError::Compile {
            cc,
            src: src.to_path_buf(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        });
    }
    Ok(out)
}

/// `target/<profile>/` of the running test executable (`target/<profile>/deps/<test>`).
pub fn target_profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let dir = exe.parent().expect("exe has a parent");
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().expect("deps has a parent").to_path_buf()
    } else {
        dir.to_path_buf()
    }
}

/// The cdylib of workspace package `package` (e.g. `poise-plugin-testkit`) built with the
/// same profile and target dir as the running test, running `cargo build -p` first so it
/// is never missing or stale. Once per package and process.
///
/// # Errors
/// A [`BuildPluginError`] when `cargo build` fails or the library is not where it should be.
pub fn workspace_cdylib(package: &str) -> Result<PathBuf, BuildPluginError> {
    type Built = (String, Result<PathBuf, BuildPluginError>);
    static BUILT: OnceLock<Mutex<Vec<Built>>> = OnceLock::new();
    let mut built = BUILT
        .get_or_init(|| Mutex::new(Vec::new()))
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some((_, r)) = built.iter().find(|(p, _)| p == package) {
        return r.clone();
    }
    let r = build_workspace_cdylib(package);
    built.push((package.to_owned(), r.clone()));
    r
}

fn build_workspace_cdylib(package: &str) -> Result<PathBuf, BuildPluginError> {
    let profile_dir = target_profile_dir();
    let layout = |what| BuildPluginError::Layout {
        dir: profile_dir.clone(),
        what,
    };
    let target_dir = profile_dir
        .parent()
        .ok_or_else(|| layout("no target dir above it"))?;
    let profile = match profile_dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") => "dev",
        Some(other) => other,
        None => return Err(layout("no profile name")),
    };
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let output = Command::new(&cargo)
        .args(["build", "--quiet", "-p", package, "--profile", profile])
        .arg("--manifest-path")
        .arg(&manifest)
        .arg("--target-dir")
        .arg(target_dir)
        .output()
        .map_err(|e| BuildPluginError::CannotRun {
            program: cargo.clone(),
            source: Arc::new(e),
        })?;
    if !output.status.success() {
        return Err(BuildPluginError::Cargo {
            package: package.to_owned(),
            profile: profile.to_owned(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        });
    }
    let stem = package.strip_prefix("poise-plugin-").unwrap_or(package);
    let file = if package.starts_with("poise-plugin-") {
        plugin_file_name(stem)
    } else {
        format!(
            "{}{}{}",
            std::env::consts::DLL_PREFIX,
            package.replace('-', "_"),
            std::env::consts::DLL_SUFFIX
        )
    };
    let path = profile_dir.join(file);
    if path.is_file() {
        Ok(path)
    } else {
        Err(BuildPluginError::Missing {
            package: package.to_owned(),
            path,
        })
    }
}

/// The `poise-plugin-testkit` cdylib (a Rust controller that panics on request).
///
/// # Errors
/// As [`workspace_cdylib`].
pub fn testkit_plugin() -> Result<PathBuf, BuildPluginError> {
    workspace_cdylib("poise-plugin-testkit")
}
