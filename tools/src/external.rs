//! External commands, as git and cargo have them: `poise NAME ARGS` runs `poise-NAME ARGS`,
//! found beside the `poise` binary first and then on `PATH`. The bridges are such
//! commands (`poise foxglove`, `poise zenoh`, `poise ros2`, and `--remote` readers through
//! `poise-zenoh`), so `poise` itself links neither Zenoh, DDS nor the Foxglove SDK and starts
//! as fast as a control call needs.

use crate::error::CliError;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The external commands poise knows of, with the package that builds each.
pub const KNOWN: [(&str, &str); 3] = [
    ("foxglove", "poise-foxglove"),
    ("zenoh", "poise-zenoh"),
    ("ros2", "poise-ros2"),
];

/// The package that builds `poise-NAME`, when poise knows it.
pub fn package_of(name: &str) -> Option<&'static str> {
    KNOWN.iter().find(|(n, _)| *n == name).map(|(_, p)| *p)
}

/// The directories searched, in order: the one of the running `poise`, then `PATH`'s.
fn search_path() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        dirs.push(dir);
    }
    if let Some(path) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&path));
    }
    dirs
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    p.metadata()
        .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// `poise-NAME`, beside `poise` or on `PATH`.
///
/// # Errors
/// [`CliError::External`] naming what was searched and the package that builds it.
pub fn find(name: &str) -> Result<PathBuf, CliError> {
    let file = format!("poise-{name}");
    let dirs = search_path();
    dirs.iter()
        .map(|d| d.join(&file))
        .find(|p| is_executable(p))
        .ok_or_else(|| CliError::External {
            name: name.to_string(),
            beside: dirs.first().map(|d| d.display().to_string()),
            package: package_of(name),
        })
}

/// Every `poise-NAME` on the search path, by name, once each (the first found wins), for
/// `poise --help`.
pub fn list() -> Vec<(String, PathBuf)> {
    let mut found: Vec<(String, PathBuf)> = Vec::new();
    for dir in search_path() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut here: Vec<(String, PathBuf)> = entries
            .filter_map(Result::ok)
            .filter_map(|e| {
                let name = e.file_name().to_str()?.strip_prefix("poise-")?.to_string();
                // Build artefacts beside a cargo-built binary (`poise-zenoh.d`) are not commands.
                let ok = !name.is_empty()
                    && name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
                (ok && is_executable(&e.path())).then(|| (name, e.path()))
            })
            .collect();
        here.sort();
        for (n, p) in here {
            if !found.iter().any(|(f, _)| *f == n) {
                found.push((n, p));
            }
        }
    }
    found
}

/// The `--help` paragraph on external commands: those found, and the known ones missing.
pub fn help_text() -> String {
    let found = list();
    let mut text = String::from("External commands (poise NAME runs poise-NAME):\n");
    for (name, path) in &found {
        text.push_str(&format!("  {name:<10} {}\n", path.display()));
    }
    for (name, package) in KNOWN {
        if !found.iter().any(|(n, _)| n == name) {
            text.push_str(&format!(
                "  {name:<10} not built (cargo build --release -p {package})\n"
            ));
        }
    }
    text
}

/// How an external command is run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// In place of `poise` (exec): the command's own pid, signals, output and exit status.
    Replace,
    /// As a child, waited for (`poise shell`, whose next lines still have to run).
    Child,
}

/// Run `poise-NAME` with `args`.
///
/// # Errors
/// It is not found, cannot be started, or (as a child) fails.
pub fn run(name: &str, args: &[OsString], mode: Mode) -> Result<(), CliError> {
    let program = find(name)?;
    let mut cmd = Command::new(&program);
    cmd.args(args);
    match mode {
        Mode::Replace => {
            use std::os::unix::process::CommandExt;
            // exec returns only when it failed.
            let e = cmd.exec();
            Err(CliError::io_at(program.display(), e))
        }
        Mode::Child => {
            let status = cmd
                .status()
                .map_err(|e| CliError::io_at(program.display(), e))?;
            if status.success() {
                Ok(())
            } else {
                // It has said why on its own stderr (and stdout with --json).
                Err(CliError::Printed(format!("poise-{name}: {status}")))
            }
        }
    }
}

/// `--instance INSTANCE [--json]`: the options every command takes, for an external
/// command handed only its own words.
pub fn global_args(instance: &str, json: bool) -> Vec<OsString> {
    let mut g: Vec<OsString> = vec!["--instance".into(), instance.into()];
    if json {
        g.push("--json".into());
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(v: &[&str]) -> Vec<OsString> {
        v.iter().map(OsString::from).collect()
    }

    #[test]
    fn the_global_options_are_handed_on() {
        assert_eq!(global_args("a", false), os(&["--instance", "a"]));
        assert_eq!(global_args("b", true), os(&["--instance", "b", "--json"]));
    }

    #[test]
    fn a_missing_command_names_its_package() {
        let e = find("surely-not-built-here").unwrap_err().to_string();
        assert!(e.contains("poise-surely-not-built-here"), "{e}");
        assert!(package_of("foxglove") == Some("poise-foxglove"));
        let e = CliError::External {
            name: "zenoh".into(),
            beside: Some("/x".into()),
            package: Some("poise-zenoh"),
        }
        .to_string();
        assert!(e.contains("cargo build --release -p poise-zenoh"), "{e}");
    }
}
