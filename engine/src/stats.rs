//! Loop timing statistics, accumulated on the tick without allocating: ipc's log-spaced
//! wake-latency histogram, since start and per one-second window, with exact window
//! percentiles (the window's latencies live in a buffer allocated once, sorted in place).

use poise_ipc::{LoopStats, LoopWindow};

pub(crate) struct LoopStatsAcc {
    period_ns: u64,
    latencies: Vec<i64>,
    window_len: usize,
    window: LoopWindow,
    total: LoopWindow,
}

impl LoopStatsAcc {
    pub(crate) fn new(period_ns: u64) -> Self {
        let window_len = (1_000_000_000 / period_ns.max(1)).max(1) as usize;
        Self {
            period_ns,
            latencies: Vec::with_capacity(window_len),
            window_len,
            window: LoopWindow::default(),
            total: LoopWindow::default(),
        }
    }

    /// Record one tick; returns the statistics when a one-second window completes.
    pub fn record(
        &mut self,
        tick: u64,
        now_ns: u64,
        latency_ns: i64,
        compute_ns: u64,
        missed: u64,
    ) -> Option<LoopStats> {
        for w in [&mut self.window, &mut self.total] {
            w.record(latency_ns, compute_ns, false);
            w.overruns += missed;
        }
        // Capacity was reserved up front: this push never reallocates.
        self.latencies.push(latency_ns);
        if self.latencies.len() < self.window_len {
            return None;
        }
        self.latencies.sort_unstable();
        let n = self.latencies.len();
        let pick = |q: f64| self.latencies[((q * (n - 1) as f64).round() as usize).min(n - 1)];
        self.window.latency_p50_ns = pick(0.50);
        self.window.latency_p99_ns = pick(0.99);
        // Since start only the histogram is kept: its percentiles are bucket upper edges.
        self.total.latency_p50_ns = self
            .total
            .histogram_percentile_ns(0.50)
            .map_or(i64::MAX, |v| v as i64);
        self.total.latency_p99_ns = self
            .total
            .histogram_percentile_ns(0.99)
            .map_or(i64::MAX, |v| v as i64);
        let stats = LoopStats {
            tick,
            time_ns: now_ns,
            period_ns: self.period_ns,
            window: self.window,
            total: self.total,
        };
        self.latencies.clear();
        self.window = LoopWindow::default();
        Some(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_gives_exact_percentiles_and_totals_accumulate() {
        let mut acc = LoopStatsAcc::new(10_000_000); // 100 ticks a window
        let mut got = Vec::new();
        for i in 0..200u64 {
            let missed = if i == 50 { 2 } else { 0 };
            if let Some(s) = acc.record(i, i * 10, ((i % 100) as i64 + 1) * 1_000, 5, missed) {
                got.push(s);
            }
        }
        assert_eq!(got.len(), 2);
        let s = got[0];
        assert_eq!(s.tick, 99);
        assert_eq!(s.window.ticks, 100);
        assert_eq!(s.window.latency_max_ns, 100_000);
        assert_eq!(s.window.latency_p50_ns, 51_000); // index round(0.5·99) = 50
        assert_eq!(s.window.latency_p99_ns, 99_000);
        assert_eq!(s.window.overruns, 2);
        assert_eq!(got[1].window.overruns, 0);
        assert_eq!(got[1].total.overruns, 2);
        assert_eq!(got[1].total.ticks, 200);
        assert_eq!(got[1].total.histogram.iter().sum::<u64>(), 200);
    }
}

/// Nearest-rank percentiles of a set of timings (the rule of `poised --bench` and
/// `poise bench`), in the unit of the values given.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest value.
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `v` (sorted in place); NaN for an empty slice.
    pub fn of(v: &mut [f64]) -> Percentiles {
        v.sort_by(f64::total_cmp);
        let q = |q: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
            }
        };
        Percentiles {
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: q(1.0),
        }
    }
}
