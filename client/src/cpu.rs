//! Readers that keep off the CPU the daemon's loop has to itself.

use crate::Target;
use crate::control::status_field;

/// Keep the calling thread, and every thread it starts from now on, off the CPU the
/// daemon's loop has to itself (`loop_cpu` in its status, `realtime.isolate_loop`): a
/// bridge, recorder or watch woken on that CPU when the loop's timer fires delays the
/// tick. Call it before starting threads. Returns that CPU; `None` when the daemon
/// isolates none, does not answer, or this process may run nowhere else.
pub fn keep_off_loop_cpu(t: &Target) -> Option<usize> {
    use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
    use nix::unistd::Pid;
    let cpu: usize = status_field(t, "loop_cpu")?.parse().ok()?;
    let mut set = sched_getaffinity(Pid::from_raw(0)).ok()?;
    if !set.is_set(cpu).ok()?
        || (0..CpuSet::count()).all(|c| c == cpu || !set.is_set(c).unwrap_or(false))
    {
        return None;
    }
    set.unset(cpu).ok()?;
    sched_setaffinity(Pid::from_raw(0), &set).ok()?;
    Some(cpu)
}
