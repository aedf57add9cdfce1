//! The load of `poise bench daemon --attach zenoh`: a `poise-zenoh` bridge on the daemon
//! under test and three remote subscribers (`poise-zenoh watch --remote`, separate processes),
//! all stopped when dropped.

use crate::bench::{Killed, bridge, free_port};
use crate::codec::Wire;
use crate::error::Error;
use poise_client::{Control, Target};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Remote subscribers attached.
pub const SUBSCRIBERS: usize = 3;

/// The bridge and its subscribers, stopped (SIGTERM) when dropped.
pub struct Attached {
    _subscribers: Vec<Killed>,
    _bridge: Killed,
}

/// Attach the bridge and [`SUBSCRIBERS`] remote subscribers to the daemon of `instance`
/// under the iceoryx2 `prefix` and `root`, once its control service answers.
///
/// # Errors
/// The daemon did not come up within 30 s, or a process could not be started.
pub fn attach(instance: &str, prefix: &str, root: &str) -> Result<Attached, Error> {
    let t = Target::with_ipc(
        instance,
        poise_ipc::IpcConfig::isolated(instance, prefix, root),
    );
    let t0 = Instant::now();
    while let Err(e) = Control::connect(&t) {
        if t0.elapsed() > Duration::from_secs(30) {
            return Err(e.into());
        }
    }
    let ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let b = bridge(&t, prefix, root, Wire::Json, &ep)?;
    // The remote subscribers stand in for other machines: started from a thread kept off
    // the daemon's loop CPU, they inherit that.
    let subscribers = std::thread::scope(|s| {
        s.spawn(|| -> std::io::Result<Vec<Killed>> {
            poise_client::keep_off_loop_cpu(&t);
            (0..SUBSCRIBERS)
                .map(|_| {
                    let child = Command::new(std::env::current_exe()?)
                        .args(["--json", "--instance", instance, "watch", "--remote", &ep])
                        .args(["--robot", "bench", "--idle-timeout", "3600"])
                        .stdout(Stdio::null())
                        .stderr(Stdio::null())
                        .spawn()?;
                    Ok(Killed(child))
                })
                .collect()
        })
        .join()
        .map_err(|_| std::io::Error::other("the thread starting the subscribers panicked"))?
    })?;
    Ok(Attached {
        _subscribers: subscribers,
        _bridge: b,
    })
}

/// `poise-zenoh attach`: [`attach`], kept until SIGINT or SIGTERM. The load of `poise
/// bench daemon --attach zenoh`, which runs it as a process of its own so that `poise`
/// links no Zenoh code.
///
/// # Errors
/// As [`attach`].
pub fn attach_until_stopped(instance: &str, prefix: &str, root: &str) -> Result<(), Error> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, std::sync::Arc::clone(&stop));
    }
    let attached = attach(instance, prefix, root)?;
    while !stop.load(std::sync::atomic::Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(attached);
    Ok(())
}
