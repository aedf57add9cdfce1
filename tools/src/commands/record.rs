//! `poise record`: the daemon's state, gains and stats topics from shared memory into CSV
//! or MCAP, by the recorder of [`poise_record::recorder`]; with `--remote`, `poise-zenoh
//! record` does it (see the CLI).

use crate::error::CliError;
use poise_client::{Target, keep_off_loop_cpu, subscribe};
use poise_record::RecordArgs;
use poise_record::recorder::{self, prepare, record_from};

/// Record until the limit, a signal or an idle stream, then print the summary.
///
/// # Errors
/// Bad limits, an uncreatable file, no daemon, or a write that fails.
pub fn run(t: &Target, json_out: bool, a: RecordArgs) -> Result<(), CliError> {
    let out = prepare(&a, &t.instance)?;
    let name = format!("poise-record-{}", std::process::id());
    let mut subs = subscribe(t, &name, a.wait, recorder::stop_flag())?;
    keep_off_loop_cpu(t);
    Ok(record_from(&mut subs, out, &a, json_out, None)?)
}
