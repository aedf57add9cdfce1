//! The hand-kept header and the Rust ABI types agree: sizes, alignments and offsets of
//! every field, and every constant, as printed by a C program compiled against the header.

use std::collections::HashMap;
use std::mem::{align_of, offset_of, size_of};
use std::process::Command;

use poise_plugin::abi::*;
use poise_plugin::testing::include_dir;

fn c_layout() -> HashMap<String, String> {
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("layout");
    let src = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/c/layout.c");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_owned());
    let status = Command::new(&cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(include_dir())
        .arg("-o")
        .arg(&exe)
        .arg(src)
        .status()
        .expect("run cc");
    assert!(status.success(), "cc failed on layout.c");
    let out = Command::new(&exe).output().expect("run layout");
    assert!(out.status.success());
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let (k, v) = l.rsplit_once(' ').unwrap();
            (k.to_owned(), v.to_owned())
        })
        .collect()
}

#[test]
fn header_matches_rust_layout_and_constants() {
    let c = c_layout();
    let mut expected: Vec<(String, String)> = Vec::new();
    let mut put = |k: String, v: String| expected.push((k, v));
    macro_rules! size {
        ($t:ty) => {
            put(
                format!("size {}", stringify!($t)),
                size_of::<$t>().to_string(),
            );
            put(
                format!("align {}", stringify!($t)),
                align_of::<$t>().to_string(),
            );
        };
    }
    macro_rules! off {
        ($t:ty, $f:ident) => {
            put(
                format!("offset {}.{}", stringify!($t), stringify!($f)),
                offset_of!($t, $f).to_string(),
            );
        };
    }
    macro_rules! konst {
        ($c:ident) => {
            put(format!("const {}", stringify!($c)), ($c as i64).to_string());
        };
    }
    size!(PoiseStepInput);
    off!(PoiseStepInput, tick);
    off!(PoiseStepInput, dt_s);
    off!(PoiseStepInput, x);
    off!(PoiseStepInput, r_rad);
    size!(PoiseGains);
    off!(PoiseGains, id);
    off!(PoiseGains, len);
    off!(PoiseGains, _reserved);
    off!(PoiseGains, values);
    size!(PoiseStepOutput);
    off!(PoiseStepOutput, u_v);
    off!(PoiseStepOutput, status);
    off!(PoiseStepOutput, _reserved);
    size!(PoiseStepReport);
    off!(PoiseStepReport, u_fb_v);
    off!(PoiseStepReport, x_int);
    size!(PoiseControllerV1);
    off!(PoiseControllerV1, abi_version);
    off!(PoiseControllerV1, struct_size);
    off!(PoiseControllerV1, name);
    off!(PoiseControllerV1, description);
    off!(PoiseControllerV1, param_schema);
    off!(PoiseControllerV1, create);
    off!(PoiseControllerV1, reset);
    off!(PoiseControllerV1, step);
    off!(PoiseControllerV1, destroy);
    off!(PoiseControllerV1, design);
    off!(PoiseControllerV1, report);
    konst!(POISE_ABI_VERSION);
    konst!(POISE_STATE_DIM);
    konst!(POISE_MAX_GAINS);
    konst!(POISE_OK);
    konst!(POISE_E_NULL);
    konst!(POISE_E_INVALID);
    konst!(POISE_E_PANIC);
    konst!(POISE_E_FAILED);
    konst!(POISE_STATUS_OK);
    konst!(POISE_STATUS_FAULT);
    konst!(POISE_STATUS_BAD_GAINS);
    konst!(POISE_CONTROLLER_V1_BASE_SIZE);
    put("entry".to_owned(), POISE_ENTRY_SYMBOL.to_owned());

    for (k, v) in &expected {
        assert_eq!(c.get(k), Some(v), "{k}: C says {:?}, Rust {v}", c.get(k));
    }
    // Nothing printed by the C side goes unchecked.
    assert_eq!(c.len(), expected.len(), "C printed {c:?}");
    // The x86-64/aarch64 figures, so a change to the ABI is a visible decision.
    assert_eq!(size_of::<PoiseStepInput>(), 56);
    assert_eq!(size_of::<PoiseGains>(), 144);
    assert_eq!(size_of::<PoiseStepOutput>(), 16);
    assert_eq!(size_of::<PoiseStepReport>(), 16);
    // 72 bytes up to `design` (the first v1 layout, still accepted), 8 for `report`.
    assert_eq!(size_of::<PoiseControllerV1>(), 80);
}
