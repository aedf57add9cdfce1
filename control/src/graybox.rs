//! Gray-box identification of the Balboa: least squares not on the 20 free entries of
//! [A_d B_d], but on the six physical numbers the linearized robot has, through the exact
//! discretization. The continuous model (DESIGN.md §2) is
//!
//! ```text
//! φ̈ = a₃₂·θ + b₃·(u − Δb·φ̇ − Δc·sgn φ̇),   θ̈ = a₄₂·θ + b₄·(u − Δb·φ̇ − Δc·sgn φ̇)
//! ```
//!
//! with u the data's (prefiltered) input: a₃₂, a₄₂ the pendulum's gravity terms, b₃, b₄ the
//! motor's input gains, Δb and Δc what the prefilter's back-EMF and Coulomb constants miss
//! (0 for a robot the motor model fits). Every Balboa, whatever its masses, lengths,
//! inertias and motor constant, has this form: the structure is the physics, the numbers
//! come from the data.
//!
//! Why: with 1 000 samples of Kalman-estimated data the free least squares of `dd_sysid`
//! spreads over 20 parameters what the estimator's noise puts in, and the gain's smallest
//! entry (K₁, set by the slow poles) moves by 10–40 % from one 10 s record to the next.
//! Six parameters take most of that out. The fit uses the two rate rows (φ̇⁺, θ̇⁺): the
//! position rows are kinematics, where the residual is the estimator's own correction.
//! Pairs whose |φ̇| is below [`SIGN_CLEAR_RADPS`] are left out: there the friction's sign,
//! and so the input, is in doubt.

use crate::dd::{DataSet, DdResult, excitation};
use crate::error::{ControlError, Result};
use crate::model::{BalboaParams, DiscreteStateSpace, StateSpace};
use crate::{c2d, place};
use nalgebra::{DMatrix, SMatrix, SVector};
use num_complex::Complex64;

/// Pairs with a smaller |φ̇| are left out \[rad/s\]: the friction's sign is in doubt there.
pub const SIGN_CLEAR_RADPS: f64 = 0.5;
/// Gauss–Newton iterations at most (from the nominal model it converges in 3–5).
const MAX_ITERATIONS: usize = 20;
/// Pairs at least, per parameter.
const MIN_PAIRS_PER_PARAMETER: usize = 20;

/// The six physical numbers of the linearized Balboa, as identified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrayBox {
    /// ∂φ̈/∂θ \[1/s²\] (gravity through the coupling; negative).
    pub a32: f64,
    /// ∂θ̈/∂θ \[1/s²\] (gravity; positive: the pendulum falls).
    pub a42: f64,
    /// ∂φ̈/∂u \[rad/(s²·V)\].
    pub b3: f64,
    /// ∂θ̈/∂u \[rad/(s²·V)\].
    pub b4: f64,
    /// Back-EMF the data's input did not take out \[V/(rad/s)\].
    pub delta_b_v_per_radps: f64,
    /// Coulomb friction the data's input did not take out \[V\].
    pub delta_c_v: f64,
    /// Pairs the fit used.
    pub pairs: usize,
}

impl GrayBox {
    /// The parameters of a model of the Balboa's form (`BalboaParams::model`), Δb = Δc = 0.
    pub fn of(sys: &StateSpace) -> Self {
        Self {
            a32: sys.a[(2, 1)],
            a42: sys.a[(3, 1)],
            b3: sys.b[(2, 0)],
            b4: sys.b[(3, 0)],
            delta_b_v_per_radps: 0.0,
            delta_c_v: 0.0,
            pairs: 0,
        }
    }

    /// The continuous model for the data's input. Δb and Δc act on that input, held over
    /// a tick as the prefilter's b·φ̇ and c·sgn φ̇ are: they are in the discrete model
    /// the fit uses, not here.
    pub fn model(&self) -> StateSpace {
        let mut a = DMatrix::zeros(4, 4);
        a[(0, 2)] = 1.0;
        a[(1, 3)] = 1.0;
        a[(2, 1)] = self.a32;
        a[(3, 1)] = self.a42;
        let b = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, self.b3, self.b4]);
        StateSpace { a, b }
    }

    /// The discrete model at `dt_s`, as the data see it: the input over a tick held, and
    /// Δb·φ̇ with it (the prefilter took b·φ̇ at the sample, so its error is held too).
    fn discrete(&self, dt_s: f64) -> Result<DiscreteStateSpace> {
        let mut d = c2d(&self.model(), dt_s)?;
        for i in 0..4 {
            let bi = d.b[(i, 0)];
            d.a[(i, 2)] -= bi * self.delta_b_v_per_radps;
        }
        Ok(d)
    }

    fn vector(&self) -> SVector<f64, 6> {
        SVector::from([
            self.a32,
            self.a42,
            self.b3,
            self.b4,
            self.delta_b_v_per_radps,
            self.delta_c_v,
        ])
    }

    fn with(&self, p: &SVector<f64, 6>) -> Self {
        Self {
            a32: p[0],
            a42: p[1],
            b3: p[2],
            b4: p[3],
            delta_b_v_per_radps: p[4],
            delta_c_v: p[5],
            pairs: self.pairs,
        }
    }
}

/// The two rate rows' residuals of every used pair, scaled by `w`, for parameters `g`.
fn residuals(
    g: &GrayBox,
    data: &DataSet,
    used: &[usize],
    dt_s: f64,
    w: [f64; 2],
) -> Result<Vec<f64>> {
    let d = g.discrete(dt_s)?;
    let (x0, x1, u0) = (data.x0(), data.x1(), data.u0());
    let mut r = Vec::with_capacity(2 * used.len());
    for &k in used {
        let u = u0[(0, k)] - g.delta_c_v * crate::sgn(x0[(2, k)]);
        for (j, row) in [2, 3].into_iter().enumerate() {
            let pred = (0..4).map(|c| d.a[(row, c)] * x0[(c, k)]).sum::<f64>() + d.b[(row, 0)] * u;
            r.push((x1[(row, k)] - pred) * w[j]);
        }
    }
    Ok(r)
}

/// Identify the Balboa's six numbers from `data` (4 states in the Balboa's order, one
/// input, sampled every `dt_s`), by Gauss–Newton from `start` (the nominal model).
///
/// # Errors
/// [`ControlError::Dimension`] for data of another shape; [`ControlError::Data`] when too
/// few pairs clear the friction's sign, or the data do not determine the parameters.
pub fn fit_graybox(data: &DataSet, dt_s: f64, start: &StateSpace) -> Result<GrayBox> {
    if data.n_states() != 4 || data.n_inputs() != 1 {
        return Err(ControlError::Dimension(format!(
            "gray-box: the Balboa's 4 states and 1 input, the data have {} and {}",
            data.n_states(),
            data.n_inputs()
        )));
    }
    let used: Vec<usize> = (0..data.samples())
        .filter(|&k| data.x0()[(2, k)].abs() > SIGN_CLEAR_RADPS)
        .collect();
    let need = 6 * MIN_PAIRS_PER_PARAMETER;
    if used.len() < need {
        return Err(ControlError::Data(format!(
            "gray-box: {} pairs with |φ̇| > {SIGN_CLEAR_RADPS} rad/s, the fit needs {need}",
            used.len()
        )));
    }
    let g = GrayBox {
        pairs: used.len(),
        ..GrayBox::of(start)
    };
    // Each row weighted by its residual's RMS on the start: equal say for φ̇ and θ̇.
    let r0 = residuals(&g, data, &used, dt_s, [1.0, 1.0])?;
    let rms = |j: usize| {
        let s = r0.iter().skip(j).step_by(2).map(|v| v * v).sum::<f64>();
        (s / used.len() as f64).sqrt()
    };
    let w = [1.0 / rms(0).max(1e-12), 1.0 / rms(1).max(1e-12)];
    let p = gauss_newton(g.vector(), |p| residuals(&g.with(p), data, &used, dt_s, w))?;
    Ok(g.with(&p))
}

/// Gauss–Newton on `N` parameters from `p0`: the `p` that minimizes ‖r(p)‖², the
/// Jacobian by forward differences (the models here are smooth in their parameters).
/// Stops when no parameter moves by more than 1e-10 of itself (or of 1), or after 20
/// iterations.
///
/// # Errors
/// The residuals' own; [`ControlError::Data`] when the normal equations are singular (the
/// data do not determine the parameters), [`ControlError::NonFinite`] for a non-finite
/// result.
pub fn gauss_newton<const N: usize>(
    p0: SVector<f64, N>,
    residuals: impl Fn(&SVector<f64, N>) -> Result<Vec<f64>>,
) -> Result<SVector<f64, N>> {
    let mut p = p0;
    for _ in 0..MAX_ITERATIONS {
        let r = residuals(&p)?;
        // Normal equations JᵀJ δ = −Jᵀr.
        let mut cols = Vec::with_capacity(N);
        for i in 0..N {
            let h = 1e-6 * p[i].abs().max(1.0);
            let mut q = p;
            q[i] += h;
            let ri = residuals(&q)?;
            cols.push(
                ri.iter()
                    .zip(&r)
                    .map(|(a, b)| (a - b) / h)
                    .collect::<Vec<f64>>(),
            );
        }
        let mut jtj = SMatrix::<f64, N, N>::zeros();
        let mut jtr = SVector::<f64, N>::zeros();
        for i in 0..N {
            jtr[i] = cols[i].iter().zip(&r).map(|(a, b)| a * b).sum();
            for j in 0..=i {
                let v: f64 = cols[i].iter().zip(&cols[j]).map(|(a, b)| a * b).sum();
                jtj[(i, j)] = v;
                jtj[(j, i)] = v;
            }
        }
        let step = jtj.cholesky().map(|c| c.solve(&-jtr)).ok_or_else(|| {
            ControlError::Data(format!(
                "gray-box: the data do not determine the {N} parameters (singular normal equations)"
            ))
        })?;
        let relative = (0..N)
            .map(|i| step[i].abs() / p[i].abs().max(1.0))
            .fold(0.0, f64::max);
        p += step;
        if relative < 1e-10 {
            break;
        }
    }
    if !p.iter().all(|v| v.is_finite()) {
        return Err(ControlError::NonFinite("gray-box parameters"));
    }
    Ok(p)
}

/// Gray-box design: identify the six numbers from `data` (started on the nominal
/// `BalboaParams::default()` model), discretize at `dt_s`, and place `poles_d` on it.
///
/// # Errors
/// As [`fit_graybox`] and [`place()`].
pub fn dd_graybox(data: &DataSet, poles_d: &[Complex64], dt_s: f64) -> Result<DdResult> {
    let excitation = excitation(data);
    if excitation.running_controller_only {
        // Such data determine nothing but the running gain: no fit to make (or to fail).
        return Ok(DdResult {
            k: excitation.running_gain.clone(),
            excitation,
            a_hat: None,
            b_hat: None,
            prefilter: data.prefilter(),
        });
    }
    let g = fit_graybox(data, dt_s, &BalboaParams::default().model())?;
    let d = g.discrete(dt_s)?;
    Ok(DdResult {
        k: place(&d.a, &d.b, poles_d)?,
        excitation,
        a_hat: Some(d.a),
        b_hat: Some(d.b),
        prefilter: data.prefilter(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Data from a Balboa of other numbers than the start, with the model's own friction
    /// left in: the fit finds all six.
    #[test]
    fn the_six_numbers_of_another_robot_are_found() {
        let p = BalboaParams {
            m_p_kg: 0.4,
            l_m: 0.03,
            motor_a_v_per_nm: 6.0,
            ..BalboaParams::default()
        };
        let truth = GrayBox {
            delta_b_v_per_radps: 0.05,
            delta_c_v: 0.1,
            ..GrayBox::of(&p.model())
        };
        let d = truth.discrete(0.01).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let k = DMatrix::from_row_slice(1, 4, &[-0.3, -6.0, -0.1, -0.5]);
        let t = 1500;
        let mut x = nalgebra::DVector::from_vec(vec![0.0, 0.01, 0.0, 0.0]);
        let (mut x0, mut x1, mut u0) = (
            DMatrix::zeros(4, t),
            DMatrix::zeros(4, t),
            DMatrix::zeros(1, t),
        );
        for c in 0..t {
            let u = -(&k * &x)[0] + rng.random_range(-1.0..1.0);
            let applied = u - truth.delta_c_v * crate::sgn(x[2]);
            let next = &d.a * &x + &d.b * applied;
            x0.set_column(c, &x);
            x1.set_column(c, &next);
            u0[(0, c)] = u;
            x = next;
        }
        let data = DataSet::new(x0, x1, u0).unwrap();
        let g = fit_graybox(&data, 0.01, &BalboaParams::default().model()).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
        assert!(close(g.a32, truth.a32), "{g:?} vs {truth:?}");
        assert!(close(g.a42, truth.a42), "{g:?}");
        assert!(close(g.b3, truth.b3), "{g:?}");
        assert!(close(g.b4, truth.b4), "{g:?}");
        assert!(close(g.delta_b_v_per_radps, 0.05), "{g:?}");
        assert!(close(g.delta_c_v, 0.1), "{g:?}");
        assert!(g.pairs > 120 && g.pairs <= t, "{g:?}");
    }

    #[test]
    fn wrong_shapes_and_unexcited_wheels_are_named() {
        let data = DataSet::new(
            DMatrix::zeros(2, 10),
            DMatrix::zeros(2, 10),
            DMatrix::zeros(1, 10),
        )
        .unwrap();
        let e = fit_graybox(&data, 0.01, &BalboaParams::default().model()).unwrap_err();
        assert!(e.to_string().contains("4 states and 1 input"), "{e}");
        // Wheels at rest: no pair clears the friction's sign.
        let data = DataSet::new(
            DMatrix::zeros(4, 500),
            DMatrix::zeros(4, 500),
            DMatrix::zeros(1, 500),
        )
        .unwrap();
        let e = fit_graybox(&data, 0.01, &BalboaParams::default().model()).unwrap_err();
        assert!(e.to_string().contains("0 pairs with |φ̇|"), "{e}");
    }
}
