//! The model-based designs of the reference work behind one call, so the tuner, the
//! plugins and the daemon compute a gain the same way: LQR with a cost factor, Bessel and
//! ITAE pole placement scaled to a settling time, each continuous or discrete, and each
//! with integral action ([`design_integral`]: LQI, or the n + 1 pole set placed on the
//! model augmented with ∫(φ − r) dt, see [`crate::integral`]).

use crate::c2d::c2d;
use crate::dd::{DataSet, DdResult, Excitation, Prefilter, dd_place, dd_sysid, excitation, mre};
use crate::error::Result;
use crate::integral::{
    augment_integral, c2d_integral, dlqi, lqi, place_integral, place_integral_discrete,
};
use crate::lqr::{dlqr_cost_factor, lqr_cost_factor};
use crate::model::DiscreteStateSpace;
use crate::model::StateSpace;
use crate::place::place;
use crate::poles::{PoleTable, to_discrete};
use nalgebra::DMatrix;
use num_complex::Complex64;

/// Which design, with its one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// `K = lqr(A, B, diag(1, 0, …), R²)` with R the cost factor.
    Lqr {
        /// R, the input weight's square root, against 1 on the wheel angle.
        cost_factor: f64,
    },
    /// A pole table scaled by 1/t_s, placed on (A, B).
    Poles {
        /// The normalized pole set.
        table: PoleTable,
        /// The settling time t_s \[s\] the set is scaled to.
        ts_s: f64,
    },
}

/// A design request: continuous on (A, B), or discrete on the ZOH model at `dt_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec {
    /// LQR or a pole table.
    pub method: Method,
    /// Design on the ZOH model (dlqr, discrete poles exp(Δt·p)) instead of the continuous one.
    pub discrete: bool,
    /// The sampling period Δt \[s\] of the ZOH model.
    pub dt_s: f64,
}

/// A designed gain with its closed-loop poles.
#[derive(Debug, Clone, PartialEq)]
pub struct Designed {
    /// u = −K x (m×n).
    pub k: DMatrix<f64>,
    /// Closed-loop poles: continuous for a continuous design, discrete for a discrete one.
    pub poles: Vec<Complex64>,
    /// The discrete closed-loop poles on the ZOH model, whatever the design domain: what
    /// the 100 Hz loop will actually see.
    pub poles_d: Vec<Complex64>,
}

/// Design K for `sys` as `spec` asks, and report the closed-loop poles in the design's
/// domain and on the ZOH model.
///
/// # Errors
/// What the solver reports ([`ControlError`](crate::ControlError)): a bad period, a
/// system that is not stabilizable or controllable, a pole count that does not fit.
pub fn design(sys: &StateSpace, spec: &Spec) -> Result<Designed> {
    let d = c2d(sys, spec.dt_s)?;
    let k = match (spec.method, spec.discrete) {
        (Method::Lqr { cost_factor }, false) => lqr_cost_factor(sys, cost_factor)?.k,
        (Method::Lqr { cost_factor }, true) => dlqr_cost_factor(&d, cost_factor)?.k,
        (Method::Poles { table, ts_s }, discrete) => {
            let p = table.poles(sys.n_states(), ts_s)?;
            if discrete {
                place(&d.a, &d.b, &to_discrete(&p, spec.dt_s))?
            } else {
                place(&sys.a, &sys.b, &p)?
            }
        }
    };
    let poles_d = d.closed_loop_poles(&k)?;
    let poles = if spec.discrete {
        poles_d.clone()
    } else {
        sys.closed_loop_poles(&k)?
    };
    Ok(Designed { k, poles, poles_d })
}

/// `design` on a model given as rows, with K and the poles flattened for a JSON reply:
/// what every design plugin does with its request.
///
/// # Errors
/// As [`design`], and \[`ControlError::Dimension`\] for ragged rows.
pub fn design_flat(
    a_rows: &[Vec<f64>],
    b_rows: &[Vec<f64>],
    spec: &Spec,
) -> Result<(Vec<f64>, Vec<[f64; 2]>)> {
    let sys = StateSpace::from_rows(a_rows, b_rows)?;
    let d = design(&sys, spec)?;
    Ok((
        d.k.iter().copied().collect(),
        d.poles.iter().map(|p| [p.re, p.im]).collect(),
    ))
}

/// `design` with integral action: K has n + 1 entries, the last the gain on
/// x_I = ∫(φ − r) dt. LQR becomes LQI with Q = diag(1, 0, …, 0, `q_int`), R = c²; a pole
/// table gives its n + 1 pole set scaled by 1/t_s, placed on the augmented continuous
/// model, or exp(Δt·p) on its ZOH (`discrete`). `q_int` is used by LQR only. The poles
/// are those of the augmented loop: continuous, or on the ZOH of the augmented model
/// (`poles_d`, whatever the domain).
///
/// # Errors
/// As [`design`], and [`ControlError::InvalidParameter`](crate::ControlError) for a
/// `q_int` that is not positive and finite.
pub fn design_integral(sys: &StateSpace, spec: &Spec, q_int: f64) -> Result<Designed> {
    let aug = augment_integral(sys)?;
    let aug_d = c2d_integral(sys, spec.dt_s)?;
    let k = match (spec.method, spec.discrete) {
        (Method::Lqr { cost_factor }, false) => lqi(sys, cost_factor, q_int)?.k,
        (Method::Lqr { cost_factor }, true) => dlqi(sys, spec.dt_s, cost_factor, q_int)?.k,
        (Method::Poles { table, ts_s }, discrete) => {
            let p = table.poles(aug.n_states(), ts_s)?;
            if discrete {
                place_integral_discrete(sys, spec.dt_s, &p)?
            } else {
                place_integral(sys, &p)?
            }
        }
    };
    let poles_d = aug_d.closed_loop_poles(&k)?;
    let poles = if spec.discrete {
        poles_d.clone()
    } else {
        aug.closed_loop_poles(&k)?
    };
    Ok(Designed { k, poles, poles_d })
}

/// [`design_flat`] with integral action ([`design_integral`]).
///
/// # Errors
/// As [`design_integral`].
pub fn design_flat_integral(
    a_rows: &[Vec<f64>],
    b_rows: &[Vec<f64>],
    spec: &Spec,
    q_int: f64,
) -> Result<(Vec<f64>, Vec<[f64; 2]>)> {
    let sys = StateSpace::from_rows(a_rows, b_rows)?;
    let d = design_integral(&sys, spec, q_int)?;
    Ok((
        d.k.iter().copied().collect(),
        d.poles.iter().map(|p| [p.re, p.im]).collect(),
    ))
}

/// The two data-driven methods of DESIGN.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DdMethod {
    /// Null-space columns per desired pole, K = −U0 M (X0 M)†.
    Place,
    /// [Â B̂] = X1 [X0; U0]†, then place on (Â, B̂).
    Sysid,
    /// The Balboa's six physical numbers by least squares through c2d
    /// ([`crate::graybox`]), then place on that model.
    Graybox,
}

impl std::str::FromStr for DdMethod {
    type Err = crate::error::ControlError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "place" => Ok(DdMethod::Place),
            "sysid" => Ok(DdMethod::Sysid),
            "graybox" => Ok(DdMethod::Graybox),
            other => Err(crate::error::ControlError::Data(format!(
                "method `{other}`: expected place, sysid or graybox"
            ))),
        }
    }
}

/// A data-driven design with what a control engineer checks before using it.
#[derive(Debug, Clone, PartialEq)]
pub struct DdReport {
    /// The data-driven gain (m×n), u = −K x.
    pub k: DMatrix<f64>,
    /// The model-based gain for the same discrete poles, `place(A_d, B_d, poles_d)`.
    pub k_model: DMatrix<f64>,
    /// MRE of `k` against `k_model`.
    pub mre: f64,
    /// Closed-loop discrete poles of `k` on the model.
    pub poles_model: Vec<Complex64>,
    /// Largest |z| of `poles_model`: ≥ 1 means the model calls `k` unstable.
    pub spectral_radius: f64,
    /// Whether the data determine a gain at all (see [`Excitation`]).
    pub excitation: Excitation,
    /// What was taken out of the logged input before the design.
    pub prefilter: Prefilter,
}

/// Run a data-driven method on `data` for the discrete poles `poles_d`, and judge the
/// result against the model `model_d`.
///
/// # Errors
/// What [`dd_place`] / [`dd_sysid`] report, and
/// \[`ControlError::Dimension`\] when the model does not fit the data.
pub fn dd_design(
    data: &DataSet,
    method: DdMethod,
    poles_d: &[Complex64],
    model_d: &DiscreteStateSpace,
) -> Result<DdReport> {
    dd_design_as_run(data, data, method, poles_d, model_d)
}

/// [`dd_design`] on `design` data (smoothed, re-estimated: not what the controller saw),
/// with the excitation diagnostic taken on `as_run`, the states the running controller
/// acted on and the same input, sample for sample.
///
/// Why: the running law u = −K_x x̂ holds exactly only for the controller's own x̂. Data
/// that show nothing but that law still look excited once x̂ is smoothed or re-estimated
/// (the new states are no longer an exact linear function of u), so a diagnostic on
/// `design` would call them excited and return a gain they cannot determine. When
/// `as_run` is flagged the gain is its running gain K_x, as [`dd_place`] does; when the
/// design data are flagged themselves (too smooth to be full rank), theirs.
///
/// # Errors
/// As [`dd_design`]; [`ControlError::Dimension`](crate::ControlError::Dimension) when the two
/// data sets differ in shape.
pub fn dd_design_as_run(
    design: &DataSet,
    as_run: &DataSet,
    method: DdMethod,
    poles_d: &[Complex64],
    model_d: &DiscreteStateSpace,
) -> Result<DdReport> {
    if (design.n_states(), design.n_inputs(), design.samples())
        != (as_run.n_states(), as_run.n_inputs(), as_run.samples())
    {
        return Err(crate::error::ControlError::Dimension(format!(
            "design data are {}x{} (+{} inputs), the as-run data {}x{} (+{} inputs)",
            design.n_states(),
            design.samples(),
            design.n_inputs(),
            as_run.n_states(),
            as_run.samples(),
            as_run.n_inputs()
        )));
    }
    let r = run_method(design, method, poles_d, model_d)?;
    let seen = if std::ptr::eq(design, as_run) {
        r.excitation.clone()
    } else {
        excitation(as_run)
    };
    judge(r, seen, poles_d, model_d)
}

/// [`dd_design`] on `design` data with the excitation diagnostic `seen` already taken
/// (by [`crate::dd::excitation_as_run`] on the controller's own output): flagged, the gain
/// is its running gain, which must then have the design's n columns.
///
/// # Errors
/// As [`dd_design`]; [`ControlError::Dimension`](crate::ControlError::Dimension) when the
/// running gain of `seen` is not m×n of the design data.
pub fn dd_design_seen(
    design: &DataSet,
    seen: Excitation,
    method: DdMethod,
    poles_d: &[Complex64],
    model_d: &DiscreteStateSpace,
) -> Result<DdReport> {
    if seen.running_gain.shape() != (design.n_inputs(), design.n_states()) {
        return Err(crate::error::ControlError::Dimension(format!(
            "the as-run running gain is {}x{}, the design data have {} inputs and {} states",
            seen.running_gain.nrows(),
            seen.running_gain.ncols(),
            design.n_inputs(),
            design.n_states()
        )));
    }
    let r = run_method(design, method, poles_d, model_d)?;
    judge(r, seen, poles_d, model_d)
}

fn run_method(
    design: &DataSet,
    method: DdMethod,
    poles_d: &[Complex64],
    model_d: &DiscreteStateSpace,
) -> Result<DdResult> {
    match method {
        DdMethod::Place => dd_place(design, poles_d),
        DdMethod::Sysid => dd_sysid(design, poles_d),
        DdMethod::Graybox => crate::graybox::dd_graybox(design, poles_d, model_d.dt_s),
    }
}

/// The gain and diagnostic to report from design result `r` and the as-run diagnostic
/// `seen`, judged on the model.
fn judge(
    r: DdResult,
    seen: Excitation,
    poles_d: &[Complex64],
    model_d: &DiscreteStateSpace,
) -> Result<DdReport> {
    let (k, excitation) = if seen.running_controller_only {
        (seen.running_gain.clone(), seen)
    } else if r.excitation.running_controller_only {
        (r.k, r.excitation)
    } else {
        (r.k, seen)
    };
    let k_model = place(&model_d.a, &model_d.b, poles_d)?;
    let poles_model = model_d.closed_loop_poles(&k)?;
    let spectral_radius = poles_model.iter().map(|p| p.norm()).fold(0.0, f64::max);
    Ok(DdReport {
        mre: mre(&k, &k_model),
        k,
        k_model,
        poles_model,
        spectral_radius,
        excitation,
        prefilter: r.prefilter,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::balboa_reference;
    use crate::poles::to_discrete;

    #[test]
    fn dd_design_on_noiseless_excited_data_recovers_the_model_gain() {
        use rand::{Rng, SeedableRng};
        let sys = c2d(&balboa_reference(), 0.01).unwrap();
        let poles_d = to_discrete(&PoleTable::Itae.poles(4, 1.0).unwrap(), 0.01);
        let k0 = place(
            &sys.a,
            &sys.b,
            &to_discrete(&PoleTable::Bessel.poles(4, 0.6).unwrap(), 0.01),
        )
        .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut x = DMatrix::from_column_slice(4, 1, &[0.0, 0.02, 0.0, 0.0]);
        let (mut xs, mut us) = (vec![], vec![]);
        for _ in 0..300 {
            xs.push([x[0], x[1], x[2], x[3]]);
            let u = -(&k0 * &x)[0] + rng.random_range(-0.5..0.5);
            us.push(u);
            x = &sys.a * &x + &sys.b * u;
        }
        xs.push([x[0], x[1], x[2], x[3]]);
        let data = DataSet::from_trajectory(&xs, &us).unwrap();
        for m in [DdMethod::Place, DdMethod::Sysid] {
            let r = dd_design(&data, m, &poles_d, &sys).unwrap();
            assert!(r.mre < 1e-8, "{m:?}: {}", r.mre);
            assert!(r.spectral_radius < 1.0);
            assert!(!r.excitation.running_controller_only);
        }
        assert!("nope".parse::<DdMethod>().is_err());
    }

    #[test]
    fn every_design_stabilizes_the_discrete_loop() {
        let sys = balboa_reference();
        for method in [
            Method::Lqr { cost_factor: 4.0 },
            Method::Poles {
                table: PoleTable::Bessel,
                ts_s: 0.6,
            },
            Method::Poles {
                table: PoleTable::Itae,
                ts_s: 1.0,
            },
        ] {
            for discrete in [false, true] {
                let r = design(
                    &sys,
                    &Spec {
                        method,
                        discrete,
                        dt_s: 0.01,
                    },
                )
                .unwrap();
                let rho = r.poles_d.iter().map(|p| p.norm()).fold(0.0, f64::max);
                assert!(rho < 1.0, "{method:?} discrete={discrete}: |z| = {rho}");
                if !discrete {
                    assert!(
                        r.poles.iter().all(|p| p.re < 0.0),
                        "{method:?}: {:?}",
                        r.poles
                    );
                }
            }
        }
    }

    #[test]
    fn integral_designs_give_five_gains_and_the_checked_bessel_gain() {
        let sys = crate::BalboaParams::default().model();
        let spec = |method, discrete| Spec {
            method,
            discrete,
            dt_s: 0.01,
        };
        let bessel = |ts_s| Method::Poles {
            table: PoleTable::Bessel,
            ts_s,
        };
        // The checked value of control::integral: Bessel-5, t_s = 1 s, discrete.
        let d = design_integral(&sys, &spec(bessel(1.0), true), 1.0).unwrap();
        assert_eq!(d.k.ncols(), 5);
        for (k, want) in
            d.k.iter()
                .zip([-0.2563, -3.9870, -0.0690, -0.3412, -0.4490])
        {
            assert!((k - want).abs() < 5e-5, "{k} vs {want}");
        }
        let want = to_discrete(&PoleTable::Bessel.poles(5, 1.0).unwrap(), 0.01);
        for p in &want {
            assert!(d.poles.iter().any(|q| (q - p).norm() < 1e-6), "{p}");
        }
        for method in [
            Method::Lqr { cost_factor: 4.0 },
            bessel(0.6),
            Method::Poles {
                table: PoleTable::Itae,
                ts_s: 1.0,
            },
        ] {
            for discrete in [false, true] {
                let d = design_integral(&sys, &spec(method, discrete), 1.0).unwrap();
                assert_eq!((d.k.ncols(), d.poles.len(), d.poles_d.len()), (5, 5, 5));
                let rho = d.poles_d.iter().map(|p| p.norm()).fold(0.0, f64::max);
                assert!(rho < 1.0, "{method:?} discrete={discrete}: |z| = {rho}");
            }
        }
        let e = design_integral(&sys, &spec(Method::Lqr { cost_factor: 4.0 }, false), 0.0);
        assert!(e.unwrap_err().to_string().contains("q_int"));
    }

    #[test]
    fn the_lqr_cost_factor_4_design_is_the_published_gain() {
        let r = design(
            &balboa_reference(),
            &Spec {
                method: Method::Lqr { cost_factor: 4.0 },
                discrete: false,
                dt_s: 0.01,
            },
        )
        .unwrap();
        for (k, want) in r.k.iter().zip([-0.25, -5.3, -0.091, -0.46]) {
            assert!(
                (k - want).abs() <= 0.5 * 10f64.powi(want.abs().log10().floor() as i32 - 1),
                "{k} vs {want}"
            );
        }
    }
}
