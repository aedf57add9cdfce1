//! The wire layout documented in the crate docs, checked field by field: offsets, that
//! the fields tile each struct with no implicit padding, sizes, alignment and the
//! iceoryx2 type names a foreign mirror must use.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use poise_ipc::{
    ControlReply, ControlRequest, ControlStatus, GainSet, LATENCY_BUCKET_EDGES_NS, LoopStats,
    LoopWindow, StateSample, latency_bucket, latency_bucket_edges_ns,
};

/// Checks `(field, offset, size)` rows: each offset, that each field ends where the next
/// starts, that the last ends at `size_of`, the size, alignment 8 and the type name.
macro_rules! layout {
    ($t:ty, $name:literal, $size:literal; $(($f:ident, $off:literal, $len:expr)),* $(,)?) => {{
        let rows: &[(&str, usize, usize, usize)] =
            &[$((stringify!($f), offset_of!($t, $f), $off, $len)),*];
        let mut end = 0;
        for &(field, actual, documented, len) in rows {
            assert_eq!(actual, documented, "{}::{field} offset", stringify!($t));
            assert_eq!(actual, end, "{}: padding before {field}", stringify!($t));
            end = actual + len;
        }
        assert_eq!(end, size_of::<$t>(), "{}: padding at the end", stringify!($t));
        assert_eq!(size_of::<$t>(), $size, "{} size", stringify!($t));
        assert_eq!(align_of::<$t>(), 8, "{} align", stringify!($t));
        // SAFETY: `type_name` is unsafe only to implement; calling it reads a constant.
        assert_eq!(unsafe { <$t as ZeroCopySend>::type_name() }, $name);
    }};
}

#[test]
fn state_sample_layout() {
    layout!(StateSample, "poise::StateSample::v3", 184;
        (tick, 0, 8), (time_ns, 8, 8), (x, 16, 32), (x_true, 48, 32), (r_rad, 80, 8),
        (u_v, 88, 8), (u_raw_v, 96, 8), (gain_id, 104, 8), (controller_id, 112, 4),
        (flags, 116, 4), (wake_latency_ns, 120, 8), (compute_ns, 128, 4), (_pad0, 132, 4),
        (excitation_v, 136, 8), (enc_counts, 144, 8), (gyro_radps, 152, 8),
        (accel_lsb, 160, 4), (board_time_us, 164, 4), (u_fb_v, 168, 8), (x_int, 176, 8));
}

#[test]
fn gain_set_layout() {
    layout!(GainSet, "poise::GainSet::v1", 184;
        (gain_id, 0, 8), (applied_tick, 8, 8), (len, 16, 4), (source, 20, 4),
        (values, 24, 128), (controller, 152, 32));
}

#[test]
fn loop_stats_layout() {
    layout!(LoopWindow, "poise::LoopWindow::v1", 304;
        (ticks, 0, 8), (overruns, 8, 8), (latency_p50_ns, 16, 8), (latency_p99_ns, 24, 8),
        (latency_max_ns, 32, 8), (compute_max_ns, 40, 8), (histogram, 48, 256));
    layout!(LoopStats, "poise::LoopStats::v1", 632;
        (tick, 0, 8), (time_ns, 8, 8), (period_ns, 16, 8), (window, 24, 304),
        (total, 328, 304));
}

#[test]
fn control_layout() {
    layout!(ControlRequest, "poise::ControlRequest::v1", 512;
        (kind, 0, 4), (flags, 4, 4), (trial_ms, 8, 4), (len, 12, 4), (gain_id, 16, 8),
        (values, 24, 128), (ref_mode, 152, 4), (_pad0, 156, 4), (ref_value_rad, 160, 8),
        (ref_rate_rad_s, 168, 8), (ref_amplitude_rad, 176, 8), (ref_period_s, 184, 8),
        (name, 192, 64), (params, 256, 256));
    layout!(ControlStatus, "poise::ControlStatus::v1", 184;
        (tick, 0, 8), (gain_id, 8, 8), (armed, 16, 4), (k_len, 20, 4), (k, 24, 128),
        (controller, 152, 32));
    layout!(ControlReply, "poise::ControlReply::v2", 1672;
        (ok, 0, 4), (kind, 4, 4), (gain_id, 8, 8), (applied_tick, 16, 8),
        (pole_count, 24, 4), (_pad0, 28, 4), (poles, 32, 256), (status, 288, 184),
        (error, 472, 160), (text, 632, 1024), (received_ns, 1656, 8), (queued_ns, 1664, 8));
}

#[test]
fn histogram_edges_are_two_per_octave_from_one_microsecond() {
    let edges = latency_bucket_edges_ns();
    assert_eq!(edges.len(), 31);
    for (j, &e) in edges.iter().enumerate() {
        let want = (1000.0 * 2f64.powf(j as f64 / 2.0)).round() as u64;
        assert_eq!(e, want, "edge {j}");
    }
    assert_eq!(latency_bucket(-5), 0);
    assert_eq!(latency_bucket(999), 0);
    assert_eq!(latency_bucket(1_000), 1);
    assert_eq!(latency_bucket(1_413), 1);
    assert_eq!(latency_bucket(1_414), 2);
    assert_eq!(latency_bucket(10_000_000), 27); // 8.19 ms ≤ 10 ms < 11.59 ms
    assert_eq!(latency_bucket(32_767_999), 30);
    assert_eq!(latency_bucket(32_768_000), 31);
    assert_eq!(latency_bucket(i64::MAX), 31);
    assert_eq!(LATENCY_BUCKET_EDGES_NS[27], 11_585_238);
}

#[test]
fn window_record_and_histogram_percentile() {
    let mut w = LoopWindow::default();
    assert_eq!(w.histogram_percentile_ns(0.5), None);
    // 98 ticks at 5 µs, one at 50 µs, one overrun at 12 ms.
    for _ in 0..98 {
        w.record(5_000, 20_000, false);
    }
    w.record(50_000, 30_000, false);
    w.record(12_000_000, 40_000, true);
    assert_eq!((w.ticks, w.overruns), (100, 1));
    assert_eq!(w.latency_max_ns, 12_000_000);
    assert_eq!(w.compute_max_ns, 40_000);
    assert_eq!(w.histogram.iter().sum::<u64>(), 100);
    // 5 µs lies in [4 µs, 5.657 µs): the bound is that bucket's upper edge.
    assert_eq!(w.histogram_percentile_ns(0.5), Some(5_657));
    assert_eq!(w.histogram_percentile_ns(0.99), Some(64_000));
    assert_eq!(w.histogram_percentile_ns(1.0), Some(16_384_000));
}
