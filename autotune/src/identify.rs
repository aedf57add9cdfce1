//! System identification from one excited window: least squares on
//! x_{k+1} = Â x_k + B̂ u_k + d·sgn(φ̇_k) + c, with u the applied voltage. The Coulomb
//! column and the constant take out what is not linear in the state (the plant's
//! friction, a pitch-sensor offset) instead of leaving it to bias Â and B̂. Â then holds
//! the plant's back-EMF as it is, not as the model says; the law adds its own b·φ̇, so the
//! model a design sees is Â + B̂·b_law·e₃ᵀ (input: the law's feedback output).
//!
//! The states are not the loop's estimate as it is: a Kalman filter on the nominal model
//! pulls its wheel rate φ̂̇ towards what that model predicts (on a robot 30 % off the
//! model, least squares on x̂ put Â 48–270 % off), and the wheel rate, whose time constant
//! (15 ms) is shorter than the period, cannot be rebuilt from the encoder by differences.
//! So the window's states are re-estimated by a fixed-interval (Rauch–Tung–Striebel)
//! smoother on the model identified so far, from φ̂, θ̂ and θ̂̇ as measurements, and the
//! model identified again from them: expectation–maximization, started on the nominal
//! model (5 rounds; on the robot above B̂ is then within 2–3 % and the LQR design on it
//! within 1 % of the exact model's cost). Rows where the smoothed |φ̇| is below 1 rad/s are
//! left out: there the sign of the Coulomb friction is not known, and a wrong sign is a
//! 0.8 V error in the input.

use nalgebra::{DMatrix, Matrix3, Matrix3x4, Matrix4, Vector3, Vector4};
use poise_control::{DiscreteStateSpace, sgn};
use poise_ipc::{StateSample, state_flags as flags};

/// Regressors per sample: x (4), u, sgn(φ̇), 1.
const P: usize = 7;
/// Samples at least, per regressor.
const MIN_SAMPLES_PER_REGRESSOR: usize = 20;
/// Expectation–maximization rounds (smooth, identify).
pub const EM_ROUNDS: usize = 5;
/// Rows with a smoothed |φ̇| below this are left out \[rad/s\] (the friction's sign).
pub const SIGN_CLEAR_RADPS: f64 = 1.0;
/// The smoother's measurement noise: φ̂ \[rad\] (half an encoder count and the filter),
/// θ̂̇ \[rad/s\] (the gyro's 0.2°/s), θ̂ \[rad\].
const R_STD: [f64; 3] = [0.002, 0.0035, 0.004];
/// The smoother's process noise per tick on φ, θ \[rad\], φ̇, θ̇ \[rad/s\]: the rates take
/// what the model does not explain (0.1 rad/s on φ̇: tried 0.05–3 rad/s on robots 20–30 %
/// off the model, 0.1 converges in 2–3 rounds, 1 and above diverge).
const Q_STD: [f64; 4] = [1e-4, 1e-4, 0.1, 0.05];

/// Why a window identifies nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// Too few usable samples.
    #[error("{got} usable samples in the window, the identification needs {need}")]
    TooShort {
        /// Usable.
        got: usize,
        /// Needed.
        need: usize,
    },
    /// The regressor has no full rank: the data do not excite every direction.
    #[error("the data do not excite every direction of the model (rank {rank} of {P})")]
    RankDeficient {
        /// Numerical rank.
        rank: usize,
    },
    /// The identified model could not be formed.
    #[error("identified model: {0}")]
    Model(#[from] poise_control::ControlError),
}

/// An identified model and how far to trust it.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// The model the law's feedback output drives (compensation's b·φ̇ included).
    pub model: DiscreteStateSpace,
    /// 2-norm condition number of the row-normalized regressor: how well the window
    /// separates the directions (below ~100: identifiable).
    pub condition: f64,
    /// ‖u − L x‖ / ‖u‖ for the best linear state feedback L: the share of the input the
    /// running controller does not explain (0: no excitation, nothing to identify).
    pub fit_residual: f64,
    /// Samples used.
    pub samples: usize,
}

/// Minimum-norm least squares X with A X ≈ B (SVD), and A's condition number.
fn lstsq(a: &DMatrix<f64>, b: &DMatrix<f64>) -> (DMatrix<f64>, f64, usize) {
    let svd = a.clone().svd(true, true);
    let sv = &svd.singular_values;
    let max = sv.iter().copied().fold(0.0, f64::max);
    let min = sv.iter().copied().fold(f64::INFINITY, f64::min);
    let tol = max * a.nrows().max(a.ncols()) as f64 * f64::EPSILON;
    let rank = sv.iter().filter(|&&s| s > tol).count();
    let x = svd.solve(b, tol).expect("U and V computed");
    (x, if min > 0.0 { max / min } else { f64::INFINITY }, rank)
}

/// The usable pairs (k, k+1) of `s`: consecutive ticks, armed, no fall, no stale sensor.
fn pairs(s: &[StateSample]) -> Vec<usize> {
    let ok =
        |x: &StateSample| x.has(flags::ARMED) && !x.has(flags::FELL) && !x.has(flags::STALE_SENSOR);
    (0..s.len().saturating_sub(1))
        .filter(|&k| s[k + 1].tick == s[k].tick + 1 && ok(&s[k]) && ok(&s[k + 1]))
        .collect()
}

/// The plant as the regression sees it: x⁺ = A x + B u + d·sgn(φ̇) + c.
#[derive(Debug, Clone, PartialEq)]
struct Plant {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    d: Vector4<f64>,
    c: Vector4<f64>,
}

/// Identify from the pairs `use_k` of `s`, with `x[k]` the state of sample k.
fn identify_pairs(
    s: &[StateSample],
    x: &[[f64; 4]],
    use_k: &[usize],
    dt_s: f64,
    b_law: f64,
) -> Result<(Identified, Plant), IdentifyError> {
    let t = use_k.len();
    let need = P * MIN_SAMPLES_PER_REGRESSOR;
    if t < need {
        return Err(IdentifyError::TooShort { got: t, need });
    }
    // Rows are samples: Z (T×P), Y (T×4).
    let z = DMatrix::from_fn(t, P, |i, j| {
        let k = use_k[i];
        match j {
            0..=3 => x[k][j],
            4 => s[k].u_v,
            5 => sgn(x[k][2]),
            _ => 1.0,
        }
    });
    let y = DMatrix::from_fn(t, 4, |i, j| x[use_k[i] + 1][j]);
    // Columns normalized to unit RMS: the condition then compares directions, not units.
    let scale: Vec<f64> = (0..P)
        .map(|j| {
            let rms = (z.column(j).norm_squared() / t as f64).sqrt();
            if rms > 0.0 { rms } else { 1.0 }
        })
        .collect();
    let zs = DMatrix::from_fn(t, P, |i, j| z[(i, j)] / scale[j]);
    let (theta_s, condition, rank) = lstsq(&zs, &y);
    if rank < P {
        return Err(IdentifyError::RankDeficient { rank });
    }
    // Θ (P×4) in the scaled regressors; unscale its rows.
    let theta = DMatrix::from_fn(P, 4, |j, i| theta_s[(j, i)] / scale[j]);
    let plant = Plant {
        a: Matrix4::from_fn(|i, j| theta[(j, i)]),
        b: Vector4::from_fn(|i, _| theta[(4, i)]),
        d: Vector4::from_fn(|i, _| theta[(5, i)]),
        c: Vector4::from_fn(|i, _| theta[(6, i)]),
    };
    // The law adds its own b·φ̇: the model its feedback output drives.
    let a = DMatrix::from_fn(4, 4, |i, j| {
        plant.a[(i, j)] + if j == 2 { plant.b[i] * b_law } else { 0.0 }
    });
    let b = DMatrix::from_fn(4, 1, |i, _| plant.b[i]);
    // How much of u the best linear feedback (with a constant) explains.
    let xs = z.columns(0, 4).into_owned();
    let x1 = DMatrix::from_fn(t, 5, |i, j| if j < 4 { xs[(i, j)] } else { 1.0 });
    let u = z.columns(4, 1).into_owned();
    let (l, _, _) = lstsq(&x1, &u);
    let fit_residual = if u.norm() > 0.0 {
        (&u - &x1 * l).norm() / u.norm()
    } else {
        0.0
    };
    Ok((
        Identified {
            model: DiscreteStateSpace::new(a, b, dt_s)?,
            condition,
            fit_residual,
            samples: t,
        },
        plant,
    ))
}

/// The longest run of consecutive usable samples: (first, one past the last).
fn longest_run(s: &[StateSample]) -> (usize, usize) {
    let p = pairs(s);
    let (mut best, mut start) = ((0, 0), None::<usize>);
    for (i, &k) in p.iter().enumerate() {
        let first = *start.get_or_insert(k);
        let ends = p.get(i + 1).is_none_or(|&n| n != k + 1);
        if ends {
            if k + 2 - first > best.1 - best.0 {
                best = (first, k + 2);
            }
            start = None;
        }
    }
    best
}

/// The states of `s[lo..hi]` smoothed (Rauch–Tung–Striebel) on `plant`, from φ̂, θ̂̇ and
/// θ̂; indices outside the run keep the estimate.
fn smooth(s: &[StateSample], (lo, hi): (usize, usize), plant: &Plant) -> Vec<[f64; 4]> {
    let mut out: Vec<[f64; 4]> = s.iter().map(|x| x.x).collect();
    if hi <= lo + 1 {
        return out;
    }
    let c = Matrix3x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let r = Matrix3::from_diagonal(&Vector3::from_fn(|i, _| R_STD[i] * R_STD[i]));
    let q = Matrix4::from_diagonal(&Vector4::from_fn(|i, _| Q_STD[i] * Q_STD[i]));
    let n = hi - lo;
    let (mut xf, mut pf) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut xp, mut pp) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut x = Vector4::from(s[lo].x);
    let mut p = Matrix4::identity() * 1e-2;
    for sample in &s[lo..hi] {
        xp.push(x);
        pp.push(p);
        let y = Vector3::new(sample.x[0], sample.x[3], sample.x[1]);
        let innovation_cov = c * p * c.transpose() + r;
        let gain = match innovation_cov.try_inverse() {
            Some(inv) => p * c.transpose() * inv,
            None => return out,
        };
        x += gain * (y - c * x);
        p = (Matrix4::identity() - gain * c) * p;
        xf.push(x);
        pf.push(p);
        x = plant.a * x + plant.b * sample.u_v + plant.d * sgn(x[2]) + plant.c;
        p = plant.a * p * plant.a.transpose() + q;
    }
    let mut xs = xf[n - 1];
    out[hi - 1] = xs.into();
    for i in (0..n - 1).rev() {
        let Some(inv) = pp[i + 1].try_inverse() else {
            break;
        };
        let j = pf[i] * plant.a.transpose() * inv;
        xs = xf[i] + j * (xs - xp[i + 1]);
        out[lo + i] = xs.into();
    }
    out
}

/// An identification: its model, and the smoothed states and rows it was fitted on (what
/// [`Fit::jackknife`] refits parts of, without smoothing again).
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The identified model and its figures.
    pub identified: Identified,
    states: Vec<[f64; 4]>,
    rows: Vec<usize>,
    dt_s: f64,
    b_law: f64,
}

/// Identify the model of `s` (a window sampled every `dt_s`, run by a law whose viscous
/// compensation is `b_law` \[V/(rad/s)\]), starting from the `nominal` model (the law's
/// view): expectation–maximization over the longest usable run of `s`, the states
/// smoothed on the last model, the rows clear of the friction's sign.
///
/// # Errors
/// [`IdentifyError`]: too short, not excited in every direction.
pub fn identify(
    s: &[StateSample],
    dt_s: f64,
    b_law: f64,
    nominal: &DiscreteStateSpace,
) -> Result<Fit, IdentifyError> {
    let run = longest_run(s);
    let need = P * MIN_SAMPLES_PER_REGRESSOR;
    if run.1 - run.0 < need {
        return Err(IdentifyError::TooShort {
            got: run.1 - run.0,
            need,
        });
    }
    // The nominal plant as the regression sees it (input: the applied voltage).
    let b0 = Vector4::from_fn(|i, _| nominal.b[(i, 0)]);
    let mut a0 = Matrix4::from_fn(|i, j| nominal.a[(i, j)]);
    for i in 0..4 {
        a0[(i, 2)] -= b0[i] * b_law;
    }
    let mut plant = Plant {
        a: a0,
        b: b0,
        d: -b0 * poise_control::BalboaParams::default().motor_c_v,
        c: Vector4::zeros(),
    };
    let mut last = None;
    for _ in 0..EM_ROUNDS {
        let states = smooth(s, run, &plant);
        let rows: Vec<usize> = (run.0..run.1 - 1)
            .filter(|&k| states[k][2].abs() > SIGN_CLEAR_RADPS)
            .collect();
        let (identified, next) = identify_pairs(s, &states, &rows, dt_s, b_law)?;
        plant = next;
        last = Some(Fit {
            identified,
            states,
            rows,
            dt_s,
            b_law,
        });
    }
    Ok(last.expect("EM_ROUNDS > 0"))
}

impl Fit {
    /// The models with one of `parts` equal blocks of the rows left out each, on the same
    /// smoothed states: what the robustness gate checks a design on. `s` is the window
    /// this fit was made from.
    ///
    /// # Errors
    /// As [`identify`], for the first block that fails.
    pub fn jackknife(
        &self,
        s: &[StateSample],
        parts: usize,
    ) -> Result<Vec<Identified>, IdentifyError> {
        let n = self.rows.len();
        (0..parts)
            .map(|p| {
                let (lo, hi) = (p * n / parts, (p + 1) * n / parts);
                let keep: Vec<usize> = self.rows[..lo]
                    .iter()
                    .chain(&self.rows[hi..])
                    .copied()
                    .collect();
                identify_pairs(s, &self.states, &keep, self.dt_s, self.b_law).map(|(id, _)| id)
            })
            .collect()
    }
}

/// ‖[A B] − [A₀ B₀]‖_F / ‖[A₀ B₀]‖_F: how far an identified model is from another.
pub fn distance(m: &DiscreteStateSpace, reference: &DiscreteStateSpace) -> f64 {
    let d = (&m.a - &reference.a).norm_squared() + (&m.b - &reference.b).norm_squared();
    let r = reference.a.norm_squared() + reference.b.norm_squared();
    (d / r).sqrt()
}
