//! Linear-quadratic regulators: continuous and discrete algebraic Riccati equations (CARE,
//! DARE) and the LQR gains built on them, in the convention u = −K x.
//!
//! nalgebra has no ordered Schur form, so the Riccati solvers avoid the invariant-subspace
//! method altogether and use the structure-preserving doubling algorithm (SDA; Chu, Fan,
//! Lin & Wang 2004 for the DARE, Chu, Fan & Lin 2005 for the CARE): the DARE directly, the
//! CARE after a Cayley transform of its Hamiltonian. Doubling converges quadratically to
//! the stabilizing solution. The result is then polished by at most two Newton steps
//! (Kleinman for the CARE, Hewer for the DARE: a Lyapunov or Stein solve by Bartels–Stewart,
//! for which an unordered real Schur form suffices), and accepted only after a relative
//! residual check, a closed-loop stability check and a PSD check on X.
//!
//! Known limit: when Q weighs an unstable mode some 1e10 times less than the others in a
//! basis that mixes them (CAREX 12 at d ≥ 1e5), doubling loses that mode to round-off and
//! the solver fails with `Residual` instead of returning a wrong X.

use crate::error::{ControlError, Result, check_finite};
use crate::model::{DiscreteStateSpace, StateSpace, sorted_poles};
use nalgebra::DMatrix;
use nalgebra::linalg::Schur;
use num_complex::Complex64;

/// Largest accepted relative Riccati residual (see [`Riccati::residual`]).
pub const RESIDUAL_TOL: f64 = 1e-9;

// Relative asymmetry accepted in Q and R (round-off of a caller's C'C, say); they are
// symmetrized afterwards.
const SYMMETRY_TOL: f64 = 1e-10;
// Relative distance to uncontrollability (unobservability) of a mode below which the mode
// counts as uncontrollable. The eigenvalues fed to the PBH test carry errors of order
// √eps·‖A‖ for a double (defective) eigenvalue, so a tighter bound would miss exactly
// uncontrollable Jordan blocks; a mode that close to uncontrollable would need gains
// ~10⁷ times the model's scale anyway.
const PBH_TOL: f64 = 1e-7;
// A mode counts as "not stable" (and is PBH-tested) within this relative margin of the
// stability boundary, so marginal modes computed as −1e−17 are not waved through.
const MARGIN_TOL: f64 = 1e-8;
const MAX_DOUBLINGS: usize = 100;
const MAX_NEWTON_STEPS: usize = 2;

/// A stabilizing solution X of a Riccati equation.
#[derive(Debug, Clone, PartialEq)]
pub struct Riccati {
    /// The stabilizing, symmetric positive semidefinite solution.
    pub x: DMatrix<f64>,
    /// Relative residual ‖Res(X)‖_F / (sum of the Frobenius norms of the terms of Res):
    /// CARE ‖Q‖ + 2‖AᵀX‖ + ‖XBR⁻¹BᵀX‖; DARE ‖Q‖ + ‖X‖ + ‖AᵀXA‖ + ‖AᵀXB(R+BᵀXB)⁻¹BᵀXA‖.
    pub residual: f64,
}

/// A linear-quadratic regulator u = −K x.
#[derive(Debug, Clone, PartialEq)]
pub struct Lqr {
    /// Gain, m × n.
    pub k: DMatrix<f64>,
    /// Riccati solution, n × n.
    pub x: DMatrix<f64>,
    /// Closed-loop poles (eigenvalues of A − B K), sorted by [`sorted_poles`].
    pub poles: Vec<Complex64>,
    /// Relative Riccati residual, see [`Riccati::residual`].
    pub residual: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Time {
    Continuous,
    Discrete,
}

/// The validated problem: symmetrized weights, and G = B R⁻¹ Bᵀ formed as B̃ B̃ᵀ with
/// B̃ = B L⁻ᵀ (R = L Lᵀ), so that it is symmetric PSD by construction.
struct Problem {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    g: DMatrix<f64>,
}

/// Stabilizing solution of the CARE AᵀX + XA − XBR⁻¹BᵀX + Q = 0.
///
/// # Errors
/// [`ControlError`]: weights of the wrong size or not (semi)definite, (A, B) not
/// stabilizable, (A, Q) not detectable, no convergence, or a residual check that fails.
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Riccati> {
    let p = validate(a, b, q, r, Time::Continuous)?;
    solve(&p, Time::Continuous)
}

/// Stabilizing solution of the DARE X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q.
///
/// # Errors
/// As [`care`].
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Riccati> {
    let p = validate(a, b, q, r, Time::Discrete)?;
    solve(&p, Time::Discrete)
}

/// Continuous LQR: minimizes ∫ xᵀQx + uᵀRu dt with u = −K x, K = R⁻¹BᵀX.
///
/// # Errors
/// As [`care`].
pub fn lqr(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<Lqr> {
    let p = validate(a, b, q, r, Time::Continuous)?;
    let sol = solve(&p, Time::Continuous)?;
    let k = continuous_gain(&p, &sol.x)?;
    finish(&p, k, sol)
}

/// Discrete LQR: minimizes Σ xᵀQx + uᵀRu with u = −K x, K = (R + BᵀXB)⁻¹BᵀXA.
///
/// # Errors
/// As [`dare`].
pub fn dlqr(
    ad: &DMatrix<f64>,
    bd: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Lqr> {
    let p = validate(ad, bd, q, r, Time::Discrete)?;
    let sol = solve(&p, Time::Discrete)?;
    let k = discrete_gain(&p, &sol.x)?;
    finish(&p, k, sol)
}

/// The reference work's "cost factor R": Q = diag(1, 0, …, 0) (only the first state, the
/// wheel angle, is weighted), R = cost_factor² · I.
///
/// # Errors
/// [`ControlError::InvalidParameter`] for a cost factor that is not positive and finite;
/// as [`care`].
pub fn lqr_cost_factor(sys: &StateSpace, cost_factor: f64) -> Result<Lqr> {
    let (q, r) = cost_factor_weights(sys.n_states(), sys.n_inputs(), cost_factor)?;
    lqr(&sys.a, &sys.b, &q, &r)
}

/// [`lqr_cost_factor`]'s weights on the discrete model.
///
/// # Errors
/// As [`lqr_cost_factor`], with [`dare`].
pub fn dlqr_cost_factor(sys: &DiscreteStateSpace, cost_factor: f64) -> Result<Lqr> {
    let (q, r) = cost_factor_weights(sys.n_states(), sys.n_inputs(), cost_factor)?;
    dlqr(&sys.a, &sys.b, &q, &r)
}

fn cost_factor_weights(
    n: usize,
    m: usize,
    cost_factor: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    if !cost_factor.is_finite() {
        return Err(ControlError::NonFinite("cost factor"));
    }
    // A cost factor is a positive weight; its sign would silently not matter in R = c².
    if cost_factor <= 0.0 {
        return Err(ControlError::RNotPositiveDefinite);
    }
    if n == 0 {
        return Err(ControlError::Dimension("the model has no states".into()));
    }
    let mut q = DMatrix::zeros(n, n);
    q[(0, 0)] = 1.0;
    let r = DMatrix::identity(m, m) * (cost_factor * cost_factor);
    Ok((q, r))
}

fn continuous_gain(p: &Problem, x: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let chol =
        p.r.clone()
            .cholesky()
            .ok_or(ControlError::RNotPositiveDefinite)?;
    Ok(chol.solve(&(p.b.transpose() * x)))
}

fn discrete_gain(p: &Problem, x: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let btx = p.b.transpose() * x;
    let s = &p.r + &btx * &p.b;
    let chol = s
        .cholesky()
        .ok_or_else(|| ControlError::NoConvergence("R + BᵀXB is not positive definite".into()))?;
    Ok(chol.solve(&(btx * &p.a)))
}

fn finish(p: &Problem, k: DMatrix<f64>, sol: Riccati) -> Result<Lqr> {
    check_finite(&k, "K")?;
    let poles = sorted_poles(eigenvalues(&(&p.a - &p.b * &k))?);
    Ok(Lqr {
        k,
        x: sol.x,
        poles,
        residual: sol.residual,
    })
}

// ---------------------------------------------------------------------------------------
// Validation

fn validate(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    time: Time,
) -> Result<Problem> {
    let n = a.nrows();
    if !a.is_square() || n == 0 {
        return Err(ControlError::Dimension(format!(
            "A is {}x{}, must be square and non-empty",
            a.nrows(),
            a.ncols()
        )));
    }
    let m = b.ncols();
    if b.nrows() != n || m == 0 {
        return Err(ControlError::Dimension(format!(
            "B is {}x{}, A is {n}x{n}: B needs {n} rows and at least one column",
            b.nrows(),
            b.ncols()
        )));
    }
    if q.shape() != (n, n) {
        return Err(ControlError::Dimension(format!(
            "Q is {}x{}, expected {n}x{n}",
            q.nrows(),
            q.ncols()
        )));
    }
    if r.shape() != (m, m) {
        return Err(ControlError::Dimension(format!(
            "R is {}x{}, expected {m}x{m}",
            r.nrows(),
            r.ncols()
        )));
    }
    check_finite(a, "A")?;
    check_finite(b, "B")?;
    check_finite(q, "Q")?;
    check_finite(r, "R")?;

    let q = symmetrized(q).ok_or(ControlError::QNotPositiveSemidefinite)?;
    let q_eig = q.symmetric_eigenvalues();
    let q_max = q_eig.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
    if q_eig.iter().any(|&v| v < -SYMMETRY_TOL * q_max) {
        return Err(ControlError::QNotPositiveSemidefinite);
    }

    let r = symmetrized(r).ok_or(ControlError::RNotPositiveDefinite)?;
    let r_eig = r.symmetric_eigenvalues();
    let r_max = r_eig.max();
    let r_min = r_eig.min();
    if !(r_max > 0.0 && r_min > m as f64 * f64::EPSILON * r_max) {
        return Err(ControlError::RNotPositiveDefinite);
    }
    let l = r
        .clone()
        .cholesky()
        .ok_or(ControlError::RNotPositiveDefinite)?
        .l();
    let bt = l
        .solve_lower_triangular(&b.transpose())
        .ok_or(ControlError::RNotPositiveDefinite)?
        .transpose();
    let g = &bt * bt.transpose();

    check_modes(a, b, &q, time)?;

    Ok(Problem {
        a: a.clone(),
        b: b.clone(),
        q,
        r,
        g,
    })
}

/// (M + Mᵀ)/2 if M is symmetric to within SYMMETRY_TOL (relative), else None.
fn symmetrized(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let mt = m.transpose();
    if (m - &mt).norm() > SYMMETRY_TOL * m.norm() {
        return None;
    }
    Some((m + mt) * 0.5)
}

/// PBH tests on every mode of A that is not strictly stable: stabilizability through
/// rank [A − λI, B] = n and detectability through rank [A − λI; C] = n, C = Q^½ (same
/// null space as Q, but on the scale of A rather than of A²). Each column of B and the
/// whole of C are normalized to ‖A‖ first: input and output scaling change neither
/// property, and it keeps a weakly actuated but controllable mode (B entries of 1e−6,
/// say) from being declared uncontrollable by a tolerance relative to A.
fn check_modes(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, time: Time) -> Result<()> {
    let n = a.nrows();
    let a_norm = a.norm();
    let lambdas = eigenvalues(a)?;
    let unstable: Vec<Complex64> = lambdas
        .into_iter()
        .filter(|l| match time {
            Time::Continuous => l.re >= -MARGIN_TOL * a_norm,
            Time::Discrete => l.norm() >= 1.0 - MARGIN_TOL,
        })
        .collect();
    if unstable.is_empty() {
        return Ok(());
    }

    let mut b_scaled = b.clone();
    let b_scale = if a_norm > 0.0 { a_norm } else { 1.0 };
    for mut col in b_scaled.column_iter_mut() {
        let c = col.norm();
        if c > 0.0 {
            col *= b_scale / c;
        }
    }
    let eig = q.clone().symmetric_eigen();
    let sqrt_vals = eig.eigenvalues.map(|v| v.max(0.0).sqrt());
    let mut c =
        &eig.eigenvectors * DMatrix::from_diagonal(&sqrt_vals) * eig.eigenvectors.transpose();
    let c_norm = c.norm();
    if c_norm > 0.0 {
        c *= b_scale / c_norm;
    }

    let ac = a.map(|v| Complex64::new(v, 0.0));
    let bc = b_scaled.map(|v| Complex64::new(v, 0.0));
    let cc = c.map(|v| Complex64::new(v, 0.0));
    let scale = b_scale.max(unstable.iter().map(|l| l.norm()).fold(0.0, f64::max));
    for &lambda in &unstable {
        let shifted = &ac - DMatrix::<Complex64>::identity(n, n) * lambda;
        let mut ctrb = DMatrix::<Complex64>::zeros(n, n + b.ncols());
        ctrb.view_mut((0, 0), (n, n)).copy_from(&shifted);
        ctrb.view_mut((0, n), (n, b.ncols())).copy_from(&bc);
        if min_singular_value(ctrb) <= PBH_TOL * scale {
            return Err(ControlError::NotStabilizable(format!(
                "the mode at λ = {lambda:.6} is uncontrollable"
            )));
        }
        let mut obsv = DMatrix::<Complex64>::zeros(2 * n, n);
        obsv.view_mut((0, 0), (n, n)).copy_from(&shifted);
        obsv.view_mut((n, 0), (n, n)).copy_from(&cc);
        if min_singular_value(obsv) <= PBH_TOL * scale {
            return Err(ControlError::NotDetectable(format!(
                "the mode at λ = {lambda:.6} is not seen by Q"
            )));
        }
    }
    Ok(())
}

/// The smallest of the min(rows, cols) singular values.
fn min_singular_value(m: DMatrix<Complex64>) -> f64 {
    m.svd(false, false)
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Eigenvalues by a bounded real Schur iteration: nalgebra's unbounded one can spin forever.
fn eigenvalues(m: &DMatrix<f64>) -> Result<Vec<Complex64>> {
    let n = m.nrows();
    let schur = Schur::try_new(m.clone(), f64::EPSILON, 1000 * n.max(1)).ok_or_else(|| {
        ControlError::NoConvergence(
            "the Schur iteration for the eigenvalues did not converge".into(),
        )
    })?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

// ---------------------------------------------------------------------------------------
// Solver

fn solve(p: &Problem, time: Time) -> Result<Riccati> {
    let (e0, g0, h0) = match time {
        Time::Continuous => cayley(p)?,
        Time::Discrete => (p.a.clone(), p.g.clone(), p.q.clone()),
    };
    let mut x = sda(e0, g0, h0)?;
    let mut res = residual(p, &x, time);
    // Newton polish: each step is the exact Newton step on the residual, kept only if it
    // helps (a nearly singular Lyapunov operator could make it worse).
    for _ in 0..MAX_NEWTON_STEPS {
        if res.1 <= 16.0 * f64::EPSILON {
            break;
        }
        let Some(step) = newton_step(p, &x, &res.0, time) else {
            break;
        };
        let x_new = sym(&(&x + step));
        if !x_new.iter().all(|v| v.is_finite()) {
            break;
        }
        let res_new = residual(p, &x_new, time);
        if res_new.1 < res.1 {
            x = x_new;
            res = res_new;
        } else {
            break;
        }
    }
    // residual() maps NaN to infinity, so this also rejects a non-finite X.
    if res.1 > RESIDUAL_TOL {
        return Err(ControlError::Residual {
            residual: res.1,
            tolerance: RESIDUAL_TOL,
        });
    }

    let a_cl = closed_loop(p, &x, time)?;
    let poles = eigenvalues(&a_cl)?;
    let stable = match time {
        Time::Continuous => poles.iter().all(|l| l.re < 0.0),
        Time::Discrete => poles.iter().all(|l| l.norm() < 1.0),
    };
    if !stable {
        return Err(ControlError::NoConvergence(format!(
            "the solution does not stabilize the closed loop (poles {poles:.4?})"
        )));
    }
    let x_eig = x.symmetric_eigenvalues();
    let x_max = x_eig.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
    if x_eig.min() < -RESIDUAL_TOL * x_max.max(f64::MIN_POSITIVE) {
        return Err(ControlError::NoConvergence(format!(
            "the solution is not positive semidefinite (smallest eigenvalue {:e})",
            x_eig.min()
        )));
    }
    Ok(Riccati { x, residual: res.1 })
}

/// Cayley transform of the CARE into the SDA's symplectic form (SSF-1).
///
/// With Hamiltonian H = [A −G; −Q −Aᵀ] and a shift γ > 0, (H + γI)(H − γI)⁻¹ maps the
/// stable closed-loop poles t to (t + γ)/(t − γ) inside the unit disk; bringing that
/// pencil to the form [E 0; −H₀ I] − λ[I G₀; 0 Eᵀ] gives, with A_γ = A − γI and
/// W_γ = A_γᵀ + Q A_γ⁻¹ G:
///     E₀ = I + 2γ W_γ⁻ᵀ,   G₀ = 2γ A_γ⁻¹ G W_γ⁻¹,   H₀ = 2γ W_γ⁻¹ Q A_γ⁻¹.
///
/// The shift. Doubling needs about log₂(log ε / log ρ) steps, ρ the largest transformed
/// pole magnitude, and a pole t maps near the unit circle both when |t| ≪ γ and when
/// |t| ≫ γ. So γ should sit in the middle of the closed-loop pole magnitudes, on a log
/// scale. Their geometric mean is known before solving: the Hamiltonian's eigenvalues are
/// ±t, so |det H|^{1/2n} = (Π|tᵢ|)^{1/n}, one LU away. (A shift from ‖H‖ instead is
/// far too large for the Balboa, whose ‖H‖ of 4e2–2e4 is set by B²/R while its poles
/// have magnitudes 3–12: they map to within 10⁻³ of −1, and doubling takes 12–16 steps
/// instead of 6 and ends with a residual 2–120 times larger, digits lost to the
/// cancellation in E₀ ≈ −I.) γ must also keep A_γ and W_γ (which
/// is singular exactly when γ is an eigenvalue of H) well conditioned, so a few nearby
/// multiples are tried when the first choice is close to an eigenvalue.
fn cayley(p: &Problem) -> Result<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
    let n = p.a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut ham = DMatrix::<f64>::zeros(2 * n, 2 * n);
    ham.view_mut((0, 0), (n, n)).copy_from(&p.a);
    ham.view_mut((0, n), (n, n)).copy_from(&(-&p.g));
    ham.view_mut((n, 0), (n, n)).copy_from(&(-&p.q));
    ham.view_mut((n, n), (n, n)).copy_from(&(-p.a.transpose()));
    let ham_norm = ham.norm();
    let lu = ham.lu();
    let log_det: f64 = lu.u().diagonal().iter().map(|d| d.abs().ln()).sum();
    let mut gamma0 = (log_det / (2 * n) as f64).exp();
    if !(gamma0.is_finite() && gamma0 > 0.0) {
        gamma0 = ham_norm.max(1.0);
    }

    const FACTORS: [f64; 7] = [1.0, 2.0, 0.5, 4.0, 0.25, 8.0, 0.125];
    const GOOD_RCOND: f64 = 1e-8;
    let mut best: Option<(f64, DMatrix<f64>, DMatrix<f64>, f64)> = None;
    for f in FACTORS {
        let gamma = gamma0 * f;
        let a_g = &p.a - &id * gamma;
        let Some(a_g_inv) = a_g.clone().try_inverse() else {
            continue;
        };
        let w = a_g.transpose() + &p.q * (&a_g_inv * &p.g);
        let Some(w_inv) = w.clone().try_inverse() else {
            continue;
        };
        let rcond = (1.0 / (norm1(&a_g) * norm1(&a_g_inv))).min(1.0 / (norm1(&w) * norm1(&w_inv)));
        if !rcond.is_finite() {
            continue;
        }
        if best.as_ref().is_none_or(|b| rcond > b.0) {
            best = Some((rcond, a_g_inv, w_inv, gamma));
        }
        if rcond >= GOOD_RCOND {
            break;
        }
    }
    let (_, a_g_inv, w_inv, gamma) = best.ok_or_else(|| {
        ControlError::NoConvergence("no usable Cayley shift: A − γI or W_γ singular".into())
    })?;
    let two_g = 2.0 * gamma;
    let e0 = &id + w_inv.transpose() * two_g;
    let g0 = sym(&(&a_g_inv * &p.g * &w_inv * two_g));
    let h0 = sym(&(&w_inv * &p.q * &a_g_inv * two_g));
    Ok((e0, g0, h0))
}

/// The doubling iteration on [E 0; −H I] − λ[I G; 0 Eᵀ]: H → X, E → 0 quadratically.
fn sda(mut e: DMatrix<f64>, mut g: DMatrix<f64>, mut h: DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = e.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    for _ in 0..MAX_DOUBLINGS {
        // I + GH is nonsingular for PSD G, H: its eigenvalues are 1 + eig(GH) ≥ 1.
        let lu = (&id + &g * &h).lu();
        let (Some(v_e), Some(v_g)) = (lu.solve(&e), lu.solve(&g)) else {
            return Err(ControlError::NoConvergence(
                "doubling: I + GH became singular".into(),
            ));
        };
        let h_next = sym(&(&h + e.transpose() * &h * &v_e));
        let g_next = sym(&(&g + &e * v_g * e.transpose()));
        let e_next = &e * v_e;
        if !h_next.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NoConvergence(
                "doubling diverged (a mode too close to the stability boundary?)".into(),
            ));
        }
        let change = (&h_next - &h).norm();
        h = h_next;
        g = g_next;
        e = e_next;
        // Quadratic convergence: a change of 1e−13 leaves an error far below round-off.
        if change <= 1e-13 * h.norm() {
            return Ok(h);
        }
    }
    // Not converged to round-off; the Newton polish and the residual check decide.
    Ok(h)
}

/// Residual matrix and relative residual (see [`Riccati::residual`]).
fn residual(p: &Problem, x: &DMatrix<f64>, time: Time) -> (DMatrix<f64>, f64) {
    let (res, scale) = match time {
        Time::Continuous => {
            let atx = p.a.transpose() * x;
            let xgx = x * &p.g * x;
            let res = &atx + atx.transpose() - &xgx + &p.q;
            (res, p.q.norm() + 2.0 * atx.norm() + xgx.norm())
        }
        Time::Discrete => {
            let xa = x * &p.a;
            let atxa = p.a.transpose() * &xa;
            let btxa = p.b.transpose() * &xa;
            let s = &p.r + p.b.transpose() * x * &p.b;
            let t = match s.cholesky() {
                Some(c) => btxa.transpose() * c.solve(&btxa),
                None => return (x.clone(), f64::INFINITY),
            };
            let res = &atxa - x - &t + &p.q;
            (res, p.q.norm() + x.norm() + atxa.norm() + t.norm())
        }
    };
    let rel = if scale > 0.0 {
        res.norm() / scale
    } else {
        res.norm()
    };
    (sym(&res), if rel.is_finite() { rel } else { f64::INFINITY })
}

fn closed_loop(p: &Problem, x: &DMatrix<f64>, time: Time) -> Result<DMatrix<f64>> {
    Ok(match time {
        Time::Continuous => &p.a - &p.g * x,
        Time::Discrete => &p.a - &p.b * discrete_gain(p, x)?,
    })
}

/// Newton correction Δ with Res(X + Δ) = O(‖Δ‖²): Kleinman's Lyapunov equation
/// A_cᵀΔ + ΔA_c = −Res(X), A_c = A − GX; Hewer's Stein equation A_cᵀΔA_c − Δ = −Res(X),
/// A_c = A − BK.
fn newton_step(
    p: &Problem,
    x: &DMatrix<f64>,
    res: &DMatrix<f64>,
    time: Time,
) -> Option<DMatrix<f64>> {
    let a_cl = closed_loop(p, x, time).ok()?;
    solve_lyapunov_like(&a_cl, &(-res), time)
}

/// Bartels–Stewart on a real Schur form F = U T Uᵀ for FᵀY + YF = C (continuous) or
/// FᵀYF − Y = C (discrete). Any quasi-triangular T will do: no ordering is needed.
fn solve_lyapunov_like(f: &DMatrix<f64>, c: &DMatrix<f64>, time: Time) -> Option<DMatrix<f64>> {
    let n = f.nrows();
    let (u, t) = Schur::try_new(f.clone(), f64::EPSILON, 1000 * n.max(1))?.unpack();
    let ct = u.transpose() * c * &u;
    // Diagonal blocks of T: 1×1, or 2×2 for a complex pair.
    let mut blocks = Vec::new();
    let mut i = 0;
    while i < n {
        let size = if i + 1 < n && t[(i + 1, i)] != 0.0 {
            2
        } else {
            1
        };
        blocks.push((i, size));
        i += size;
    }
    let mut y = DMatrix::<f64>::zeros(n, n);
    // Rows of Y·T already final (discrete case), block row by block row.
    let mut yt = DMatrix::<f64>::zeros(n, n);
    for &(ri, pi) in &blocks {
        let t_ii = t.view((ri, ri), (pi, pi)).into_owned();
        for &(cj, qj) in &blocks {
            let t_jj = t.view((cj, cj), (qj, qj)).into_owned();
            let mut rhs = ct.view((ri, cj), (pi, qj)).into_owned();
            let coef = match time {
                Time::Continuous => {
                    // T_iiᵀY_ij + Y_ijT_jj = C_ij − Σ_{k<i} T_kiᵀY_kj − Σ_{l<j} Y_ilT_lj
                    if ri > 0 {
                        rhs -= t.view((0, ri), (ri, pi)).transpose() * y.view((0, cj), (ri, qj));
                    }
                    if cj > 0 {
                        rhs -= y.view((ri, 0), (pi, cj)) * t.view((0, cj), (cj, qj));
                    }
                    DMatrix::<f64>::identity(qj, qj).kronecker(&t_ii.transpose())
                        + t_jj
                            .transpose()
                            .kronecker(&DMatrix::<f64>::identity(pi, pi))
                }
                Time::Discrete => {
                    // T_iiᵀY_ijT_jj − Y_ij = C_ij − Σ_{k<i} T_kiᵀ(YT)_kj − T_iiᵀ Σ_{l<j} Y_ilT_lj
                    if ri > 0 {
                        rhs -= t.view((0, ri), (ri, pi)).transpose() * yt.view((0, cj), (ri, qj));
                    }
                    if cj > 0 {
                        rhs -= t_ii.transpose()
                            * (y.view((ri, 0), (pi, cj)) * t.view((0, cj), (cj, qj)));
                    }
                    t_jj.transpose().kronecker(&t_ii.transpose())
                        - DMatrix::<f64>::identity(pi * qj, pi * qj)
                }
            };
            let rhs_vec = DMatrix::from_column_slice(pi * qj, 1, rhs.as_slice());
            let z = coef.full_piv_lu().solve(&rhs_vec)?;
            y.view_mut((ri, cj), (pi, qj))
                .copy_from(&DMatrix::from_column_slice(pi, qj, z.as_slice()));
        }
        if time == Time::Discrete {
            let row = y.view((ri, 0), (pi, n)) * &t;
            yt.view_mut((ri, 0), (pi, n)).copy_from(&row);
        }
    }
    let sol = sym(&(&u * y * u.transpose()));
    sol.iter().all(|v| v.is_finite()).then_some(sol)
}

fn sym(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

fn norm1(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DT_S;
    use crate::c2d::c2d;
    use crate::model::{BalboaParams, balboa_reference};

    fn mat(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(rows, cols, v)
    }

    fn rel_err(x: &DMatrix<f64>, want: &DMatrix<f64>) -> f64 {
        (x - want).norm() / want.norm()
    }

    /// Independent CARE solver: the Hamiltonian matrix sign function (Newton iteration with
    /// determinant scaling), then X from the stable invariant subspace by least squares.
    fn care_by_sign_function(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> DMatrix<f64> {
        let n = a.nrows();
        let g = b * r.clone().try_inverse().unwrap() * b.transpose();
        let mut z = DMatrix::<f64>::zeros(2 * n, 2 * n);
        z.view_mut((0, 0), (n, n)).copy_from(a);
        z.view_mut((0, n), (n, n)).copy_from(&(-&g));
        z.view_mut((n, 0), (n, n)).copy_from(&(-q));
        z.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
        for _ in 0..100 {
            let c = z.determinant().abs().powf(-1.0 / (2 * n) as f64);
            let zi = z.clone().try_inverse().unwrap();
            let next = (&z * c + zi / c) * 0.5;
            let change = (&next - &z).norm() / next.norm();
            z = next;
            if change < 1e-13 {
                break;
            }
        }
        let id = DMatrix::<f64>::identity(n, n);
        let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
        lhs.view_mut((0, 0), (n, n))
            .copy_from(&z.view((0, n), (n, n)));
        lhs.view_mut((n, 0), (n, n))
            .copy_from(&(z.view((n, n), (n, n)) + &id));
        let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
        rhs.view_mut((0, 0), (n, n))
            .copy_from(&(-(z.view((0, 0), (n, n)) + &id)));
        rhs.view_mut((n, 0), (n, n))
            .copy_from(&(-z.view((n, 0), (n, n))));
        let x = lhs.svd(true, true).solve(&rhs, 0.0).unwrap();
        (&x + x.transpose()) * 0.5
    }

    /// Independent DARE solver: the Riccati difference equation run to its fixed point.
    fn dare_by_iteration(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> DMatrix<f64> {
        let mut x = q.clone();
        for _ in 0..200_000 {
            let btxa = b.transpose() * &x * a;
            let s = r + b.transpose() * &x * b;
            let next = q + a.transpose() * &x * a - btxa.transpose() * s.lu().solve(&btxa).unwrap();
            let next = (&next + next.transpose()) * 0.5;
            let change = (&next - &x).norm() / next.norm();
            x = next;
            if change < 1e-15 {
                break;
            }
        }
        x
    }

    fn balboa_q() -> DMatrix<f64> {
        let mut q = DMatrix::zeros(4, 4);
        q[(0, 0)] = 1.0;
        q
    }

    /// Half a unit of the last printed digit of a table entry such as "-0.062".
    fn half_unit(printed: &str) -> f64 {
        let decimals = printed.split('.').nth(1).map_or(0, str::len);
        0.5 * 10f64.powi(-(decimals as i32))
    }

    // The reference work's table of LQR gains for cost factor R = 2, 4, 8, 16.
    const PRINTED_GAINS: [(f64, [&str; 4]); 4] = [
        (2.0, ["-0.5", "-7.1", "-0.16", "-0.63"]),
        (4.0, ["-0.25", "-5.3", "-0.091", "-0.46"]),
        (8.0, ["-0.13", "-4.2", "-0.055", "-0.36"]),
        (16.0, ["-0.062", "-3.5", "-0.035", "-0.3"]),
    ];

    /// Whether every gain rounds to its printed figure. Two entries (1/8 → "-0.13" and
    /// 1/16 → "-0.062") are exact ties, so the half unit is allowed a hair of round-off.
    fn matches_printed(k: &DMatrix<f64>, printed: &[&str; 4]) -> bool {
        printed.iter().enumerate().all(|(j, p)| {
            let want: f64 = p.parse().unwrap();
            (k[(0, j)] - want).abs() <= half_unit(p) * (1.0 + 1e-9)
        })
    }

    #[test]
    fn the_reference_gains_are_reproduced_to_the_printed_digits() {
        let sys = balboa_reference();
        for (cost, printed) in PRINTED_GAINS {
            let l = lqr_cost_factor(&sys, cost).unwrap();
            assert!(matches_printed(&l.k, &printed), "R = {cost}: K = {}", l.k);
            assert!(l.residual <= 1e-12, "R = {cost}: residual {:e}", l.residual);
            // With Q = diag(1, 0, 0, 0) on a wheel-angle integrator chain, |K₁| = √(q/r) = 1/R.
            assert!((l.k[(0, 0)] + 1.0 / cost).abs() < 1e-10, "{}", l.k[(0, 0)]);
            assert!(l.poles.iter().all(|p| p.re < 0.0), "{:?}", l.poles);
        }
    }

    #[test]
    fn the_physical_parameter_model_gives_the_printed_gains_too() {
        let sys = BalboaParams::default().model();
        for (cost, printed) in PRINTED_GAINS {
            let l = lqr_cost_factor(&sys, cost).unwrap();
            assert!(matches_printed(&l.k, &printed), "R = {cost}: K = {}", l.k);
            // The closest call: K₂ = −5.2501 at R = 4, printed −5.3.
            assert!(l.residual <= 1e-12, "R = {cost}: residual {:e}", l.residual);
        }
    }

    #[test]
    fn balboa_care_agrees_with_the_sign_function_solution() {
        let sys = balboa_reference();
        for cost in [2.0, 16.0] {
            let r = DMatrix::identity(1, 1) * (cost * cost);
            let sol = care(&sys.a, &sys.b, &balboa_q(), &r).unwrap();
            assert!(sol.residual <= 1e-12, "{:e}", sol.residual);
            let x_sign = care_by_sign_function(&sys.a, &sys.b, &balboa_q(), &r);
            assert!(
                rel_err(&sol.x, &x_sign) < 1e-10,
                "{}",
                rel_err(&sol.x, &x_sign)
            );
            let l = lqr(&sys.a, &sys.b, &balboa_q(), &r).unwrap();
            assert_eq!(l.x, sol.x);
            let want_k = r.clone().try_inverse().unwrap() * sys.b.transpose() * &sol.x;
            assert!(rel_err(&l.k, &want_k) < 1e-14);
        }
    }

    #[test]
    fn balboa_dare_at_10_ms_agrees_with_the_riccati_difference_iteration() {
        let dsys = c2d(&balboa_reference(), DT_S).unwrap();
        for cost in [2.0, 4.0, 8.0, 16.0] {
            let l = dlqr_cost_factor(&dsys, cost).unwrap();
            assert!(l.residual <= 1e-12, "R = {cost}: residual {:e}", l.residual);
            let (q, r) = cost_factor_weights(4, 1, cost).unwrap();
            let x_iter = dare_by_iteration(&dsys.a, &dsys.b, &q, &r);
            assert!(rel_err(&l.x, &x_iter) < 1e-10, "{}", rel_err(&l.x, &x_iter));
            let s = &r + dsys.b.transpose() * &l.x * &dsys.b;
            let want_k = s.try_inverse().unwrap() * dsys.b.transpose() * &l.x * &dsys.a;
            assert!(rel_err(&l.k, &want_k) < 1e-13);
            assert!(l.poles.iter().all(|p| p.norm() < 1.0), "{:?}", l.poles);
            let rho = dsys.spectral_radius(&l.k).unwrap();
            assert!((rho - l.poles.iter().map(|p| p.norm()).fold(0.0, f64::max)).abs() < 1e-12);
        }
    }

    #[test]
    fn dlqr_tends_to_lqr_as_the_period_shrinks() {
        // Same Q and R on the sampled model weigh the sampled cost, ≈ (1/Δt)·∫: only the
        // ratio matters, so the gains agree to O(Δt). At 10 ms the gap is about 18 %.
        let sys = balboa_reference();
        let k_cont = lqr_cost_factor(&sys, 4.0).unwrap().k;
        let gap = |dt: f64| {
            let k = dlqr_cost_factor(&c2d(&sys, dt).unwrap(), 4.0).unwrap().k;
            rel_err(&k, &k_cont)
        };
        let (g1, g2, g3) = (gap(1e-2), gap(1e-3), gap(1e-4));
        assert!(g1 > 0.05 && g1 < 0.3, "{g1}");
        assert!(g2 < g1 / 5.0 && g3 < g2 / 5.0, "{g1} {g2} {g3}");
        assert!(g3 < 5e-3, "{g3}");
    }

    #[test]
    fn scalar_riccati_equations_match_their_closed_forms() {
        // CARE 2aX − b²X²/r + q = 0 → X = r(a + √(a² + b²q/r))/b².
        for (a, b, q, r) in [
            (1.0, 1.0, 1.0, 1.0),
            (-3.0, 0.2, 5.0, 0.1),
            (40.0, 2.0, 0.5, 3.0),
        ] {
            let sol = care(
                &mat(1, 1, &[a]),
                &mat(1, 1, &[b]),
                &mat(1, 1, &[q]),
                &mat(1, 1, &[r]),
            );
            let x = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            let got = sol.unwrap().x[(0, 0)];
            assert!((got - x).abs() <= 1e-13 * x.abs(), "{got} vs {x}");
        }
        // A stable mode with no weight needs no feedback: X = 0 exactly.
        let sol = care(
            &mat(1, 1, &[-2.0]),
            &mat(1, 1, &[1.0]),
            &mat(1, 1, &[0.0]),
            &mat(1, 1, &[1.0]),
        );
        assert_eq!(sol.unwrap().x[(0, 0)], 0.0);
        // DARE: b²X² + (r − a²r − qb²)X − qr = 0, positive root.
        for (a, b, q, r) in [
            (1.2, 1.0, 1.0, 1.0),
            (0.5, 0.3, 2.0, 0.1),
            (-3.0, 1.0, 0.5, 1.0),
        ] {
            let sol = dare(
                &mat(1, 1, &[a]),
                &mat(1, 1, &[b]),
                &mat(1, 1, &[q]),
                &mat(1, 1, &[r]),
            );
            let c1 = r - a * a * r - q * b * b;
            let x = (-c1 + (c1 * c1 + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
            let got = sol.unwrap().x[(0, 0)];
            assert!((got - x).abs() <= 1e-13 * x.abs(), "{got} vs {x}");
        }
    }

    // Benner, Laub & Mehrmann, "A collection of benchmark examples for the numerical
    // solution of algebraic Riccati equations I: continuous-time case" (SPC 95_23, 1995),
    // CAREX numbering of their carex.m.

    #[test]
    fn carex_2_closed_form() {
        let a = mat(2, 2, &[4.0, 3.0, -4.5, -3.5]);
        let b = mat(2, 1, &[1.0, -1.0]);
        let q = mat(2, 2, &[9.0, 6.0, 6.0, 4.0]);
        let sol = care(&a, &b, &q, &mat(1, 1, &[1.0])).unwrap();
        let want = &q * (1.0 + 2f64.sqrt());
        assert!(rel_err(&sol.x, &want) < 1e-12, "{}", sol.x);
        assert!(sol.residual < 1e-12, "{:e}", sol.residual);
    }

    #[test]
    fn carex_3_as_printed_has_an_indefinite_q() {
        // The rounded Q of CAREX 3 has an eigenvalue of −5.1e−4: an LQR weight must be PSD.
        #[rustfmt::skip]
        let a = mat(4, 4, &[
            0.0,    1.0,     0.0,   0.0,
            0.0,   -1.89,    0.39, -5.53,
            0.0,   -0.034,  -2.98,  2.43,
            0.034, -0.0011, -0.99, -0.21,
        ]);
        let b = mat(4, 2, &[0.0, 0.0, 0.36, -1.6, -0.95, -0.032, 0.03, 0.0]);
        #[rustfmt::skip]
        let q = mat(4, 4, &[
            2.313, 2.727, 0.688, 0.023,
            2.727, 4.271, 1.148, 0.323,
            0.688, 1.148, 0.313, 0.102,
            0.023, 0.323, 0.102, 0.083,
        ]);
        let r = DMatrix::identity(2, 2);
        assert_eq!(
            care(&a, &b, &q, &r),
            Err(ControlError::QNotPositiveSemidefinite)
        );
    }

    #[test]
    fn carex_5_nine_states_three_inputs_agrees_with_the_sign_function() {
        #[rustfmt::skip]
        let a = mat(9, 9, &[
            -4.019, 5.12, 0.0, 0.0, -2.082, 0.0, 0.0, 0.0, 0.87,
            -0.346, 0.986, 0.0, 0.0, -2.34, 0.0, 0.0, 0.0, 0.97,
            -7.909, 15.407, -4.069, 0.0, -6.45, 0.0, 0.0, 0.0, 2.68,
            -21.816, 35.606, -0.339, -3.87, -17.8, 0.0, 0.0, 0.0, 7.39,
            -60.196, 98.188, -7.907, 0.34, -53.008, 0.0, 0.0, 0.0, 20.4,
            0.0, 0.0, 0.0, 0.0, 94.0, -147.2, 0.0, 53.2, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 94.0, -147.2, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 12.8, 0.0, -31.6, 0.0,
            0.0, 0.0, 0.0, 0.0, 12.8, 0.0, 0.0, 18.8, -31.6,
        ]);
        #[rustfmt::skip]
        let b = mat(3, 9, &[
            0.010, 0.003, 0.009, 0.024, 0.068, 0.0, 0.0, 0.0, 0.0,
            -0.011, -0.021, -0.059, -0.162, -0.445, 0.0, 0.0, 0.0, 0.0,
            -0.151, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ])
        .transpose();
        let q = DMatrix::identity(9, 9);
        let r = DMatrix::identity(3, 3);
        let l = lqr(&a, &b, &q, &r).unwrap();
        assert!(l.residual < 1e-12, "{:e}", l.residual);
        let x_sign = care_by_sign_function(&a, &b, &q, &r);
        assert!(rel_err(&l.x, &x_sign) < 1e-10, "{}", rel_err(&l.x, &x_sign));
        assert_eq!(l.k.shape(), (3, 9));
        assert!(l.poles.iter().all(|p| p.re < 0.0));
    }

    #[test]
    fn carex_7_nearly_uncontrollable_unstable_mode() {
        // B = [ε; 0] barely reaches the unstable mode: X₁₁ ≈ 2/ε² = 2e12 next to X₂₂ ≈ ¼.
        let eps = 1e-6;
        let a = mat(2, 2, &[1.0, 0.0, 0.0, -2.0]);
        let b = mat(2, 1, &[eps, 0.0]);
        let q = mat(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        let sol = care(&a, &b, &q, &mat(1, 1, &[1.0])).unwrap();
        let dd = eps * eps;
        let s = (1.0 + dd).sqrt();
        let s2 = 2.0 + s;
        let want = mat(
            2,
            2,
            &[
                (1.0 + s) / dd,
                1.0 / s2,
                1.0 / s2,
                (1.0 - dd / (s2 * s2)) / 4.0,
            ],
        );
        for (got, w) in sol.x.iter().zip(want.iter()) {
            assert!((got - w).abs() <= 1e-9 * w.abs(), "{} vs {}", sol.x, want);
        }
        assert!(sol.residual < 1e-9, "{:e}", sol.residual);
    }

    #[test]
    fn carex_9_badly_scaled() {
        // A = [0 d; 0 0], d = 1e6: X = [s/d 1; 1 s], s = √(1 + 2d); entries span 1e6.
        let d = 1e6;
        let a = mat(2, 2, &[0.0, d, 0.0, 0.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let sol = care(&a, &b, &DMatrix::identity(2, 2), &mat(1, 1, &[1.0])).unwrap();
        let s = (1.0 + 2.0 * d).sqrt();
        let want = mat(2, 2, &[s / d, 1.0, 1.0, s]);
        for (got, w) in sol.x.iter().zip(want.iter()) {
            assert!((got - w).abs() <= 1e-9 * w.abs(), "{} vs {}", sol.x, want);
        }
        assert!(sol.residual < 1e-9, "{:e}", sol.residual);
    }

    fn carex_12(d: f64) -> (DMatrix<f64>, Result<Riccati>) {
        // A = d·U diag(1,2,3) U, G = I/d, Q = U diag(1/d, 1, d) U, U = I − ⅔·11ᵀ.
        let u = DMatrix::<f64>::identity(3, 3) - DMatrix::from_element(3, 3, 2.0 / 3.0);
        let diag = |v: [f64; 3]| DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&v));
        let a = &u * diag([1.0, 2.0, 3.0]) * &u * d;
        let q = &u * diag([1.0 / d, 1.0, d]) * &u;
        let q = (&q + q.transpose()) * 0.5;
        let b = DMatrix::identity(3, 3);
        let r = DMatrix::identity(3, 3) * d;
        let dd = d * d;
        let want =
            &u * diag([
                dd + (1.0 + dd * dd).sqrt(),
                2.0 * dd + (d + 4.0 * dd * dd).sqrt(),
                3.0 * dd + d * (1.0 + 9.0 * dd).sqrt(),
            ]) * &u;
        (want, care(&a, &b, &q, &r))
    }

    #[test]
    fn carex_12_badly_scaled_multi_input() {
        // d = 1e4: A ~ 1e4, Q's eigenvalues from 1e−4 to 1e4, X ~ 1e8.
        let (want, sol) = carex_12(1e4);
        let sol = sol.unwrap();
        assert!(rel_err(&sol.x, &want) < 1e-10, "{}", rel_err(&sol.x, &want));
        assert!(sol.residual < 1e-12, "{:e}", sol.residual);
        // At the collection's default d = 1e6 (Q spanning 1e12) the doubling loses the
        // weakly weighted unstable mode to round-off and Newton cannot recover it: the
        // solver must say so rather than return a wrong X.
        let (_, sol) = carex_12(1e6);
        assert!(
            matches!(
                sol,
                Err(ControlError::Residual { .. } | ControlError::NoConvergence(_))
            ),
            "{sol:?}"
        );
    }

    #[test]
    fn carex_14_lightly_damped_oscillators() {
        // Two oscillators at ±i with damping ∓1e−6 and one input: nearly uncontrollable,
        // and the Hamiltonian has eigenvalues 5e−13 from the imaginary axis, so X is
        // determined by the data only to ~1e−4 (published solutions with residuals at
        // round-off differ by 1e−3). Check what is well determined: the residual, and the
        // closed loop equal to the stable half of the Hamiltonian spectrum.
        let e = 1e-6;
        #[rustfmt::skip]
        let a = mat(4, 4, &[
            -e, 1.0, 0.0, 0.0,
            -1.0, -e, 0.0, 0.0,
            0.0, 0.0, e, 1.0,
            0.0, 0.0, -1.0, e,
        ]);
        let b = DMatrix::from_element(4, 1, 1.0);
        let q = DMatrix::from_element(4, 4, 1.0);
        let r = mat(1, 1, &[1.0]);
        let l = lqr(&a, &b, &q, &r).unwrap();
        assert!(l.residual < 1e-12, "{:e}", l.residual);
        let g = &b * b.transpose();
        let mut ham = DMatrix::<f64>::zeros(8, 8);
        ham.view_mut((0, 0), (4, 4)).copy_from(&a);
        ham.view_mut((0, 4), (4, 4)).copy_from(&(-&g));
        ham.view_mut((4, 0), (4, 4)).copy_from(&(-&q));
        ham.view_mut((4, 4), (4, 4)).copy_from(&(-a.transpose()));
        let stable_half = sorted_poles(
            eigenvalues(&ham)
                .unwrap()
                .into_iter()
                .filter(|z| z.re < 0.0),
        );
        assert_eq!(stable_half.len(), 4);
        for (p, h) in l.poles.iter().zip(&stable_half) {
            assert!((p - h).norm() < 1e-12, "{:?} vs {stable_half:?}", l.poles);
            assert!(p.re < 0.0);
        }
        assert!(l.poles[2].re > -1e-12, "{:?}", l.poles);
        let x_sign = care_by_sign_function(&a, &b, &q, &r);
        assert!(rel_err(&l.x, &x_sign) < 1e-3, "{}", rel_err(&l.x, &x_sign));
    }

    #[test]
    fn carex_19_lightly_damped_spring_chain() {
        // Chain of l = 10 masses (μ = 4) and springs (κ = 1), free ends (a rigid-body
        // mode at 0), forced at both ends (m = 2); damping δ cut from 4 to 0.01.
        let (l, mu, kappa, delta) = (10usize, 4.0, 1.0, 0.01);
        let n = 2 * l;
        let mut a = DMatrix::<f64>::zeros(n, n);
        for i in 0..l {
            a[(i, l + i)] = 1.0;
            let deg = if i == 0 || i == l - 1 { 1.0 } else { 2.0 };
            a[(l + i, i)] = -kappa * deg / mu;
            if i > 0 {
                a[(l + i, i - 1)] = kappa / mu;
            }
            if i + 1 < l {
                a[(l + i, i + 1)] = kappa / mu;
            }
            a[(l + i, l + i)] = -delta / mu;
        }
        let mut b = DMatrix::<f64>::zeros(n, 2);
        b[(l, 0)] = 1.0 / mu;
        b[(n - 1, 1)] = -1.0 / mu;
        let q = DMatrix::identity(n, n);
        let r = DMatrix::identity(2, 2);
        let lq = lqr(&a, &b, &q, &r).unwrap();
        assert!(lq.residual < 1e-10, "{:e}", lq.residual);
        let x_sign = care_by_sign_function(&a, &b, &q, &r);
        assert!(
            rel_err(&lq.x, &x_sign) < 1e-9,
            "{}",
            rel_err(&lq.x, &x_sign)
        );
        assert!(lq.poles.iter().all(|p| p.re < 0.0));
    }

    // Benner, Laub & Mehrmann, "... II: discrete-time case" (SPC 95_23), darex.m numbering.

    #[test]
    fn darex_1_closed_form() {
        let a = mat(2, 2, &[4.0, 3.0, -4.5, -3.5]);
        let b = mat(2, 1, &[1.0, -1.0]);
        let q = mat(2, 2, &[9.0, 6.0, 6.0, 4.0]);
        let sol = dare(&a, &b, &q, &mat(1, 1, &[1.0])).unwrap();
        let want = &q * ((1.0 + 5f64.sqrt()) / 2.0);
        assert!(rel_err(&sol.x, &want) < 1e-12, "{}", sol.x);
        assert!(sol.residual < 1e-12, "{:e}", sol.residual);
    }

    #[test]
    fn darex_2_multi_input_agrees_with_the_difference_iteration() {
        let a = mat(2, 2, &[0.9512, 0.0, 0.0, 0.9048]);
        let b = mat(2, 2, &[4.877, 4.877, -1.1895, 3.569]);
        let r = mat(2, 2, &[1.0 / 3.0, 0.0, 0.0, 3.0]);
        let q = mat(2, 2, &[0.005, 0.0, 0.0, 0.02]);
        let l = dlqr(&a, &b, &q, &r).unwrap();
        assert!(l.residual < 1e-12, "{:e}", l.residual);
        let x_iter = dare_by_iteration(&a, &b, &q, &r);
        assert!(rel_err(&l.x, &x_iter) < 1e-11, "{}", rel_err(&l.x, &x_iter));
    }

    #[test]
    fn darex_5_singular_a_closed_form() {
        let a = mat(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let q = mat(2, 2, &[1.0, 2.0, 2.0, 4.0]);
        let sol = dare(&a, &b, &q, &mat(1, 1, &[1.0])).unwrap();
        let want = mat(2, 2, &[1.0, 2.0, 2.0, 2.0 + 5f64.sqrt()]);
        assert!(rel_err(&sol.x, &want) < 1e-12, "{}", sol.x);
    }

    #[test]
    fn darex_6_lightly_damped_multi_input() {
        // Two rotations at radius ≈ 0.998, close to the unit circle.
        let mut a = DMatrix::<f64>::identity(4, 4) * 0.998;
        a[(0, 1)] = 0.067;
        a[(1, 0)] = -0.067;
        a[(2, 3)] = 0.153;
        a[(3, 2)] = -0.153;
        let b = mat(
            4,
            2,
            &[0.0033, 0.02, 0.1, -0.0007, 0.04, 0.0073, -0.0028, 0.1],
        );
        #[rustfmt::skip]
        let q = mat(4, 4, &[
            1.87, 0.0, 0.0, -0.244,
            0.0, 0.744, 0.205, 0.0,
            0.0, 0.205, 0.589, 0.0,
            -0.244, 0.0, 0.0, 1.048,
        ]);
        let r = DMatrix::identity(2, 2);
        let l = dlqr(&a, &b, &q, &r).unwrap();
        assert!(l.residual < 1e-12, "{:e}", l.residual);
        let x_iter = dare_by_iteration(&a, &b, &q, &r);
        assert!(rel_err(&l.x, &x_iter) < 1e-10, "{}", rel_err(&l.x, &x_iter));
    }

    #[test]
    fn darex_12_badly_scaled() {
        // A = [0 d; 0 0], d = 1e6: X = diag(1, 1 + d²), entries spanning 1e12.
        let d = 1e6;
        let a = mat(2, 2, &[0.0, d, 0.0, 0.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let sol = dare(&a, &b, &DMatrix::identity(2, 2), &mat(1, 1, &[1.0])).unwrap();
        assert!((sol.x[(0, 0)] - 1.0).abs() < 1e-9, "{}", sol.x);
        assert!(
            (sol.x[(1, 1)] - (1.0 + d * d)).abs() < 1e-9 * d * d,
            "{}",
            sol.x
        );
        assert!(sol.x[(0, 1)].abs() < 1e-9 * d * d, "{}", sol.x);
        assert!(sol.residual < 1e-9, "{:e}", sol.residual);
    }

    #[test]
    fn darex_13_scaled_multi_input_closed_form() {
        let d = 1e6;
        let u = DMatrix::<f64>::identity(3, 3) - DMatrix::from_element(3, 3, 2.0 / 3.0);
        let diag = |v: [f64; 3]| DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&v));
        let a = &u * diag([0.0, 1.0, 3.0]) * &u;
        let b = DMatrix::identity(3, 3);
        let r = DMatrix::identity(3, 3) * d;
        let q = DMatrix::identity(3, 3) * d;
        let sol = dare(&a, &b, &q, &r).unwrap();
        let want = &u * diag([1.0, (1.0 + 5f64.sqrt()) / 2.0, (9.0 + 85f64.sqrt()) / 2.0]) * &u * d;
        assert!(rel_err(&sol.x, &want) < 1e-12, "{}", rel_err(&sol.x, &want));
    }

    #[test]
    fn darex_15_shift_chain_of_20_states() {
        // A = upper shift, B = e_n, Q = I: X = diag(1, 2, …, n).
        let n = 20;
        let mut a = DMatrix::<f64>::zeros(n, n);
        for i in 0..n - 1 {
            a[(i, i + 1)] = 1.0;
        }
        let mut b = DMatrix::<f64>::zeros(n, 1);
        b[(n - 1, 0)] = 1.0;
        let sol = dare(&a, &b, &DMatrix::identity(n, n), &mat(1, 1, &[1.0])).unwrap();
        let want = DMatrix::from_diagonal(&nalgebra::DVector::from_fn(n, |i, _| (i + 1) as f64));
        assert!(rel_err(&sol.x, &want) < 1e-12, "{}", rel_err(&sol.x, &want));
    }

    #[test]
    fn lyapunov_and_stein_solvers_on_complex_schur_blocks() {
        // A stable matrix with a complex pair and a real pole, not normal.
        #[rustfmt::skip]
        let f = mat(3, 3, &[
            -1.0, 5.0, 2.0,
            -3.0, -1.5, 0.7,
            0.4, 0.0, -2.0,
        ]);
        let c = mat(3, 3, &[1.0, 0.2, 0.3, 0.2, 2.0, -0.1, 0.3, -0.1, 0.5]);
        let y = solve_lyapunov_like(&f, &c, Time::Continuous).unwrap();
        let res = f.transpose() * &y + &y * &f - &c;
        assert!(res.norm() < 1e-12 * c.norm(), "{:e}", res.norm());
        let fd = &f * 0.2;
        let y = solve_lyapunov_like(&fd, &c, Time::Discrete).unwrap();
        let res = fd.transpose() * &y * &fd - &y - &c;
        assert!(res.norm() < 1e-12 * c.norm(), "{:e}", res.norm());
    }

    // Errors.

    #[test]
    fn an_uncontrollable_unstable_mode_is_not_stabilizable() {
        let a = mat(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = mat(1, 1, &[1.0]);
        assert!(matches!(
            care(&a, &b, &q, &r),
            Err(ControlError::NotStabilizable(_))
        ));
        assert!(matches!(
            lqr(&a, &b, &q, &r),
            Err(ControlError::NotStabilizable(_))
        ));
        // Hidden behind a change of coordinates, and in discrete time (|λ| = 1.5).
        let t = mat(2, 2, &[1.0, 2.0, 0.5, 2.0]);
        let ti = t.clone().try_inverse().unwrap();
        let ad = &t * mat(2, 2, &[1.5, 0.0, 0.0, 0.5]) * &ti;
        let bd = &t * &b;
        assert!(matches!(
            dare(&ad, &bd, &q, &r),
            Err(ControlError::NotStabilizable(_))
        ));
        // The Balboa with the motor disconnected from the body: θ's unstable mode is lost.
        let mut sys = balboa_reference();
        sys.b[(3, 0)] = 0.0;
        sys.a[(2, 1)] = 0.0;
        assert!(matches!(
            lqr_cost_factor(&sys, 2.0),
            Err(ControlError::NotStabilizable(_))
        ));
        // An uncontrollable stable mode is fine.
        let a = mat(2, 2, &[-1.0, 0.0, 0.0, 1.0]);
        assert!(care(&a, &b, &q, &r).is_ok());
    }

    #[test]
    fn a_weight_that_hides_an_unstable_mode_is_not_detectable() {
        let a = mat(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = mat(2, 1, &[1.0, 1.0]);
        let q = mat(2, 2, &[0.0, 0.0, 0.0, 1.0]);
        let r = mat(1, 1, &[1.0]);
        assert!(matches!(
            care(&a, &b, &q, &r),
            Err(ControlError::NotDetectable(_))
        ));
        let ad = mat(2, 2, &[1.2, 0.0, 0.0, 0.3]);
        assert!(matches!(
            dlqr(&ad, &b, &q, &r),
            Err(ControlError::NotDetectable(_))
        ));
        // A marginal mode (the Balboa's wheel angle) unweighted: Q = diag(0, 1, 0, 0).
        let sys = balboa_reference();
        let mut q4 = DMatrix::zeros(4, 4);
        q4[(1, 1)] = 1.0;
        let e = lqr(&sys.a, &sys.b, &q4, &mat(1, 1, &[4.0])).unwrap_err();
        assert!(matches!(e, ControlError::NotDetectable(_)), "{e}");
    }

    #[test]
    fn weights_must_be_definite_and_symmetric() {
        let a = mat(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::identity(2, 2);
        let q = DMatrix::identity(2, 2);
        for r in [
            DMatrix::zeros(2, 2),
            mat(2, 2, &[1.0, 0.0, 0.0, -1e-3]),
            mat(2, 2, &[1.0, 2.0, 2.0, 1.0]),
            mat(2, 2, &[1.0, 0.5, 0.0, 1.0]),
        ] {
            assert_eq!(
                care(&a, &b, &q, &r),
                Err(ControlError::RNotPositiveDefinite)
            );
            assert_eq!(
                dlqr(&a, &b, &q, &r).unwrap_err(),
                ControlError::RNotPositiveDefinite
            );
        }
        let r = DMatrix::identity(2, 2);
        for q in [
            mat(2, 2, &[1.0, 0.0, 0.0, -0.1]),
            mat(2, 2, &[1.0, 1.0, 0.0, 1.0]),
        ] {
            assert_eq!(
                care(&a, &b, &q, &r),
                Err(ControlError::QNotPositiveSemidefinite)
            );
        }
        let sys = balboa_reference();
        assert_eq!(
            lqr_cost_factor(&sys, 0.0).unwrap_err(),
            ControlError::RNotPositiveDefinite
        );
        assert_eq!(
            lqr_cost_factor(&sys, -2.0).unwrap_err(),
            ControlError::RNotPositiveDefinite
        );
        assert_eq!(
            lqr_cost_factor(&sys, f64::NAN).unwrap_err(),
            ControlError::NonFinite("cost factor")
        );
    }

    #[test]
    fn non_finite_entries_are_named() {
        let sys = balboa_reference();
        let (q, r) = cost_factor_weights(4, 1, 2.0).unwrap();
        let mut a = sys.a.clone();
        a[(2, 1)] = f64::NAN;
        assert_eq!(
            lqr(&a, &sys.b, &q, &r).unwrap_err(),
            ControlError::NonFinite("A")
        );
        let mut b = sys.b.clone();
        b[(2, 0)] = f64::INFINITY;
        assert_eq!(
            care(&sys.a, &b, &q, &r).unwrap_err(),
            ControlError::NonFinite("B")
        );
        let mut qn = q.clone();
        qn[(0, 0)] = f64::NAN;
        assert_eq!(
            dare(&sys.a, &sys.b, &qn, &r).unwrap_err(),
            ControlError::NonFinite("Q")
        );
        let rn = mat(1, 1, &[f64::NAN]);
        assert_eq!(
            dlqr(&sys.a, &sys.b, &q, &rn).unwrap_err(),
            ControlError::NonFinite("R")
        );
    }

    #[test]
    fn wrong_shapes_are_named() {
        let sys = balboa_reference();
        let (q, r) = cost_factor_weights(4, 1, 2.0).unwrap();
        let msg = |e: ControlError| match e {
            ControlError::Dimension(s) => s,
            other => panic!("expected a dimension error, got {other}"),
        };
        let e = care(&DMatrix::zeros(4, 3), &sys.b, &q, &r).unwrap_err();
        assert!(msg(e).contains("A is 4x3"));
        let e = care(&sys.a, &DMatrix::zeros(3, 1), &q, &r).unwrap_err();
        assert!(msg(e).contains("B is 3x1"));
        let e = dare(&sys.a, &DMatrix::zeros(4, 0), &q, &DMatrix::zeros(0, 0)).unwrap_err();
        assert!(msg(e).contains("B is 4x0"));
        let e = lqr(&sys.a, &sys.b, &DMatrix::identity(3, 3), &r).unwrap_err();
        assert!(msg(e).contains("Q is 3x3"));
        let e = dlqr(&sys.a, &sys.b, &q, &DMatrix::identity(2, 2)).unwrap_err();
        assert!(msg(e).contains("R is 2x2, expected 1x1"));
        let e = care(&DMatrix::zeros(0, 0), &DMatrix::zeros(0, 1), &q, &r).unwrap_err();
        assert!(msg(e).contains("A is 0x0"));
    }
}
