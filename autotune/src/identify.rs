//! System identification from one excited window: least squares on
//! x_{k+1} = Â x_k + B̂ u_k + d·sgn(φ̇_k) + c, with u the applied voltage. The Coulomb
//! column and the constant take out what is not linear in the state (the plant's
//! friction, a pitch-sensor offset) instead of leaving it to bias Â and B̂. Â then holds
//! the plant's back-EMF as it is, not as the model says; the law adds its own b·φ̇, so the
//! model a design sees is Â + B̂·b_law·e₃ᵀ (input: the law's feedback output).

use nalgebra::DMatrix;
use poise_control::{DiscreteStateSpace, sgn};
use poise_ipc::{StateSample, state_flags as flags};

/// Regressors per sample: x (4), u, sgn(φ̇), 1.
const P: usize = 7;
/// Samples at least, per regressor.
const MIN_SAMPLES_PER_REGRESSOR: usize = 20;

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
    /// RMS one-step prediction error over the RMS of the state increments.
    pub prediction_error: f64,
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

/// Identify from the pairs `use_k` of `s`.
fn identify_pairs(
    s: &[StateSample],
    use_k: &[usize],
    dt_s: f64,
    b_law: f64,
) -> Result<Identified, IdentifyError> {
    let t = use_k.len();
    let need = P * MIN_SAMPLES_PER_REGRESSOR;
    if t < need {
        return Err(IdentifyError::TooShort { got: t, need });
    }
    // Rows are samples: Z (T×P), Y (T×4).
    let z = DMatrix::from_fn(t, P, |i, j| {
        let x = &s[use_k[i]];
        match j {
            0..=3 => x.x[j],
            4 => x.u_v,
            5 => sgn(x.x[2]),
            _ => 1.0,
        }
    });
    let y = DMatrix::from_fn(t, 4, |i, j| s[use_k[i] + 1].x[j]);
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
    let mut a = DMatrix::from_fn(4, 4, |i, j| theta[(j, i)]);
    let b = DMatrix::from_fn(4, 1, |i, _| theta[(4, i)]);
    for i in 0..4 {
        a[(i, 2)] += b[(i, 0)] * b_law;
    }
    let pred = &z * &theta;
    let dx = DMatrix::from_fn(t, 4, |i, j| y[(i, j)] - z[(i, j)]);
    let err = (&y - &pred).norm();
    let prediction_error = if dx.norm() > 0.0 {
        err / dx.norm()
    } else {
        f64::NAN
    };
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
    Ok(Identified {
        model: DiscreteStateSpace::new(a, b, dt_s)?,
        condition,
        fit_residual,
        prediction_error,
        samples: t,
    })
}

/// Identify the model of `s` (a window sampled every `dt_s`, run by a law whose viscous
/// compensation is `b_law` \[V/(rad/s)\]).
///
/// # Errors
/// [`IdentifyError`]: too short, not excited in every direction.
pub fn identify(s: &[StateSample], dt_s: f64, b_law: f64) -> Result<Identified, IdentifyError> {
    identify_pairs(s, &pairs(s), dt_s, b_law)
}

/// The models of the window with one of `parts` equal blocks left out each: what the
/// robustness gate checks a design on.
///
/// # Errors
/// As [`identify`], for the first block that fails.
pub fn jackknife(
    s: &[StateSample],
    dt_s: f64,
    b_law: f64,
    parts: usize,
) -> Result<Vec<Identified>, IdentifyError> {
    let all = pairs(s);
    let n = all.len();
    (0..parts)
        .map(|p| {
            let (lo, hi) = (p * n / parts, (p + 1) * n / parts);
            let keep: Vec<usize> = all[..lo].iter().chain(&all[hi..]).copied().collect();
            identify_pairs(s, &keep, dt_s, b_law)
        })
        .collect()
}

/// ‖[A B] − [A₀ B₀]‖_F / ‖[A₀ B₀]‖_F: how far an identified model is from another.
pub fn distance(m: &DiscreteStateSpace, reference: &DiscreteStateSpace) -> f64 {
    let d = (&m.a - &reference.a).norm_squared() + (&m.b - &reference.b).norm_squared();
    let r = reference.a.norm_squared() + reference.b.norm_squared();
    (d / r).sqrt()
}
