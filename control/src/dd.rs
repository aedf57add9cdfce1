//! Data-driven state-feedback design from a recorded trajectory (DESIGN.md):
//! X0 = [x_0..x_{T−1}], X1 = [x_1..x_T], U0 = [u_0..u_{T−1}] (n×T, n×T, m×T).
//!
//! - `dd_place`: direct pole placement. For each desired discrete pole λ_i a data weight
//!   vector m_i ∈ ℂ^T with (X1 − λ_i X0) m_i = 0 makes v_i = X0 m_i a closed-loop
//!   eigenvector for the input w_i = U0 m_i, and K = −U0 M (X0 M)⁻¹.
//! - `dd_sysid`: least-squares model [Â B̂] = X1 [X0; U0]†, then `place(Â, B̂, poles)`.
//!
//! Both assume the data obey x⁺ = A x + B u with u the *model* input: apply a `Prefilter`
//! to take the motor's friction and back-EMF terms out of the logged voltage first.
//! Data in which u is only the running state feedback (U0 = −K_x X0) carry no information
//! beyond K_x; `excitation` detects that, and both methods then return K_x, flagged.

use crate::error::{ControlError, Result, check_finite};
use crate::model::BalboaParams;
use crate::place::place;
use nalgebra::{ComplexField, DMatrix};
use num_complex::Complex64;

/// What is taken out of the logged input before design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prefilter {
    /// Use the logged input as it is.
    None,
    /// The motor model: u − b·φ̇ − c·sgn(φ̇), φ̇ = state 2 (Balboa state order).
    MotorModel {
        /// Viscous coefficient b [V/(rad/s)].
        b_v_per_radps: f64,
        /// Coulomb voltage c \[V\].
        c_v: f64,
    },
    /// The reference work's cruder u − c·sgn(u), for logs whose firmware folded b into K₃.
    CoulombOnInput {
        /// Coulomb voltage c \[V\].
        c_v: f64,
    },
}

impl Prefilter {
    /// `MotorModel` with the motor constants of `p`.
    pub fn motor_model(p: &BalboaParams) -> Self {
        Prefilter::MotorModel {
            b_v_per_radps: p.motor_b_v_per_radps,
            c_v: p.motor_c_v,
        }
    }

    /// `CoulombOnInput` with the friction offset of `p`.
    pub fn coulomb_on_input(p: &BalboaParams) -> Self {
        Prefilter::CoulombOnInput { c_v: p.motor_c_v }
    }

    /// The model input for one sample: the logged input `u` less what this prefilter takes
    /// out, with φ̇ = `x[2]` (what [`DataSet::with_prefilter`] does column by column). For
    /// callers that filter the signals afterwards (friction is not linear, so it must come
    /// out before a linear smoothing).
    pub fn model_input(&self, x: &[f64; 4], u: f64) -> f64 {
        match *self {
            Prefilter::None => u,
            Prefilter::MotorModel { b_v_per_radps, c_v } => {
                u - b_v_per_radps * x[2] - c_v * crate::sgn(x[2])
            }
            Prefilter::CoulombOnInput { c_v } => u - c_v * crate::sgn(u),
        }
    }
}

/// Recorded data arranged for design. `u0` is the design input: the logged input after
/// `prefilter`.
#[derive(Debug, Clone, PartialEq)]
pub struct DataSet {
    x0: DMatrix<f64>,
    x1: DMatrix<f64>,
    u0: DMatrix<f64>,
    prefilter: Prefilter,
}

impl DataSet {
    /// From X0, X1 (n×T) and U0 (m×T); no prefilter applied.
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when the matrices do not share T columns (or X0, X1 not
    /// the same rows); [`ControlError::NonFinite`] for a NaN or infinite entry.
    pub fn new(x0: DMatrix<f64>, x1: DMatrix<f64>, u0: DMatrix<f64>) -> Result<Self> {
        let (n, t) = x0.shape();
        if n == 0 || t == 0 {
            return Err(ControlError::Dimension(format!(
                "X0 is {n}x{t}: need at least one state and one sample"
            )));
        }
        if x1.shape() != (n, t) {
            return Err(ControlError::Dimension(format!(
                "X1 is {}x{}, X0 is {n}x{t}",
                x1.nrows(),
                x1.ncols()
            )));
        }
        if u0.ncols() != t || u0.nrows() == 0 {
            return Err(ControlError::Dimension(format!(
                "U0 is {}x{}: need at least one input and {t} samples like X0",
                u0.nrows(),
                u0.ncols()
            )));
        }
        check_finite(&x0, "X0")?;
        check_finite(&x1, "X1")?;
        check_finite(&u0, "U0")?;
        Ok(Self {
            x0,
            x1,
            u0,
            prefilter: Prefilter::None,
        })
    }

    /// From a Balboa trajectory x_0..x_T (N states each: 4, or 5 with the integral state)
    /// and inputs u_0..u_{T−1}. `u` may also have T+1 entries, as a log has (u_T, applied
    /// after the last recorded state, is unused).
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when `u` has neither T nor T+1 entries or there are fewer
    /// than two states; as [`DataSet::new`].
    pub fn from_trajectory<const N: usize>(x: &[[f64; N]], u: &[f64]) -> Result<Self> {
        if x.len() < 2 {
            return Err(ControlError::Dimension(format!(
                "a trajectory needs at least 2 states, got {}",
                x.len()
            )));
        }
        let t = x.len() - 1;
        if u.len() != t && u.len() != t + 1 {
            return Err(ControlError::Dimension(format!(
                "{} states need {t} or {} inputs, got {}",
                x.len(),
                t + 1,
                u.len()
            )));
        }
        let x0 = DMatrix::from_fn(N, t, |i, k| x[k][i]);
        let x1 = DMatrix::from_fn(N, t, |i, k| x[k + 1][i]);
        let u0 = DMatrix::from_fn(1, t, |_, k| u[k]);
        Self::new(x0, x1, u0)
    }

    /// The same data with `prefilter` applied to U0. A data set is filtered at most once.
    ///
    /// # Errors
    /// [`ControlError::Data`] when the data were already filtered;
    /// [`ControlError::NonFinite`] when the filtered input is not finite.
    pub fn with_prefilter(mut self, prefilter: Prefilter) -> Result<Self> {
        if self.prefilter != Prefilter::None {
            return Err(ControlError::Data(format!(
                "prefilter {:?} is already applied",
                self.prefilter
            )));
        }
        match prefilter {
            Prefilter::None => {}
            Prefilter::MotorModel { b_v_per_radps, c_v } => {
                if self.n_states() < 3 || self.n_inputs() != 1 {
                    return Err(ControlError::Dimension(format!(
                        "the motor-model prefilter needs φ̇ as state 2 and one input; data have \
                         {} states, {} inputs",
                        self.n_states(),
                        self.n_inputs()
                    )));
                }
                for k in 0..self.samples() {
                    let phi_dot = self.x0[(2, k)];
                    self.u0[(0, k)] -= b_v_per_radps * phi_dot + c_v * crate::sgn(phi_dot);
                }
            }
            Prefilter::CoulombOnInput { c_v } => {
                self.u0.apply(|u| *u -= c_v * crate::sgn(*u));
            }
        }
        check_finite(&self.u0, "prefiltered U0")?;
        self.prefilter = prefilter;
        Ok(self)
    }

    /// X0 = [x_0 … x_{T−1}] (n×T).
    pub fn x0(&self) -> &DMatrix<f64> {
        &self.x0
    }
    /// X1 = [x_1 … x_T] (n×T).
    pub fn x1(&self) -> &DMatrix<f64> {
        &self.x1
    }
    /// The design input (after the prefilter).
    pub fn u0(&self) -> &DMatrix<f64> {
        &self.u0
    }
    /// The prefilter the input went through.
    pub fn prefilter(&self) -> Prefilter {
        self.prefilter
    }
    /// n, the number of states.
    pub fn n_states(&self) -> usize {
        self.x0.nrows()
    }
    /// m, the number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.u0.nrows()
    }
    /// T, the number of transitions.
    pub fn samples(&self) -> usize {
        self.x0.ncols()
    }

    /// [X0; U0], (n+m)×T.
    fn stacked(&self) -> DMatrix<f64> {
        let (n, m, t) = (self.n_states(), self.n_inputs(), self.samples());
        let mut d = DMatrix::zeros(n + m, t);
        d.rows_mut(0, n).copy_from(&self.x0);
        d.rows_mut(n, m).copy_from(&self.u0);
        d
    }
}

/// The largest relative residual ‖U0 + K_x X0‖_F / ‖U0‖_F at which the data are taken to
/// show only the running controller u = −K_x x.
///
/// Why 10 %: with no excitation, what a linear fit misses is only the log's rounding (u and
/// the states printed to 2 decimals, the firmware computing u from its unrounded states).
/// On the real `itae_1.0_excited.txt`, 0–5 s (no excitation, c·sgn(u) taken out) that is
/// 2.0 %; simulated firmware-like logs (test below) 1.4–1.6 %. A Gaussian excitation of
/// σ = 0.5 V leaves 50 % unexplained on the real log (5–30 s), 80 % in simulation.
/// 10 % is 5× from both. Rank and condition alone cannot tell: rounding makes [X0; U0]
/// full rank, with a condition of only ~1e3.
pub const RUNNING_FIT_MAX_RESIDUAL: f64 = 0.1;

/// How much the data say beyond the running controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    /// Numerical rank of [X0; U0]: singular values above σ_max · max(n+m, T) · ε count
    /// (the usual LAPACK/numpy `matrix_rank` tolerance). Full rank is n+m.
    pub rank: usize,
    /// 2-norm condition number σ_max/σ_min of [X0; U0] (∞ if rank deficient in shape).
    /// In SI units (rad, rad/s, V), unscaled.
    pub condition: f64,
    /// The data only show the running controller: rank < n+m, or
    /// `fit_residual` < `RUNNING_FIT_MAX_RESIDUAL`.
    pub running_controller_only: bool,
    /// Least-squares running gain K_x = −U0 X0† (m×n), in the u = −K x convention.
    pub running_gain: DMatrix<f64>,
    /// ‖U0 + K_x X0‖_F / ‖U0‖_F (0 when U0 = 0).
    pub fit_residual: f64,
}

fn rank_tol(sv_max: f64, rows: usize, cols: usize) -> f64 {
    sv_max * rows.max(cols) as f64 * f64::EPSILON
}

/// Minimum-norm least-squares solution X of A X = B (SVD, singular values below the rank
/// tolerance dropped), and A's numerical rank.
fn lstsq<T: ComplexField<RealField = f64>>(a: DMatrix<T>, b: &DMatrix<T>) -> (DMatrix<T>, usize) {
    let (r, c) = a.shape();
    let svd = a.svd(true, true);
    let sv_max = svd.singular_values.iter().copied().fold(0.0, f64::max);
    let tol = rank_tol(sv_max, r, c);
    let rank = svd.singular_values.iter().filter(|&&s| s > tol).count();
    let x = svd
        .solve(b, tol)
        .expect("U and V were computed and the tolerance is non-negative");
    (x, rank)
}

/// Rank, conditioning and running-controller diagnostic of a data set.
pub fn excitation(data: &DataSet) -> Excitation {
    diagnose(&data.x0, &data.u0)
}

/// The exact as-run diagnostic: the controller's own output `u_c` (m×T) regressed on what
/// it acted on, `z` (n×T, sample for sample): z = [x̂ − x_ref; x₅], x₅ only with integral
/// action, u_c its law's output before its compensation plus what was added after it
/// (excitation, switch transfer, clipping). On data with nothing added, u_c = −K z holds
/// to rounding, so the running gain comes back exactly and the fit residual is ~1e-15,
/// where [`excitation`] on [X0; U0] (x̂ itself, the logged input less a compensation
/// rebuilt from K) misses the reference's K₁·r and the controller's own x₅.
///
/// # Errors
/// [`ControlError::Dimension`] when `z` and `u_c` differ in columns or are empty,
/// [`ControlError::NonFinite`] for a NaN or infinite entry.
pub fn excitation_as_run(z: &DMatrix<f64>, u_c: &DMatrix<f64>) -> Result<Excitation> {
    if z.ncols() != u_c.ncols() || z.ncols() == 0 || z.nrows() == 0 || u_c.nrows() == 0 {
        return Err(ControlError::Dimension(format!(
            "as-run data: z is {}x{}, u_c {}x{} (need the same, non-zero number of samples)",
            z.nrows(),
            z.ncols(),
            u_c.nrows(),
            u_c.ncols()
        )));
    }
    check_finite(z, "as-run z")?;
    check_finite(u_c, "as-run u_c")?;
    Ok(diagnose(z, u_c))
}

/// Rank and condition of [X; U], and the least-squares fit U ≈ −K_x X.
fn diagnose(x0: &DMatrix<f64>, u0: &DMatrix<f64>) -> Excitation {
    let (n, m, t) = (x0.nrows(), u0.nrows(), x0.ncols());
    let mut stacked = DMatrix::zeros(n + m, t);
    stacked.rows_mut(0, n).copy_from(x0);
    stacked.rows_mut(n, m).copy_from(u0);
    let sv = stacked.singular_values();
    let sv_max = sv.iter().copied().fold(0.0, f64::max);
    let tol = rank_tol(sv_max, n + m, t);
    let rank = sv.iter().filter(|&&s| s > tol).count();
    let condition = if sv.len() < n + m {
        f64::INFINITY
    } else {
        sv_max / sv.min()
    };
    // U0 ≈ −K X0 ⇔ X0ᵀ (−Kᵀ) ≈ U0ᵀ.
    let (kt, _) = lstsq(x0.transpose(), &u0.transpose());
    let running_gain = -kt.transpose();
    let u_norm = u0.norm();
    let fit_residual = if u_norm > 0.0 {
        (u0 + &running_gain * x0).norm() / u_norm
    } else {
        0.0
    };
    Excitation {
        rank,
        condition,
        running_controller_only: rank < n + m || fit_residual < RUNNING_FIT_MAX_RESIDUAL,
        running_gain,
        fit_residual,
    }
}

/// A data-driven design.
#[derive(Debug, Clone, PartialEq)]
pub struct DdResult {
    /// The gain (m×n), u = −K x. Equal to `excitation.running_gain` when
    /// `excitation.running_controller_only`: such data determine nothing else.
    pub k: DMatrix<f64>,
    /// Whether the data determine a gain at all.
    pub excitation: Excitation,
    /// The identified model (`dd_sysid`, and `dd_graybox` on excited data).
    pub a_hat: Option<DMatrix<f64>>,
    /// The identified input matrix (`dd_sysid`, and `dd_graybox` on excited data).
    pub b_hat: Option<DMatrix<f64>>,
    /// The prefilter the data went through.
    pub prefilter: Prefilter,
}

/// One representative per real pole or conjugate pair (the member with Im > 0), in the
/// order of first appearance.
fn pole_blocks(poles: &[Complex64], n: usize) -> Result<Vec<Complex64>> {
    if poles.len() != n {
        return Err(ControlError::PoleCount {
            expected: n,
            got: poles.len(),
        });
    }
    if poles
        .iter()
        .any(|p| !(p.re.is_finite() && p.im.is_finite()))
    {
        return Err(ControlError::NonFinite("poles"));
    }
    let scale = |p: &Complex64| p.norm().max(1.0);
    let mut used = vec![false; n];
    let mut blocks = Vec::new();
    for i in 0..n {
        if used[i] {
            continue;
        }
        used[i] = true;
        let p = poles[i];
        if p.im.abs() <= 1e-12 * scale(&p) {
            blocks.push(Complex64::new(p.re, 0.0));
            continue;
        }
        let partner =
            (i + 1..n).find(|&j| !used[j] && (poles[j] - p.conj()).norm() <= 1e-9 * scale(&p));
        match partner {
            Some(j) => {
                used[j] = true;
                blocks.push(if p.im > 0.0 { p } else { p.conj() });
            }
            None => return Err(ControlError::UnpairedPole(format!("{p}"))),
        }
    }
    Ok(blocks)
}

fn to_complex(m: &DMatrix<f64>) -> DMatrix<Complex64> {
    m.map(|v| Complex64::new(v, 0.0))
}

/// Direct data-driven pole placement, K = −U0 M (X0 M)⁻¹.
///
/// The choice of m_i. With noiseless single-input data every m in the null space of
/// (X1 − λ_i X0) gives the same X0 m up to scale, but with noise that matrix has full row
/// rank n and its null space, of dimension T − n, holds a weight vector for *any*
/// eigenvector guess: the choice decides K. We take, with D = [X0; U0],
///
///   m_i = D† g_i,  g_i = [v_i; e_j] ∈ ℂ^{n+m}  solving  (X1 − λ_i X0) D† g_i = 0,
///
/// i.e. v_i = −N_v⁻¹ N_w e_j with N = (X1 − λ_i X0) D† = [N_v | N_w] split after column n,
/// and e_j the j-th unit input direction, j = (index of the real pole or conjugate pair,
/// in order of first appearance) mod m — for a single input simply U0 m_i = 1, which only
/// fixes the scale (K does not depend on it). D† is the SVD pseudo-inverse with the rank
/// tolerance of `Excitation::rank`.
///
/// Why: m_i is the minimum-norm weight vector that produces its own data combination
/// D m_i = g_i, so it lies in the row space of D and takes no part of the noise that only
/// X1 carries. The unrestricted alternative, argmin ‖m‖ with (X1 − λ X0) m = 0 and
/// U0 m = 1, lives partly in the row space of X1, correlates with its noise and is biased:
/// in the state-noise test below its median MRE stalls at 2.1e−3 for T = 10 000 (2.5e−3
/// at T = 1 000) where this choice keeps falling as 1/√T.
///
/// Consequence, by design: when D has full row rank, X0 D† = [I 0] and U0 D† = [0 I], so
/// N = [Â − λI | B̂] with [Â B̂] = X1 D†, and v_i is the closed-loop eigenvector of the
/// least-squares model. For a single input K is then the pole placement on (Â, B̂), the
/// same gain as `dd_sysid` up to rounding; with several inputs this picks one of the many
/// gains that place the poles (input directions e_j), where `dd_sysid` leaves the choice
/// to `place`.
///
/// Then V = X0 M, W = U0 M, where a real pole contributes the column m_i and a conjugate
/// pair (λ, λ̄) the two columns Re m_i, Im m_i (m_i computed for the member with Im > 0;
/// the partner's vector is its conjugate), so V, W and K = −W V⁻¹ are real.
/// Repeated poles give repeated eigenvectors and a singular V: they are rejected.
///
/// # Errors
/// [`ControlError::PoleCount`] / [`ControlError::UnpairedPole`] for a bad pole set,
/// [`ControlError::Data`] for data that cannot place it (too short, repeated poles, a
/// singular X0 M).
pub fn dd_place(data: &DataSet, poles_d: &[Complex64]) -> Result<DdResult> {
    let (n, m) = (data.n_states(), data.n_inputs());
    let blocks = pole_blocks(poles_d, n)?;
    let excitation = excitation(data);
    let mut result = DdResult {
        k: excitation.running_gain.clone(),
        excitation,
        a_hat: None,
        b_hat: None,
        prefilter: data.prefilter,
    };
    if result.excitation.running_controller_only {
        return Ok(result);
    }
    // [X1; X0; U0] D†, from Dᵀ Yᵀ = [X1; X0; U0]ᵀ: everything needed without forming any
    // T-long m_i.
    let mut rows = DMatrix::zeros(2 * n + m, data.samples());
    rows.rows_mut(0, n).copy_from(&data.x1);
    rows.rows_mut(n, n + m).copy_from(&data.stacked());
    let (yt, _) = lstsq(data.stacked().transpose(), &rows.transpose());
    let y = to_complex(&yt.transpose());
    let x1d = y.rows(0, n);
    let x0d = y.rows(n, n);
    let u0d = y.rows(2 * n, m);
    let mut v = DMatrix::<f64>::zeros(n, n);
    let mut w = DMatrix::<f64>::zeros(m, n);
    let mut col = 0;
    for (b, lambda) in blocks.iter().enumerate() {
        let nl = x1d - x0d * *lambda;
        let mut g = DMatrix::<Complex64>::zeros(n + m, 1);
        g[(n + b % m, 0)] = Complex64::new(1.0, 0.0);
        let rhs = -nl.column(n + b % m);
        let vi = nl
            .columns(0, n)
            .into_owned()
            .lu()
            .solve(&rhs)
            .ok_or_else(|| {
                ControlError::Data(format!(
                    "λ = {lambda} is a pole of the data's own model (X1 − λX0 singular on the \
                 states): it cannot be placed from these data"
                ))
            })?;
        g.rows_mut(0, n).copy_from(&vi);
        let x0m = x0d * &g;
        let u0m = u0d * &g;
        let parts: &[fn(&Complex64) -> f64] = if lambda.im == 0.0 {
            &[|z| z.re]
        } else {
            &[|z| z.re, |z| z.im]
        };
        for part in parts {
            v.set_column(col, &x0m.column(0).map(|z| part(&z)));
            w.set_column(col, &u0m.column(0).map(|z| part(&z)));
            col += 1;
        }
    }
    // K = −W V⁻¹ ⇔ Vᵀ Kᵀ = −Wᵀ.
    let kt = v.transpose().lu().solve(&(-w.transpose())).ok_or_else(|| {
        ControlError::Data(
            "the data eigenvectors X0 M are dependent (repeated poles, or poles the data \
             cannot reach)"
                .into(),
        )
    })?;
    result.k = kt.transpose();
    check_finite(&result.k, "K")?;
    Ok(result)
}

/// Identify [Â B̂] = X1 [X0; U0]† (minimum-norm least squares), then place the poles on
/// (Â, B̂). Â and B̂ are returned even when the data show only the running controller
/// (then they are the minimum-norm fit, not a model of the plant, and K = K_x).
///
/// # Errors
/// [`ControlError::Data`] for data too short to identify [Â B̂]; what [`place`](crate::place())
/// reports on the identified model.
pub fn dd_sysid(data: &DataSet, poles_d: &[Complex64]) -> Result<DdResult> {
    let n = data.n_states();
    pole_blocks(poles_d, n)?;
    let excitation = excitation(data);
    // Θ [X0; U0] ≈ X1 ⇔ [X0; U0]ᵀ Θᵀ ≈ X1ᵀ.
    let (theta_t, _) = lstsq(data.stacked().transpose(), &data.x1.transpose());
    let theta = theta_t.transpose();
    let a_hat = theta.columns(0, n).into_owned();
    let b_hat = theta.columns(n, data.n_inputs()).into_owned();
    let k = if excitation.running_controller_only {
        excitation.running_gain.clone()
    } else {
        place(&a_hat, &b_hat, poles_d)?
    };
    check_finite(&k, "K")?;
    Ok(DdResult {
        k,
        excitation,
        a_hat: Some(a_hat),
        b_hat: Some(b_hat),
        prefilter: data.prefilter,
    })
}

/// Mean relative error between gains, mean_i |K_i − K_ref,i| / |K_ref,i| over all entries
/// (∞ or NaN if an entry of K_ref is 0).
///
/// # Panics
/// If the shapes differ.
pub fn mre(k: &DMatrix<f64>, k_ref: &DMatrix<f64>) -> f64 {
    assert_eq!(k.shape(), k_ref.shape(), "mre: K and K_ref differ in shape");
    k.iter()
        .zip(k_ref.iter())
        .map(|(k, r)| (k - r).abs() / r.abs())
        .sum::<f64>()
        / k.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Window;
    use crate::model::{DiscreteStateSpace, balboa_reference};
    use crate::{DT_S, c2d, read_log};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/balboa/");

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    /// A continuous pole set for t_s = 1 s, scaled to `ts_s` and discretised by exp(Δt p).
    fn discrete(poles_ts1: &[(f64, f64)], ts_s: f64) -> Vec<Complex64> {
        poles_ts1
            .iter()
            .flat_map(|&(re, im)| [c(re, im), c(re, -im)])
            .map(|p| (p / ts_s * DT_S).exp())
            .collect()
    }
    const ITAE4: [(f64, f64); 2] = [(-4.236, 12.617), (-6.254, 4.139)];
    const BESSEL4: [(f64, f64); 2] = [(-4.016, 5.072), (-5.528, 1.655)];

    fn plant() -> DiscreteStateSpace {
        c2d(&balboa_reference(), DT_S).unwrap()
    }

    fn round2(v: f64) -> f64 {
        (v * 100.0).round() / 100.0
    }

    struct Sim {
        /// Std of the excitation e added to the logged input \[V\].
        sigma_e_v: f64,
        /// Std of an unlogged input disturbance d \[V\] (keeps an unexcited robot moving).
        sigma_d_v: f64,
        /// Log like the firmware: 2-decimal states, u computed from them, 2-decimal u.
        firmware_rounding: bool,
    }

    /// x⁺ = A_d x + B_d (u + d), u = −K₀ x + e; returns x_0..x_T and u_0..u_{T−1}.
    fn simulate(
        sys: &DiscreteStateSpace,
        k0: &DMatrix<f64>,
        t: usize,
        sim: &Sim,
        seed: u64,
    ) -> (Vec<[f64; 4]>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = DMatrix::from_column_slice(4, 1, &[0.0, 0.02, 0.0, 0.0]);
        let (mut xs, mut us) = (Vec::with_capacity(t + 1), Vec::with_capacity(t));
        for k in 0..=t {
            let mut xk = [x[0], x[1], x[2], x[3]];
            if sim.firmware_rounding {
                xk = xk.map(round2);
            }
            xs.push(xk);
            if k == t {
                break;
            }
            let xl = DMatrix::from_column_slice(4, 1, &xk);
            let e: f64 = rng.sample::<f64, _>(StandardNormal) * sim.sigma_e_v;
            let d: f64 = rng.sample::<f64, _>(StandardNormal) * sim.sigma_d_v;
            let mut u = -(k0 * &xl)[0] + e;
            if sim.firmware_rounding {
                u = round2(u);
            }
            us.push(u);
            x = &sys.a * &x + &sys.b * (u + d);
        }
        (xs, us)
    }

    fn running_gain() -> DMatrix<f64> {
        let sys = plant();
        place(&sys.a, &sys.b, &discrete(&BESSEL4, 0.6)).unwrap()
    }

    fn target() -> (Vec<Complex64>, DMatrix<f64>) {
        let sys = plant();
        let poles = discrete(&ITAE4, 1.0);
        let k = place(&sys.a, &sys.b, &poles).unwrap();
        (poles, k)
    }

    fn rel_err(k: &DMatrix<f64>, k_ref: &DMatrix<f64>) -> f64 {
        (k - k_ref).norm() / k_ref.norm()
    }

    const EXCITED: Sim = Sim {
        sigma_e_v: 0.5,
        sigma_d_v: 0.0,
        firmware_rounding: false,
    };

    #[test]
    fn noiseless_excited_data_give_the_model_based_gain() {
        let sys = plant();
        let (poles, k_ref) = target();
        let (x, u) = simulate(&sys, &running_gain(), 500, &EXCITED, 1);
        let data = DataSet::from_trajectory(&x, &u).unwrap();
        let ex = excitation(&data);
        assert_eq!(ex.rank, 5);
        assert!(!ex.running_controller_only, "{ex:?}");
        assert!(ex.fit_residual > 0.3, "{}", ex.fit_residual);
        for res in [
            dd_place(&data, &poles).unwrap(),
            dd_sysid(&data, &poles).unwrap(),
        ] {
            assert!(rel_err(&res.k, &k_ref) < 1e-8, "{} vs {k_ref}", res.k);
            assert!(mre(&res.k, &k_ref) < 1e-8);
            assert_eq!(res.prefilter, Prefilter::None);
        }
        let id = dd_sysid(&data, &poles).unwrap();
        assert!(rel_err(id.a_hat.as_ref().unwrap(), &sys.a) < 1e-10);
        assert!(rel_err(id.b_hat.as_ref().unwrap(), &sys.b) < 1e-10);
        assert!(dd_place(&data, &poles).unwrap().a_hat.is_none());
    }

    #[test]
    fn unexcited_data_give_the_running_gain_and_say_so() {
        let sys = plant();
        let (poles, k_ref) = target();
        let k0 = running_gain();
        let quiet = Sim {
            sigma_e_v: 0.0,
            ..EXCITED
        };
        let (x, u) = simulate(&sys, &k0, 300, &quiet, 2);
        let data = DataSet::from_trajectory(&x, &u).unwrap();
        let ex = excitation(&data);
        assert!(ex.running_controller_only, "{ex:?}");
        assert!(ex.rank < 5 || ex.condition > 1e12, "{ex:?}");
        assert!(ex.fit_residual < 1e-10, "{}", ex.fit_residual);
        for res in [
            dd_place(&data, &poles).unwrap(),
            dd_sysid(&data, &poles).unwrap(),
        ] {
            assert!(res.excitation.running_controller_only);
            assert!(rel_err(&res.k, &k0) < 1e-8, "{} vs {k0}", res.k);
            assert!(mre(&res.k, &k_ref) > 0.1, "K₀ is not the target gain");
        }
    }

    /// A tracking loop with the controller's own law u_fb = −K·(x − x_ref) − K₅·x₅ (x₅ by
    /// forward Euler, as the plugins integrate), a friction compensation on top and an
    /// unlogged disturbance keeping the robot moving. Returns z = [x − x_ref; x₅] (x₅ with
    /// `k5`), u_c = u_fb + e, and [x; u] as a logged trajectory.
    #[allow(clippy::type_complexity)]
    fn tracking_loop(
        k: &DMatrix<f64>,
        k5: Option<f64>,
        sigma_e_v: f64,
        t: usize,
        seed: u64,
    ) -> (DMatrix<f64>, DMatrix<f64>, Vec<[f64; 4]>, Vec<f64>) {
        let sys = plant();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nz = if k5.is_some() { 5 } else { 4 };
        let mut x = DMatrix::from_column_slice(4, 1, &[0.0, 0.02, 0.0, 0.0]);
        let mut x5 = 0.0;
        let (mut z, mut uc) = (DMatrix::zeros(nz, t), DMatrix::zeros(1, t));
        let (mut xs, mut us) = (Vec::new(), Vec::new());
        for i in 0..t {
            let r = 0.5 * (i as f64 * DT_S).sin();
            let e4 = [x[0] - r, x[1], x[2], x[3]];
            let mut u_fb = -(0..4).map(|j| k[j] * e4[j]).sum::<f64>();
            if let Some(k5) = k5 {
                u_fb -= k5 * x5;
                z[(4, i)] = x5;
            }
            for j in 0..4 {
                z[(j, i)] = e4[j];
            }
            let e: f64 = sigma_e_v * rng.sample::<f64, _>(StandardNormal);
            uc[(0, i)] = u_fb + e;
            let u = u_fb + e + 0.19 * x[2] + 0.4 * u_fb.signum();
            xs.push([x[0], x[1], x[2], x[3]]);
            us.push(u);
            let d: f64 = 0.3 * rng.sample::<f64, _>(StandardNormal);
            x = &sys.a * &x + &sys.b * (u - 0.19 * x[2] - 0.4 * x[2].signum() + d);
            x5 += DT_S * (x[0] - r);
        }
        xs.push([x[0], x[1], x[2], x[3]]);
        (z, uc, xs, us)
    }

    #[test]
    fn the_as_run_diagnostic_recovers_the_running_gain_exactly() {
        let k0 = running_gain();
        for k5 in [None, Some(-0.2)] {
            let (z, uc, x, u) = tracking_loop(&k0, k5, 0.0, 400, 3);
            let ex = excitation_as_run(&z, &uc).unwrap();
            assert!(ex.running_controller_only, "{k5:?}: {ex:?}");
            assert!(ex.fit_residual < 1e-12, "{k5:?}: {}", ex.fit_residual);
            let mut want = DMatrix::zeros(1, z.nrows());
            want.columns_mut(0, 4).copy_from(&k0);
            if let Some(k5) = k5 {
                want[(0, 4)] = k5;
            }
            assert!(
                rel_err(&ex.running_gain, &want) < 1e-10,
                "{}",
                ex.running_gain
            );
            // The same run as [x̂; u] with the compensation taken out misses K₁·r (and the
            // x₅ term): a fit that large is "excited", and its gain is not K.
            let linear: Vec<f64> = (0..u.len()).map(|i| uc[(0, i)]).collect();
            let old = excitation(&DataSet::from_trajectory(&x, &linear).unwrap());
            assert!(old.fit_residual > 0.1, "{k5:?}: {}", old.fit_residual);
            assert!(!old.running_controller_only, "{k5:?}");
        }
        // With an excitation the law explains little: not flagged.
        let (z, uc, _, _) = tracking_loop(&k0, Some(-0.2), 0.5, 400, 4);
        let ex = excitation_as_run(&z, &uc).unwrap();
        assert!(
            !ex.running_controller_only && ex.fit_residual > 0.3,
            "{ex:?}"
        );
        assert_eq!(ex.rank, 6);
    }

    #[test]
    fn the_as_run_diagnostic_refuses_bad_shapes_and_nan() {
        let z = DMatrix::from_element(4, 10, 1.0);
        assert!(matches!(
            excitation_as_run(&z, &DMatrix::zeros(1, 9)),
            Err(ControlError::Dimension(_))
        ));
        let mut u = DMatrix::zeros(1, 10);
        u[(0, 3)] = f64::NAN;
        assert!(matches!(
            excitation_as_run(&z, &u),
            Err(ControlError::NonFinite(_))
        ));
    }

    #[test]
    fn firmware_like_logs_are_flagged_only_without_excitation() {
        let sys = plant();
        let k0 = running_gain();
        // The robot is kept moving by an unlogged disturbance; u is computed from the
        // 2-decimal states and printed to 2 decimals.
        let quiet = Sim {
            sigma_e_v: 0.0,
            sigma_d_v: 0.3,
            firmware_rounding: true,
        };
        let excited = Sim {
            sigma_e_v: 0.5,
            ..quiet
        };
        for seed in 0..5 {
            let (x, u) = simulate(&sys, &k0, 2000, &quiet, seed);
            let ex = excitation(&DataSet::from_trajectory(&x, &u).unwrap());
            // Rounding makes [X0; U0] full rank: the rank alone cannot tell.
            assert_eq!(ex.rank, 5);
            assert!(ex.running_controller_only, "seed {seed}: {ex:?}");
            assert!(ex.fit_residual < 0.03, "{}", ex.fit_residual);
            assert!(rel_err(&ex.running_gain, &k0) < 0.05, "{}", ex.running_gain);

            let (x, u) = simulate(&sys, &k0, 2000, &excited, seed);
            let ex = excitation(&DataSet::from_trajectory(&x, &u).unwrap());
            assert!(!ex.running_controller_only, "seed {seed}: {ex:?}");
            assert!(ex.fit_residual > 0.3, "{}", ex.fit_residual);
        }
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    #[test]
    fn with_state_noise_the_error_falls_as_t_grows() {
        let sys = plant();
        let (poles, k_ref) = target();
        let k0 = running_gain();
        let sigma_x = 1e-4;
        let mut medians = Vec::new();
        for t in [100, 1000, 10_000] {
            let (mut e_place, mut e_sysid) = (Vec::new(), Vec::new());
            for seed in 0..7 {
                let (mut x, u) = simulate(&sys, &k0, t, &EXCITED, 100 + seed);
                let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
                for xk in &mut x {
                    for v in xk.iter_mut() {
                        *v += sigma_x * rng.sample::<f64, _>(StandardNormal);
                    }
                }
                let data = DataSet::from_trajectory(&x, &u).unwrap();
                e_place.push(mre(&dd_place(&data, &poles).unwrap().k, &k_ref));
                e_sysid.push(mre(&dd_sysid(&data, &poles).unwrap().k, &k_ref));
            }
            medians.push((median(e_place), median(e_sysid)));
        }
        println!("median MRE (place, sysid) for T = 100, 1000, 10000: {medians:?}");
        for w in medians.windows(2) {
            assert!(w[1].0 < 0.5 * w[0].0, "{medians:?}");
            assert!(w[1].1 < 0.5 * w[0].1, "{medians:?}");
        }
        assert!(
            medians[0].0 > 1e-4 && medians[0].1 > 1e-4,
            "noise must matter: {medians:?}"
        );
    }

    #[test]
    fn dd_place_handles_several_inputs() {
        // A 3-state, 2-input discrete plant, noiseless and excited: the poles land exactly.
        let a = DMatrix::from_row_slice(3, 3, &[1.1, 0.2, 0.0, 0.0, 0.9, 0.3, 0.1, 0.0, 1.05]);
        let b = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 0.5, 0.2, 1.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let t = 60;
        let mut x = DMatrix::zeros(3, t + 1);
        let u = DMatrix::from_fn(2, t, |_, _| rng.sample::<f64, _>(StandardNormal));
        for k in 0..t {
            let next = &a * x.column(k) + &b * u.column(k);
            x.set_column(k + 1, &next);
        }
        let data = DataSet::new(x.columns(0, t).into(), x.columns(1, t).into(), u).unwrap();
        let poles = [c(0.5, 0.2), c(0.5, -0.2), c(0.3, 0.0)];
        let k = dd_place(&data, &poles).unwrap().k;
        let got = crate::model::closed_loop_poles(&a, &b, &k).unwrap();
        let want = crate::model::sorted_poles(poles);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).norm() < 1e-9, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn prefilters_take_out_the_motor_terms() {
        let x = [
            [0.0, 0.0, 2.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ];
        let u = [1.0, 1.0, -0.5];
        let raw = DataSet::from_trajectory(&x, &u).unwrap();
        let p = BalboaParams::default();
        let mm = raw
            .clone()
            .with_prefilter(Prefilter::motor_model(&p))
            .unwrap();
        // u − 0.19 φ̇ − 0.4 sgn(φ̇), sgn(0) = 0.
        let want = [1.0 - 0.38 - 0.4, 1.0 + 0.19 + 0.4, -0.5];
        for (g, w) in mm.u0().iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{} vs {want:?}", mm.u0());
        }
        assert_eq!(mm.prefilter(), Prefilter::motor_model(&p));
        let co = raw
            .clone()
            .with_prefilter(Prefilter::coulomb_on_input(&p))
            .unwrap();
        let want = [0.6, 0.6, -0.1];
        for (g, w) in co.u0().iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{} vs {want:?}", co.u0());
        }
        assert!(
            co.with_prefilter(Prefilter::None).is_err(),
            "filtered twice"
        );
        let none = raw.clone().with_prefilter(Prefilter::None).unwrap();
        assert_eq!(none.u0(), raw.u0());
        // The design result reports it.
        let (poles, _) = target();
        let (xs, us) = simulate(&plant(), &running_gain(), 200, &EXCITED, 3);
        let data = DataSet::from_trajectory(&xs, &us)
            .unwrap()
            .with_prefilter(Prefilter::coulomb_on_input(&p))
            .unwrap();
        assert_eq!(
            dd_sysid(&data, &poles).unwrap().prefilter,
            Prefilter::CoulombOnInput { c_v: 0.4 }
        );
    }

    #[test]
    fn sizes_and_poles_are_checked() {
        let x = [[0.0; 4]; 5];
        assert!(DataSet::from_trajectory(&x, &[0.0; 4]).is_ok());
        assert!(DataSet::from_trajectory(&x, &[0.0; 5]).is_ok());
        let e = DataSet::from_trajectory(&x, &[0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("need 4 or 5 inputs, got 3"), "{e}");
        assert!(DataSet::from_trajectory(&x[..1], &[0.0]).is_err());
        let e = DataSet::new(
            DMatrix::zeros(4, 10),
            DMatrix::zeros(4, 9),
            DMatrix::zeros(1, 10),
        );
        assert!(matches!(e, Err(ControlError::Dimension(_))), "{e:?}");
        let e = DataSet::new(
            DMatrix::zeros(4, 10),
            DMatrix::zeros(4, 10),
            DMatrix::zeros(1, 9),
        );
        assert!(matches!(e, Err(ControlError::Dimension(_))), "{e:?}");
        let mut bad = DMatrix::zeros(4, 10);
        bad[(1, 3)] = f64::INFINITY;
        let e = DataSet::new(DMatrix::zeros(4, 10), bad, DMatrix::zeros(1, 10));
        assert_eq!(e.unwrap_err(), ControlError::NonFinite("X1"));

        let (xs, us) = simulate(&plant(), &running_gain(), 100, &EXCITED, 4);
        let data = DataSet::from_trajectory(&xs, &us).unwrap();
        let three = [c(0.9, 0.0), c(0.8, 0.0), c(0.7, 0.0)];
        for r in [dd_place(&data, &three), dd_sysid(&data, &three)] {
            assert_eq!(
                r.unwrap_err(),
                ControlError::PoleCount {
                    expected: 4,
                    got: 3
                }
            );
        }
        let unpaired = [c(0.9, 0.1), c(0.9, 0.1), c(0.8, 0.0), c(0.7, 0.0)];
        assert!(matches!(
            dd_place(&data, &unpaired),
            Err(ControlError::UnpairedPole(_))
        ));
        // Conjugates in any order pair up.
        let (poles, k_ref) = target();
        let shuffled = [poles[1], poles[2], poles[0], poles[3]];
        let k = dd_place(&data, &shuffled).unwrap().k;
        assert!(rel_err(&k, &k_ref) < 1e-8);
        // A repeated pole has no second eigenvector.
        let repeated = [c(0.9, 0.0), c(0.9, 0.0), c(0.8, 0.0), c(0.7, 0.0)];
        assert!(matches!(
            dd_place(&data, &repeated),
            Err(ControlError::Data(_))
        ));
    }

    #[test]
    fn mre_is_the_mean_entrywise_relative_error() {
        let k_ref = DMatrix::from_row_slice(1, 4, &[-1.0, -2.0, -4.0, 10.0]);
        let k = DMatrix::from_row_slice(1, 4, &[-1.1, -2.0, -3.0, 15.0]);
        assert!((mre(&k, &k_ref) - (0.1 + 0.0 + 0.25 + 0.5) / 4.0).abs() < 1e-12);
        assert_eq!(mre(&k_ref, &k_ref), 0.0);
    }

    fn itae_log() -> crate::log::FirmwareLog {
        read_log(std::path::Path::new(&format!("{DATA}itae_1.0_excited.txt"))).unwrap()
    }

    fn close(got: f64, want: f64, rtol: f64) -> bool {
        (got - want).abs() <= rtol * want.abs().max(1e-12)
    }

    #[test]
    fn itae_run_first_five_seconds_show_only_the_firmware_gain() {
        // No excitation yet. The firmware adds c·sgn(u) and folds b into K₃ of the
        // continuous ITAE gain: only the CoulombOnInput prefilter leaves a linear law.
        let log = itae_log();
        let r = Window::new(0.0, 4.99).unwrap().range(&log.t_s());
        assert_eq!(r, 0..498);
        let raw = DataSet::from_trajectory(&log.x[r.clone()], &log.u_v[r]).unwrap();
        let p = BalboaParams::default();
        let resid = |pf| excitation(&raw.clone().with_prefilter(pf).unwrap());
        let ex = resid(Prefilter::coulomb_on_input(&p));
        assert!(ex.running_controller_only, "{ex:?}");
        assert_eq!(
            ex.rank, 5,
            "rounding makes the rank full: the fit must tell"
        );
        assert!(
            close(ex.fit_residual, 0.0195453, 1e-4),
            "{}",
            ex.fit_residual
        );
        let ct = balboa_reference();
        let ct_poles: Vec<Complex64> = discrete(&ITAE4, 1.0)
            .iter()
            .map(|z| z.ln() / DT_S)
            .collect();
        let mut k_fw = place(&ct.a, &ct.b, &ct_poles).unwrap();
        k_fw[(0, 2)] -= p.motor_b_v_per_radps;
        for (g, w) in ex.running_gain.iter().zip(k_fw.iter()) {
            assert!(close(*g, *w, 0.01), "{} vs {k_fw}", ex.running_gain);
        }
        for pf in [Prefilter::None, Prefilter::motor_model(&p)] {
            let ex = resid(pf);
            assert!(
                !ex.running_controller_only && ex.fit_residual > 0.25,
                "{pf:?}: {ex:?}"
            );
        }
    }

    /// Reference values of the data-driven designs on the real excited run, 5–30 s, for
    /// the ITAE-4 t_s = 1 poles: an independent implementation must match them to 1e−6.
    struct RealRef {
        prefilter: Prefilter,
        condition: f64,
        fit_residual: f64,
        k: [f64; 4],
        mre: f64,
        /// Closed-loop poles of K on (A_d, B_d), sorted.
        poles: [(f64, f64); 4],
    }

    #[test]
    fn itae_run_designs_match_the_reference_values() {
        let p = BalboaParams::default();
        #[rustfmt::skip]
        let refs = [
            RealRef {
                prefilter: Prefilter::None,
                condition: 60.189509195, fit_residual: 0.53456557634,
                k: [2.3034579700, 11.034120434, -1.2395128557, -1.7738637037],
                mre: 8.0919711740,
                poles: [(0.79939072453, 0.0), (1.0199265634, 0.0), (1.1602105490, 0.0), (2.1497946492, 0.0)],
            },
            RealRef {
                prefilter: Prefilter::motor_model(&p),
                condition: 57.281747460, fit_residual: 0.65696334215,
                k: [1.7500653019, 7.3708183752, -0.77050768898, -1.5109527096],
                mre: 5.6585578790,
                poles: [(0.71665239047, 0.0), (1.0245949854, 0.0), (1.2166696456, -0.18257434836), (1.2166696456, 0.18257434836)],
            },
            RealRef {
                prefilter: Prefilter::coulomb_on_input(&p),
                condition: 62.126068449, fit_residual: 0.49519961674,
                k: [1.4038706254, 5.8826181479, -0.81582570111, -1.1969440482],
                mre: 5.1661046575,
                poles: [(0.80793335069, 0.0), (1.0181823308, 0.0), (1.1861429486, 0.0), (1.6903884183, 0.0)],
            },
        ];
        let sys = plant();
        let (poles_d, k_ref) = target();
        let log = itae_log();
        let r = Window::new(5.0, 30.0).unwrap().range(&log.t_s());
        assert_eq!(r, 499..2989);
        for want in &refs {
            let data = DataSet::from_trajectory(&log.x[r.clone()], &log.u_v[r.clone()])
                .unwrap()
                .with_prefilter(want.prefilter)
                .unwrap();
            assert_eq!(data.samples(), 2489);
            let placed = dd_place(&data, &poles_d).unwrap();
            let identified = dd_sysid(&data, &poles_d).unwrap();
            // Single input, full-rank data: the two coincide (see `dd_place`).
            assert!(rel_err(&placed.k, &identified.k) < 1e-9);
            for res in [&placed, &identified] {
                let tag = format!("{:?}", want.prefilter);
                let ex = &res.excitation;
                assert_eq!(res.prefilter, want.prefilter);
                assert!(!ex.running_controller_only && ex.rank == 5, "{tag}: {ex:?}");
                assert!(
                    close(ex.condition, want.condition, 1e-6),
                    "{tag}: {}",
                    ex.condition
                );
                assert!(
                    close(ex.fit_residual, want.fit_residual, 1e-6),
                    "{tag}: {ex:?}"
                );
                for (g, w) in res.k.iter().zip(want.k) {
                    assert!(close(*g, w, 1e-6), "{tag}: K = {}", res.k);
                }
                assert!(close(mre(&res.k, &k_ref), want.mre, 1e-6), "{tag}");
                let cl = sys.closed_loop_poles(&res.k).unwrap();
                for (g, w) in cl.iter().zip(want.poles) {
                    assert!((g - c(w.0, w.1)).norm() < 1e-6, "{tag}: {cl:?}");
                }
                // The real log does not fit the model: every design is unstable on it.
                assert!(sys.spectral_radius(&res.k).unwrap() > 1.0);
            }
        }
    }
}
