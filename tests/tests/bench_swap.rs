//! `poise bench swap`: a short run against its own daemon swaps over both ways in, counts
//! every swap exactly once, and splits each swap's time with the daemon's stamps in an
//! order that can only hold if they are on the caller's clock.

use poise_tests::bin_dir;
use std::process::Command;

#[test]
fn a_short_swap_bench_accounts_for_every_swap_on_both_channels() {
    let out = Command::new(bin_dir().join("poise"))
        .args([
            "--json",
            "bench",
            "swap",
            "--count",
            "30",
            "--cli-count",
            "3",
        ])
        .output()
        .expect("run poise bench swap");
    let v = poise_tests::parse_json(&out);
    assert!(
        out.status.success(),
        "{v} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["swaps"], 30);
    for way in ["socket", "shm"] {
        let w = &v[way];
        let at = &w["applied_at_tick_after_send"];
        let counted: u64 = ["first", "second", "later"]
            .iter()
            .map(|k| at[k].as_u64().unwrap())
            .sum();
        assert_eq!(counted, 30, "{way}: {w}");
        let missed = at["second"].as_u64().unwrap() + at["later"].as_u64().unwrap();
        assert!(w["missed_before_taken"].as_u64().unwrap() <= missed, "{w}");
        assert!(w["first_boundary"].as_u64().unwrap() <= 30, "{w}");
        // Sent → taken → queued → applied: each part is positive, and the parts before
        // the reply fit inside the round trip.
        let p50 = |k: &str| w[k]["p50_us"].as_f64().unwrap();
        assert!(p50("sent_to_received_us") > 0.0, "{w}");
        assert!(p50("received_to_queued_us") > 0.0, "{w}");
        assert!(
            p50("sent_to_received_us") + p50("received_to_queued_us")
                <= p50("sent_to_reply_us") * 1.5,
            "{w}"
        );
        assert_eq!(w["sent_to_applied_us"]["samples"], 30, "{w}");
    }
    // The socket's figures are also the top level's (the way the CLI goes).
    assert_eq!(v["first_tick_percent"], v["socket"]["first_tick_percent"]);
    assert_eq!(v["floor_one_way_us"]["samples"], 30, "{v}");
    assert!(v["floor_one_way_us"]["p50_us"].as_f64().unwrap() > 0.0);
    for k in [
        "cli_round_trip_us",
        "cli_status_round_trip_us",
        "shell_round_trip_us",
    ] {
        assert_eq!(v[k]["samples"], 3, "{k}: {v}");
    }
}
