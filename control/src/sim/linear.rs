//! The linear discrete plant x⁺ = A_d x + B_d u + n.

use crate::error::{ControlError, Result};
use crate::model::DiscreteStateSpace;
use crate::sim::noise::{PLANT_STREAM, gaussian, require, seeded_rng};
use nalgebra::{Matrix4, Vector4};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// x⁺ = A_d x + B_d u + n for a 4-state, 1-input discrete model.
///
/// n is white Gaussian noise on every state with one standard deviation given in degrees,
/// `noise_sigma_deg`, applied as σ·π/180 alike to the angles \[rad\] and to the rates
/// \[rad/s\]. It is drawn fresh each step, in state order, from a `ChaCha8Rng` seeded by
/// `seed`. The input is whatever the model's input is (for `BalboaParams::model()` the
/// model voltage a·τ \[V\]); there is no saturation and no floor, a fall diverges.
#[derive(Debug, Clone)]
pub struct LinearPlant {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    x: Vector4<f64>,
    dt_s: f64,
    noise: Normal<f64>,
    rng: ChaCha8Rng,
    /// An input delay of a fraction of a sample: the input columns of the old and the
    /// new command, Φ(Δt−δ)·Γ(δ) and Γ(Δt−δ) (see [`set_input_split`](Self::set_input_split)).
    b_split: Option<(Vector4<f64>, Vector4<f64>)>,
}

impl LinearPlant {
    /// The plant of the discrete model `sys`, started at `x0` = \[φ, θ, φ̇, θ̇\]
    /// \[rad, rad, rad/s, rad/s\], with process noise of `noise_sigma_deg` \[deg\] per state
    /// and step (0: none) drawn from `seed`.
    ///
    /// # Errors
    ///
    /// [`ControlError::Dimension`] unless `sys` has 4 states and 1 input,
    /// [`ControlError::InvalidParameter`] for a negative or non-finite `noise_sigma_deg`,
    /// [`ControlError::NonFinite`] for a non-finite `x0`.
    pub fn new(
        sys: &DiscreteStateSpace,
        noise_sigma_deg: f64,
        seed: u64,
        x0: [f64; 4],
    ) -> Result<Self> {
        if sys.n_states() != 4 || sys.n_inputs() != 1 {
            return Err(ControlError::Dimension(format!(
                "the linear plant needs 4 states and 1 input, the model has {} states and {} inputs",
                sys.n_states(),
                sys.n_inputs()
            )));
        }
        require(
            noise_sigma_deg >= 0.0,
            "noise_sigma_deg",
            noise_sigma_deg,
            ">= 0",
        )?;
        if !x0.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("initial state"));
        }
        Ok(Self {
            a: Matrix4::from_fn(|i, j| sys.a[(i, j)]),
            b: Vector4::from_fn(|i, _| sys.b[(i, 0)]),
            x: Vector4::from(x0),
            dt_s: sys.dt_s,
            noise: gaussian(noise_sigma_deg.to_radians(), "noise sigma [rad]")?,
            rng: seeded_rng(seed, PLANT_STREAM),
            b_split: None,
        })
    }

    /// One sample: input `u_v` (the model's input, \[V\] for the Balboa) held over it;
    /// returns the new state. A non-finite input is taken as 0.
    pub fn step(&mut self, u_v: f64) -> [f64; 4] {
        let u = if u_v.is_finite() { u_v } else { 0.0 };
        let n = Vector4::from_fn(|_, _| self.noise.sample(&mut self.rng));
        self.x = self.a * self.x + self.b * u + n;
        self.state()
    }

    /// Make [`step_split`](Self::step_split) hold the old input for the first `first.dt_s`
    /// of a sample and the new one for the rest: `first` and `rest` are the model
    /// discretized over those two parts (they add up to the sample), so
    /// x⁺ = A_d x + Φ_rest Γ_first u_old + Γ_rest u_new.
    pub fn set_input_split(&mut self, first: &DiscreteStateSpace, rest: &DiscreteStateSpace) {
        let g1 = Vector4::from_fn(|i, _| first.b[(i, 0)]);
        let phi2 = Matrix4::from_fn(|i, j| rest.a[(i, j)]);
        let g2 = Vector4::from_fn(|i, _| rest.b[(i, 0)]);
        self.b_split = Some((phi2 * g1, g2));
    }

    /// One sample whose input changes within it (see [`set_input_split`](Self::set_input_split));
    /// without a split set, [`step`](Self::step) with `u_new`.
    pub fn step_split(&mut self, u_old: f64, u_new: f64) -> [f64; 4] {
        let Some((b_old, b_new)) = self.b_split else {
            return self.step(u_new);
        };
        let fin = |u: f64| if u.is_finite() { u } else { 0.0 };
        let n = Vector4::from_fn(|_, _| self.noise.sample(&mut self.rng));
        self.x = self.a * self.x + b_old * fin(u_old) + b_new * fin(u_new) + n;
        self.state()
    }

    /// The state \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub fn state(&self) -> [f64; 4] {
        self.x.into()
    }

    /// Put the plant at `x` (the noise sequence carries on).
    pub fn set_state(&mut self, x: [f64; 4]) {
        self.x = Vector4::from(x);
    }

    /// Sample time of the model \[s\].
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BalboaParams, DT_S, c2d};
    use nalgebra::DMatrix;

    fn balboa_d() -> DiscreteStateSpace {
        c2d(&BalboaParams::default().model(), DT_S).unwrap()
    }

    fn run(seed: u64, sigma_deg: f64) -> Vec<[f64; 4]> {
        let mut p = LinearPlant::new(&balboa_d(), sigma_deg, seed, [0.0, 0.01, 0.0, 0.0]).unwrap();
        (0..200).map(|k| p.step((k as f64 * 0.1).sin())).collect()
    }

    #[test]
    fn same_seed_same_trajectory_bit_for_bit() {
        let a = run(7, 0.5);
        let b = run(7, 0.5);
        let c = run(8, 0.5);
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| { x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()) })
        );
        assert!(a.iter().zip(&c).any(|(x, y)| x != y));
    }

    #[test]
    fn noiseless_step_is_a_d_x_plus_b_d_u() {
        let d = balboa_d();
        let x0 = [0.1, 0.02, -0.3, 0.05];
        let mut p = LinearPlant::new(&d, 0.0, 1, x0).unwrap();
        let x1 = p.step(1.5);
        let want = &d.a * DMatrix::from_column_slice(4, 1, &x0) + &d.b * 1.5;
        for i in 0..4 {
            assert!(
                (x1[i] - want[i]).abs() < 1e-14,
                "{i}: {} vs {}",
                x1[i],
                want[i]
            );
        }
    }

    #[test]
    fn noise_sigma_is_in_degrees_on_every_state() {
        // With A_d = I and B_d = 0 the increments are the noise itself.
        let d =
            DiscreteStateSpace::new(DMatrix::identity(4, 4), DMatrix::zeros(4, 1), DT_S).unwrap();
        let mut p = LinearPlant::new(&d, 2.0, 3, [0.0; 4]).unwrap();
        let n = 20_000;
        let mut sum_sq = [0.0; 4];
        let mut prev = p.state();
        for _ in 0..n {
            let x = p.step(0.0);
            for i in 0..4 {
                sum_sq[i] += (x[i] - prev[i]).powi(2);
            }
            prev = x;
        }
        for s in sum_sq {
            let sigma = (s / n as f64).sqrt();
            // 2° = 0.034907 rad; the estimate's relative standard error is 1/√(2n) = 0.5 %.
            assert!(
                (sigma - 2f64.to_radians()).abs() < 0.02 * 2f64.to_radians(),
                "{sigma}"
            );
        }
    }

    #[test]
    fn wrong_shapes_and_bad_sigma_are_rejected() {
        let d3 =
            DiscreteStateSpace::new(DMatrix::identity(3, 3), DMatrix::zeros(3, 1), DT_S).unwrap();
        let e = LinearPlant::new(&d3, 0.0, 0, [0.0; 4]).unwrap_err();
        assert!(e.to_string().contains("3 states"), "{e}");
        let d2in =
            DiscreteStateSpace::new(DMatrix::identity(4, 4), DMatrix::zeros(4, 2), DT_S).unwrap();
        let e = LinearPlant::new(&d2in, 0.0, 0, [0.0; 4]).unwrap_err();
        assert!(e.to_string().contains("2 inputs"), "{e}");
        let e = LinearPlant::new(&balboa_d(), -1.0, 0, [0.0; 4]).unwrap_err();
        assert!(matches!(e, ControlError::InvalidParameter(_)), "{e}");
    }
}
