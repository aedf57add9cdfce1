//! What a benchmark reads of another process in `/proc`.

use crate::error::BenchError;

/// `/proc/<pid>/stat` counts CPU time in USER_HZ, 100 per second on Linux.
const USER_HZ: f64 = 100.0;

/// utime + stime of process `pid` \[s\], from `/proc/<pid>/stat`.
pub fn cpu_seconds(pid: u32) -> Result<f64, BenchError> {
    let path = format!("/proc/{pid}/stat");
    let stat = std::fs::read_to_string(&path).map_err(BenchError::io(&path))?;
    // The command name may hold spaces: the fields start after its closing parenthesis.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or("bad /proc stat")?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state is field 3, utime 14 and stime 15 (1-based in proc(5)).
    let ticks = |i: usize| f.get(i - 3).and_then(|v| v.parse::<f64>().ok());
    match (ticks(14), ticks(15)) {
        (Some(u), Some(s)) => Ok((u + s) / USER_HZ),
        _ => Err(format!("/proc/{pid}/stat: no utime/stime").into()),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn our_own_cpu_time_reads_and_a_missing_process_is_named() {
        let t = super::cpu_seconds(std::process::id()).unwrap();
        assert!((0.0..1e6).contains(&t), "{t}");
        let e = super::cpu_seconds(u32::MAX).unwrap_err().to_string();
        assert!(e.starts_with(&format!("/proc/{}/stat", u32::MAX)), "{e}");
    }
}
