//! `Instance::step` (host) and the exported Rust step shim with `StateFeedback` (plugin)
//! allocate nothing: counted by this test binary's global allocator, per thread.
//! (The cdylib has its own allocator, so the plugin side is checked in process.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ffi::c_void;

use poise_plugin::__export;
use poise_plugin::abi::*;
use poise_plugin::testing::testkit_plugin;
use poise_plugin::{Plugin, StateFeedback};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; counting touches
// only a thread-local and never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: forwarded.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|n| n.get())
}

const K: [f64; 4] = [-0.6, -35.0, -1.1, -2.9];

#[test]
fn host_step_allocates_nothing() {
    let p = Plugin::load(testkit_plugin().unwrap()).unwrap();
    let mut inst = p.create("").unwrap();
    let g = PoiseGains::new(1, &K).unwrap();
    let mut input = PoiseStepInput {
        tick: 0,
        dt_s: 0.01,
        x: [0.1, 0.01, 1.5, 0.0],
        r_rad: 0.0,
    };
    let before = allocs();
    let mut sum = 0.0;
    for tick in 0..1000 {
        input.tick = tick;
        sum += inst.step(&input, &g).unwrap();
        inst.reset(&input.x, 0.0).unwrap();
    }
    assert_eq!(allocs() - before, 0);
    assert!(sum.is_finite() && sum != 0.0);
}

#[test]
fn rust_step_shim_allocates_nothing() {
    // SAFETY: an empty NUL-terminated params string, no error buffer (null, length 0).
    let inst: *mut c_void =
        unsafe { __export::create::<StateFeedback>(c"".as_ptr(), std::ptr::null_mut(), 0) };
    assert!(!inst.is_null());
    let g = PoiseGains::new(1, &K).unwrap();
    let input = PoiseStepInput {
        tick: 0,
        dt_s: 0.01,
        x: [0.1, 0.01, 1.5, 0.0],
        r_rad: 0.0,
    };
    let mut out = PoiseStepOutput::default();
    let before = allocs();
    for _ in 0..1000 {
        // SAFETY: `inst` is live (created above, destroyed below); the other pointers are
        // references to locals.
        let rc = unsafe { __export::step::<StateFeedback>(inst, &input, &g, &mut out) };
        assert_eq!(rc, POISE_OK);
    }
    assert_eq!(allocs() - before, 0);
    let want = StateFeedback::default().control(&K, &input.x, 0.0);
    assert_eq!((out.u_v, out.status), (want, POISE_STATUS_OK));
    // SAFETY: `inst` came from `create` above and is destroyed once.
    unsafe { __export::destroy::<StateFeedback>(inst) };
}
