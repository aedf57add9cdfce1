//! The `poise` CLI starts once per call (`poise gains set …` from a script), so its start-up
//! time is part of every round trip:
//! - linked as a position-dependent executable, the loader has no relocations to apply to
//!   its image, which took ~0.7 ms of CPU and 140 page faults off each call (`perf stat -r
//!   20 poise --version`: 2.07 → 1.32 ms, 335 → 195 faults). The libraries, heap and stack
//!   stay randomized; only the CLI's own code sits at a fixed address;
//! - linked without debug info (`--strip-debug`: the line tables of ~240 crates, 55 of
//!   its 66 MB), so the file it maps is 11 MB. A panic's backtrace still names the
//!   functions (the symbol table stays); file and line come from a build without this
//!   line. The daemon starts once and keeps both its PIE and its line tables.

fn main() {
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-link-arg-bin=poise=-no-pie");
        println!("cargo:rustc-link-arg-bin=poise=-Wl,--strip-debug");
    }
}
