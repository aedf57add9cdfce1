//! The first node a process opens makes its configuration iceoryx2's process-global one,
//! which iceoryx2 falls back to when it cleans up a dead node whose details file is
//! missing. Without it, that fallback searches iceoryx2's config path, warns, and looks
//! for the dead node's files under the default prefix and root. (Its own process: the
//! global is set once.)

use iceoryx2::config::Config;
use iceoryx2::prelude::SemanticString;
use poise_ipc::IpcConfig;

#[test]
fn the_first_node_sets_the_global_config_and_a_second_does_not_change_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iox2");
    let first = IpcConfig::isolated("globalcfg", "gcfg1_", &root);
    let node = first.open_node("first").unwrap();
    let g = Config::global_config();
    assert_eq!(g.global.prefix.as_bytes(), b"gcfg1_");
    let want = format!("{}/", root.display());
    let got = String::from_utf8_lossy(g.global.root_path().as_bytes()).to_string();
    assert!(
        got == want || got == root.display().to_string(),
        "{got} vs {want}"
    );
    // The temporary file it was handed through is gone.
    let leftover =
        std::env::temp_dir().join(format!("poise-iceoryx2-global-{}.toml", std::process::id()));
    assert!(!leftover.exists(), "{}", leftover.display());

    let other_root = dir.path().join("other");
    let second = IpcConfig::isolated("globalcfg2", "gcfg2_", &other_root);
    let node2 = second.open_node("second").unwrap();
    assert_eq!(Config::global_config().global.prefix.as_bytes(), b"gcfg1_");
    drop((node, node2));
    let _ = first.remove_private_shm();
    let _ = second.remove_private_shm();
}
