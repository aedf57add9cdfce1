//! Prototype pole sets (Bessel, ITAE) normalized to a 1 s settling time, their scaling to
//! a chosen settling time, the map to discrete time, and the pole specification the CLI
//! and plugins accept (`bessel:0.6`, `itae:1`, `-3+2i,-3-2i,…`).
//!
//! Bessel: the table of Franklin, Powell & Emami-Naeini (*Feedback Control of Dynamic
//! Systems*), orders 1–6. ITAE: orders 4 and 5 as the reference work used them (three
//! decimals, see DESIGN.md); orders 2, 3 and 6 are the roots of the ITAE polynomials of
//! Graham & Lathrop scaled here the same way the book scales its tables, so that the
//! 1 % settling time of the unit-step response is 1 s; order 1 is the book's −4.62 shared
//! with Bessel (the first-order prototype is the same for both criteria).

use crate::error::{ControlError, Result};
use num_complex::Complex64;
use std::fmt;
use std::str::FromStr;

/// (re, im) with im ≥ 0; a positive im stands for the conjugate pair.
type Table = [&'static [(f64, f64)]; 6];

const BESSEL_TS1: Table = [
    &[(-4.6200, 0.0)],
    &[(-4.0530, 2.3400)],
    &[(-5.0093, 0.0), (-3.9668, 3.7845)],
    &[(-4.0156, 5.0723), (-5.5281, 1.6553)],
    &[(-4.1104, 6.3142), (-5.9268, 3.0813), (-6.4480, 0.0)],
    &[(-4.2169, 7.5300), (-6.2613, 4.4018), (-7.1205, 1.4540)],
];

const ITAE_TS1: Table = [
    &[(-4.6200, 0.0)],
    &[(-4.6023, 4.6953)],
    &[(-5.9064, 0.0), (-4.3454, 8.9093)],
    &[(-4.236, 12.617), (-6.254, 4.139)],
    &[(-3.948, 13.553), (-6.040, 5.601), (-9.394, 0.0)],
    &[(-2.9885, 12.1850), (-5.5989, 7.5503), (-7.0854, 2.7705)],
];

/// Highest order the tables cover.
pub const MAX_TABLE_ORDER: usize = 6;

/// A classical prototype pole set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PoleTable {
    /// Bessel: maximally flat group delay, step response with almost no overshoot.
    Bessel,
    /// ITAE: minimises the integral of time × |error| of the step response; faster, with
    /// a few percent overshoot and lighter damping.
    Itae,
}

impl PoleTable {
    /// The table's name as the CLI and plugins spell it (`bessel`, `itae`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Bessel => "bessel",
            Self::Itae => "itae",
        }
    }

    /// The `order` continuous poles of the table for a settling time of `ts_s` seconds
    /// (the 1 s set scaled by 1/t_s), conjugate pairs adjacent, upper member first.
    ///
    /// # Errors
    /// [`ControlError::BadPoleSpec`] for a settling time that is not positive and finite,
    /// [`ControlError::UnknownPoleSet`] for an order the table does not have (4 or 5).
    pub fn poles(self, order: usize, ts_s: f64) -> Result<Vec<Complex64>> {
        if !(ts_s.is_finite() && ts_s > 0.0) {
            return Err(ControlError::BadPoleSpec(format!(
                "settling time must be positive and finite, got {ts_s} s"
            )));
        }
        if order == 0 || order > MAX_TABLE_ORDER {
            return Err(ControlError::UnknownPoleSet(format!(
                "{} of order {order} (the tables cover orders 1 to {MAX_TABLE_ORDER})",
                self.name()
            )));
        }
        let table = match self {
            Self::Bessel => &BESSEL_TS1,
            Self::Itae => &ITAE_TS1,
        };
        let mut p = Vec::with_capacity(order);
        for &(re, im) in table[order - 1] {
            p.push(Complex64::new(re, im) / ts_s);
            if im > 0.0 {
                p.push(Complex64::new(re, -im) / ts_s);
            }
        }
        debug_assert_eq!(p.len(), order);
        Ok(p)
    }
}

impl fmt::Display for PoleTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PoleTable {
    type Err = ControlError;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "bessel" => Ok(Self::Bessel),
            "itae" => Ok(Self::Itae),
            other => Err(ControlError::UnknownPoleSet(format!(
                "{other:?} (known: bessel, itae)"
            ))),
        }
    }
}

/// Discrete-time poles z = exp(Δt·s) of continuous poles s, for a zero-order-hold model
/// sampled every `dt_s` seconds.
pub fn to_discrete(poles_c: &[Complex64], dt_s: f64) -> Vec<Complex64> {
    poles_c.iter().map(|p| (p * dt_s).exp()).collect()
}

/// Where the closed-loop poles come from: a table and settling time, or a list.
#[derive(Debug, Clone, PartialEq)]
pub enum PoleSpec {
    /// A normalized table scaled by 1/t_s.
    Table {
        /// The pole table.
        table: PoleTable,
        /// The settling time t_s \[s\].
        ts_s: f64,
    },
    /// Continuous poles given one by one.
    Explicit(Vec<Complex64>),
}

impl PoleSpec {
    /// The poles for a plant with `order` states: continuous poles for a table (map them
    /// with [`to_discrete`] for a discrete design), explicit poles exactly as given.
    ///
    /// # Errors
    /// [`ControlError::PoleCount`] when an explicit list has another length than `order`;
    /// as [`PoleTable::poles`] for a table.
    pub fn resolve(&self, order: usize) -> Result<Vec<Complex64>> {
        match self {
            Self::Table { table, ts_s } => table.poles(order, *ts_s),
            Self::Explicit(p) if p.len() != order => Err(ControlError::PoleCount {
                expected: order,
                got: p.len(),
            }),
            Self::Explicit(p) => Ok(p.clone()),
        }
    }
}

impl fmt::Display for PoleSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Table { table, ts_s } => write!(f, "{table}:{ts_s}"),
            Self::Explicit(p) => {
                for (i, z) in p.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    if z.im == 0.0 {
                        write!(f, "{}", z.re)?;
                    } else {
                        write!(f, "{}{:+}i", z.re, z.im)?;
                    }
                }
                Ok(())
            }
        }
    }
}

impl FromStr for PoleSpec {
    type Err = ControlError;

    /// `bessel:0.6`, `itae:1` (table and settling time in s), or a comma-separated list of
    /// real or complex poles: `-3+2i,-3-2i,-5,-6` or `0.95,0.9+0.1j,0.9-0.1j`.
    fn from_str(s: &str) -> Result<Self> {
        let s = s.trim();
        if let Some((name, ts)) = s.split_once(':') {
            let table: PoleTable = name.parse()?;
            let ts_s: f64 = ts.trim().parse().map_err(|_| {
                ControlError::BadPoleSpec(format!(
                    "settling time {:?} in {s:?} is not a number of seconds",
                    ts.trim()
                ))
            })?;
            // Validate now so a bad spec fails when it is read, not when it is used.
            table.poles(1, ts_s)?;
            return Ok(Self::Table { table, ts_s });
        }
        if s.is_empty() {
            return Err(ControlError::BadPoleSpec(
                "empty: give a table (bessel:0.6, itae:1) or a list of poles".into(),
            ));
        }
        s.split(',')
            .map(parse_complex)
            .collect::<Result<Vec<_>>>()
            .map(Self::Explicit)
    }
}

/// One pole: `0.95`, `-3+2i`, `-3-2i`, `0.9+0.1j`, `2i`, `-i`, `1e-3-2.5e+1i`.
fn parse_complex(text: &str) -> Result<Complex64> {
    let s: String = text.chars().filter(|c| !c.is_whitespace()).collect();
    let bad = |why: &str| ControlError::BadPoleSpec(format!("pole {:?}: {why}", text.trim()));
    if s.is_empty() {
        return Err(bad("empty entry"));
    }
    let number = |t: &str| -> Result<f64> {
        let v: f64 = t
            .parse()
            .map_err(|_| bad("expected a real number or re±im i (or j)"))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(bad("not finite"))
        }
    };
    let Some(body) = s.strip_suffix(['i', 'j']) else {
        return Ok(Complex64::new(number(&s)?, 0.0));
    };
    // The sign that starts the imaginary part: the last + or − that is not the leading
    // sign and not an exponent's sign.
    let bytes = body.as_bytes();
    let split = (1..bytes.len())
        .rev()
        .find(|&k| matches!(bytes[k], b'+' | b'-') && !matches!(bytes[k - 1], b'e' | b'E'));
    let (re, im) = match split {
        Some(k) => (number(&body[..k])?, &body[k..]),
        None => (0.0, body),
    };
    let im = match im {
        "" | "+" => 1.0,
        "-" => -1.0,
        t => number(t)?,
    };
    Ok(Complex64::new(re, im))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{StateSpace, c2d};
    use nalgebra::DMatrix;

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    fn round3(x: f64) -> f64 {
        (x * 1000.0).round() / 1000.0
    }

    #[test]
    fn orders_4_and_5_equal_design_md() {
        let design: [(PoleTable, usize, &[Complex64]); 4] = [
            (
                PoleTable::Bessel,
                4,
                &[
                    c(-4.016, 5.072),
                    c(-4.016, -5.072),
                    c(-5.528, 1.655),
                    c(-5.528, -1.655),
                ],
            ),
            (
                PoleTable::Itae,
                4,
                &[
                    c(-4.236, 12.617),
                    c(-4.236, -12.617),
                    c(-6.254, 4.139),
                    c(-6.254, -4.139),
                ],
            ),
            (
                PoleTable::Bessel,
                5,
                &[
                    c(-4.110, 6.314),
                    c(-4.110, -6.314),
                    c(-5.927, 3.081),
                    c(-5.927, -3.081),
                    c(-6.448, 0.0),
                ],
            ),
            (
                PoleTable::Itae,
                5,
                &[
                    c(-3.948, 13.553),
                    c(-3.948, -13.553),
                    c(-6.040, 5.601),
                    c(-6.040, -5.601),
                    c(-9.394, 0.0),
                ],
            ),
        ];
        for (table, order, want) in design {
            let got = table.poles(order, 1.0).unwrap();
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (round3(g.re) - w.re).abs() < 1e-9 && (round3(g.im) - w.im).abs() < 1e-9,
                    "{table}-{order}: {g} vs DESIGN.md {w}"
                );
            }
        }
    }

    /// Roots of the monic polynomial sⁿ + c₁sⁿ⁻¹ + … + cₙ (companion eigenvalues).
    fn roots(coef: &[f64]) -> Vec<Complex64> {
        let n = coef.len();
        let mut a = DMatrix::zeros(n, n);
        for i in 0..n - 1 {
            a[(i, i + 1)] = 1.0;
        }
        for j in 0..n {
            a[(n - 1, j)] = -coef[n - 1 - j];
        }
        a.complex_eigenvalues().iter().copied().collect()
    }

    /// Each table row must be its prototype's roots times one common factor: catches a
    /// mistyped digit in any entry. Scaling keeps the angle, so poles match by angle.
    fn assert_scaled_prototype(table: PoleTable, protos: &[&[f64]], rtol: f64) {
        for (i, coef) in protos.iter().enumerate() {
            let order = i + 1;
            let proto = roots(coef);
            let got = table.poles(order, 1.0).unwrap();
            let factors: Vec<f64> = got
                .iter()
                .map(|z| {
                    let r = proto
                        .iter()
                        .min_by(|x, y| {
                            (x.arg() - z.arg())
                                .abs()
                                .total_cmp(&(y.arg() - z.arg()).abs())
                        })
                        .unwrap();
                    assert!(
                        (r.arg() - z.arg()).abs() < rtol,
                        "{table}-{order}: {z} vs root {r}"
                    );
                    z.norm() / r.norm()
                })
                .collect();
            let mean = factors.iter().sum::<f64>() / factors.len() as f64;
            for (z, f) in got.iter().zip(&factors) {
                assert!(
                    (f - mean).abs() <= rtol * mean,
                    "{table}-{order}: {z} is {f} x its root, the row's mean factor is {mean}"
                );
            }
        }
    }

    #[test]
    fn bessel_table_is_the_scaled_bessel_polynomials() {
        let protos: [&[f64]; 6] = [
            &[1.0],
            &[3.0, 3.0],
            &[6.0, 15.0, 15.0],
            &[10.0, 45.0, 105.0, 105.0],
            &[15.0, 105.0, 420.0, 945.0, 945.0],
            &[21.0, 210.0, 1260.0, 4725.0, 10395.0, 10395.0],
        ];
        assert_scaled_prototype(PoleTable::Bessel, &protos, 1e-4);
    }

    #[test]
    fn itae_table_is_the_scaled_itae_polynomials() {
        let protos: [&[f64]; 6] = [
            &[1.0],
            &[1.4, 1.0],
            &[1.75, 2.15, 1.0],
            &[2.1, 3.4, 2.7, 1.0],
            &[2.8, 5.0, 5.5, 3.4, 1.0],
            &[3.25, 6.6, 8.6, 7.45, 3.95, 1.0],
        ];
        // Orders 4 and 5 carry three decimals only.
        assert_scaled_prototype(PoleTable::Itae, &protos, 1e-3);
    }

    /// 1 % settling time of the unit-step response of Π(−pᵢ) / Π(s − pᵢ).
    fn settling_time_s(poles: &[Complex64]) -> f64 {
        // Real coefficients of Π(s − pᵢ), highest power first.
        let mut poly = vec![c(1.0, 0.0)];
        for p in poles {
            let mut next = vec![c(0.0, 0.0); poly.len() + 1];
            for (i, q) in poly.iter().enumerate() {
                next[i] += q;
                next[i + 1] -= q * p;
            }
            poly = next;
        }
        let n = poles.len();
        let mut a = DMatrix::zeros(n, n);
        for i in 0..n - 1 {
            a[(i, i + 1)] = 1.0;
        }
        for j in 0..n {
            a[(n - 1, j)] = -poly[n - j].re;
        }
        let mut b = DMatrix::zeros(n, 1);
        b[(n - 1, 0)] = 1.0;
        let dt_s = 1e-4;
        let d = c2d(&StateSpace { a, b }, dt_s).unwrap();
        let dc = poly[n].re;
        let mut x = DMatrix::<f64>::zeros(n, 1);
        let mut last_outside_s = 0.0;
        for k in 1..=30_000 {
            x = &d.a * &x + &d.b;
            if (dc * x[(0, 0)] - 1.0).abs() > 0.01 {
                last_outside_s = k as f64 * dt_s;
            }
        }
        last_outside_s
    }

    #[test]
    fn every_table_settles_in_about_one_second_and_scales_with_ts() {
        for table in [PoleTable::Bessel, PoleTable::Itae] {
            for order in 1..=MAX_TABLE_ORDER {
                let p = table.poles(order, 1.0).unwrap();
                assert_eq!(p.len(), order);
                assert!(p.iter().all(|z| z.re < 0.0), "{table}-{order} unstable");
                // Closed under conjugation.
                for z in &p {
                    assert!(p.iter().any(|w| (w - z.conj()).norm() == 0.0));
                }
                // The book's Bessel entries run up to 0.4 % fast of the exact 1 % settling.
                let ts = settling_time_s(&p);
                assert!(
                    (0.99..=1.0005).contains(&ts),
                    "{table}-{order}: t_s = {ts} s"
                );
                let half = table.poles(order, 0.5).unwrap();
                for (h, z) in half.iter().zip(&p) {
                    assert!((h - z * 2.0).norm() <= 1e-12 * z.norm());
                }
            }
        }
    }

    #[test]
    fn orders_and_settling_times_out_of_range_are_refused() {
        let e = PoleTable::Bessel.poles(7, 1.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown pole table: bessel of order 7 (the tables cover orders 1 to 6)"
        );
        assert!(matches!(
            PoleTable::Itae.poles(0, 1.0),
            Err(ControlError::UnknownPoleSet(_))
        ));
        for ts in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = PoleTable::Itae.poles(4, ts).unwrap_err();
            assert!(
                e.to_string()
                    .contains("settling time must be positive and finite"),
                "{e}"
            );
        }
    }

    #[test]
    fn discrete_poles_are_the_exponential_map() {
        let pc = PoleTable::Bessel.poles(4, 1.0).unwrap();
        let pd = to_discrete(&pc, 0.01);
        for (s, z) in pc.iter().zip(&pd) {
            assert!((z.norm() - (0.01 * s.re).exp()).abs() < 1e-15);
            assert!((z.arg() - 0.01 * s.im).abs() < 1e-15);
            assert!(z.norm() < 1.0);
        }
        assert_eq!(to_discrete(&[c(0.0, 0.0)], 0.01), vec![c(1.0, 0.0)]);
    }

    #[test]
    fn table_specs_parse() {
        let s: PoleSpec = "bessel:0.6".parse().unwrap();
        assert_eq!(
            s,
            PoleSpec::Table {
                table: PoleTable::Bessel,
                ts_s: 0.6
            }
        );
        let s: PoleSpec = " ITAE : 1 ".parse().unwrap();
        assert_eq!(
            s,
            PoleSpec::Table {
                table: PoleTable::Itae,
                ts_s: 1.0
            }
        );
        assert_eq!(s.to_string(), "itae:1");
        let p = s.resolve(4).unwrap();
        assert_eq!(p, PoleTable::Itae.poles(4, 1.0).unwrap());
        let p = "bessel:0.5"
            .parse::<PoleSpec>()
            .unwrap()
            .resolve(4)
            .unwrap();
        assert!((p[0] - c(-8.0312, 10.1446)).norm() < 1e-12, "{}", p[0]);
    }

    #[test]
    fn explicit_specs_parse() {
        let s: PoleSpec = "-3+2i, -3-2i,0.95, 0.9+0.1j,0.9-0.1j".parse().unwrap();
        let want = vec![
            c(-3.0, 2.0),
            c(-3.0, -2.0),
            c(0.95, 0.0),
            c(0.9, 0.1),
            c(0.9, -0.1),
        ];
        assert_eq!(s, PoleSpec::Explicit(want.clone()));
        assert_eq!(s.resolve(5).unwrap(), want);
        // Round trip through Display.
        assert_eq!(s.to_string().parse::<PoleSpec>().unwrap(), s);
        let s: PoleSpec = "1e-3-2.5e+1i,2i,-i,+j,-1.5E-2".parse().unwrap();
        assert_eq!(
            s,
            PoleSpec::Explicit(vec![
                c(1e-3, -25.0),
                c(0.0, 2.0),
                c(0.0, -1.0),
                c(0.0, 1.0),
                c(-0.015, 0.0)
            ])
        );
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        let cases = [
            ("lqr:1", "unknown pole table: \"lqr\" (known: bessel, itae)"),
            (
                "bessel:fast",
                "bad pole specification: settling time \"fast\" in \"bessel:fast\" is not a number of seconds",
            ),
            (
                "itae:-1",
                "bad pole specification: settling time must be positive and finite, got -1 s",
            ),
            (
                "",
                "bad pole specification: empty: give a table (bessel:0.6, itae:1) or a list of poles",
            ),
            ("-1,,-2", "bad pole specification: pole \"\": empty entry"),
            (
                "-3+2k",
                "bad pole specification: pole \"-3+2k\": expected a real number or re±im i (or j)",
            ),
            (
                "-3+2ii",
                "bad pole specification: pole \"-3+2ii\": expected a real number or re±im i (or j)",
            ),
            ("nan", "bad pole specification: pole \"nan\": not finite"),
            (
                "1+infi",
                "bad pole specification: pole \"1+infi\": not finite",
            ),
        ];
        for (text, msg) in cases {
            let e = text.parse::<PoleSpec>().unwrap_err();
            assert_eq!(e.to_string(), msg, "for {text:?}");
        }
        let e = PoleSpec::Explicit(vec![c(-1.0, 0.0)])
            .resolve(4)
            .unwrap_err();
        assert_eq!(
            e,
            ControlError::PoleCount {
                expected: 4,
                got: 1
            }
        );
    }
}
