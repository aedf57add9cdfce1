//! The median the benchmarks' summaries share.

/// The median of `v` (NaN for none; a NaN in `v` sorts last, as `total_cmp` puts it):
/// `bench autotune`'s and `bench dd`'s.
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
