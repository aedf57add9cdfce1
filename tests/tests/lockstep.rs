//! Lockstep as a library call: `poised --lockstep --samples-out` writes fixed bytes (a
//! pinned hash), `poise_engine::lockstep::simulate`
//! gives exactly those samples in-process, and a sweep of lockstep experiments creates no
//! file in shared memory, in iceoryx2's root or in the temporary directory.

use poise_ipc::StateSample;
use poise_tests::{World, bin_dir, read_samples};
use sha2::{Digest, Sha256};
use std::collections::BTreeSet;
use std::path::Path;
use std::process::Stdio;
use std::sync::Mutex;
use std::time::Duration;

/// sha256 of `poised --lockstep --seed 7 --duration 20 --samples-out FILE` on the embedded
/// default (368000 bytes, 2000 samples of `StateSample::v3`). Re-pinned when the samples
/// gained the raw measurement (144 → 168 bytes) and the default estimator became the
/// Kalman filter on the simulated raw measurement (it was 16e71248…, v1 with the
/// simulator's gyro-integrated estimate), and again when they gained the controller's
/// report `u_fb_v`, `x_int` (168 → 184 bytes, appended): the first 168 bytes of every
/// sample still hash to the v2 pin ([`SEED7_20S_V2_PREFIX_SHA256`]), so no old field moved
/// or changed value.
const SEED7_20S_SHA256: &str = "ae313a2112b818a25ada73f5927cb3c73bdeb6ebc7d698b1ee89302616f3ad0e";

/// The v2 pin (336000 bytes of 168-byte samples): what the first 168 bytes of every v3
/// sample of the same run must hash to.
const SEED7_20S_V2_PREFIX_SHA256: &str =
    "2279dc8f8f05f995eec5e871f784f1fb65d5f00fe61aa66d99277b09aa61caea";

/// The shared-memory test must not see the daemon of the other tests make its segments.
static SERIAL: Mutex<()> = Mutex::new(());

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn seed7_samples_file(w: &World) -> Vec<u8> {
    let out = w.path("x.bin");
    let mut d = w.spawn_daemon(
        "",
        &[
            "--lockstep",
            "--seed",
            "7",
            "--duration",
            "20",
            "--samples-out",
            out.to_str().unwrap(),
        ],
    );
    let st = d.wait(Duration::from_secs(120));
    assert!(st.success(), "poised failed: {st}\n{}", d.log_text());
    std::fs::read(&out).expect("samples file")
}

#[test]
fn poised_lockstep_samples_keep_their_bytes() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let w = World::new("hash");
    let bytes = seed7_samples_file(&w);
    assert_eq!(bytes.len(), 368_000);
    let v2: Vec<u8> = bytes
        .chunks_exact(size_of::<StateSample>())
        .flat_map(|s| &s[..168])
        .copied()
        .collect();
    assert_eq!(hex(&Sha256::digest(&v2)), SEED7_20S_V2_PREFIX_SHA256);
    assert_eq!(hex(&Sha256::digest(&bytes)), SEED7_20S_SHA256);
}

#[test]
fn simulate_gives_the_samples_poised_writes() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let w = World::new("simeq");
    let from_poised = read_samples(&{
        let bytes = seed7_samples_file(&w);
        let p = w.path("copy.bin");
        std::fs::write(&p, bytes).unwrap();
        p
    });
    let mut cfg = poise_engine::Config::default();
    cfg.sim.seed = 7;
    cfg.plugins.dir = bin_dir().display().to_string();
    let simulated: Vec<StateSample> = poise_engine::lockstep::simulate(&cfg, 20.0).unwrap();
    assert_eq!(simulated.len(), 2000);
    assert_eq!(simulated.len(), from_poised.len());
    for (i, (a, b)) in simulated.iter().zip(&from_poised).enumerate() {
        assert_eq!(
            bytemuck::bytes_of(a),
            bytemuck::bytes_of(b),
            "sample {i} differs: {a:?} vs {b:?}"
        );
    }
    let mut sink = Vec::new();
    let finished = poise_engine::lockstep::simulate_into(&cfg, 20.0, &mut sink).unwrap();
    assert_eq!(finished.ticks, 2000);
    // By bytes: x_int is NaN without integral action, and NaN != NaN.
    let bytes = |v: &[StateSample]| bytemuck::cast_slice::<StateSample, u8>(v).to_vec();
    assert_eq!(bytes(&sink), bytes(&simulated));
}

/// A simulated robot that differs from the model: its run changes, the controller (designed
/// by the plugin on the nominal model) does not, and an override at the nominal value
/// changes nothing at all.
#[test]
fn a_robot_that_differs_from_the_model_changes_the_run_not_the_design() {
    use poise_engine::plant::PlantKey;
    let mut cfg = poise_engine::Config::default();
    cfg.sim.seed = 7;
    cfg.plugins.dir = bin_dir().display().to_string();
    let run = |cfg: &poise_engine::Config| {
        let mut s: Vec<StateSample> = Vec::new();
        let f = poise_engine::lockstep::simulate_into(cfg, 5.0, &mut s).unwrap();
        (s, f.controller.k)
    };
    let (nominal, k) = run(&cfg);
    let mut heavy = cfg.clone();
    heavy.sim.plant.overrides.set(PlantKey::MP, 0.4);
    heavy.validate().unwrap();
    let (h, k_heavy) = run(&heavy);
    assert_eq!(k_heavy, k, "the design must see the nominal model");
    assert_eq!(h.len(), nominal.len());
    let theta = |s: &[StateSample]| s.iter().map(|s| s.x[1]).collect::<Vec<_>>();
    let most = theta(&nominal)
        .iter()
        .zip(theta(&h))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(most > 1e-4, "θ̂ differs by at most {most} rad");
    let mut same = cfg.clone();
    same.sim.plant.overrides.set(PlantKey::MP, 0.316);
    let (s, _) = run(&same);
    assert!(
        s.iter()
            .zip(&nominal)
            .all(|(a, b)| bytemuck::bytes_of(a) == bytemuck::bytes_of(b))
    );
}

/// Every path under `dir` (recursively), or nothing if it does not exist.
/// Whether the file name of `path` holds `number` as a whole run of digits (`t123x0_…`
/// holds 123, not 12).
fn carries_number(path: &str, number: &str) -> bool {
    let name = path.rsplit('/').next().unwrap_or(path);
    name.split(|c: char| !c.is_ascii_digit())
        .any(|run| run == number)
}

#[test]
fn a_pid_counts_only_as_a_whole_number_in_a_name() {
    assert!(carries_number("/dev/shm/t123x0_state", "123"));
    assert!(carries_number("/tmp/iceoryx2/poise-exp-123", "123"));
    assert!(!carries_number("/dev/shm/t12345x0_state", "123"));
    assert!(!carries_number("/dev/shm/t1123x0_state", "123"));
    assert!(!carries_number("/123/other", "123"));
}

fn listing(dir: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                stack.push(p.clone());
            }
            out.insert(p.display().to_string());
        }
    }
    out
}

#[test]
fn a_sweep_creates_no_file_in_shared_memory_or_the_iceoryx2_root() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let w = World::new("noshm");
    // The sweep's temporary directory is its own, so anything it makes there shows.
    let tmp = w.path("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let watched = [
        Path::new("/dev/shm").to_path_buf(),
        // iceoryx2's default root, and that of a private configuration under TMPDIR.
        Path::new("/tmp/iceoryx2").to_path_buf(),
        std::env::temp_dir().join("poise-iox2"),
        tmp.clone(),
    ];
    let before: Vec<BTreeSet<String>> = watched.iter().map(|d| listing(d)).collect();
    let csv = w.path("s.csv");
    let mut child = std::process::Command::new(bin_dir().join("poise"))
        .args([
            "sweep",
            "--vary",
            "ts=0.4:1.2:9",
            "--repeats",
            "4",
            "--controller",
            "bessel",
            "--csv",
        ])
        .arg(&csv)
        .env("TMPDIR", &tmp)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run poise sweep");
    let pid = child.id().to_string();
    // Look during the run too: a file made and removed again still counts.
    let mut seen: Vec<String> = Vec::new();
    let look = |seen: &mut Vec<String>| {
        for (d, b) in watched.iter().zip(&before) {
            for p in listing(d).difference(b) {
                // Other processes on the machine (a soak beside it) make their own segments
                // meanwhile; ours would carry the sweep's pid as a number of its own in the
                // name (prefix, instance), or be in its TMPDIR.
                if d == &tmp || carries_number(p, &pid) {
                    seen.push(p.clone());
                }
            }
        }
    };
    while child.try_wait().expect("wait").is_none() {
        look(&mut seen);
        std::thread::sleep(Duration::from_millis(5));
    }
    look(&mut seen);
    let out = child.wait_with_output().expect("sweep output");
    assert!(
        out.status.success(),
        "poise sweep failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = std::fs::read_to_string(&csv).expect("sweep csv");
    assert!(rows.lines().count() > 1, "{rows}");
    seen.sort();
    seen.dedup();
    assert!(seen.is_empty(), "the sweep created files: {seen:?}");
}
