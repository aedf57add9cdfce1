//! System identification from one excited window, on the Balboa's own structure: the
//! rate rows of x_{k+1} = A_d x_k + B_d (u_k − c·sgn φ̇_k) + (I − A_d)·δ·e_θ through the
//! exact discretization of
//!
//! ```text
//! φ̈ = a₃₂·θ + b₃·(u − b·φ̇),   θ̈ = a₄₂·θ + b₄·(u − b·φ̇)
//! ```
//!
//! with u the applied voltage: seven numbers (a₃₂, a₄₂ gravity, b₃, b₄ the motor's input
//! gains, b the back-EMF and viscous friction, c the Coulomb friction, δ the pitch sensor's
//! offset), not the 28 of a free [A B d c]. Every Balboa has this form whatever its masses,
//! lengths and motor; with 28 free numbers the window's noise went into the gain
//! (`poise bench autotune --seed 2 --target lqr:4`: median J_AT/J* 1.103 and 1 set kept
//! of 40 with the free fit, 1.023 and 9 with this, before a cut record fell back on the
//! baseline; on the nonlinear plant the free fit refused robot 44 in 3 seeds of 3, this
//! keeps a set in 6 of 6). The back-EMF acts
//! through the tick, as the motor's physics has it; a simulated linear plant, which takes
//! it at the sample and holds it, is fitted as well by this structure as by its own (the
//! bench's figures are the same with either, and the test below designs within 1.2 % of
//! such a robot's gain). The law adds its own b_law·φ̇, so the model a design sees is
//! A_d + B_d·b_law·e₃ᵀ (input: the law's feedback output).
//!
//! The states are not the loop's estimate as it is: a Kalman filter on the nominal model
//! pulls its wheel rate φ̂̇ towards what that model predicts (on a robot 30 % off the
//! model, least squares on x̂ put Â 48–270 % off), and the wheel rate, whose time constant
//! (15 ms) is shorter than the period, cannot be rebuilt from the encoder by differences.
//! So the window's states are re-estimated by a fixed-interval (Rauch–Tung–Striebel)
//! smoother on the model identified so far, from φ̂, θ̂ and θ̂̇ as measurements, and the
//! model identified again from them: expectation–maximization, started on the nominal
//! model (5 rounds). Rows where the smoothed |φ̇| is below 1 rad/s are left out: there the
//! sign of the Coulomb friction is not known, and a wrong sign is a 0.8 V error in the
//! input. The condition number and the fit residual, the window's figures of how well it
//! excites, are those of the free regression [x u sgn φ̇ 1].

use nalgebra::{DMatrix, Matrix3, Matrix3x4, Matrix4, SVector, Vector3, Vector4};
use poise_control::graybox::gauss_newton;
use poise_control::{ControlError, DiscreteStateSpace, StateSpace, c2d, sgn};
use poise_ipc::{StateSample, state_flags as flags};

/// Regressors per sample of the free regression the window's figures are taken on: x (4),
/// u, sgn(φ̇), 1; and the physical numbers the model is fitted on (as many).
const P: usize = 7;
/// Samples at least, per regressor (and per physical number: each sample gives two
/// residuals). 20 refused 1–5 more robots per bench run for a record too short, and kept
/// no better.
const MIN_SAMPLES_PER_REGRESSOR: usize = 10;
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
    /// The data do not determine the robot's seven numbers (Gauss–Newton's normal
    /// equations are singular, or its numbers not finite).
    #[error("the data do not determine the robot's seven numbers")]
    Undetermined,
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

/// Minimum-norm least squares X with A X ≈ B (SVD).
fn lstsq(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let svd = a.clone().svd(true, true);
    let max = svd.singular_values.iter().copied().fold(0.0, f64::max);
    let tol = max * a.nrows().max(a.ncols()) as f64 * f64::EPSILON;
    svd.solve(b, tol).expect("U and V computed")
}

/// The usable pairs (k, k+1) of `s`: consecutive ticks, armed, no fall, no stale sensor.
fn pairs(s: &[StateSample]) -> Vec<usize> {
    let ok =
        |x: &StateSample| x.has(flags::ARMED) && !x.has(flags::FELL) && !x.has(flags::STALE_SENSOR);
    (0..s.len().saturating_sub(1))
        .filter(|&k| s[k + 1].tick == s[k].tick + 1 && ok(&s[k]) && ok(&s[k + 1]))
        .collect()
}

/// The plant as the smoother sees it: x⁺ = A x + B u + d·sgn(φ̇) + c.
#[derive(Debug, Clone, PartialEq)]
struct Plant {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    d: Vector4<f64>,
    c: Vector4<f64>,
}

/// The seven physical numbers: a₃₂, a₄₂ \[1/s²\], b₃, b₄ \[rad/(s²·V)\], back-EMF b
/// \[V/(rad/s)\], Coulomb c \[V\], pitch offset δ \[rad\].
type Numbers = SVector<f64, P>;

/// The Balboa's structure with its numbers, as one window identified it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Physics {
    p: Numbers,
}

impl Physics {
    /// The numbers a discrete model of the law's view (`nominal`, run with compensation
    /// `b_law`) has to first order in the period: where Gauss–Newton starts.
    fn of(nominal: &DiscreteStateSpace, b_law: f64, c_v: f64) -> Self {
        let dt = nominal.dt_s;
        let b3 = nominal.b[(2, 0)] / dt;
        // A_d[2][2] ≈ 1 − b₃·(b − b_law)·dt.
        let b = if b3.abs() > 0.0 {
            b_law + (1.0 - nominal.a[(2, 2)]) / (b3 * dt)
        } else {
            b_law
        };
        Self {
            p: Numbers::from([
                nominal.a[(2, 1)] / dt,
                nominal.a[(3, 1)] / dt,
                b3,
                nominal.b[(3, 0)] / dt,
                b,
                c_v,
                0.0,
            ]),
        }
    }

    /// The plant, discretized at `dt_s`, input the applied voltage.
    fn plant(&self, dt_s: f64) -> Result<Plant, ControlError> {
        let [a32, a42, b3, b4, b, c, offset] = self.p.into();
        let mut a = DMatrix::zeros(4, 4);
        a[(0, 2)] = 1.0;
        a[(1, 3)] = 1.0;
        a[(2, 1)] = a32;
        a[(3, 1)] = a42;
        a[(2, 2)] = -b3 * b;
        a[(3, 2)] = -b4 * b;
        let d = c2d(
            &StateSpace {
                a,
                b: DMatrix::from_column_slice(4, 1, &[0.0, 0.0, b3, b4]),
            },
            dt_s,
        )?;
        let bd = Vector4::from_fn(|i, _| d.b[(i, 0)]);
        let ad = Matrix4::from_fn(|i, j| d.a[(i, j)]);
        // x_measured = x + δ·e_θ: the constant the offset puts in x⁺.
        let c_vec = (Matrix4::identity() - ad) * Vector4::new(0.0, offset, 0.0, 0.0);
        Ok(Plant {
            a: ad,
            b: bd,
            d: -bd * c,
            c: c_vec,
        })
    }
}

/// The rate rows' residuals of `rows` for `physics`, each row scaled by `w`.
fn residuals(
    physics: &Physics,
    s: &[StateSample],
    x: &[[f64; 4]],
    rows: &[usize],
    dt_s: f64,
    w: [f64; 2],
) -> Result<Vec<f64>, ControlError> {
    let pl = physics.plant(dt_s)?;
    let mut r = Vec::with_capacity(2 * rows.len());
    for &k in rows {
        let xk = Vector4::from(x[k]);
        let pred = pl.a * xk + pl.b * s[k].u_v + pl.d * sgn(x[k][2]) + pl.c;
        r.push((x[k + 1][2] - pred[2]) * w[0]);
        r.push((x[k + 1][3] - pred[3]) * w[1]);
    }
    Ok(r)
}

/// The numbers that fit `rows` best (rows weighted by `w`), Gauss–Newton from `start`.
fn fit_physics(
    start: &Physics,
    s: &[StateSample],
    x: &[[f64; 4]],
    rows: &[usize],
    dt_s: f64,
    w: [f64; 2],
) -> Result<Physics, IdentifyError> {
    gauss_newton(start.p, |p| {
        residuals(&Physics { p: *p }, s, x, rows, dt_s, w)
    })
    .map(|p| Physics { p })
    .map_err(|e| match e {
        ControlError::Data(_) | ControlError::NonFinite(_) => IdentifyError::Undetermined,
        other => other.into(),
    })
}

/// The row weights: each rate row by its residual's RMS on `start`, for an equal say.
fn weights(
    start: &Physics,
    s: &[StateSample],
    x: &[[f64; 4]],
    rows: &[usize],
    dt_s: f64,
) -> Result<[f64; 2], ControlError> {
    let r0 = residuals(start, s, x, rows, dt_s, [1.0, 1.0])?;
    let rms = |j: usize| {
        let ss = r0.iter().skip(j).step_by(2).map(|v| v * v).sum::<f64>();
        (ss / rows.len().max(1) as f64).sqrt().max(1e-12)
    };
    Ok([1.0 / rms(0), 1.0 / rms(1)])
}

/// Identify from the pairs `use_k` of `s`, with `x[k]` the state of sample k: the
/// window's figures on the free regression, and the numbers, Gauss–Newton from `start`.
fn identify_pairs(
    s: &[StateSample],
    x: &[[f64; 4]],
    use_k: &[usize],
    dt_s: f64,
    b_law: f64,
    start: &Physics,
) -> Result<(Identified, Physics), IdentifyError> {
    let t = use_k.len();
    let need = P * MIN_SAMPLES_PER_REGRESSOR;
    if t < need {
        return Err(IdentifyError::TooShort { got: t, need });
    }
    // The free regression, rows are samples: Z (T×P).
    let z = DMatrix::from_fn(t, P, |i, j| {
        let k = use_k[i];
        match j {
            0..=3 => x[k][j],
            4 => s[k].u_v,
            5 => sgn(x[k][2]),
            _ => 1.0,
        }
    });
    // Columns normalized to unit RMS: the condition then compares directions, not units.
    let scale: Vec<f64> = (0..P)
        .map(|j| {
            let rms = (z.column(j).norm_squared() / t as f64).sqrt();
            if rms > 0.0 { rms } else { 1.0 }
        })
        .collect();
    let zs = DMatrix::from_fn(t, P, |i, j| z[(i, j)] / scale[j]);
    let (condition, rank) = condition(&zs);
    if rank < P {
        return Err(IdentifyError::RankDeficient { rank });
    }
    let w = weights(start, s, x, use_k, dt_s)?;
    let physics = fit_physics(start, s, x, use_k, dt_s, w)?;
    let plant = physics.plant(dt_s)?;
    // The law adds its own b·φ̇: the model its feedback output drives.
    let a = DMatrix::from_fn(4, 4, |i, j| {
        plant.a[(i, j)] + if j == 2 { plant.b[i] * b_law } else { 0.0 }
    });
    let b = DMatrix::from_fn(4, 1, |i, _| plant.b[i]);
    // How much of u the best linear feedback (with a constant) explains.
    let xs = z.columns(0, 4).into_owned();
    let x1 = DMatrix::from_fn(t, 5, |i, j| if j < 4 { xs[(i, j)] } else { 1.0 });
    let u = z.columns(4, 1).into_owned();
    let l = lstsq(&x1, &u);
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
        physics,
    ))
}

/// 2-norm condition number and numerical rank of `a`.
fn condition(a: &DMatrix<f64>) -> (f64, usize) {
    let sv = a.clone().singular_values();
    let max = sv.iter().copied().fold(0.0, f64::max);
    let min = sv.iter().copied().fold(f64::INFINITY, f64::min);
    let tol = max * a.nrows().max(a.ncols()) as f64 * f64::EPSILON;
    let rank = sv.iter().filter(|&&v| v > tol).count();
    (if min > 0.0 { max / min } else { f64::INFINITY }, rank)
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
    physics: Physics,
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
    let mut physics = Physics::of(
        nominal,
        b_law,
        poise_control::BalboaParams::default().motor_c_v,
    );
    let mut plant = physics.plant(dt_s)?;
    let mut last = None;
    for _ in 0..EM_ROUNDS {
        let states = smooth(s, run, &plant);
        let rows: Vec<usize> = (run.0..run.1 - 1)
            .filter(|&k| states[k][2].abs() > SIGN_CLEAR_RADPS)
            .collect();
        let (identified, next) = identify_pairs(s, &states, &rows, dt_s, b_law, &physics)?;
        physics = next;
        plant = physics.plant(dt_s)?;
        last = Some(Fit {
            identified,
            states,
            rows,
            physics,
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
                identify_pairs(s, &self.states, &keep, self.dt_s, self.b_law, &self.physics)
                    .map(|(id, _)| id)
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

#[cfg(test)]
mod tests {
    use super::*;
    use poise_control::{BalboaParams, dlqr};

    const DT_S: f64 = 0.01;
    const B_LAW: f64 = 0.19;

    /// A robot of other numbers than the nominal one: heavier, taller, a stronger motor,
    /// more back-EMF and friction than the law compensates, the IMU 1° off.
    fn robot() -> Physics {
        let m = BalboaParams {
            m_p_kg: 0.316 * 1.3,
            l_m: 0.023 * 1.2,
            motor_a_v_per_nm: 7.5 * 0.8,
            ..BalboaParams::default()
        }
        .model();
        Physics {
            p: Numbers::from([
                m.a[(2, 1)],
                m.a[(3, 1)],
                m.b[(2, 0)],
                m.b[(3, 0)],
                0.25,
                0.5,
                1f64.to_radians(),
            ]),
        }
    }

    /// `p` as a simulated linear plant sees it: the back-EMF taken at the sample and held
    /// over the tick, not acting through it.
    fn held(p: &Physics) -> Plant {
        let no_emf = Physics {
            p: Numbers::from_fn(|i, _| if i == 4 { 0.0 } else { p.p[i] }),
        };
        let mut pl = no_emf.plant(DT_S).unwrap();
        let b = pl.b;
        for i in 0..4 {
            pl.a[(i, 2)] -= b[i] * p.p[4];
        }
        pl.d = -b * p.p[5];
        pl
    }

    /// The law's view of `pl`: what a design on the identified model should see.
    fn law_view(pl: &Plant) -> DiscreteStateSpace {
        DiscreteStateSpace::new(
            DMatrix::from_fn(4, 4, |i, j| {
                pl.a[(i, j)] + if j == 2 { pl.b[i] * B_LAW } else { 0.0 }
            }),
            DMatrix::from_fn(4, 1, |i, _| pl.b[i]),
            DT_S,
        )
        .unwrap()
    }

    fn lqr_gain(m: &DiscreteStateSpace) -> DMatrix<f64> {
        dlqr(
            &m.a,
            &m.b,
            &DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 1.0, 0.01, 0.01])),
            &DMatrix::from_element(1, 1, 16.0),
        )
        .unwrap()
        .k
    }

    /// 20 s of `pl` (pitch offset `offset_rad`) under an LQR law designed on its own
    /// model, with ±0.5 V of a pseudo-random binary excitation switching every 50 ms,
    /// measured without noise.
    fn record(pl: &Plant, offset_rad: f64) -> Vec<StateSample> {
        let k = lqr_gain(&law_view(pl));
        let offset = Vector4::new(0.0, offset_rad, 0.0, 0.0);
        let (mut x, mut lfsr) = (Vector4::new(0.0, 0.02, 0.0, 0.0), 0xACE1u16);
        let mut e = 0.5;
        (0..2000u64)
            .map(|tick| {
                if tick % 5 == 0 {
                    // 16-bit Fibonacci LFSR: a binary sequence with no period inside 20 s.
                    let bit = (lfsr ^ (lfsr >> 2) ^ (lfsr >> 3) ^ (lfsr >> 5)) & 1;
                    lfsr = (lfsr >> 1) | (bit << 15);
                    e = if bit == 1 { 0.5 } else { -0.5 };
                }
                let measured = x + offset;
                let u_law = -(0..4).map(|j| k[(0, j)] * measured[j]).sum::<f64>();
                let u_v = u_law + B_LAW * x[2] + 0.4 * sgn(x[2]) + e;
                let sample = StateSample {
                    tick,
                    x: measured.into(),
                    u_v,
                    flags: flags::ARMED,
                    ..StateSample::default()
                };
                x = pl.a * x + pl.b * u_v + pl.d * sgn(x[2]);
                sample
            })
            .collect()
    }

    /// From the nominal model, a robot 20–30 % off it is found well enough that the LQR
    /// gain on the identified model is within 2 % of the one on its exact model (0.3 %),
    /// and within a quarter of the nominal model's distance (20 %); its numbers to 10 %
    /// (gravity), 5 % (input gains) and 2 % (the rest). The numbers settle 5–7 % off in
    /// a₃₂ and a₄₂ even on noise-free data: the expectation–maximization over smoothed
    /// states has a biased fixed point (20 rounds instead of 5 do not move it), where the
    /// states' errors and the numbers' trade off in the gain. The same robot as a linear
    /// plant (back-EMF held over the tick) gives a gain within 1.2 % of its own (the
    /// nominal's: 7 %).
    #[test]
    fn a_robot_off_the_model_is_found_and_designed_for_on_either_plant() {
        let nominal = c2d(&BalboaParams::default().model(), DT_S).unwrap();
        let truth = robot();
        for (plant, physics) in [("physical", true), ("linear", false)] {
            let pl = if physics {
                truth.plant(DT_S).unwrap()
            } else {
                held(&truth)
            };
            let fit = identify(&record(&pl, truth.p[6]), DT_S, B_LAW, &nominal).unwrap();
            if physics {
                for (i, (got, want)) in fit.physics.p.iter().zip(truth.p.iter()).enumerate() {
                    let tol = [0.1, 0.1, 0.05, 0.05, 0.02, 0.02, 0.02][i];
                    assert!(
                        (got - want).abs() <= tol * want.abs(),
                        "number {i} is {got}, the robot's {want}"
                    );
                }
            }
            let k_star = lqr_gain(&law_view(&pl));
            let k = lqr_gain(&fit.identified.model);
            let step = (&k - &k_star).norm() / k_star.norm();
            let nominal_step = (&lqr_gain(&nominal) - &k_star).norm() / k_star.norm();
            assert!(step < 0.02, "{plant}: K {k} against the robot's {k_star}");
            assert!(
                step < 0.25 * nominal_step,
                "{plant}: {step} against {nominal_step}"
            );
        }
    }
}
