//! Pole placement: the state feedback u = −K x that puts the eigenvalues of A − B K where
//! they are asked for.
//!
//! One method serves every input count. The eigenvector of a closed-loop pole λ must lie
//! in S(λ) = null(U₁ᴴ (A − λI)), where U₁ spans the complement of range(B); once n
//! independent eigenvectors V are chosen, A_cl = V Λ V⁻¹ and K = B⁺ (A − A_cl).
//! With one input each S(λ) is a line, so V is unique up to scaling (the eigenvector
//! method, exact, no controllability-matrix inverse). With more inputs the freedom left in
//! V is used as Kautsky, Nichols & Van Dooren (1985, "method 0") do: sweep over the
//! eigenvectors, turning each towards the normal of the others, which maximises
//! |det V| for unit columns and so keeps the closed-loop eigenvalues insensitive.
//! Conjugate pairs share one complex eigenvector and its conjugate; the gain is assembled
//! in real arithmetic from the real Schur-like form of the pair, so K is real.

use crate::error::{ControlError, Result};
use crate::model::{DiscreteStateSpace, StateSpace};
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

/// Two poles closer than this (relative to their size) are the same pole: for pairing
/// conjugates, for calling a pole real, and for counting multiplicity.
const POLE_RTOL: f64 = 1e-8;
/// Cap on the sweeps of the eigenvector update (KNV needs about ten for small systems).
const MAX_SWEEPS: usize = 60;
/// SVD iteration cap: inputs are finite, so this is only a guard against a hang.
const SVD_MAX_ITER: usize = 100_000;

/// Gain K (m×n) such that the eigenvalues of A − B K are `poles` (the law u = −K x).
///
/// Complex poles must come with their conjugates; a pole may be repeated at most
/// rank(B) times (the closed loop is kept diagonalizable, as MATLAB's and SciPy's
/// `place` do). Fails with `NotControllable` if (A, B) has a mode the inputs cannot move.
///
/// # Errors
/// [`ControlError::PoleCount`], [`ControlError::UnpairedPole`],
/// [`ControlError::PoleMultiplicity`], [`ControlError::NotControllable`], or
/// [`ControlError::Dimension`] / [`ControlError::NonFinite`] for bad inputs.
pub fn place(a: &DMatrix<f64>, b: &DMatrix<f64>, poles: &[Complex64]) -> Result<DMatrix<f64>> {
    check_inputs(a, b, poles)?;
    let n = a.nrows();
    let m = b.ncols();
    if n == 0 {
        return Ok(DMatrix::zeros(m, 0));
    }
    let slots = pair_conjugates(poles)?;

    let scale = a.norm().max(b.norm());
    let rank_tol = rank_rtol(n, m) * scale;
    let rank_b = InputBasis::new(b, rank_tol)?.rank;
    check_controllable(a, b, rank_tol)?;
    check_multiplicity(&slots, rank_b)?;

    let k = place_slots(a, b, &slots, rank_b)?;
    // Badly scaled states cost digits in the eigenvectors. Redo the design in the state
    // coordinates that balance this first closed loop (x = D x̃, D powers of 2, so the
    // scaling itself is exact): there the eigenvectors, and K, usually come out more
    // accurately. Keep whichever gain reproduces the poles better.
    let d = balancing_scale(&(a - b * &k));
    if d.iter().all(|&x| x == 1.0) {
        return Ok(k);
    }
    let mut a_s = a.clone();
    let mut b_s = b.clone();
    for i in 0..n {
        a_s.row_mut(i).unscale_mut(d[i]);
        a_s.column_mut(i).scale_mut(d[i]);
        b_s.row_mut(i).unscale_mut(d[i]);
    }
    let Ok(mut k_s) = place_slots(&a_s, &b_s, &slots, rank_b) else {
        return Ok(k);
    };
    for i in 0..n {
        k_s.column_mut(i).unscale_mut(d[i]);
    }
    if placement_error(a, b, &k_s, poles) <= placement_error(a, b, &k, poles) {
        Ok(k_s)
    } else {
        Ok(k)
    }
}

/// Largest distance, relative to max(|pole|, 1), from each wanted pole to its nearest
/// unclaimed eigenvalue of the balanced A − B K.
pub(crate) fn placement_error(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
    poles: &[Complex64],
) -> f64 {
    let mut acl = a - b * k;
    for (i, f) in balancing_scale(&acl).into_iter().enumerate() {
        acl.row_mut(i).unscale_mut(f);
        acl.column_mut(i).scale_mut(f);
    }
    let eig: Vec<Complex64> = acl.complex_eigenvalues().iter().copied().collect();
    let mut used = vec![false; eig.len()];
    let mut worst: f64 = 0.0;
    for p in poles {
        let nearest = eig
            .iter()
            .enumerate()
            .filter(|(j, _)| !used[*j])
            .map(|(j, e)| (j, (e - p).norm()))
            .min_by(|x, y| x.1.total_cmp(&y.1));
        let Some((j, dist)) = nearest else {
            return f64::INFINITY;
        };
        used[j] = true;
        worst = worst.max(dist / p.norm().max(1.0));
    }
    if worst.is_nan() { f64::INFINITY } else { worst }
}

/// The design proper, on (A, B) already checked (rank B = `rank_b`, multiplicities fit).
fn place_slots(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    slots: &[Slot],
    rank_b: usize,
) -> Result<DMatrix<f64>> {
    let (n, m) = b.shape();
    let rank_tol = rank_rtol(n, m) * a.norm().max(b.norm());
    let input = InputBasis::new(b, rank_tol)?;
    if input.rank != rank_b {
        return Err(ControlError::NotControllable(format!(
            "rank(B) is {} after state scaling, {rank_b} before: B is too close to rank deficient",
            input.rank
        )));
    }
    let bases = slots
        .iter()
        .map(|s| eigenvector_space(a, &input.u_perp, s.lambda, rank_tol))
        .collect::<Result<Vec<_>>>()?;
    let v = choose_eigenvectors(slots, &bases)?;
    let a_cl = closed_loop_matrix(slots, &v)?;
    let k = input.pseudo_inverse() * (a - a_cl);
    if k.iter().all(|x| x.is_finite()) {
        Ok(k)
    } else {
        Err(ControlError::NonFinite("K"))
    }
}

/// Diagonal similarity D (powers of 2) that evens out the off-diagonal row and column
/// norms of `m` (Parlett & Reinsch, as LAPACK's gebal): D⁻¹ m D is balanced. Entries at
/// rounding level count as zero, so a coupling that is only noise cannot pull a state's
/// scale to extremes.
pub(crate) fn balancing_scale(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let noise = 10.0 * n as f64 * f64::EPSILON * m.norm();
    let mut m = m.map(|x| if x.abs() <= noise { 0.0 } else { x });
    let mut d = vec![1.0; n];
    for _ in 0..100 {
        let mut done = true;
        for i in 0..n {
            let col: f64 = (0..n).filter(|&j| j != i).map(|j| m[(j, i)].abs()).sum();
            let row: f64 = (0..n).filter(|&j| j != i).map(|j| m[(i, j)].abs()).sum();
            if col == 0.0 || row == 0.0 {
                continue;
            }
            let (mut c, mut f) = (col, 1.0);
            while c < row / 2.0 {
                c *= 4.0;
                f *= 2.0;
            }
            while c >= row * 2.0 {
                c /= 4.0;
                f /= 2.0;
            }
            if (c + row) / f < 0.95 * (col + row) {
                done = false;
                d[i] *= f;
                m.row_mut(i).unscale_mut(f);
                m.column_mut(i).scale_mut(f);
            }
        }
        if done {
            break;
        }
    }
    d
}

/// Place continuous-time poles on ẋ = A x + B u.
///
/// # Errors
/// As [`place`].
pub fn place_continuous(sys: &StateSpace, poles_c: &[Complex64]) -> Result<DMatrix<f64>> {
    place(&sys.a, &sys.b, poles_c)
}

/// Place discrete-time poles (inside the unit circle for stability) on x⁺ = A_d x + B_d u.
///
/// # Errors
/// As [`place`].
pub fn place_discrete(sys: &DiscreteStateSpace, poles_d: &[Complex64]) -> Result<DMatrix<f64>> {
    place(&sys.a, &sys.b, poles_d)
}

fn check_inputs(a: &DMatrix<f64>, b: &DMatrix<f64>, poles: &[Complex64]) -> Result<()> {
    crate::model::check_ab(a, b)?;
    if !poles.iter().all(|p| p.re.is_finite() && p.im.is_finite()) {
        return Err(ControlError::NonFinite("poles"));
    }
    if poles.len() != a.nrows() {
        return Err(ControlError::PoleCount {
            expected: a.nrows(),
            got: poles.len(),
        });
    }
    Ok(())
}

/// Relative tolerance of the rank decisions (B, the staircase, PBH at each pole).
fn rank_rtol(n: usize, m: usize) -> f64 {
    1e3 * n.max(m) as f64 * f64::EPSILON
}

fn same_pole(x: Complex64, y: Complex64) -> bool {
    (x - y).norm() <= POLE_RTOL * x.norm().max(y.norm())
}

/// One eigenvalue of the closed loop to be placed: a real pole, or the upper member
/// (Im > 0) of a conjugate pair, which then fills two columns.
#[derive(Debug, Clone, Copy)]
struct Slot {
    lambda: Complex64,
    pair: bool,
}

impl Slot {
    fn width(&self) -> usize {
        if self.pair { 2 } else { 1 }
    }
}

/// Group the poles into real poles and conjugate pairs, in the order given.
fn pair_conjugates(poles: &[Complex64]) -> Result<Vec<Slot>> {
    let mut used = vec![false; poles.len()];
    let mut slots = Vec::with_capacity(poles.len());
    for i in 0..poles.len() {
        if used[i] {
            continue;
        }
        used[i] = true;
        let p = poles[i];
        if p.im.abs() <= POLE_RTOL * p.norm() {
            slots.push(Slot {
                lambda: Complex64::new(p.re, 0.0),
                pair: false,
            });
            continue;
        }
        // The nearest unused candidate, so repeated pairs pair up with their own.
        let partner = (0..poles.len())
            .filter(|&j| !used[j] && same_pole(poles[j], p.conj()))
            .min_by(|&x, &y| {
                (poles[x] - p.conj())
                    .norm()
                    .total_cmp(&(poles[y] - p.conj()).norm())
            });
        let Some(j) = partner else {
            return Err(ControlError::UnpairedPole(format!("{p}")));
        };
        used[j] = true;
        // Average the two so the pair is exactly conjugate.
        let upper = if p.im > 0.0 { p } else { p.conj() };
        let lower = if p.im > 0.0 {
            poles[j]
        } else {
            poles[j].conj()
        };
        slots.push(Slot {
            lambda: (upper + lower.conj()) * 0.5,
            pair: true,
        });
    }
    Ok(slots)
}

/// A pole with geometric multiplicity above rank(B) cannot be placed, and a defective
/// (Jordan) closed loop is what the robust method avoids: refuse both, like `place` does.
fn check_multiplicity(slots: &[Slot], rank_b: usize) -> Result<()> {
    for (i, s) in slots.iter().enumerate() {
        let count = slots
            .iter()
            .filter(|t| t.pair == s.pair && same_pole(t.lambda, s.lambda))
            .count();
        let first = slots
            .iter()
            .position(|t| t.pair == s.pair && same_pole(t.lambda, s.lambda));
        if count > rank_b && first == Some(i) {
            let pole = if s.pair {
                format!("{} (and its conjugate)", s.lambda)
            } else {
                format!("{}", s.lambda.re)
            };
            return Err(ControlError::PoleMultiplicity {
                pole,
                multiplicity: count,
                rank_b,
            });
        }
    }
    Ok(())
}

fn svd_full_u<T: nalgebra::ComplexField<RealField = f64>>(
    m: DMatrix<T>,
) -> Result<(DMatrix<T>, Vec<f64>, DMatrix<T>)> {
    let svd = m
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITER)
        .ok_or_else(|| ControlError::NoConvergence("SVD in pole placement".into()))?;
    let u = svd.u.expect("u was asked for");
    let v_t = svd.v_t.expect("v_t was asked for");
    Ok((u, svd.singular_values.iter().copied().collect(), v_t))
}

/// Square (or wider) copy of `m` padded with zero columns, so the thin SVD has a full U.
fn pad_columns(m: &DMatrix<f64>) -> DMatrix<f64> {
    let (r, c) = m.shape();
    if c >= r {
        return m.clone();
    }
    let mut p = DMatrix::zeros(r, r);
    p.view_mut((0, 0), (r, c)).copy_from(m);
    p
}

/// The SVD of B: rank, an orthonormal basis of the complement of range(B) (the directions
/// the inputs cannot push), and the pieces of B⁺.
struct InputBasis {
    rank: usize,
    /// U₁ (n × (n − rank)).
    u_perp: DMatrix<f64>,
    /// U₀ Σ₀⁻¹ transposed pieces: B⁺ = W₀ Σ₀⁻¹ U₀ᵀ.
    u_range: DMatrix<f64>,
    sigma: Vec<f64>,
    w_range: DMatrix<f64>,
}

impl InputBasis {
    fn new(b: &DMatrix<f64>, tol: f64) -> Result<Self> {
        let (n, m) = b.shape();
        let (u, sigma, v_t) = svd_full_u(pad_columns(b))?;
        let rank = sigma.iter().filter(|&&s| s > tol).count();
        if rank == 0 {
            return Err(ControlError::NotControllable(
                "B is zero: no input reaches any state".into(),
            ));
        }
        Ok(Self {
            rank,
            u_perp: u.columns(rank, n - rank).into_owned(),
            u_range: u.columns(0, rank).into_owned(),
            sigma: sigma[..rank].to_vec(),
            w_range: v_t.view((0, 0), (rank, m)).transpose(),
        })
    }

    fn pseudo_inverse(&self) -> DMatrix<f64> {
        let mut w = self.w_range.clone();
        for (j, s) in self.sigma.iter().enumerate() {
            w.column_mut(j).unscale_mut(*s);
        }
        w * self.u_range.transpose()
    }
}

/// Orthogonal controllability staircase: peel off the states each stage of inputs reaches.
/// Unlike the rank of [B AB … Aⁿ⁻¹B] it does not square condition numbers up to the n-th
/// power, so it stays sound for badly scaled and higher-order models.
fn check_controllable(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) -> Result<()> {
    let n = a.nrows();
    let mut a_cur = a.clone();
    let mut b_cur = b.clone();
    loop {
        let n_rem = a_cur.nrows();
        if n_rem == 0 {
            return Ok(());
        }
        let (u, sigma, _) = svd_full_u(pad_columns(&b_cur))?;
        let reached = sigma.iter().filter(|&&s| s > tol).count();
        if reached == 0 {
            return Err(ControlError::NotControllable(format!(
                "the staircase reduction leaves {n_rem} of {n} states that no input reaches"
            )));
        }
        if reached >= n_rem {
            return Ok(());
        }
        let at = u.transpose() * &a_cur * &u;
        b_cur = at
            .view((reached, 0), (n_rem - reached, reached))
            .into_owned();
        a_cur = at
            .view((reached, reached), (n_rem - reached, n_rem - reached))
            .into_owned();
    }
}

/// Orthonormal basis (n × rank B) of the eigenvectors allowed for pole λ:
/// null(U₁ᴴ (A − λI)).
fn eigenvector_space(
    a: &DMatrix<f64>,
    u_perp: &DMatrix<f64>,
    lambda: Complex64,
    tol: f64,
) -> Result<DMatrix<Complex64>> {
    let n = a.nrows();
    let k = u_perp.ncols();
    if k == 0 {
        return Ok(DMatrix::identity(n, n));
    }
    let shifted = a - DMatrix::<f64>::identity(n, n) * lambda.re;
    // Pad to n rows so the SVD returns every right singular vector.
    let (sigma, v_t) = if lambda.im == 0.0 {
        let mut m = DMatrix::<f64>::zeros(n, n);
        m.rows_mut(0, k).copy_from(&(u_perp.transpose() * shifted));
        let (_, sigma, v_t) = svd_full_u(m)?;
        (sigma, v_t.map(|x| Complex64::new(x, 0.0)))
    } else {
        let c = |x: &DMatrix<f64>| x.map(|v| Complex64::new(v, 0.0));
        let shifted_c =
            c(&shifted) - DMatrix::<Complex64>::identity(n, n) * Complex64::new(0.0, lambda.im);
        let mut m = DMatrix::<Complex64>::zeros(n, n);
        m.rows_mut(0, k)
            .copy_from(&(c(&u_perp.transpose()) * shifted_c));
        let (_, sigma, v_t) = svd_full_u(m)?;
        (sigma, v_t)
    };
    // PBH: U₁ᴴ (A − λI) must have full row rank, or λ is an uncontrollable mode of A.
    if sigma[k - 1] <= tol {
        return Err(ControlError::NotControllable(format!(
            "rank [A − λI, B] < n at λ = {lambda}"
        )));
    }
    let dim = n - k;
    Ok(v_t.rows(k, dim).adjoint())
}

/// One eigenvector per pole (the conjugate fills the lower member of a pair): the first
/// basis vectors, improved by KNV sweeps where there is freedom.
fn choose_eigenvectors(slots: &[Slot], bases: &[DMatrix<Complex64>]) -> Result<DMatrix<Complex64>> {
    let v = initial_eigenvectors(slots, bases);
    // With one input (or one state) every basis is a line: nothing to choose.
    if v.nrows() == 1 || bases.iter().all(|s| s.ncols() == 1) {
        return Ok(v);
    }
    improve_eigenvectors(slots, bases, v)
}

fn columns_of(slots: &[Slot]) -> Vec<usize> {
    slots
        .iter()
        .scan(0, |col, s| {
            let c = *col;
            *col += s.width();
            Some(c)
        })
        .collect()
}

fn initial_eigenvectors(slots: &[Slot], bases: &[DMatrix<Complex64>]) -> DMatrix<Complex64> {
    let n: usize = slots.iter().map(Slot::width).sum();
    let cols = columns_of(slots);
    let mut v = DMatrix::<Complex64>::zeros(n, n);
    for (i, s) in slots.iter().enumerate() {
        // Repeated poles start on different basis vectors of their common space
        // (check_multiplicity guarantees there are enough).
        let repeat = slots[..i]
            .iter()
            .filter(|t| t.pair == s.pair && same_pole(t.lambda, s.lambda))
            .count();
        let x: DVector<Complex64> = bases[i].column(repeat).into_owned();
        set_eigenvector(&mut v, cols[i], s, &x);
    }
    v
}

/// KNV method 0: replace each eigenvector by the unit vector of its allowed space closest
/// to the normal of all the others; keeps the best-conditioned V seen.
fn improve_eigenvectors(
    slots: &[Slot],
    bases: &[DMatrix<Complex64>],
    mut v: DMatrix<Complex64>,
) -> Result<DMatrix<Complex64>> {
    let cols = columns_of(slots);
    let mut best = v.clone();
    let mut best_cond = condition(&v)?;
    let mut last_cond = best_cond;
    for _ in 0..MAX_SWEEPS {
        for (i, s) in slots.iter().enumerate() {
            let y = normal_to_others(&v, cols[i])?;
            let coef = bases[i].adjoint() * &y;
            let mut x: DVector<Complex64> = &bases[i] * coef;
            let norm = x.norm();
            if norm <= f64::EPSILON {
                // The normal is orthogonal to S(λ): no vector of S(λ) does better.
                continue;
            }
            x.unscale_mut(norm);
            if !s.pair {
                x = real_direction(&x);
            }
            set_eigenvector(&mut v, cols[i], s, &x);
        }
        let cond = condition(&v)?;
        if cond < best_cond {
            best_cond = cond;
            best.copy_from(&v);
        }
        // The last digits of cond(V) buy no robustness; the sweeps converge linearly.
        if (last_cond - cond).abs() <= 1e-4 * cond {
            break;
        }
        last_cond = cond;
    }
    Ok(best)
}

fn set_eigenvector(v: &mut DMatrix<Complex64>, col: usize, s: &Slot, x: &DVector<Complex64>) {
    v.set_column(col, x);
    if s.pair {
        v.set_column(col + 1, &x.map(|z| z.conj()));
    }
}

/// Unit vector orthogonal to every column of V but `col`: the direction in which the
/// column adds most volume (|det V|) to the others.
fn normal_to_others(v: &DMatrix<Complex64>, col: usize) -> Result<DVector<Complex64>> {
    let n = v.nrows();
    let mut others = DMatrix::<Complex64>::zeros(n, n);
    let mut j = 0;
    for c in 0..n {
        if c != col {
            others.set_column(j, &v.column(c));
            j += 1;
        }
    }
    let (u, _, _) = svd_full_u(others)?;
    Ok(u.column(n - 1).into_owned())
}

/// The eigenvector of a real pole lies, up to a phase, on a real line: rotate it there.
fn real_direction(x: &DVector<Complex64>) -> DVector<Complex64> {
    let pivot = x
        .iter()
        .copied()
        .max_by(|p, q| p.norm().total_cmp(&q.norm()))
        .unwrap_or(Complex64::new(1.0, 0.0));
    let phase = pivot.conj() / pivot.norm();
    let mut r = x.map(|z| Complex64::new((z * phase).re, 0.0));
    let norm = r.norm();
    if norm > 0.0 {
        r.unscale_mut(norm);
    }
    r
}

/// 2-norm condition number of V with unit columns (the KNV robustness measure).
fn condition<T: nalgebra::ComplexField<RealField = f64>>(v: &DMatrix<T>) -> Result<f64> {
    let svd = v
        .clone()
        .try_svd(false, false, f64::EPSILON, SVD_MAX_ITER)
        .ok_or_else(|| ControlError::NoConvergence("SVD in pole placement".into()))?;
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    Ok(if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    })
}

/// A_cl = V Λ V⁻¹ in real arithmetic: a pair λ = a + ib with eigenvector x + iy gives the
/// columns x, y and the block [[a, b], [−b, a]].
fn closed_loop_matrix(slots: &[Slot], v: &DMatrix<Complex64>) -> Result<DMatrix<f64>> {
    let n = v.nrows();
    let mut v_r = DMatrix::<f64>::zeros(n, n);
    let mut lam = DMatrix::<f64>::zeros(n, n);
    let mut col = 0;
    for s in slots {
        let (a, b) = (s.lambda.re, s.lambda.im);
        if s.pair {
            v_r.set_column(col, &v.column(col).map(|z| z.re));
            v_r.set_column(col + 1, &v.column(col).map(|z| z.im));
            lam[(col, col)] = a;
            lam[(col + 1, col)] = -b;
            lam[(col, col + 1)] = b;
            lam[(col + 1, col + 1)] = a;
        } else {
            v_r.set_column(col, &v.column(col).map(|z| z.re));
            lam[(col, col)] = a;
        }
        col += s.width();
    }
    if condition(&v_r)? >= 1.0 / (n as f64 * f64::EPSILON) {
        return Err(ControlError::NotControllable(
            "no independent set of closed-loop eigenvectors exists for these poles".into(),
        ));
    }
    // A_clᵀ = V⁻ᵀ (V Λ)ᵀ: one LU solve instead of an explicit inverse.
    let rhs = (&v_r * lam).transpose();
    let sol = v_r.transpose().lu().solve(&rhs).ok_or_else(|| {
        ControlError::NotControllable("closed-loop eigenvectors are dependent".into())
    })?;
    Ok(sol.transpose())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poles::{PoleTable, to_discrete};
    use crate::{BalboaParams, DT_S, balboa_reference, c2d};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    fn reals(p: &[f64]) -> Vec<Complex64> {
        p.iter().map(|&x| c(x, 0.0)).collect()
    }

    /// The pole error as `place` itself judges it: eigenvalues of the balanced closed loop
    /// (an exact similarity, so the solver, which does not balance, measures K and not its
    /// own rounding), matched nearest first, relative to max(|pole|, 1).
    fn pole_error(a: &DMatrix<f64>, b: &DMatrix<f64>, k: &DMatrix<f64>, want: &[Complex64]) -> f64 {
        placement_error(a, b, k, want)
    }

    fn assert_placed(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        poles: &[Complex64],
        what: &str,
    ) -> DMatrix<f64> {
        let k = place(a, b, poles).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(k.shape(), (b.ncols(), a.nrows()));
        let err = pole_error(a, b, &k, poles);
        println!("{what}: pole error {err:.1e}");
        assert!(err < 1e-9, "{what}: pole error {err:e}");
        k
    }

    fn sig4(x: f64) -> String {
        let digits = 3 - x.abs().log10().floor() as i32;
        format!("{:.*}", digits.max(0) as usize, x)
    }

    /// Unit of the last digit the reference prints.
    fn last_unit(printed: &str) -> f64 {
        let decimals = printed.split_once('.').map_or(0, |(_, f)| f.len());
        10f64.powi(-(decimals as i32))
    }

    /// Entries of K further than half a unit of the last printed digit from the print.
    fn misses(k: &DMatrix<f64>, printed: &[&str; 4]) -> Vec<usize> {
        (0..4)
            .filter(|&i| {
                (k[i] - printed[i].parse::<f64>().unwrap()).abs() > 0.5 * last_unit(printed[i])
            })
            .collect()
    }

    fn show(k: &DMatrix<f64>) -> String {
        k.iter().map(|&x| sig4(x)).collect::<Vec<_>>().join(" ")
    }

    const TS_S: [f64; 4] = [0.8, 0.9, 1.0, 1.1];
    const BESSEL_GAINS: [[&str; 4]; 4] = [
        ["-0.11", "-3.4", "-0.045", "-0.28"],
        ["-0.067", "-2.9", "-0.031", "-0.23"],
        ["-0.044", "-2.5", "-0.023", "-0.2"],
        ["-0.03", "-2.3", "-0.017", "-0.17"],
    ];
    const ITAE_GAINS: [[&str; 4]; 4] = [
        ["-0.76", "-6.8", "-0.17", "-0.55"],
        ["-0.48", "-5.4", "-0.12", "-0.42"],
        ["-0.31", "-4.4", "-0.085", "-0.34"],
        ["-0.21", "-3.8", "-0.064", "-0.28"],
    ];

    /// On the printed (three-digit) matrices 28 of the 32 gains round to the printed digits;
    /// four land just past the rounding edge, none by a whole printed unit: Bessel 0.8 s
    /// K₂ = −3.348 (printed −3.4), ITAE 0.8 s K₃ = −0.1647 (−0.17), ITAE 1 s K₃ = −0.08432
    /// (−0.085), ITAE 1.1 s K₃ = −0.06335 (−0.064). The physical-parameter model matches all
    /// 32 (next test): the reference computed its tables on the unrounded model.
    #[test]
    fn reference_gains_on_the_printed_model() {
        let sys = balboa_reference();
        let mut missed = Vec::new();
        for (table, gains) in [
            (PoleTable::Bessel, BESSEL_GAINS),
            (PoleTable::Itae, ITAE_GAINS),
        ] {
            for (ts, printed) in TS_S.iter().zip(&gains) {
                let poles = table.poles(4, *ts).unwrap();
                let what = format!("{table} t_s = {ts} s");
                let k = assert_placed(&sys.a, &sys.b, &poles, &what);
                println!("{what}: K = [{}], printed {printed:?}", show(&k));
                assert_eq!(k, place_continuous(&sys, &poles).unwrap());
                for i in misses(&k, printed) {
                    // Never off by a whole printed unit.
                    let p: f64 = printed[i].parse().unwrap();
                    assert!(
                        (k[i] - p).abs() < last_unit(printed[i]),
                        "{what}: K{} = {}",
                        i + 1,
                        k[i]
                    );
                    missed.push(format!("{what} K{}", i + 1));
                }
            }
        }
        assert_eq!(
            missed,
            [
                "bessel t_s = 0.8 s K2",
                "itae t_s = 0.8 s K3",
                "itae t_s = 1 s K3",
                "itae t_s = 1.1 s K3"
            ]
        );
    }

    #[test]
    fn reference_gains_on_the_physical_model() {
        let sys = BalboaParams::default().model();
        for (table, gains) in [
            (PoleTable::Bessel, BESSEL_GAINS),
            (PoleTable::Itae, ITAE_GAINS),
        ] {
            for (ts, printed) in TS_S.iter().zip(&gains) {
                let poles = table.poles(4, *ts).unwrap();
                let what = format!("physical model, {table} t_s = {ts} s");
                let k = assert_placed(&sys.a, &sys.b, &poles, &what);
                println!("{what}: K = [{}], printed {printed:?}", show(&k));
                assert!(
                    misses(&k, printed).is_empty(),
                    "{what}: K = [{}], printed {printed:?}",
                    show(&k)
                );
            }
        }
    }

    #[test]
    fn reference_gain_discrete_bessel() {
        let printed = ["-0.04", "-2.41", "-0.021", "-0.19"];
        for (name, model) in [
            ("printed", balboa_reference()),
            ("physical", BalboaParams::default().model()),
        ] {
            let sys = c2d(&model, DT_S).unwrap();
            let poles = to_discrete(&PoleTable::Bessel.poles(4, 1.0).unwrap(), DT_S);
            let k = place_discrete(&sys, &poles).unwrap();
            let err = pole_error(&sys.a, &sys.b, &k, &poles);
            println!(
                "discrete Bessel t_s = 1 s, {name} model: K = [{}], pole error {err:.1e}",
                show(&k)
            );
            assert!(err < 1e-9, "{err}");
            assert!(
                misses(&k, &printed).is_empty(),
                "{name}: K = [{}]",
                show(&k)
            );
            assert!(sys.spectral_radius(&k).unwrap() < 1.0);
        }
    }

    fn random_system(n: usize, m: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut draw = |r, c| DMatrix::from_fn(r, c, |_, _| StandardNormal.sample(&mut rng));
        (draw(n, n), draw(n, m))
    }

    #[test]
    fn multi_input_5x2() {
        let (a, b) = random_system(5, 2, 1);
        let poles = vec![
            c(-1.0, 0.0),
            c(-2.0, 0.0),
            c(-3.0, 1.0),
            c(-3.0, -1.0),
            c(-4.0, 0.0),
        ];
        let k = assert_placed(&a, &b, &poles, "5x2");
        // The measure sees a gain that is off in the sixth digit.
        let mut off = k.clone();
        off[(1, 3)] *= 1.0 + 1e-6;
        assert!(pole_error(&a, &b, &off, &poles) > 1e-9);
        let (a, b) = random_system(6, 2, 2);
        let poles = vec![
            c(-1.0, 2.0),
            c(-1.0, -2.0),
            c(-2.0, 0.5),
            c(-2.0, -0.5),
            c(-0.5, 0.0),
            c(-6.0, 0.0),
        ];
        assert_placed(&a, &b, &poles, "6x2");
        let (a, b) = random_system(2, 3, 3);
        assert_placed(
            &a,
            &b,
            &reals(&[-1.0, -2.0]),
            "2x3 (more inputs than states)",
        );
    }

    #[test]
    fn knv_sweeps_improve_the_eigenvector_conditioning() {
        let (a, b) = random_system(5, 2, 1);
        let slots = pair_conjugates(&[
            c(-1.0, 0.0),
            c(-2.0, 0.0),
            c(-3.0, 1.0),
            c(-3.0, -1.0),
            c(-4.0, 0.0),
        ])
        .unwrap();
        let input = InputBasis::new(&b, 1e-12).unwrap();
        let bases: Vec<_> = slots
            .iter()
            .map(|s| eigenvector_space(&a, &input.u_perp, s.lambda, 1e-12).unwrap())
            .collect();
        let v0 = initial_eigenvectors(&slots, &bases);
        let v = improve_eigenvectors(&slots, &bases, v0.clone()).unwrap();
        let (c0, c1) = (condition(&v0).unwrap(), condition(&v).unwrap());
        println!("5x2: cond(V) {c0:.3} -> {c1:.3}");
        assert!(c1 < 0.9 * c0, "{c0} -> {c1}");
        // With B = I every direction is allowed: KNV reaches orthogonal eigenvectors.
        let a = random_system(4, 1, 4).0;
        let k = assert_placed(
            &a,
            &DMatrix::identity(4, 4),
            &reals(&[-1.0, -2.0, -3.0, -4.0]),
            "B = I",
        );
        let acl = &a - &k;
        // A normal closed loop with real poles is symmetric.
        assert!((&acl - acl.transpose()).norm() < 1e-9 * acl.norm(), "{acl}");
    }

    #[test]
    fn lightly_damped_poles() {
        let sys = balboa_reference();
        let poles = vec![c(-0.01, 3.0), c(-0.01, -3.0), c(-0.02, 8.0), c(-0.02, -8.0)];
        assert_placed(&sys.a, &sys.b, &poles, "balboa, damping 0.003");
        let (a, b) = random_system(5, 2, 5);
        let poles = vec![
            c(-1e-3, 5.0),
            c(-1e-3, -5.0),
            c(-2e-3, 20.0),
            c(-2e-3, -20.0),
            c(-0.5, 0.0),
        ];
        assert_placed(&a, &b, &poles, "5x2, damping 1e-4");
    }

    #[test]
    fn badly_scaled_model() {
        // x' = T x with T spanning 1e6: the same plant, so K' = K T⁻¹ exactly.
        let sys = balboa_reference();
        let t = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1e-3, 1.0, 1e3, 1e-2]));
        let t_inv = t.clone().try_inverse().unwrap();
        let a = &t * &sys.a * &t_inv;
        let b = &t * &sys.b;
        let (lo, hi) = a
            .iter()
            .chain(b.iter())
            .filter(|x| **x != 0.0)
            .fold((f64::MAX, 0.0f64), |(lo, hi), x| {
                (lo.min(x.abs()), hi.max(x.abs()))
            });
        assert!(hi / lo >= 1e6, "entries span {}", hi / lo);
        let poles = PoleTable::Itae.poles(4, 1.0).unwrap();
        let k0 = place(&sys.a, &sys.b, &poles).unwrap();
        let want = &k0 * &t_inv;
        let k = assert_placed(&a, &b, &poles, "balboa scaled 1e-3..1e3");
        for (x, y) in k.iter().zip(want.iter()) {
            assert!((x - y).abs() <= 1e-8 * y.abs(), "{k} vs {want}");
        }
        // Multi-input, randomly scaled states.
        let (a0, b0) = random_system(5, 2, 6);
        let t = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            1e-3, 1e3, 1.0, 1e2, 1e-2,
        ]));
        let t_inv = t.clone().try_inverse().unwrap();
        let poles = reals(&[-1.0, -2.0, -3.0, -4.0, -5.0]);
        assert_placed(
            &(&t * a0 * &t_inv),
            &(&t * b0),
            &poles,
            "5x2 scaled 1e-3..1e3",
        );
    }

    #[test]
    fn poles_equal_to_open_loop_eigenvalues() {
        let sys = balboa_reference();
        // A has eigenvalues 0, 0, ±√150.
        let poles = vec![
            c(0.0, 0.0),
            c(-150f64.sqrt(), 0.0),
            c(-3.0, 2.0),
            c(-3.0, -2.0),
        ];
        assert_placed(&sys.a, &sys.b, &poles, "balboa keeping 0 and −√150");
        // Two inputs, a double open-loop eigenvalue kept twice.
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(4, 4, &[
            -1.0, 0.0, 1.0, 0.0,
            0.0, -1.0, 0.0, 2.0,
            0.0, 0.0, 3.0, 1.0,
            0.0, 0.0, 0.0, 4.0,
        ]);
        let b = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
        assert_placed(
            &a,
            &b,
            &reals(&[-1.0, -1.0, -2.0, -5.0]),
            "4x2 keeping −1 twice",
        );
    }

    #[test]
    fn repeated_poles_with_two_inputs() {
        let (a, b) = random_system(5, 2, 7);
        assert_placed(
            &a,
            &b,
            &reals(&[-1.0, -1.0, -2.0, -2.0, -3.0]),
            "5x2 two double poles",
        );
        let poles = vec![
            c(-1.0, 2.0),
            c(-1.0, -2.0),
            c(-1.0, 2.0),
            c(-1.0, -2.0),
            c(-4.0, 0.0),
        ];
        assert_placed(&a, &b, &poles, "5x2 double pair");
    }

    #[test]
    fn conjugates_within_tolerance_pair_up() {
        let sys = balboa_reference();
        let poles = vec![
            c(-3.0, 2.0),
            c(-4.0, 0.0),
            c(-3.0 + 1e-12, -2.0),
            c(-5.0, 1e-14),
        ];
        let k = place(&sys.a, &sys.b, &poles).unwrap();
        assert!(pole_error(&sys.a, &sys.b, &k, &poles) < 1e-9);
    }

    #[test]
    fn errors_say_what_is_wrong() {
        let sys = balboa_reference();
        let (a, b) = (&sys.a, &sys.b);
        let e = place(a, b, &reals(&[-1.0, -2.0, -3.0])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "wrong number of poles: 3 given, the system has 4 states"
        );
        let e = place(
            a,
            b,
            &[c(-1.0, 2.0), c(-1.0, -2.5), c(-3.0, 0.0), c(-4.0, 0.0)],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "complex pole -1+2i has no conjugate partner in the set"
        );
        let e = place(
            a,
            b,
            &[c(-1.0, 0.0), c(-1.0, -2.0), c(-3.0, 0.0), c(-4.0, 0.0)],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "complex pole -1-2i has no conjugate partner in the set"
        );
        let e = place(a, b, &reals(&[-1.0, -1.0, -3.0, -4.0])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pole -1 is repeated 2 times, more than rank(B) = 1 allows"
        );
        let pair = [c(-1.0, 2.0), c(-1.0, -2.0)];
        let e = place(a, b, &[pair, pair].concat()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pole -1+2i (and its conjugate) is repeated 2 times, more than rank(B) = 1 allows"
        );
        let (a2, b2) = random_system(5, 2, 7);
        let pair = [c(-1.0, 2.0), c(-1.0, -2.0)];
        let poles = [pair, pair, pair].concat()[..5].to_vec();
        let e = place(&a2, &b2, &poles).unwrap_err();
        assert_eq!(e, ControlError::UnpairedPole("-1+2i".into()));
        let poles = [&reals(&[-3.0, -3.0, -3.0]), &pair[..]].concat();
        let e = place(&a2, &b2, &poles).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pole -3 is repeated 3 times, more than rank(B) = 2 allows"
        );

        // Two identical integrators driven by one input.
        let e = place(
            &DMatrix::zeros(2, 2),
            &DMatrix::from_element(2, 1, 1.0),
            &reals(&[-1.0, -2.0]),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "(A, B) is not controllable: the staircase reduction leaves 1 of 2 states that no input reaches"
        );
        // A mode the input does not see, not among the wanted poles.
        let a3 = DMatrix::from_row_slice(3, 3, &[1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, -3.0]);
        let b3 = DMatrix::from_column_slice(3, 1, &[0.0, 1.0, 0.0]);
        let e = place(&a3, &b3, &reals(&[-1.0, -2.0, -4.0])).unwrap_err();
        assert!(matches!(e, ControlError::NotControllable(_)), "{e}");
        let e = place(a, &DMatrix::zeros(4, 1), &reals(&[-1.0, -2.0, -3.0, -4.0])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "(A, B) is not controllable: B is zero: no input reaches any state"
        );

        let poles = reals(&[-1.0, -2.0, -3.0, -4.0]);
        let mut bad = a.clone();
        bad[(1, 2)] = f64::NAN;
        assert_eq!(
            place(&bad, b, &poles).unwrap_err(),
            ControlError::NonFinite("A")
        );
        let mut bad = b.clone();
        bad[(2, 0)] = f64::INFINITY;
        assert_eq!(
            place(a, &bad, &poles).unwrap_err(),
            ControlError::NonFinite("B")
        );
        let e = place(
            a,
            b,
            &[c(f64::NAN, 0.0), c(-2.0, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)],
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "non-finite value in poles");

        let e = place(&DMatrix::zeros(4, 3), b, &poles).unwrap_err();
        assert_eq!(
            e.to_string(),
            "dimension mismatch: A is 4x3, must be square"
        );
        let e = place(a, &DMatrix::zeros(3, 1), &poles).unwrap_err();
        assert!(e.to_string().contains("B is 3x1, A is 4x4"), "{e}");
        let e = place(a, &DMatrix::zeros(4, 0), &poles).unwrap_err();
        assert!(e.to_string().contains("at least one column"), "{e}");
    }
}
