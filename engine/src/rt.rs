//! Real-time plumbing: the monotonic clock, absolute-deadline sleeps, and the process and
//! thread set-up (SCHED_FIFO, mlockall, CPU affinity) that degrades to a warning where the
//! process lacks the right.

use crate::config::RealtimeConfig;
use nix::errno::Errno;
use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use nix::unistd::Pid;

/// CLOCK_MONOTONIC now \[ns\].
pub fn now_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux, so this cannot fail; nix returns the
    // timespec by value (no allocation on the tick's path).
    let ts = clock_gettime(ClockId::CLOCK_MONOTONIC).expect("CLOCK_MONOTONIC");
    ts.tv_sec() as u64 * 1_000_000_000 + ts.tv_nsec() as u64
}

/// Sleep until the absolute CLOCK_MONOTONIC time `deadline_ns` (TIMER_ABSTIME, so the
/// period does not drift with the time spent in the tick). Retries on EINTR.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = TimeSpec::new(
        (deadline_ns / 1_000_000_000) as libc::time_t,
        (deadline_ns % 1_000_000_000) as libc::c_long,
    );
    while let Err(Errno::EINTR) = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    ) {}
}

/// Minor page faults of the calling thread so far (`getrusage(RUSAGE_THREAD)`), 0 when
/// the kernel does not say. Read around the loop to count the faults the ticks took.
pub fn thread_minor_faults() -> u64 {
    use nix::sys::resource::{UsageWho, getrusage};
    getrusage(UsageWho::RUSAGE_THREAD).map_or(0, |u| u.minor_page_faults() as u64)
}

/// Apply the process-wide part of the real-time set-up (memory locking). Returns the
/// warnings for what could not be done.
pub fn setup_process(cfg: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if cfg.mlockall
        && let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
    {
        warnings.push(format!(
            "realtime.mlockall requested but mlockall failed: {} (needs CAP_IPC_LOCK or a LimitMEMLOCK)",
            std::io::Error::from(e)
        ));
    }
    if cfg.cpu_dma_latency_us >= 0 {
        use std::io::Write;
        // The request holds while the file stays open: for the life of the process.
        let held = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .and_then(|mut f| {
                f.write_all(&cfg.cpu_dma_latency_us.to_ne_bytes())?;
                Ok(f)
            });
        match held {
            Ok(f) => std::mem::forget(f),
            Err(e) => warnings.push(format!(
                "realtime.cpu_dma_latency_us = {}: /dev/cpu_dma_latency: {e} (needs root)",
                cfg.cpu_dma_latency_us
            )),
        }
    }
    warnings
}

/// The CPUs the process may run on.
fn allowed_cpus() -> Vec<usize> {
    match sched_getaffinity(Pid::from_raw(0)) {
        Ok(set) => (0..CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap_or(false))
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// Pin the calling thread to `cpus`.
fn pin(cpus: &[usize]) -> std::io::Result<()> {
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c)?;
    }
    Ok(sched_setaffinity(Pid::from_raw(0), &set)?)
}

/// `realtime.isolate_loop`: the loop's CPU, when there are two or more to choose from.
pub fn loop_cpu(cfg: &RealtimeConfig) -> Option<usize> {
    let cpus = allowed_cpus();
    if !cfg.isolate_loop || cpus.len() < 2 {
        return None;
    }
    usize::try_from(cfg.cpu)
        .ok()
        .filter(|c| cpus.contains(c))
        .or(cpus.last().copied())
}

/// `realtime.isolate_loop`, on the thread that spawns the others (before it does): keep it,
/// and every thread it starts from now on, off the loop's CPU.
pub fn keep_off_loop_cpu(cfg: &RealtimeConfig) -> Vec<String> {
    let Some(lc) = loop_cpu(cfg) else {
        return Vec::new();
    };
    let rest: Vec<usize> = allowed_cpus().into_iter().filter(|&c| c != lc).collect();
    match pin(&rest) {
        Ok(()) => Vec::new(),
        Err(e) => vec![format!(
            "realtime.isolate_loop: cannot keep the other threads off CPU {lc}: {e}"
        )],
    }
}

/// Run the calling thread SCHED_FIFO at `priority` (1..=99).
///
/// # Errors
/// What `sched_setscheduler` said (EPERM without CAP_SYS_NICE or an RLIMIT_RTPRIO).
pub fn set_sched_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: neither nix nor rustix wraps sched_setscheduler; pid 0 is the calling
    // thread and `param` is a valid, initialised sched_param that outlives the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Give the heap's free pages back to the kernel (glibc's `malloc_trim(0)`: every arena,
/// free chunks anywhere in the heap, not only at its top). For a process that runs for
/// months beside the loop and frees megabytes at a time: the recorder closes a file a
/// minute (a 3.6 MB zstd context and its chunk buffers), and glibc keeps such blocks once
/// its dynamic mmap threshold has grown past them, so the RSS crept up (~100 kB/h in the
/// soak, steps of a megabyte) while the live heap stayed flat. Costs a walk of the free
/// lists: call it at such a moment, never on the loop. Elsewhere than glibc it does
/// nothing.
pub fn return_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks and trims glibc's own heap under its locks; it takes
    // no pointer and is safe to call from any thread at any time.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Stack the loop thread touches before its first tick under `realtime.prefault` \[KiB\]:
/// far more than a tick uses (a few KiB), far less than the 2 MiB a thread gets.
pub const PREFAULT_STACK_KB: u32 = 256;

/// Touch `kb` KiB of the calling thread's stack below this frame, so the pages a deep
/// tick may need are mapped (and, under `mlockall`, locked) before the first deadline
/// rather than faulted in on the way to it.
#[inline(never)]
pub fn prefault_stack(kb: u32) {
    const CHUNK: usize = 16 * 1024;
    #[inline(never)]
    fn touch(chunks: u32) {
        let mut page = [0u8; CHUNK];
        // One write per 4 KiB page; black_box keeps the array and the writes.
        for i in (0..CHUNK).step_by(4096) {
            page[i] = 1;
        }
        std::hint::black_box(&mut page);
        if chunks > 1 {
            touch(chunks - 1);
        }
    }
    let chunks = (kb as usize * 1024).div_ceil(CHUNK) as u32;
    if chunks > 0 {
        touch(chunks);
    }
}

/// Apply the per-thread part (scheduling class, CPU pinning, timer slack, the stack
/// touched under `mlockall`) to the calling thread. `isolated` is the CPU the loop has to
/// itself ([`loop_cpu`]), found before [`keep_off_loop_cpu`] took it from the spawning
/// thread: asked again here, on a thread that inherited the narrowed set, it would find
/// one CPU and pin nothing, leaving the loop on the CPU everything else was moved to.
pub fn setup_thread(cfg: &RealtimeConfig, isolated: Option<usize>) -> Vec<String> {
    let mut warnings = Vec::new();
    if cfg.mlockall && cfg.prefault {
        prefault_stack(PREFAULT_STACK_KB);
    }
    if cfg.timer_slack_ns > 0 {
        // Applies to the calling thread.
        if let Err(e) = nix::sys::prctl::set_timerslack(cfg.timer_slack_ns as libc::c_ulong) {
            warnings.push(format!(
                "realtime.timer_slack_ns = {}: prctl failed: {}",
                cfg.timer_slack_ns,
                std::io::Error::from(e)
            ));
        }
    }
    if cfg.sched_fifo
        && let Err(e) = set_sched_fifo(cfg.priority)
    {
        warnings.push(format!(
            "realtime.sched_fifo requested (priority {}) but sched_setscheduler failed: {e} (needs CAP_SYS_NICE or LimitRTPRIO); running SCHED_OTHER",
            cfg.priority,
        ));
    }
    if let Some(lc) = isolated {
        if let Err(e) = pin(&[lc]) {
            warnings.push(format!(
                "realtime.isolate_loop: cannot pin the loop to CPU {lc}: {e}"
            ));
        }
    } else if cfg.cpu >= 0 {
        // Pid 0 is the calling thread. A CPU beyond the set's 1024 is EINVAL, as the
        // kernel says for one that does not exist.
        let mut set = CpuSet::new();
        if let Err(e) = set
            .set(cfg.cpu as usize)
            .and_then(|()| sched_setaffinity(Pid::from_raw(0), &set))
        {
            warnings.push(format!(
                "realtime.cpu = {} but sched_setaffinity failed: {}",
                cfg.cpu,
                std::io::Error::from(e)
            ));
        }
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_is_monotonic_and_sleep_reaches_its_deadline() {
        let t0 = now_ns();
        let deadline = t0 + 2_000_000;
        sleep_until_ns(deadline);
        assert!(now_ns() >= deadline);
        // A deadline in the past returns at once (no assertion on how fast).
        sleep_until_ns(t0);
    }

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let cfg = RealtimeConfig {
            sched_fifo: false,
            priority: 0,
            mlockall: false,
            cpu: 1000,
            timer_slack_ns: 0,
            isolate_loop: false,
            cpu_dma_latency_us: -1,
            prefault: false,
            service_priority: 0,
        };
        let w = setup_thread(&cfg, None);
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("realtime.cpu = 1000"), "{w:?}");
    }
}
