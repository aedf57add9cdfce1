//! What a window of samples says about the loop: the cost J with a target's weights, and
//! the figures the trial's revert rules and the report use.

use crate::target::Weights;
use poise_ipc::{StateSample, state_flags as flags};

/// Which state J is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateOf {
    /// The estimate x̂ the controller acted on (a real robot has nothing else).
    Estimate,
    /// The simulated plant's truth (the bench's evaluation).
    Truth,
}

/// Figures of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    /// J = mean(q_φ·(φ − r)² + q_int·x_I² + R·u²).
    pub j: f64,
    /// max |θ| \[rad\].
    pub theta_max_rad: f64,
    /// σ of θ \[rad\].
    pub theta_sigma_rad: f64,
    /// RMS of u \[V\].
    pub u_rms_v: f64,
    /// Mean of u \[V\].
    pub u_mean_v: f64,
    /// Mean |φ − r| \[rad\].
    pub phi_err_mean_rad: f64,
    /// Share of the ticks saturated (0..1).
    pub saturated: f64,
    /// Ticks in the window.
    pub ticks: usize,
}

/// The figures of `s` (an empty window gives NaN figures).
pub fn figures(s: &[StateSample], w: Weights, dt_s: f64, of: StateOf) -> Figures {
    let n = s.len().max(1) as f64;
    let state = |x: &StateSample| match of {
        StateOf::Estimate => x.x,
        StateOf::Truth if x.x_true[0].is_finite() => x.x_true,
        StateOf::Truth => x.x,
    };
    let mut x_int = 0.0;
    let (mut j, mut th_max, mut th_sum, mut th_sq, mut u_sq, mut u_sum, mut e_sum, mut sat) =
        (0.0, 0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for x in s {
        let st = state(x);
        let e = st[0] - x.r_rad;
        x_int += dt_s * e;
        j += w.q_phi * e * e + w.q_int * x_int * x_int + w.r * x.u_v * x.u_v;
        th_max = th_max.max(st[1].abs());
        th_sum += st[1];
        th_sq += st[1] * st[1];
        u_sq += x.u_v * x.u_v;
        u_sum += x.u_v;
        e_sum += e.abs();
        sat += x.has(flags::SATURATED) as usize;
    }
    let nan = |v: f64| if s.is_empty() { f64::NAN } else { v };
    let th_mean = th_sum / n;
    Figures {
        j: nan(j / n),
        theta_max_rad: nan(th_max),
        theta_sigma_rad: nan((th_sq / n - th_mean * th_mean).max(0.0).sqrt()),
        u_rms_v: nan((u_sq / n).sqrt()),
        u_mean_v: nan(u_sum / n),
        phi_err_mean_rad: nan(e_sum / n),
        saturated: nan(sat as f64 / n),
        ticks: s.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn j_weighs_the_wheel_error_its_integral_and_u() {
        let w = Weights {
            q_phi: 1.0,
            q_int: 2.0,
            r: 16.0,
        };
        let s: Vec<StateSample> = (0..4)
            .map(|k| StateSample {
                tick: k,
                x: [0.5, 0.01 * k as f64, 0.0, 0.0],
                r_rad: 0.25,
                u_v: 0.5,
                flags: if k == 3 { flags::SATURATED } else { 0 },
                ..Default::default()
            })
            .collect();
        let f = figures(&s, w, 0.1, StateOf::Estimate);
        // e = 0.25 each tick, x_I = 0.025·k for k = 1..4, u² = 0.25.
        let xi: f64 = (1..=4).map(|k| (0.025 * k as f64).powi(2)).sum::<f64>() / 4.0;
        let want = 0.0625 + 2.0 * xi + 16.0 * 0.25;
        assert!((f.j - want).abs() < 1e-12, "{} vs {want}", f.j);
        assert!((f.theta_max_rad - 0.03).abs() < 1e-15);
        assert_eq!(f.saturated, 0.25);
        assert!((f.u_rms_v - 0.5).abs() < 1e-15);
        assert!(figures(&[], w, 0.1, StateOf::Estimate).j.is_nan());
    }
}
