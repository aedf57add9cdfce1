//! Design-routine benchmarks: c2d, lqr, dlqr, place, both data-driven methods at
//! T = 100, 1 000 and 10 000, and the simulator's real-time path (one 10 ms tick of the
//! nonlinear plant with sensors).
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::DMatrix;
use num_complex::Complex64;
use poise_control::{
    BalboaParams, DT_S, DataSet, PoleTable, SimConfig, SimulatedRobot, balboa_reference, c2d,
    dd_place, dd_sysid, dlqr_cost_factor, lqr_cost_factor, place,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::hint::black_box;

fn bench_c2d(c: &mut Criterion) {
    let sys = balboa_reference();
    c.bench_function("c2d balboa", |b| {
        b.iter(|| c2d(black_box(&sys), DT_S).unwrap())
    });
}

fn bench_sim_step(c: &mut Criterion) {
    // Closed loop (Bessel-4, t_s = 0.6 s) so the robot stays upright however many ticks run.
    let params = BalboaParams::default();
    let d = c2d(&params.model(), DT_S).unwrap();
    let poles: Vec<Complex64> = [
        (-4.016, 5.072),
        (-4.016, -5.072),
        (-5.528, 1.655),
        (-5.528, -1.655),
    ]
    .iter()
    .map(|&(re, im)| (Complex64::new(re, im) / 0.6 * DT_S).exp())
    .collect();
    let k = place(&d.a, &d.b, &poles).unwrap();
    let k = [k[0], k[1], k[2], k[3]];
    let cfg = SimConfig {
        theta0_deg: 1.0,
        disturbance_sigma_nm: 1e-3,
        ..SimConfig::default()
    };
    let mut robot = SimulatedRobot::new(&cfg).unwrap();
    c.bench_function("sim nonlinear step", |b| {
        b.iter(|| {
            let x = robot.reading().x_hat;
            // sgn with sgn(0) = 0, as the control law has it.
            let sgn = if x[2] > 0.0 {
                1.0
            } else if x[2] < 0.0 {
                -1.0
            } else {
                0.0
            };
            let u = -(0..4).map(|i| k[i] * x[i]).sum::<f64>()
                + params.motor_b_v_per_radps * x[2]
                + params.motor_c_v * sgn;
            black_box(robot.step(black_box(u)))
        })
    });
    assert!(robot.true_state()[1].abs() < 0.5, "the bench robot fell");
}

/// ITAE-4, t_s = 1 s, discretised.
fn itae_d() -> Vec<Complex64> {
    [(-4.236, 12.617), (-6.254, 4.139)]
        .iter()
        .flat_map(|&(re, im)| [Complex64::new(re, im), Complex64::new(re, -im)])
        .map(|p| (p * DT_S).exp())
        .collect()
}

/// The Balboa under the ITAE gain with a σ = 0.5 V Gaussian excitation, T transitions.
fn excited_data(t: usize) -> DataSet {
    let sys = c2d(&balboa_reference(), DT_S).unwrap();
    let k0 = place(&sys.a, &sys.b, &itae_d()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut x = DMatrix::from_column_slice(4, 1, &[0.0, 0.02, 0.0, 0.0]);
    let (mut xs, mut us) = (Vec::with_capacity(t + 1), Vec::with_capacity(t));
    for _ in 0..t {
        xs.push([x[0], x[1], x[2], x[3]]);
        let u = -(&k0 * &x)[0] + 0.5 * rng.sample::<f64, _>(StandardNormal);
        us.push(u);
        x = &sys.a * &x + &sys.b * u;
    }
    xs.push([x[0], x[1], x[2], x[3]]);
    DataSet::from_trajectory(&xs, &us).unwrap()
}

fn bench_dd(c: &mut Criterion) {
    let poles = itae_d();
    for t in [100, 1000, 10_000] {
        let data = excited_data(t);
        c.bench_with_input(BenchmarkId::new("dd_place T", t), &data, |b, d| {
            b.iter(|| dd_place(black_box(d), &poles).unwrap())
        });
        c.bench_with_input(BenchmarkId::new("dd_sysid T", t), &data, |b, d| {
            b.iter(|| dd_sysid(black_box(d), &poles).unwrap())
        });
    }
}

fn bench_lqr(c: &mut Criterion) {
    let sys = balboa_reference();
    c.bench_function("lqr balboa", |b| {
        b.iter(|| lqr_cost_factor(black_box(&sys), 2.0).unwrap())
    });
}

fn bench_dlqr(c: &mut Criterion) {
    let dsys = c2d(&balboa_reference(), DT_S).unwrap();
    c.bench_function("dlqr balboa", |b| {
        b.iter(|| dlqr_cost_factor(black_box(&dsys), 2.0).unwrap())
    });
}

fn bench_place(c: &mut Criterion) {
    let sys = balboa_reference();
    let poles = PoleTable::Bessel.poles(4, 1.0).unwrap();
    c.bench_function("place balboa", |b| {
        b.iter(|| place(black_box(&sys.a), black_box(&sys.b), black_box(&poles)).unwrap())
    });

    // A fixed, fully coupled 6-state 2-input plant (deterministic, no RNG needed).
    let a = DMatrix::from_fn(6, 6, |i, j| ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0);
    let bm = DMatrix::from_fn(6, 2, |i, j| ((i * 5 + j * 4 + 1) % 7) as f64 / 3.0 - 1.0);
    let poles6: Vec<Complex64> = PoleTable::Itae.poles(6, 2.0).unwrap();
    c.bench_function("place 6x2", |b| {
        b.iter(|| place(black_box(&a), black_box(&bm), black_box(&poles6)).unwrap())
    });
}

/// One tick of each estimator on a recorded minute of the simulated robot's raw
/// measurements (the Kalman filter's design is offline, in `new`).
fn bench_estimators(c: &mut Criterion) {
    use poise_control::{Estimator, EstimatorConfig, EstimatorKind};
    let mut robot = SimulatedRobot::new(&SimConfig {
        theta0_deg: 1.0,
        ..SimConfig::default()
    })
    .unwrap();
    let raw: Vec<_> = (0..6000)
        .map(|k| {
            robot.step(0.3 * (k as f64 * 0.05).sin());
            robot.raw_measurement()
        })
        .collect();
    let model = BalboaParams::default().model();
    for kind in EstimatorKind::ALL {
        let mut e = Estimator::new(kind, &EstimatorConfig::default(), &model).unwrap();
        let mut i = 0;
        c.bench_function(&format!("estimator update {kind}"), |b| {
            b.iter(|| {
                i = (i + 1) % raw.len();
                black_box(e.update(black_box(&raw[i]), 0.1))
            })
        });
    }
    c.bench_function("kalman design (dare on the dual)", |b| {
        b.iter(|| {
            Estimator::new(EstimatorKind::Kalman, &EstimatorConfig::default(), &model).unwrap()
        })
    });
}

criterion_group!(
    benches,
    bench_estimators,
    bench_c2d,
    bench_lqr,
    bench_dlqr,
    bench_place,
    bench_dd,
    bench_sim_step
);
criterion_main!(benches);
