//! The figures of a `poised --bench` run and the JSON object it prints.

/// Nearest-rank percentiles of a set of timings \[µs\].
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
    /// Nearest-rank percentiles of `v` (sorted in place); NaN for an empty set.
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

/// Loop timing of a `--bench` run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchFigures {
    /// Ticks timed.
    pub ticks: u64,
    /// Ticks flagged OVERRUN.
    pub overruns: u64,
    /// Wake-up latency past each deadline \[µs\].
    pub wake_latency_us: Percentiles,
    /// Time from wake-up to the sample handed over \[µs\].
    pub compute_us: Percentiles,
}

impl BenchFigures {
    /// The JSON `poised --bench` prints.
    pub fn to_json(&self) -> serde_json::Value {
        let c = self.compute_us;
        serde_json::json!({
            "ticks": self.ticks,
            "overruns": self.overruns,
            "wake_latency_us": self.wake_latency_us,
            "compute_us": {"p50": c.p50, "p99": c.p99, "max": c.max},
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_and_the_json_keys() {
        let mut v: Vec<f64> = (1..=1000).map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!((p.p50, p.p99, p.max), (501.0, 990.0, 1000.0));
        assert!(Percentiles::of(&mut []).p50.is_nan());
        let j = BenchFigures {
            ticks: 3,
            overruns: 1,
            wake_latency_us: p,
            compute_us: p,
        }
        .to_json();
        assert_eq!(j["ticks"], 3);
        assert_eq!(j["wake_latency_us"]["p999"], 999.0);
        assert!(j["compute_us"].get("p999").is_none());
    }
}
