//! Zero-order-hold discretization, by the matrix exponential of the augmented matrix
//! [A B; 0 0]·Δt, and the matrix exponential itself (Higham's scaling and squaring with a
//! degree-13 Padé approximant).

use crate::error::{ControlError, Result, check_finite};
use crate::model::{DiscreteStateSpace, StateSpace};
use nalgebra::DMatrix;

/// Zero-order hold: A_d = e^{AΔt}, B_d = ∫₀^Δt e^{Aτ} dτ B.
///
/// # Errors
/// [`ControlError::Dimension`] for a period that is not positive and finite; what
/// [`expm`] reports.
pub fn c2d(sys: &StateSpace, dt_s: f64) -> Result<DiscreteStateSpace> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(ControlError::Dimension(format!(
            "sample time must be positive, got {dt_s}"
        )));
    }
    let (n, m) = (sys.n_states(), sys.n_inputs());
    let mut aug = DMatrix::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(&sys.a * dt_s));
    aug.view_mut((0, n), (n, m)).copy_from(&(&sys.b * dt_s));
    let e = expm(&aug)?;
    DiscreteStateSpace::new(
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
        dt_s,
    )
}

// Padé(13) numerator coefficients (Higham 2005, Table 2.3) and the 1-norm bound up to which
// the approximant is accurate to double precision without scaling.
const PADE13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];
const THETA13: f64 = 5.371920351148152;

fn norm1(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// Matrix exponential e^M of a square matrix.
///
/// # Errors
/// [`ControlError::Dimension`] for a matrix that is not square, [`ControlError::NonFinite`]
/// for a NaN or infinite entry.
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    if !m.is_square() {
        return Err(ControlError::Dimension(format!(
            "expm needs a square matrix, got {}x{}",
            m.nrows(),
            m.ncols()
        )));
    }
    check_finite(m, "expm argument")?;
    let n = m.nrows();
    let nrm = norm1(m);
    let s = if nrm > THETA13 {
        (nrm / THETA13).log2().ceil() as i32
    } else {
        0
    };
    let a = m * 2f64.powi(-s);
    let id = DMatrix::<f64>::identity(n, n);
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let c = &PADE13;
    let u_inner = &a6 * (&a6 * c[13] + &a4 * c[11] + &a2 * c[9])
        + &a6 * c[7]
        + &a4 * c[5]
        + &a2 * c[3]
        + &id * c[1];
    let u = &a * u_inner;
    let v = &a6 * (&a6 * c[12] + &a4 * c[10] + &a2 * c[8])
        + &a6 * c[6]
        + &a4 * c[4]
        + &a2 * c[2]
        + &id * c[0];
    let p = &v + &u;
    let q = &v - &u;
    let mut r = q
        .lu()
        .solve(&p)
        .ok_or_else(|| ControlError::NoConvergence("expm: singular Padé denominator".into()))?;
    for _ in 0..s {
        r = &r * &r;
    }
    check_finite(&r, "expm result")?;
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::balboa_reference;

    fn rel_err(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).norm() / b.norm()
    }

    #[test]
    fn expm_of_a_rotation_generator_is_a_rotation() {
        let w = 3.7;
        let m = DMatrix::from_row_slice(2, 2, &[0.0, -w, w, 0.0]);
        let e = expm(&m).unwrap();
        let want = DMatrix::from_row_slice(2, 2, &[w.cos(), -w.sin(), w.sin(), w.cos()]);
        assert!(rel_err(&e, &want) < 1e-14, "{e}");
    }

    #[test]
    fn expm_of_a_large_diagonal_needs_scaling() {
        let m = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![-20.0, 0.5, 12.0]));
        let e = expm(&m).unwrap();
        for (i, d) in [-20.0f64, 0.5, 12.0].iter().enumerate() {
            assert!(
                (e[(i, i)] - d.exp()).abs() <= 1e-13 * d.exp(),
                "{}",
                e[(i, i)]
            );
        }
    }

    #[test]
    fn expm_of_a_nilpotent_jordan_block_is_exact() {
        // e^{tN} = I + tN + t²N²/2 for a 3x3 shift N.
        let t = 50.0;
        let m = DMatrix::from_row_slice(3, 3, &[0.0, t, 0.0, 0.0, 0.0, t, 0.0, 0.0, 0.0]);
        let e = expm(&m).unwrap();
        let want =
            DMatrix::from_row_slice(3, 3, &[1.0, t, t * t / 2.0, 0.0, 1.0, t, 0.0, 0.0, 1.0]);
        assert!(rel_err(&e, &want) < 1e-13, "{e}");
    }

    #[test]
    fn c2d_of_the_balboa_matches_the_reference_discrete_model() {
        let d = c2d(&balboa_reference(), 0.01).unwrap();
        // The reference work prints A_d and B_d rounded like this.
        #[rustfmt::skip]
        let ad: [[f64; 4]; 4] = [
            [1.0, -0.0035, 0.01, -1.2e-5],
            [0.0, 1.0, 0.0, 0.01],
            [0.0, -0.7, 1.0, -0.0035],
            [0.0, 1.5, 0.0, 1.0],
        ];
        let bd = [0.014, -0.0065, 2.7, -1.3];
        for i in 0..4 {
            for j in 0..4 {
                let tol = 0.05 * ad[i][j].abs() + 1e-6;
                assert!(
                    (d.a[(i, j)] - ad[i][j]).abs() <= tol,
                    "A_d[{i},{j}] = {}",
                    d.a[(i, j)]
                );
            }
            assert!(
                (d.b[i] - bd[i]).abs() <= 0.05 * bd[i].abs(),
                "B_d[{i}] = {}",
                d.b[i]
            );
        }
        // Exact relations of the ZOH of this structure: A_d[1,1] = cosh(√150·Δt).
        let w = 150f64.sqrt() * 0.01;
        assert!((d.a[(1, 1)] - w.cosh()).abs() < 1e-15);
        assert!((d.a[(3, 1)] - 150f64.sqrt() * w.sinh()).abs() < 1e-13);
    }

    #[test]
    fn c2d_rejects_a_bad_period() {
        assert!(c2d(&balboa_reference(), 0.0).is_err());
        assert!(c2d(&balboa_reference(), f64::NAN).is_err());
    }
}
