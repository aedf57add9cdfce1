//! Latency figures: percentiles of a run, and cyclictest's histogram read into the same
//! figures, so a benchmark prints the loop and the kernel's floor side by side.

/// Latency figures of one run \[µs\].
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Figures {
    /// Latencies measured.
    pub samples: u64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Worst.
    pub max_us: f64,
    /// Missed deadlines, where known.
    pub overruns: Option<u64>,
}

/// The percentiles of `v` \[µs\] by the nearest-rank rule of `poised --bench`.
pub fn percentiles(mut v: Vec<f64>, overruns: Option<u64>) -> Figures {
    // The same nearest-rank rule as `poised --bench`.
    let p = poise_engine::stats::Percentiles::of(&mut v);
    Figures {
        samples: v.len() as u64,
        p50_us: p.p50,
        p99_us: p.p99,
        p999_us: p.p999,
        max_us: p.max,
        overruns,
    }
}

/// Parse cyclictest's `-q -h N` output: the histogram rows "µs count" and the summary.
pub fn parse_cyclictest(text: &str) -> Option<Figures> {
    let mut lat = Vec::new();
    let mut overflows = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            continue;
        }
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        let mut f = line.split_whitespace();
        if let (Some(us), Some(n), None) = (f.next(), f.next(), f.next())
            && let (Ok(us), Ok(n)) = (us.parse::<u64>(), n.parse::<u64>())
        {
            lat.extend(std::iter::repeat_n(us as f64, n as usize));
        }
    }
    let max = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("# Max Latencies:"))
        .and_then(|r| r.split_whitespace().next()?.parse::<f64>().ok());
    if lat.is_empty() {
        return None;
    }
    // Overflowing samples are beyond the histogram: count them at the reported maximum.
    let m = max.unwrap_or(f64::NAN);
    lat.extend(std::iter::repeat_n(m, overflows as usize));
    let mut f = percentiles(lat, None);
    if let Some(m) = max {
        f.max_us = m;
    }
    Some(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histograms_parse() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000050 000090\n000100 000009\n\
                    # Total: 000000100\n# Min Latencies: 00050\n# Avg Latencies: 00055\n# Max Latencies: 01234\n\
                    # Histogram Overflows: 00001\n";
        let f = parse_cyclictest(text).unwrap();
        assert_eq!(f.samples, 100);
        assert_eq!(f.p50_us, 50.0);
        assert_eq!(f.p99_us, 100.0);
        assert_eq!(f.max_us, 1234.0);
    }
}
