//! The publish-subscribe payloads: [`StateSample`] (every tick), [`GainSet`] (current
//! gains, history 1) and [`LoopStats`] (about once a second).
//!
//! Each is `#[repr(C)]`, `Copy`, fixed-size, heap-free, with explicit `_pad` fields so
//! there is no implicit padding: the layout written in the crate docs is the whole truth,
//! and a zeroed value is a valid value. The iceoryx2 type names carry a version suffix;
//! bump it on any layout change so an old reader fails to open the service instead of
//! misreading it.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{IpcError, Result};
use crate::text;

/// Most gain values a [`GainSet`] (and a control request) carries: K, then extras.
pub const MAX_GAIN_VALUES: usize = 16;
/// Bytes of a controller name field including its terminating NUL.
pub const CONTROLLER_NAME_LEN: usize = 32;

/// Supervisor and loop flags of a [`StateSample`] (`StateSample::flags`).
pub mod state_flags {
    /// The loop drives the motors (otherwise the supervisor forces u = 0).
    pub const ARMED: u32 = 1 << 0;
    /// `u_raw_v` was clipped to the voltage limit.
    pub const SATURATED: u32 = 1 << 1;
    /// Fall detection tripped (|θ| beyond the limit).
    pub const FELL: u32 = 1 << 2;
    /// The controller returned NaN or ±∞; u was forced to 0.
    pub const NONFINITE_OUTPUT: u32 = 1 << 3;
    /// The plugin panicked or reported an error.
    pub const PLUGIN_FAULT: u32 = 1 << 4;
    /// No fresh sensor frame for this tick.
    pub const STALE_SENSOR: u32 = 1 << 5;
    /// A gain trial is running (it reverts unless confirmed).
    pub const TRIAL_ACTIVE: u32 = 1 << 6;
    /// A trial was reverted at this tick.
    pub const TRIAL_REVERTED: u32 = 1 << 7;
    /// New gains took effect at this tick.
    pub const GAINS_CHANGED: u32 = 1 << 8;
    /// A new controller instance took effect at this tick.
    pub const CONTROLLER_CHANGED: u32 = 1 << 9;
    /// The previous tick overran its deadline.
    pub const OVERRUN: u32 = 1 << 10;
    /// An excitation is added to u at this tick (`StateSample::excitation_v`, which may
    /// itself be 0 at a PRBS edge or a chirp's zero crossing).
    pub const EXCITING: u32 = 1 << 11;

    /// Every flag with its name, in bit order (for printing and for the Python mirror).
    pub const ALL: [(u32, &str); 12] = [
        (ARMED, "ARMED"),
        (SATURATED, "SATURATED"),
        (FELL, "FELL"),
        (NONFINITE_OUTPUT, "NONFINITE_OUTPUT"),
        (PLUGIN_FAULT, "PLUGIN_FAULT"),
        (STALE_SENSOR, "STALE_SENSOR"),
        (TRIAL_ACTIVE, "TRIAL_ACTIVE"),
        (TRIAL_REVERTED, "TRIAL_REVERTED"),
        (GAINS_CHANGED, "GAINS_CHANGED"),
        (CONTROLLER_CHANGED, "CONTROLLER_CHANGED"),
        (OVERRUN, "OVERRUN"),
        (EXCITING, "EXCITING"),
    ];

    /// The names of the flags set in `flags`, `|`-separated in bit order (empty when none
    /// is set): what `poise watch` prints and what a recording's `flag_names` holds.
    ///
    /// ```
    /// use poise_ipc::state_flags::{self, ARMED, SATURATED};
    /// assert_eq!(state_flags::names(ARMED | SATURATED), "ARMED|SATURATED");
    /// assert_eq!(state_flags::names(0), "");
    /// ```
    pub fn names(flags: u32) -> String {
        let set: Vec<&str> = ALL
            .iter()
            .filter(|(bit, _)| flags & bit != 0)
            .map(|(_, name)| *name)
            .collect();
        set.join("|")
    }
}

/// One tick of the loop, published on `poise/<instance>/state`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("poise::StateSample::v3")]
#[repr(C)]
pub struct StateSample {
    /// Tick number k since the loop started.
    pub tick: u64,
    /// CLOCK_MONOTONIC at the tick's start \[ns\] (virtual in lockstep simulation).
    pub time_ns: u64,
    /// Estimated state \[φ, θ, φ̇, θ̇\] \[rad, rad, rad/s, rad/s\].
    pub x: [f64; 4],
    /// Plant truth in simulation, NaN on hardware.
    pub x_true: [f64; 4],
    /// Reference wheel angle r(t) \[rad\].
    pub r_rad: f64,
    /// Voltage applied to the motors after the supervisor \[V\].
    pub u_v: f64,
    /// Controller output before the supervisor \[V\].
    pub u_raw_v: f64,
    /// Id of the gain set in use.
    pub gain_id: u64,
    /// Id of the controller instance in use.
    pub controller_id: u32,
    /// Bits of [`state_flags`].
    pub flags: u32,
    /// Wake time minus deadline \[ns\] (negative if woken early).
    pub wake_latency_ns: i64,
    /// Time from wake to publish of the previous tick \[ns\].
    pub compute_ns: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
    /// Excitation added to u (identification experiments), 0 otherwise \[V\].
    pub excitation_v: f64,
    /// The raw measurement x̂ was made from (the firmware's SENSOR frame, or the simulated
    /// one): accumulated encoder counts, left and right, wrapping (161 per wheel radian).
    pub enc_counts: [i32; 2],
    /// Raw measurement: gyro pitch rate, bias and noise included \[rad/s\].
    pub gyro_radps: f64,
    /// Raw measurement: accelerometer \[x, z\] in the body frame \[LSB, 0.061 mg each\].
    pub accel_lsb: [i16; 2],
    /// Raw measurement: board time at sampling \[µs\], wrapping (0 before the first frame).
    pub board_time_us: u32,
    /// The controller's output before its own compensation, the excitation, the switch
    /// transfer and the limits: for state feedback −K·(x − x_ref) − K₅·x₅ \[V\]; NaN when
    /// the plugin does not report it.
    pub u_fb_v: f64,
    /// The integral state x₅ = ∫(φ − r) dt the controller used at this tick \[rad·s\];
    /// NaN without integral action.
    pub x_int: f64,
}

impl Default for StateSample {
    fn default() -> Self {
        Self {
            tick: 0,
            time_ns: 0,
            x: [0.0; 4],
            x_true: [f64::NAN; 4],
            r_rad: 0.0,
            u_v: 0.0,
            u_raw_v: 0.0,
            gain_id: 0,
            controller_id: 0,
            flags: 0,
            wake_latency_ns: 0,
            compute_ns: 0,
            _pad0: 0,
            excitation_v: 0.0,
            enc_counts: [0; 2],
            gyro_radps: 0.0,
            accel_lsb: [0; 2],
            board_time_us: 0,
            u_fb_v: f64::NAN,
            x_int: f64::NAN,
        }
    }
}

impl StateSample {
    /// True when every bit of `flag` is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }
}

/// Where a gain set came from (`GainSet::source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum GainSource {
    /// The daemon's config file at start.
    Config = 0,
    /// `poise gains set`.
    Cli = 1,
    /// `poise tune --apply`.
    Tune = 2,
    /// An explicit revert request.
    Revert = 3,
    /// A trial ran out unconfirmed and was reverted.
    TrialRevert = 4,
    /// Config reload (SIGHUP).
    Reload = 5,
    /// `poise autotune`, on trial (reverted unless the round keeps it).
    AutotuneTrial = 6,
    /// `poise autotune`: the set a round tried, measured and kept.
    Autotune = 7,
}

impl GainSource {
    /// Every source, by discriminant.
    pub const ALL: [GainSource; 8] = [
        GainSource::Config,
        GainSource::Cli,
        GainSource::Tune,
        GainSource::Revert,
        GainSource::TrialRevert,
        GainSource::Reload,
        GainSource::AutotuneTrial,
        GainSource::Autotune,
    ];

    /// As the messages, the recordings and the CLI say it.
    ///
    /// ```
    /// use poise_ipc::GainSource;
    /// assert_eq!(GainSource::Autotune.name(), "autotune");
    /// assert_eq!(GainSource::from_name("trial_revert"), Some(GainSource::TrialRevert));
    /// ```
    pub fn name(self) -> &'static str {
        match self {
            GainSource::Config => "config",
            GainSource::Cli => "cli",
            GainSource::Tune => "tune",
            GainSource::Revert => "revert",
            GainSource::TrialRevert => "trial_revert",
            GainSource::Reload => "reload",
            GainSource::AutotuneTrial => "autotune_trial",
            GainSource::Autotune => "autotune",
        }
    }

    /// The source of a name ([`GainSource::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl TryFrom<u32> for GainSource {
    type Error = IpcError;
    fn try_from(v: u32) -> Result<Self> {
        Ok(match v {
            0 => GainSource::Config,
            1 => GainSource::Cli,
            2 => GainSource::Tune,
            3 => GainSource::Revert,
            4 => GainSource::TrialRevert,
            5 => GainSource::Reload,
            6 => GainSource::AutotuneTrial,
            7 => GainSource::Autotune,
            value => {
                return Err(IpcError::UnknownDiscriminant {
                    what: "GainSource",
                    value,
                });
            }
        })
    }
}

/// The active gain set, published on `poise/<instance>/gains` with history 1 so a late
/// subscriber gets the current one at once.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("poise::GainSet::v1")]
#[repr(C)]
pub struct GainSet {
    /// Monotonic id of this gain set (0 = none yet).
    pub gain_id: u64,
    /// Tick at which it took effect.
    pub applied_tick: u64,
    /// How many of `values` are used.
    pub len: u32,
    /// A [`GainSource`] discriminant.
    pub source: u32,
    /// K (4 entries for the Balboa), then the controller's extra parameters.
    pub values: [f64; MAX_GAIN_VALUES],
    /// Controller (plugin) name, UTF-8, NUL-padded, at most 31 bytes.
    pub controller: [u8; CONTROLLER_NAME_LEN],
}

impl Default for GainSet {
    fn default() -> Self {
        Self {
            gain_id: 0,
            applied_tick: 0,
            len: 0,
            source: GainSource::Config as u32,
            values: [0.0; MAX_GAIN_VALUES],
            controller: [0; CONTROLLER_NAME_LEN],
        }
    }
}

impl GainSet {
    /// A gain set; errors when `values` has more than 16 entries or the name is too long.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] for more than 16 values, [`IpcError::TextTooLong`] /
    /// [`IpcError::TextContainsNul`] for the controller name.
    pub fn new(
        gain_id: u64,
        applied_tick: u64,
        source: GainSource,
        controller: &str,
        values: &[f64],
    ) -> Result<Self> {
        let mut g = GainSet {
            gain_id,
            applied_tick,
            source: source as u32,
            ..GainSet::default()
        };
        g.set_values(values)?;
        g.set_controller(controller)?;
        Ok(g)
    }

    /// Replaces the values (clearing unused entries to 0).
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] for more than 16 values.
    pub fn set_values(&mut self, values: &[f64]) -> Result<()> {
        self.len = copy_values(&mut self.values, values, "GainSet::values")?;
        Ok(())
    }

    /// The used values; errors when a foreign writer set `len` beyond 16.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`].
    pub fn values(&self) -> Result<&[f64]> {
        used_values(&self.values, self.len, "GainSet::values")
    }

    /// Sets the controller name (at most 31 bytes, no NUL).
    ///
    /// # Errors
    /// [`IpcError::TextTooLong`] or [`IpcError::TextContainsNul`].
    pub fn set_controller(&mut self, name: &str) -> Result<()> {
        text::write_checked(&mut self.controller, name, "GainSet::controller")
    }

    /// The controller name.
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`].
    pub fn controller(&self) -> Result<&str> {
        text::read(&self.controller, "GainSet::controller")
    }

    /// The source as an enum.
    ///
    /// # Errors
    /// [`IpcError::UnknownDiscriminant`].
    pub fn source(&self) -> Result<GainSource> {
        GainSource::try_from(self.source)
    }
}

/// Copies `src` into `dst`, zeroing the rest; returns the length.
pub(crate) fn copy_values(dst: &mut [f64], src: &[f64], field: &'static str) -> Result<u32> {
    if src.len() > dst.len() {
        return Err(IpcError::TooManyValues {
            field,
            len: src.len(),
            max: dst.len(),
        });
    }
    dst.fill(0.0);
    dst[..src.len()].copy_from_slice(src);
    Ok(src.len() as u32)
}

pub(crate) fn used_values<'a>(
    values: &'a [f64],
    len: u32,
    field: &'static str,
) -> Result<&'a [f64]> {
    values.get(..len as usize).ok_or(IpcError::TooManyValues {
        field,
        len: len as usize,
        max: values.len(),
    })
}

/// Buckets of the wake-latency histogram.
pub const LATENCY_BUCKETS: usize = 32;

/// Lower edges \[ns\] of histogram buckets 1..=31: `round(1 µs · 2^(j/2))` for j = 0..=30,
/// i.e. 1 µs, 1.414 µs, 2 µs, … , 23.17 ms, 32.768 ms (two buckets per octave).
/// Bucket 0 holds latencies below 1 µs (negative ones too); bucket i (1..=30) holds
/// `[EDGES[i-1], EDGES[i])`; bucket 31 holds everything from 32.768 ms up (beyond three
/// periods at 100 Hz).
pub const LATENCY_BUCKET_EDGES_NS: [u64; LATENCY_BUCKETS - 1] = [
    1_000, 1_414, 2_000, 2_828, 4_000, 5_657, 8_000, 11_314, 16_000, 22_627, 32_000, 45_255,
    64_000, 90_510, 128_000, 181_019, 256_000, 362_039, 512_000, 724_077, 1_024_000, 1_448_155,
    2_048_000, 2_896_309, 4_096_000, 5_792_619, 8_192_000, 11_585_238, 16_384_000, 23_170_475,
    32_768_000,
];

/// The histogram's bucket edges (see [`LATENCY_BUCKET_EDGES_NS`]).
pub fn latency_bucket_edges_ns() -> &'static [u64; LATENCY_BUCKETS - 1] {
    &LATENCY_BUCKET_EDGES_NS
}

/// The bucket a wake latency falls in. No allocation, no float: usable on the tick.
pub fn latency_bucket(latency_ns: i64) -> usize {
    if latency_ns < 0 {
        return 0;
    }
    // Number of edges <= latency = index of the bucket.
    LATENCY_BUCKET_EDGES_NS.partition_point(|&edge| edge <= latency_ns as u64)
}

/// Loop timing over one span of ticks (a window, or since start).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("poise::LoopWindow::v1")]
#[repr(C)]
pub struct LoopWindow {
    /// Ticks in the span.
    pub ticks: u64,
    /// Ticks that missed their deadline.
    pub overruns: u64,
    /// Median wake latency \[ns\].
    pub latency_p50_ns: i64,
    /// 99th percentile wake latency \[ns\].
    pub latency_p99_ns: i64,
    /// Worst wake latency \[ns\].
    pub latency_max_ns: i64,
    /// Worst compute time (wake to publish) \[ns\].
    pub compute_max_ns: u64,
    /// Wake-latency histogram, see [`LATENCY_BUCKET_EDGES_NS`].
    pub histogram: [u64; LATENCY_BUCKETS],
}

impl LoopWindow {
    /// Counts one tick into ticks, overruns, histogram and the maxima (not the
    /// percentiles, which the owner sets, e.g. from [`Self::histogram_percentile_ns`]).
    pub fn record(&mut self, wake_latency_ns: i64, compute_ns: u64, overrun: bool) {
        self.ticks += 1;
        self.overruns += overrun as u64;
        self.histogram[latency_bucket(wake_latency_ns)] += 1;
        self.latency_max_ns = self.latency_max_ns.max(wake_latency_ns);
        self.compute_max_ns = self.compute_max_ns.max(compute_ns);
    }

    /// Upper edge \[ns\] of the bucket holding quantile `q` (0..=1) of the histogram: a
    /// bound within a factor √2 of the true quantile. `None` for an empty histogram or a
    /// quantile in the open last bucket.
    pub fn histogram_percentile_ns(&self, q: f64) -> Option<u64> {
        let total: u64 = self.histogram.iter().sum();
        if total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.histogram.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return LATENCY_BUCKET_EDGES_NS.get(i).copied();
            }
        }
        None
    }
}

/// Loop statistics, published on `poise/<instance>/stats` about once a second.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("poise::LoopStats::v1")]
#[repr(C)]
pub struct LoopStats {
    /// Last tick counted.
    pub tick: u64,
    /// CLOCK_MONOTONIC when published \[ns\].
    pub time_ns: u64,
    /// Loop period \[ns\].
    pub period_ns: u64,
    /// The window since the previous `LoopStats`.
    pub window: LoopWindow,
    /// Everything since the loop started.
    pub total: LoopWindow,
}
