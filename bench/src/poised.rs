//! A `poised` of a benchmark's own, on a private iceoryx2 configuration.

use crate::daemon::poised_path;
use crate::error::BenchError;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// A `poised` of its own on the simulated robot, under a private iceoryx2 prefix and root
/// in `dir`; stopped (SIGTERM) and its shared memory removed when dropped.
pub struct BenchDaemon {
    child: Child,
    /// Its instance name.
    pub instance: String,
    /// Its iceoryx2 prefix.
    pub prefix: String,
    /// Its iceoryx2 root.
    pub root: PathBuf,
}

impl BenchDaemon {
    /// Start one at `rate_hz`, named `<name>-<pid>-<tag>`, with `extra` TOML appended to
    /// its configuration.
    ///
    /// # Errors
    /// [`BenchError`] when poised is missing or cannot start.
    pub fn start(
        dir: &Path,
        name: &str,
        tag: &str,
        rate_hz: f64,
        extra: &str,
    ) -> Result<BenchDaemon, BenchError> {
        let pid = std::process::id();
        let instance = format!("{name}-{pid}-{tag}");
        let prefix = format!("{}{pid}x{tag}_", name.replace('-', ""));
        let root = dir.join("iox2");
        let cfg = dir.join(format!("poised-{tag}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "instance = \"{instance}\"\n[loop]\nrate_hz = {rate_hz}\nstatus_line = false\n[ipc]\nprefix = \"{prefix}\"\nroot = \"{}\"\n{extra}",
                root.display()
            ),
        )
        .map_err(BenchError::io(cfg.display()))?;
        let child = Command::new(poised_path()?)
            .arg("--config")
            .arg(&cfg)
            .arg("--quiet")
            .env("POISE_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(BenchError::io("starting poised"))?;
        Ok(BenchDaemon {
            child,
            instance,
            prefix,
            root,
        })
    }
}

impl Drop for BenchDaemon {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
        let _ = self.child.wait();
        let _ = poise_ipc::IpcConfig::isolated(&self.instance, &self.prefix, &self.root)
            .remove_private_shm();
    }
}
