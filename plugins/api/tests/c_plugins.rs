//! The loader against the C test plugins: the good one works end to end, each broken one
//! is refused (or faults) with the exact error.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use poise_plugin::abi::*;
use poise_plugin::testing::{C_TEST_PLUGINS, FIXED_GAIN_K, build_c_plugin, c_test_plugin_source};
use poise_plugin::{Plugin, PluginError, StepFault, resolve_plugin};

/// All C test plugins, built once into a directory that lives for the whole test run.
fn plugin_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        for name in C_TEST_PLUGINS {
            build_c_plugin(c_test_plugin_source(name), dir.path()).unwrap();
        }
        dir
    })
    .path()
}

fn path_of(name: &str) -> PathBuf {
    resolve_plugin(plugin_dir(), name).unwrap()
}

fn load(name: &str) -> Result<Plugin, PluginError> {
    Plugin::load(path_of(name))
}

fn input(tick: u64, x: [f64; 4], r_rad: f64) -> PoiseStepInput {
    PoiseStepInput {
        tick,
        dt_s: 0.01,
        x,
        r_rad,
    }
}

fn gains() -> PoiseGains {
    PoiseGains::new(1, &[9.0, 9.0, 9.0, 9.0]).unwrap()
}

#[test]
fn good_plugin_runs_end_to_end() {
    let p = load("fixed_gain").unwrap();
    assert_eq!(p.name(), "fixed_gain");
    assert_eq!(p.description(), "fixed-gain C test plugin");
    assert!(p.param_schema().contains("\"name\":\"fail\""));
    assert!(p.has_design());
    let mut inst = p.create("").unwrap();
    inst.reset(&[0.0; 4], 0.0).unwrap();
    let x = [0.3, -0.02, 1.0, 0.4];
    let r = 0.5;
    let e = [x[0] - r, x[1], x[2], x[3]];
    let want: f64 = -(0..4).map(|i| FIXED_GAIN_K[i] * e[i]).sum::<f64>();
    // The C plugin ignores the gains it gets: proves it computed with its own K.
    assert!(p.has_report());
    assert!(inst.report().u_fb_v.is_nan(), "no step yet");
    let u = inst.step(&input(0, x, r), &gains()).unwrap();
    assert!((u - want).abs() < 1e-12, "u = {u}, want {want}");
    assert!((want - 0.5).abs() < 1e-12, "hand value: {want}");
    let rep = inst.report();
    assert_eq!(rep.u_fb_v, u);
    assert!(rep.x_int.is_nan(), "no integral action: {rep:?}");
}

#[test]
fn a_plugin_of_the_first_v1_layout_loads_and_reports_nothing() {
    // Its vtable's `report` slot, past the 72 bytes it announces, is filled: a host that
    // read beyond `struct_size` would call it and see numbers.
    let p = load("v1_base").unwrap();
    assert!(!p.has_report());
    let mut inst = p.create("").unwrap();
    let u = inst
        .step(&input(0, [0.0, 0.1, 0.0, 0.0], 0.0), &gains())
        .unwrap();
    assert!((u - 2.0).abs() < 1e-12, "u = {u}");
    let rep = inst.report();
    assert!(rep.u_fb_v.is_nan() && rep.x_int.is_nan(), "{rep:?}");
}

#[test]
fn create_error_message_comes_back() {
    let p = load("fixed_gain").unwrap();
    let e = p.create("fail=boom\n").unwrap_err();
    assert!(
        matches!(&e, PluginError::Create { plugin, message, .. }
            if plugin == "fixed_gain" && message == "asked to fail: boom"),
        "{e}"
    );
    assert!(matches!(
        p.create("a=\0"),
        Err(PluginError::ParamsNul { .. })
    ));
}

#[test]
fn design_reply_failure_and_growing_buffer() {
    let p = load("fixed_gain").unwrap();
    assert_eq!(
        p.design("{}").unwrap(),
        r#"{"K":[-1,-20,-0.5,-1.5],"request":{}}"#
    );
    // Longer than the host's first 64 KiB buffer: the plugin asks for more.
    let big = format!("\"{}\"", "x".repeat(100_000));
    let reply = p.design(&big).unwrap();
    assert_eq!(reply.len(), 34 + big.len() + 1);
    assert!(reply.ends_with("x\"}"));
    let e = p.design("fail").unwrap_err();
    assert!(
        matches!(&e, PluginError::Design { code: POISE_E_FAILED, message, .. }
            if message == "cannot design from `fail`"),
        "{e}"
    );
}

#[test]
fn missing_symbol_is_named() {
    let path = path_of("missing_symbol");
    let e = Plugin::load(&path).unwrap_err();
    assert!(
        matches!(&e, PluginError::MissingSymbol { symbol: "poise_controller_v1", path: p, .. } if *p == path),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!(
            "plugin {}: missing symbol `poise_controller_v1`",
            path.display()
        )),
        "{msg}"
    );
}

#[test]
fn wrong_abi_version_is_refused() {
    let path = path_of("wrong_abi");
    let e = Plugin::load(&path).unwrap_err();
    assert_eq!(
        e,
        PluginError::AbiVersion {
            path: path.clone(),
            found: 7,
            expected: 1
        }
    );
    assert_eq!(
        e.to_string(),
        format!("plugin {}: ABI version 7 but host speaks 1", path.display())
    );
}

#[test]
fn wrong_struct_size_and_null_step_are_refused() {
    let e = load("short_vtable").unwrap_err();
    assert!(
        matches!(
            e,
            PluginError::StructSize {
                found: 64,
                expected: 80,
                ..
            }
        ),
        "{e}"
    );
    let e = load("null_step").unwrap_err();
    assert!(
        matches!(e, PluginError::NullField { field: "step", .. }),
        "{e}"
    );
}

#[test]
fn unloadable_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("libpoise_plugin_junk.so");
    std::fs::write(&junk, b"not an ELF file").unwrap();
    let e = Plugin::load(&junk).unwrap_err();
    assert!(
        matches!(&e, PluginError::Open { path, .. } if *path == junk),
        "{e}"
    );
    assert!(e.to_string().contains("libpoise_plugin_junk.so"), "{e}");
    let e = Plugin::load(dir.path().join("absent.so")).unwrap_err();
    assert!(matches!(e, PluginError::Open { .. }), "{e}");
}

#[test]
fn nan_output_is_a_fault() {
    let p = load("nan_step").unwrap();
    let mut inst = p.create("").unwrap();
    let fault = inst.step(&input(0, [0.1; 4], 0.0), &gains()).unwrap_err();
    assert!(
        matches!(fault, StepFault::NonFinite(u) if u.is_nan()),
        "{fault}"
    );
}

#[test]
fn error_status_and_error_code_are_faults() {
    let p = load("error_status").unwrap();
    let mut inst = p.create("").unwrap();
    assert_eq!(
        inst.step(&input(0, [0.0; 4], 0.0), &gains()),
        Err(StepFault::Status(POISE_STATUS_FAULT))
    );
    let mut inst = p.create("code=-2").unwrap();
    assert_eq!(
        inst.step(&input(0, [0.0; 4], 0.0), &gains()),
        Err(StepFault::Code(POISE_E_INVALID))
    );
}

#[test]
fn instance_keeps_the_library_and_moves_between_threads() {
    let p = load("fixed_gain").unwrap();
    let mut inst = p.create("").unwrap();
    drop(p);
    // The last Plugin handle is gone; the instance still holds the library.
    let u = std::thread::spawn(move || {
        let u = inst.step(&input(5, [0.0, 0.1, 0.0, 0.0], 0.0), &gains());
        drop(inst);
        u
    })
    .join()
    .unwrap()
    .unwrap();
    assert!((u - 2.0).abs() < 1e-12, "u = {u}");
}
