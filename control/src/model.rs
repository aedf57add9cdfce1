//! Linear state-space models, and the Balboa 32U4 model built from its physical parameters.

use crate::error::{ControlError, Result, check_finite};
use nalgebra::{DMatrix, Matrix2, Vector2};
use num_complex::Complex64;

/// Continuous-time model ẋ = A x + B u (n states, m inputs).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    /// System matrix A (n×n).
    pub a: DMatrix<f64>,
    /// Input matrix B (n×m).
    pub b: DMatrix<f64>,
}

/// Discrete-time model x⁺ = A_d x + B_d u, sampled every `dt_s` seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteStateSpace {
    /// System matrix A_d (n×n).
    pub a: DMatrix<f64>,
    /// Input matrix B_d (n×m).
    pub b: DMatrix<f64>,
    /// Sampling period Δt \[s\].
    pub dt_s: f64,
}

/// Shapes and finiteness of a model's (A, B), with errors naming which is wrong.
pub(crate) fn check_ab(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<()> {
    if !a.is_square() {
        return Err(ControlError::Dimension(format!(
            "A is {}x{}, must be square",
            a.nrows(),
            a.ncols()
        )));
    }
    if b.nrows() != a.nrows() || b.ncols() == 0 {
        return Err(ControlError::Dimension(format!(
            "B is {}x{}, A is {}x{}: B needs {} rows and at least one column",
            b.nrows(),
            b.ncols(),
            a.nrows(),
            a.ncols(),
            a.nrows()
        )));
    }
    check_finite(a, "A")?;
    check_finite(b, "B")
}

impl StateSpace {
    /// The model ẋ = A x + B u.
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when A is not square or B does not fit it,
    /// [`ControlError::NonFinite`] for a NaN or infinite entry.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>) -> Result<Self> {
        check_ab(&a, &b)?;
        Ok(Self { a, b })
    }
    /// From row-major nested rows, as a JSON design request carries them.
    ///
    /// # Errors
    /// As [`StateSpace::new`], and [`ControlError::Dimension`] for ragged rows.
    pub fn from_rows(a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<Self> {
        Self::new(matrix_from_rows(a, "A")?, matrix_from_rows(b, "B")?)
    }
    /// n, the number of states.
    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }
    /// m, the number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.b.ncols()
    }
    /// Eigenvalues of A − B K: the closed-loop poles of u = −K x.
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when K is not m×n.
    pub fn closed_loop_poles(&self, k: &DMatrix<f64>) -> Result<Vec<Complex64>> {
        closed_loop_poles(&self.a, &self.b, k)
    }
}

impl DiscreteStateSpace {
    /// The model x⁺ = A_d x + B_d u sampled every `dt_s`.
    ///
    /// # Errors
    /// As [`StateSpace::new`], and [`ControlError::Dimension`] for a period that is not
    /// positive and finite.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, dt_s: f64) -> Result<Self> {
        check_ab(&a, &b)?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ControlError::Dimension(format!(
                "sample time must be positive, got {dt_s}"
            )));
        }
        Ok(Self { a, b, dt_s })
    }
    /// n, the number of states.
    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }
    /// m, the number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.b.ncols()
    }
    /// Eigenvalues of A_d − B_d K.
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when K is not m×n.
    pub fn closed_loop_poles(&self, k: &DMatrix<f64>) -> Result<Vec<Complex64>> {
        closed_loop_poles(&self.a, &self.b, k)
    }
    /// Largest closed-loop pole magnitude: < 1 means u = −K x stabilizes the model.
    ///
    /// # Errors
    /// [`ControlError::Dimension`] when K is not m×n.
    pub fn spectral_radius(&self, k: &DMatrix<f64>) -> Result<f64> {
        Ok(self
            .closed_loop_poles(k)?
            .iter()
            .map(|p| p.norm())
            .fold(0.0, f64::max))
    }
}

fn matrix_from_rows(rows: &[Vec<f64>], what: &str) -> Result<DMatrix<f64>> {
    let ncols = rows.first().map_or(0, Vec::len);
    if rows.is_empty() || ncols == 0 || rows.iter().any(|r| r.len() != ncols) {
        return Err(ControlError::Dimension(format!(
            "{what} must be a non-empty matrix with rows of equal length"
        )));
    }
    Ok(DMatrix::from_fn(rows.len(), ncols, |i, j| rows[i][j]))
}

/// Eigenvalues of A − B K, sorted by real part then imaginary part.
///
/// # Errors
/// [`ControlError::Dimension`] when K is not m×n.
pub fn closed_loop_poles(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<Vec<Complex64>> {
    if k.nrows() != b.ncols() || k.ncols() != a.nrows() {
        return Err(ControlError::Dimension(format!(
            "K is {}x{}, expected {}x{}",
            k.nrows(),
            k.ncols(),
            b.ncols(),
            a.nrows()
        )));
    }
    check_finite(k, "K")?;
    let acl = a - b * k;
    Ok(sorted_poles(acl.complex_eigenvalues().iter().copied()))
}

/// Sort poles by real part, then imaginary part, for stable printing and comparison.
pub fn sorted_poles(p: impl IntoIterator<Item = Complex64>) -> Vec<Complex64> {
    let mut v: Vec<Complex64> = p.into_iter().collect();
    v.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    v
}

/// Physical parameters of the Balboa 32U4 (SI units), as identified by the reference work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BalboaParams {
    /// Pendulum (body) mass \[kg\].
    pub m_p_kg: f64,
    /// Mass of both wheels \[kg\].
    pub m_w_kg: f64,
    /// Axle to body centre of mass \[m\].
    pub l_m: f64,
    /// Wheel radius \[m\].
    pub r_m: f64,
    /// Body inertia about the axle [kg m²].
    pub i_p_kgm2: f64,
    /// Inertia of both wheels [kg m²].
    pub i_w_kgm2: f64,
    /// Gravity [m/s²].
    pub g_mps2: f64,
    /// Motor model u = a·τ + b·φ̇ + c·sgn(φ̇): a [V/Nm].
    pub motor_a_v_per_nm: f64,
    /// Back-EMF / viscous term b [V/(rad/s)].
    pub motor_b_v_per_radps: f64,
    /// Coulomb friction offset c \[V\].
    pub motor_c_v: f64,
    /// Battery voltage, the input saturation \[V\].
    pub battery_v: f64,
}

impl Default for BalboaParams {
    fn default() -> Self {
        Self {
            m_p_kg: 0.316,
            m_w_kg: 0.042,
            l_m: 0.023,
            r_m: 0.040,
            i_p_kgm2: 444.43e-6,
            i_w_kgm2: 2.0 * 26.89e-6,
            g_mps2: 9.81,
            motor_a_v_per_nm: 7.5,
            motor_b_v_per_radps: 0.19,
            motor_c_v: 0.4,
            battery_v: 7.2,
        }
    }
}

impl BalboaParams {
    /// Mass matrix E(θ) of the wheel–pendulum in coordinates (φ, θ).
    pub fn mass_matrix(&self, theta_rad: f64) -> Matrix2<f64> {
        let c = self.m_p_kg * self.r_m * self.l_m * theta_rad.cos();
        Matrix2::new(
            self.i_w_kgm2 + self.r_m * self.r_m * (self.m_w_kg + self.m_p_kg),
            c,
            c,
            self.i_p_kgm2 + self.m_p_kg * self.l_m * self.l_m,
        )
    }

    /// The linearised model about upright, state [φ, θ, φ̇, θ̇], input the model voltage
    /// a·τ (the motor voltage with b·φ̇ + c·sgn(φ̇) taken out).
    pub fn model(&self) -> StateSpace {
        let e_inv = self
            .mass_matrix(0.0)
            .try_inverse()
            .expect("the mass matrix of physical parameters is positive definite");
        let gravity = e_inv * Vector2::new(0.0, self.m_p_kg * self.g_mps2 * self.l_m);
        let input = e_inv * Vector2::new(1.0, 0.0) / self.motor_a_v_per_nm;
        let mut a = DMatrix::zeros(4, 4);
        a[(0, 2)] = 1.0;
        a[(1, 3)] = 1.0;
        a[(2, 1)] = gravity[0];
        a[(3, 1)] = gravity[1];
        let b = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, input[0], input[1]]);
        StateSpace { a, b }
    }
}

/// The Balboa model as printed in the reference work (rounded to three digits). Its
/// published LQR gains reproduce on these matrices too, but four of its Bessel/ITAE entries
/// do not: the tables were computed on the unrounded physical model, `BalboaParams::model()`.
pub fn balboa_reference() -> StateSpace {
    #[rustfmt::skip]
    let a = DMatrix::from_row_slice(4, 4, &[
        0.0, 0.0,   1.0, 0.0,
        0.0, 0.0,   0.0, 1.0,
        0.0, -69.4, 0.0, 0.0,
        0.0, 150.0, 0.0, 0.0,
    ]);
    let b = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, 273.0, -130.0]);
    StateSpace { a, b }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn physical_parameters_reproduce_the_reference_model() {
        let m = BalboaParams::default().model();
        let r = balboa_reference();
        // The reference prints A and B to three significant digits.
        for (x, y) in m.a.iter().zip(r.a.iter()) {
            assert!((x - y).abs() <= 0.005 * y.abs().max(1.0), "{x} vs {y}");
        }
        for (x, y) in m.b.iter().zip(r.b.iter()) {
            assert!((x - y).abs() <= 0.005 * y.abs().max(1.0), "{x} vs {y}");
        }
        assert!((m.a[(2, 1)] - -69.39).abs() < 0.01, "{}", m.a[(2, 1)]);
        assert!((m.a[(3, 1)] - 149.57).abs() < 0.01, "{}", m.a[(3, 1)]);
    }

    #[test]
    fn from_rows_is_row_major_and_checks_shapes() {
        let s = StateSpace::from_rows(&[vec![0.0, 1.0], vec![2.0, 3.0]], &[vec![0.0], vec![1.0]])
            .unwrap();
        assert_eq!(s.a[(1, 0)], 2.0);
        assert!(
            StateSpace::from_rows(&[vec![0.0, 1.0], vec![2.0]], &[vec![0.0], vec![1.0]]).is_err()
        );
        assert!(StateSpace::from_rows(&[], &[]).is_err());
    }

    #[test]
    fn bad_shapes_are_named() {
        let e = StateSpace::new(DMatrix::zeros(3, 2), DMatrix::zeros(3, 1)).unwrap_err();
        assert!(e.to_string().contains("A is 3x2"), "{e}");
        let e = StateSpace::new(DMatrix::zeros(3, 3), DMatrix::zeros(2, 1)).unwrap_err();
        assert!(e.to_string().contains("B is 2x1"), "{e}");
        let mut a = DMatrix::zeros(2, 2);
        a[(0, 0)] = f64::NAN;
        let e = StateSpace::new(a, DMatrix::zeros(2, 1)).unwrap_err();
        assert_eq!(e, ControlError::NonFinite("A"));
    }

    #[test]
    fn closed_loop_poles_of_a_double_integrator() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_column_slice(2, 1, &[0.0, 1.0]);
        // s² + 3 s + 2 = (s + 1)(s + 2)
        let k = DMatrix::from_row_slice(1, 2, &[2.0, 3.0]);
        let p = closed_loop_poles(&a, &b, &k).unwrap();
        assert!((p[0].re + 2.0).abs() < 1e-12 && (p[1].re + 1.0).abs() < 1e-12);
    }
}
