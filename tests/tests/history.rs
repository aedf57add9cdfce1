//! The bounded gain history: `[service] history_len` keeps the newest sets, `poise gains
//! history` says how many older ones were dropped, and a bound below 2 is refused.

use poise_tests::World;

fn lqr_gain(w: &World, r: f64) -> Vec<String> {
    let (ok, v) = w.poise_json(&["tune", "lqr", "--r", &r.to_string()]);
    assert!(ok, "{v}");
    v["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap().to_string())
        .collect()
}

#[test]
fn the_history_keeps_its_bound_and_counts_what_it_dropped() {
    let w = World::new("histlen");
    let mut d = w.spawn_daemon("[service]\nhistory_len = 3\n", &[]);
    w.wait_ready(&mut d);
    for r in [3.0, 5.0, 4.0, 6.0] {
        let mut args = vec!["gains".to_string(), "set".to_string()];
        args.extend(lqr_gain(&w, r));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, v) = w.poise_json(&args);
        assert!(ok, "gains set: {v}");
    }
    // Five sets in all (the config's and four): the newest three kept, two dropped.
    let (ok, h) = w.poise_json(&["gains", "history"]);
    assert!(ok, "{h}");
    let ids: Vec<u64> = h
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["gain_id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [5, 4, 3], "{h}");
    let out = w.poise().args(["gains", "history"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("(2 older gain set(s) dropped"), "{text}");
    // Revert to the one before still works at the bound.
    let (ok, v) = w.poise_json(&["gains", "revert"]);
    assert!(ok, "{v}");
    d.stop();
}

#[test]
fn a_history_shorter_than_two_is_refused() {
    let w = World::new("histbad");
    let cfg = w.config("bad.toml", "[service]\nhistory_len = 1\n");
    let out = std::process::Command::new(poise_tests::bin_dir().join("poised"))
        .arg("--check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("service.history_len = 1"), "{err}");
}
