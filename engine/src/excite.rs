//! Excitation signals for identification experiments, and what the tick needs to run one:
//! the signal (Gaussian, PRBS, linear chirp), its end, the cap and who asked for it.
//!
//! A signal is written `gauss:SIGMA_V`, `prbs:AMP_V[:BAND_HZ]` or `chirp:AMP_V:F0_HZ:F1_HZ`:
//!
//! ```
//! use poise_engine::excite::Signal;
//! let s: Signal = "prbs:0.8:4".parse()?;
//! assert_eq!(s, Signal::Prbs { amp_v: 0.8, band_hz: 4.0 });
//! assert_eq!(s.to_string(), "prbs:0.8:4");
//! assert!("chirp:1:5".parse::<Signal>().is_err()); // a chirp needs both frequencies
//! # Ok::<(), poise_engine::excite::SignalError>(())
//! ```
//!
//! The generator is built off the real-time thread and steps with no allocation. Every
//! value is clamped to ±cap (`[safety] excite_max_v`) whatever the signal's own amplitude.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The PRBS band when `prbs:AMP` gives none \[Hz\]: the Balboa's balancing modes lie
/// between 0.5 and 5 Hz.
pub const PRBS_BAND_DEFAULT_HZ: f64 = 5.0;

/// An excitation signal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Signal {
    /// White Gaussian noise of standard deviation `sigma_v` \[V\].
    Gauss {
        /// σ \[V\].
        sigma_v: f64,
    },
    /// A maximum-length pseudo-random binary sequence of ±`amp_v`, clocked so that its
    /// spectrum is flat up to about `band_hz` (one bit lasts 1/(2·band) s).
    Prbs {
        /// Level \[V\].
        amp_v: f64,
        /// Upper edge of the flat band \[Hz\].
        band_hz: f64,
    },
    /// A linear sweep `amp_v·sin(2π(f0·t + (f1 − f0)·t²/(2T)))` over the excitation's
    /// duration T.
    Chirp {
        /// Amplitude \[V\].
        amp_v: f64,
        /// Start frequency \[Hz\].
        f0_hz: f64,
        /// End frequency \[Hz\].
        f1_hz: f64,
    },
}

/// Why a signal text was refused; each names the text.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SignalError {
    /// Not one of the three kinds.
    #[error(
        "excitation signal `{0}`: expected gauss:SIGMA_V, prbs:AMP_V[:BAND_HZ] or chirp:AMP_V:F0_HZ:F1_HZ"
    )]
    Unknown(String),
    /// A field that is not a number, or out of its range.
    #[error("excitation signal `{text}`: {field} {value}: {expected}")]
    Field {
        /// The whole text.
        text: String,
        /// Which field.
        field: &'static str,
        /// What it said.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
}

impl std::str::FromStr for Signal {
    type Err = SignalError;
    fn from_str(text: &str) -> Result<Self, SignalError> {
        let parts: Vec<&str> = text.split(':').collect();
        let num = |i: usize, field: &'static str, expected: &'static str| {
            let v = parts[i];
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(SignalError::Field {
                    text: text.to_string(),
                    field,
                    value: v.to_string(),
                    expected,
                }),
            }
        };
        let amp = "must be a positive number of volts";
        let hz = "must be a positive number of hertz";
        match (parts[0], parts.len()) {
            ("gauss", 2) => Ok(Signal::Gauss {
                sigma_v: num(1, "SIGMA_V", amp)?,
            }),
            ("prbs", 2) => Ok(Signal::Prbs {
                amp_v: num(1, "AMP_V", amp)?,
                band_hz: PRBS_BAND_DEFAULT_HZ,
            }),
            ("prbs", 3) => Ok(Signal::Prbs {
                amp_v: num(1, "AMP_V", amp)?,
                band_hz: num(2, "BAND_HZ", hz)?,
            }),
            ("chirp", 4) => Ok(Signal::Chirp {
                amp_v: num(1, "AMP_V", amp)?,
                f0_hz: num(2, "F0_HZ", hz)?,
                f1_hz: num(3, "F1_HZ", hz)?,
            }),
            _ => Err(SignalError::Unknown(text.to_string())),
        }
    }
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Signal::Gauss { sigma_v } => write!(f, "gauss:{sigma_v}"),
            Signal::Prbs { amp_v, band_hz } => write!(f, "prbs:{amp_v}:{band_hz}"),
            Signal::Chirp {
                amp_v,
                f0_hz,
                f1_hz,
            } => write!(f, "chirp:{amp_v}:{f0_hz}:{f1_hz}"),
        }
    }
}

impl Signal {
    /// The amplitude the cap is checked against: σ for Gaussian noise, the level or
    /// amplitude otherwise \[V\].
    pub fn amplitude_v(&self) -> f64 {
        match *self {
            Signal::Gauss { sigma_v } => sigma_v,
            Signal::Prbs { amp_v, .. } | Signal::Chirp { amp_v, .. } => amp_v,
        }
    }

    /// The same signal at another amplitude (σ for Gaussian noise).
    pub fn with_amplitude(self, a_v: f64) -> Self {
        match self {
            Signal::Gauss { .. } => Signal::Gauss { sigma_v: a_v },
            Signal::Prbs { band_hz, .. } => Signal::Prbs {
                amp_v: a_v,
                band_hz,
            },
            Signal::Chirp { f0_hz, f1_hz, .. } => Signal::Chirp {
                amp_v: a_v,
                f0_hz,
                f1_hz,
            },
        }
    }
}

/// The state of one signal: steps once per tick.
#[derive(Debug, Clone)]
pub struct Generator {
    signal: Signal,
    rng: ChaCha8Rng,
    normal: Normal<f64>,
    /// PRBS: 15-bit LFSR register, ticks per bit, ticks left in this bit.
    lfsr: u16,
    bit_ticks: u32,
    left: u32,
    /// Chirp: ticks stepped, Δt and the sweep's duration.
    k: u64,
    dt_s: f64,
    sweep_s: f64,
}

impl Generator {
    /// A generator at its start. `seed` draws the noise and the PRBS register; `sweep_s`
    /// is a chirp's duration T (ignored by the others).
    pub fn new(signal: Signal, seed: u64, dt_s: f64, sweep_s: f64) -> Self {
        // The same stream the lockstep `[sim] excitation_v` always had.
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6578_6369_7465);
        let sigma = match signal {
            Signal::Gauss { sigma_v } => sigma_v,
            _ => 1.0,
        };
        let lfsr = match signal {
            // A non-zero start: the all-zero state is the LFSR's fixed point.
            Signal::Prbs { .. } => (rng.random::<u16>() & 0x7fff).max(1),
            _ => 1,
        };
        let bit_ticks = match signal {
            Signal::Prbs { band_hz, .. } => ((1.0 / (2.0 * band_hz * dt_s)).round() as u32).max(1),
            _ => 1,
        };
        Self {
            signal,
            rng,
            normal: Normal::new(0.0, sigma).unwrap_or_else(|_| Normal::new(0.0, 1.0).unwrap()),
            lfsr,
            bit_ticks,
            left: 0,
            k: 0,
            dt_s,
            sweep_s: sweep_s.max(dt_s),
        }
    }

    /// The signal it generates.
    pub fn signal(&self) -> Signal {
        self.signal
    }

    /// The next value \[V\] (unclamped).
    pub fn next_v(&mut self) -> f64 {
        match self.signal {
            Signal::Gauss { .. } => self.normal.sample(&mut self.rng),
            Signal::Prbs { amp_v, .. } => {
                if self.left == 0 {
                    // x¹⁵ + x¹⁴ + 1: period 2¹⁵ − 1 bits.
                    let bit = ((self.lfsr >> 14) ^ (self.lfsr >> 13)) & 1;
                    self.lfsr = ((self.lfsr << 1) | bit) & 0x7fff;
                    self.left = self.bit_ticks;
                }
                self.left -= 1;
                if self.lfsr & 1 == 1 { amp_v } else { -amp_v }
            }
            Signal::Chirp {
                amp_v,
                f0_hz,
                f1_hz,
            } => {
                let t = self.k as f64 * self.dt_s;
                self.k += 1;
                let phase = f0_hz * t + (f1_hz - f0_hz) * t * t / (2.0 * self.sweep_s);
                amp_v * (std::f64::consts::TAU * phase).sin()
            }
        }
    }
}

/// Why an excitation ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndCause {
    /// Its time ran out.
    Elapsed,
    /// Stopped on request.
    Stopped,
    /// The supervisor disarmed (a trip or a disarm request).
    Disarmed,
    /// A controller switch.
    ControllerSwitch,
    /// Its holder's lease lapsed (the client is gone or stuck) or was given up.
    LeaseLapsed,
    /// Another excitation replaced it.
    Replaced,
}

impl EndCause {
    /// As logged and reported.
    pub fn as_str(self) -> &'static str {
        match self {
            EndCause::Elapsed => "its time ran out",
            EndCause::Stopped => "stopped on request",
            EndCause::Disarmed => "the supervisor disarmed",
            EndCause::ControllerSwitch => "the controller was switched",
            EndCause::LeaseLapsed => "its holder's lease ended",
            EndCause::Replaced => "another excitation replaced it",
        }
    }
}

/// An excitation as the tick runs it.
#[derive(Debug, Clone)]
pub struct Excitation {
    /// The signal's state.
    pub generator: Generator,
    /// |e| is clamped to this \[V\].
    pub cap_v: f64,
    /// How many ticks it adds to u (`None`: until stopped).
    pub for_ticks: Option<u64>,
    /// Ticks it has added to u so far.
    pub ran_ticks: u64,
    /// Ends at a disarm (a request's excitation); otherwise it pauses while disarmed and
    /// resumes (the lockstep `[sim] excitation_v`, which runs from before the first arm).
    pub ends_at_disarm: bool,
    /// Ends when the lease of its holder lapses.
    pub leased: bool,
    /// The process that asked for it (0: the configuration).
    pub holder_pid: u32,
}

impl Excitation {
    /// Gaussian noise of σ `sigma_v` from the first tick to the end, paused while
    /// disarmed: the lockstep `[sim] excitation_v`.
    pub fn gaussian(sigma_v: f64, seed: u64, dt_s: f64, cap_v: f64) -> Self {
        Excitation {
            generator: Generator::new(Signal::Gauss { sigma_v }, seed, dt_s, 0.0),
            cap_v,
            for_ticks: None,
            ran_ticks: 0,
            ends_at_disarm: false,
            leased: false,
            holder_pid: 0,
        }
    }

    /// A request's excitation: `generator`'s signal for `for_ticks` ticks, clamped to
    /// `cap_v`, ended by a disarm, and by the lease of `holder_pid` if `leased`.
    pub fn requested(
        generator: Generator,
        for_ticks: u64,
        cap_v: f64,
        leased: bool,
        holder_pid: u32,
    ) -> Self {
        Excitation {
            generator,
            cap_v,
            for_ticks: Some(for_ticks),
            ran_ticks: 0,
            ends_at_disarm: true,
            leased,
            holder_pid,
        }
    }

    /// The next value, clamped to the cap \[V\].
    pub fn next_v(&mut self) -> f64 {
        self.ran_ticks += 1;
        self.generator.next_v().clamp(-self.cap_v, self.cap_v)
    }

    /// It has run all its ticks.
    pub fn done(&self) -> bool {
        self.for_ticks.is_some_and(|n| self.ran_ticks >= n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signals_parse_print_and_name_their_faults() {
        for (text, want) in [
            ("gauss:0.5", Signal::Gauss { sigma_v: 0.5 }),
            (
                "prbs:1",
                Signal::Prbs {
                    amp_v: 1.0,
                    band_hz: 5.0,
                },
            ),
            (
                "chirp:0.7:0.5:8",
                Signal::Chirp {
                    amp_v: 0.7,
                    f0_hz: 0.5,
                    f1_hz: 8.0,
                },
            ),
        ] {
            let s: Signal = text.parse().unwrap();
            assert_eq!(s, want);
            assert_eq!(s.to_string().parse::<Signal>().unwrap(), s);
        }
        assert_eq!(
            "sine:1".parse::<Signal>().unwrap_err().to_string(),
            "excitation signal `sine:1`: expected gauss:SIGMA_V, prbs:AMP_V[:BAND_HZ] or chirp:AMP_V:F0_HZ:F1_HZ"
        );
        assert_eq!(
            "prbs:-1".parse::<Signal>().unwrap_err().to_string(),
            "excitation signal `prbs:-1`: AMP_V -1: must be a positive number of volts"
        );
        assert!("gauss:NaN".parse::<Signal>().is_err());
        assert!("prbs:1:0".parse::<Signal>().is_err());
    }

    #[test]
    fn prbs_holds_its_bits_and_is_balanced() {
        // 5 Hz at 100 Hz: bits of 10 ticks.
        let mut g = Generator::new("prbs:0.8:5".parse().unwrap(), 3, 0.01, 0.0);
        let v: Vec<f64> = (0..20_000).map(|_| g.next_v()).collect();
        assert!(v.iter().all(|x| x.abs() == 0.8));
        for bit in v.chunks(10) {
            assert!(bit.iter().all(|x| *x == bit[0]), "{bit:?}");
        }
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean.abs() < 0.05, "mean {mean}");
    }

    #[test]
    fn chirp_sweeps_from_f0_to_f1() {
        // Zero crossings per second near the start and the end: 2·f.
        let (dt, t) = (0.001, 10.0);
        let mut g = Generator::new("chirp:1:1:9".parse().unwrap(), 0, dt, t);
        let v: Vec<f64> = (0..(t / dt) as usize).map(|_| g.next_v()).collect();
        let crossings = |s: &[f64]| s.windows(2).filter(|w| w[0] * w[1] < 0.0).count();
        assert!((crossings(&v[..1000]) as i64 - 3).abs() <= 1); // f ≈ 1–1.8 Hz over 1 s
        assert!((crossings(&v[9000..]) as i64 - 17).abs() <= 1); // f ≈ 8.2–9 Hz
        assert!(v.iter().all(|x| x.abs() <= 1.0));
    }

    #[test]
    fn the_cap_clamps_every_value() {
        let mut e = Excitation {
            generator: Generator::new(Signal::Gauss { sigma_v: 2.0 }, 1, 0.01, 0.0),
            cap_v: 1.5,
            for_ticks: None,
            ran_ticks: 0,
            ends_at_disarm: true,
            leased: false,
            holder_pid: 0,
        };
        let v: Vec<f64> = (0..1000).map(|_| e.next_v()).collect();
        assert!(v.iter().all(|x| x.abs() <= 1.5));
        assert!(v.iter().filter(|x| x.abs() == 1.5).count() > 100);
    }
}
