//! `poise watch`: the state stream from shared memory, shown live
//! ([`poise_client::watch`]); with `--remote`, `poise-zenoh watch` does it (see the CLI).

use crate::error::CliError;
use poise_client::watch::{WatchArgs, watch_from};
use poise_client::{Target, keep_off_loop_cpu, subscribe_state};

/// Show the state stream until the limit, or fail when it goes quiet.
///
/// # Errors
/// No daemon, or no sample for `--idle-timeout` seconds.
pub fn run(t: &Target, json_out: bool, a: WatchArgs) -> Result<(), CliError> {
    let mut feed = subscribe_state(
        t,
        &format!("poise-watch-{}", std::process::id()),
        a.idle_timeout,
    )?;
    keep_off_loop_cpu(t);
    Ok(watch_from(&mut feed, json_out, &a)?)
}
