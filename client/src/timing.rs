//! `POISE_CLI_TIMING=1`: where a short-lived client's time goes, stamped on
//! CLOCK_MONOTONIC so a caller on the same clock can place the process's start and exit.

/// `POISE_CLI_TIMING=1`: each stage of a CLI call on stderr, with the time since the
/// previous stage and the CLOCK_MONOTONIC stamp it ended at, so a caller that notes its
/// own spawn and wait stamps on that clock sees the process start and exit too. Nothing
/// when the variable is unset.
pub fn stage(what: &str) {
    use std::cell::Cell;
    thread_local! {
        static ON: bool = std::env::var_os("POISE_CLI_TIMING").is_some();
        static LAST: Cell<Option<u64>> = const { Cell::new(None) };
    }
    if !ON.with(|on| *on) {
        return;
    }
    let now = monotonic_ns();
    let since = LAST.with(|l| l.replace(Some(now)));
    match since {
        Some(t) => eprintln!(
            "poise timing: {what} in {:.3} ms (at {now} ns)",
            (now - t) as f64 / 1e6
        ),
        None => eprintln!("poise timing: {what} (at {now} ns)"),
    }
}

/// CLOCK_MONOTONIC in nanoseconds, the clock `stage` stamps with.
pub fn monotonic_ns() -> u64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
}
