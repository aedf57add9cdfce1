//! Real-time plumbing: the monotonic clock, absolute-deadline sleeps, and the process and
//! thread set-up (SCHED_FIFO, mlockall, CPU affinity) that degrades to a warning where the
//! process lacks the right.

use crate::config::RealtimeConfig;

/// CLOCK_MONOTONIC now \[ns\].
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until the absolute CLOCK_MONOTONIC time `deadline_ns` (TIMER_ABSTIME, so the
/// period does not drift with the time spent in the tick). Retries on EINTR.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Apply the process-wide part of the real-time set-up (memory locking). Returns the
/// warnings for what could not be done.
pub fn setup_process(cfg: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if cfg.mlockall {
        // SAFETY: plain syscall with flag constants.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc != 0 {
            warnings.push(format!(
                "realtime.mlockall requested but mlockall failed: {} (needs CAP_IPC_LOCK or a LimitMEMLOCK)",
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
}

/// Apply the per-thread part (scheduling class, CPU pinning) to the calling thread.
pub fn setup_thread(cfg: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if cfg.sched_fifo {
        let param = libc::sched_param {
            sched_priority: cfg.priority,
        };
        // SAFETY: 0 = the calling thread; param is valid.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            warnings.push(format!(
                "realtime.sched_fifo requested (priority {}) but sched_setscheduler failed: {} (needs CAP_SYS_NICE or LimitRTPRIO); running SCHED_OTHER",
                cfg.priority,
                std::io::Error::last_os_error()
            ));
        }
    }
    if cfg.cpu >= 0 {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cfg.cpu as usize, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            warnings.push(format!(
                "realtime.cpu = {} but sched_setaffinity failed: {}",
                cfg.cpu,
                std::io::Error::last_os_error()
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
        };
        let w = setup_thread(&cfg);
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("realtime.cpu = 1000"), "{w:?}");
    }
}
