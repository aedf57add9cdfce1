//! The `poised` a benchmark runs: the one built beside it.

use std::path::PathBuf;

/// Why the daemon under test cannot be found.
#[derive(Debug, thiserror::Error)]
pub enum DaemonNotFound {
    /// The running executable's path is unknown.
    #[error("the path of this executable: {0}")]
    Exe(#[source] std::io::Error),
    /// `poised` is not in the same directory.
    #[error("{0}: poised is not next to this program (build both: cargo build --workspace)")]
    Missing(PathBuf),
}

/// The `poised` next to the running executable (a benchmark runs the build it belongs to).
///
/// # Errors
/// [`DaemonNotFound`] when there is none.
pub fn poised_path() -> Result<PathBuf, DaemonNotFound> {
    let exe = std::env::current_exe().map_err(DaemonNotFound::Exe)?;
    let p = exe.with_file_name("poised");
    if p.exists() {
        Ok(p)
    } else {
        Err(DaemonNotFound::Missing(p))
    }
}
