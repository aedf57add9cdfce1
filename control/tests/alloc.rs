//! The tick path allocates nothing: [`SimulatedRobot::step`] on both plants and every
//! estimator's `update`, counted by a global allocator.
//!
//! This is its own test binary because counting allocations takes a `#[global_allocator]`,
//! which needs `unsafe`; the library itself forbids `unsafe_code`.

use poise_control::{
    BalboaParams, DT_S, Estimator, EstimatorConfig, EstimatorKind, PlantKind, PoleTable, SimConfig,
    SimulatedRobot, c2d, place, to_discrete,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // Per thread: the test harness runs tests in parallel, each counts only its own.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, counting allocations per thread.
struct Counting;

// SAFETY: every method forwards to the system allocator with the caller's arguments
// unchanged, so `System`'s guarantees are ours; the counter is a const-initialized
// thread-local `Cell` that never allocates, and `try_with` does nothing once it is gone.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract (non-zero size),
        // which is `System.alloc`'s.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `alloc` above, i.e. by `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// Allocations made so far by this thread.
fn allocations() -> usize {
    ALLOCATIONS.with(|n| n.get())
}

/// A Bessel-4 (t_s = 0.6 s) discrete gain, the controller of the simulated runs.
fn bessel_k() -> [f64; 4] {
    let d = c2d(&BalboaParams::default().model(), DT_S).unwrap();
    let p = to_discrete(&PoleTable::Bessel.poles(4, 0.6).unwrap(), DT_S);
    let k = place(&d.a, &d.b, &p).unwrap();
    [k[0], k[1], k[2], k[3]]
}

/// u = −K x̂ + b φ̂̇ + c sgn φ̂̇, and the model input v an estimator is told: u saturated,
/// compensation taken out again.
fn control(k: &[f64; 4], x: &[f64; 4], p: &BalboaParams) -> (f64, f64) {
    let sgn = if x[2] > 0.0 {
        1.0
    } else if x[2] < 0.0 {
        -1.0
    } else {
        0.0
    };
    let fb = -(0..4).map(|i| k[i] * x[i]).sum::<f64>();
    let comp = p.motor_b_v_per_radps * x[2] + p.motor_c_v * sgn;
    let u = fb + comp;
    (u, u.clamp(-p.battery_v, p.battery_v) - comp)
}

/// Every noise source of the plant and the sensors on.
fn noisy(plant: PlantKind) -> SimConfig {
    SimConfig {
        plant,
        seed: 2024,
        theta0_deg: 3.0,
        gyro_sigma_degps: 0.5,
        disturbance_sigma_nm: 2e-3,
        linear_noise_sigma_deg: 0.01,
        ..Default::default()
    }
}

#[test]
fn the_tick_path_does_not_allocate() {
    let k = bessel_k();
    for kind in [PlantKind::Nonlinear, PlantKind::Linear] {
        let cfg = noisy(kind);
        let mut robot = SimulatedRobot::new(&cfg).unwrap();
        let before = allocations();
        for _ in 0..1000 {
            let (u, _) = control(&k, &robot.reading().x_hat, &cfg.params);
            robot.step(u);
        }
        let after = allocations();
        assert_eq!(
            after - before,
            0,
            "{kind:?}: {} allocations",
            after - before
        );
        // The counter does count.
        let v = std::hint::black_box(Vec::<u8>::with_capacity(16));
        assert!(allocations() > after, "{}", v.capacity());
    }
}

#[test]
fn the_estimators_do_not_allocate_on_the_tick() {
    let mut robot = SimulatedRobot::new(&SimConfig {
        theta0_deg: 1.0,
        ..Default::default()
    })
    .unwrap();
    let k = bessel_k();
    let model = BalboaParams::default().model();
    let mut ests: Vec<Estimator> = EstimatorKind::ALL
        .iter()
        .map(|&kind| Estimator::new(kind, &EstimatorConfig::default(), &model).unwrap())
        .collect();
    let mut x = [0.0; 4];
    let before = allocations();
    for _ in 0..1000 {
        let (u, v) = control(&k, &x, &BalboaParams::default());
        robot.step(u);
        let m = robot.raw_measurement();
        for e in ests.iter_mut() {
            x = e.update(&m, v);
        }
    }
    assert_eq!(allocations() - before, 0);
}
