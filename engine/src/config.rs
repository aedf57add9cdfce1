//! The daemon's TOML configuration: the embedded default, partial files over it, and
//! validation that names the offending key.

use crate::plant::params::{PlantKey, PlantOverrides, ValueProblem};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The embedded default configuration (`poised --print-config`).
pub const DEFAULT_TOML: &str = include_str!("../poised.default.toml");

/// A whole `poised` configuration, one field per TOML table (see `poised.default.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Instance name: services are `poise/<instance>/<topic>`.
    pub instance: String,
    /// `\[loop\]`: rate and status line.
    #[serde(rename = "loop")]
    pub loop_: LoopConfig,
    /// `\[driver\]`: the simulated robot or the serial link.
    pub driver: DriverConfig,
    /// `\[sim\]`: the simulated plant and its sensors.
    pub sim: SimSection,
    /// `\[estimator\]`: how x̂ is made from the raw measurement (both drivers).
    #[serde(default)]
    pub estimator: EstimatorSection,
    /// `\[model\]`: the model gains are designed and checked on.
    pub model: ModelConfig,
    /// `\[controller\]`: the plugin the loop starts with.
    pub controller: ControllerConfig,
    /// `\[plugins\]`: where plugins are found.
    pub plugins: PluginsConfig,
    /// `\[safety\]`: supervisor limits and gain checks.
    pub safety: SafetyConfig,
    /// `\[trial\]`: bounds of a trial gain swap.
    pub trial: TrialConfig,
    /// `\[realtime\]`: scheduling, memory locking, CPU pinning.
    pub realtime: RealtimeConfig,
    /// `\[ipc\]`: a private iceoryx2 configuration (tests only).
    pub ipc: IpcSection,
    /// `\[reference\]`: r(t) at start.
    #[serde(default)]
    pub reference: ReferenceSection,
    /// `\[control\]`: who may send requests that change the loop.
    #[serde(default)]
    pub control: ControlSection,
    /// `\[service\]`: the bounds of the service thread's state.
    #[serde(default)]
    pub service: ServiceSection,
}

/// `\[loop\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Loop rate \[Hz\].
    pub rate_hz: f64,
    /// Print a live status line (only when stdout is a terminal).
    pub status_line: bool,
    /// Wake the publisher thread every this many ticks (1 = each tick). More batches the
    /// samples onto `state` and spares the loop wake-ups, delaying the stream by up to
    /// that many ticks.
    #[serde(default = "one_tick")]
    pub publisher_wake_ticks: u32,
}

fn one_tick() -> u32 {
    1
}

/// Which plant the loop drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriverKind {
    /// The simulated Balboa of poise-control.
    Sim,
    /// The real robot over its serial link.
    Serial,
}

/// `\[driver\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverConfig {
    /// `sim` or `serial`.
    pub kind: DriverKind,
    /// Serial device path (empty: find the robot by `vid`/`pid`).
    pub path: String,
    /// USB vendor id of the robot's serial port.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vid: Option<u16>,
    /// USB product id of the robot's serial port.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<u16>,
    /// Serial baud rate.
    pub baud: u32,
    /// Serial: tick on each arriving frame (the default: minimal frame → command delay)
    /// instead of on the daemon's own clock (see `run::run_paced`).
    pub paced_by_frames: bool,
    /// Ticks without a fresh sensor frame before the supervisor disarms.
    pub stale_ticks: u32,
    /// Estimate (both drivers): encoder resolution \[counts/rad\].
    pub counts_per_rad: f64,
    /// Serial: gyro scale of the SENSOR frame \[deg/s per LSB\].
    pub gyro_dps_per_lsb: f64,
    /// Estimate (both drivers): gyro bias \[deg/s\].
    pub gyro_bias_dps: f64,
    /// Estimate (both drivers): time constant of the accelerometer correction of θ \[s\].
    pub accel_tau_s: f64,
    /// Estimate (both drivers): the accelerometer's pitch at the balance point \[deg\]; the
    /// Kalman filter's starting pitch zero.
    pub pitch_zero_deg: f64,
}

/// The simulated plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// Pendulum on wheel, integrated with RK4.
    Nonlinear,
    /// x⁺ = A_d x + B_d u + w.
    Linear,
}

/// What the simulated controller's state estimate is made from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimateKind {
    /// The `[estimator]` on the simulated raw measurement, as on the robot.
    Sensors,
    /// The true state (a model simulation with full state measurement).
    Ideal,
}

/// `\[sim\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// The plant's kind, and the physical parameters in which the simulated robot differs
    /// from the model (`[sim.plant]`).
    pub plant: SimPlant,
    /// What the controller's state estimate is made from.
    pub estimate: EstimateKind,
    /// Seed of every random draw of the simulation.
    pub seed: u64,
    /// Apply the motor's reaction torque on the body.
    pub reaction_torque: bool,
    /// Nonlinear plant: σ of a random torque on the body per tick \[N m\].
    pub disturbance_nm: f64,
    /// Initial body pitch \[deg\].
    pub theta0_deg: f64,
    /// σ of white noise on the state estimate \[deg, deg/s\].
    pub measurement_noise_deg: f64,
    /// Zero error of the measured pitch \[deg\].
    pub pitch_offset_deg: f64,
    /// Dead time from the command to the motors \[ms\] (0 = none; a fraction of a tick
    /// holds the previous command for that part of it).
    pub input_delay_ms: f64,
    /// Linear plant: σ of the process noise on every state per tick \[deg, deg/s\].
    pub process_noise_deg: f64,
    /// Sensor model: gyro noise σ \[deg/s\].
    pub gyro_noise_dps: f64,
    /// Sensor model: gyro bias \[deg/s\].
    pub gyro_bias_dps: f64,
    /// Sensor model: encoder resolution \[ticks/rad\].
    pub encoder_ticks_per_rad: f64,
    /// Sensor model: random walk of the gyro bias \[deg/s per √s\] (0 = constant bias).
    #[serde(default)]
    pub gyro_bias_walk_dps_per_sqrt_s: f64,
    /// Sensor model: σ of the accelerometer's white noise on each axis \[g\].
    #[serde(default = "default_accel_noise_g")]
    pub accel_noise_g: f64,
    /// Sensor model: accelerometer bias \[x, z\] \[g\].
    #[serde(default)]
    pub accel_bias_g: [f64; 2],
    /// Sensor model: the IMU's height above the axle along the body axis \[m\].
    #[serde(default)]
    pub imu_height_m: f64,
    /// Sensor model: σ of a jitter on the encoder count before rounding \[counts\].
    #[serde(default)]
    pub encoder_jitter_counts: f64,
    /// σ of a Gaussian excitation added to u while armed \[V\] (0 = none).
    pub excitation_v: f64,
}

fn default_accel_noise_g() -> f64 {
    poise_control::sim::DEFAULT_ACCEL_SIGMA_G
}

/// `sim.plant`: which plant the simulation runs, and the physical parameters in which the
/// simulated robot differs from the nominal ones of `[model]` (only the simulated robot
/// takes them: see [`crate::plant`]). In TOML either the kind alone, `plant = "linear"` in
/// `[sim]`, or the table `[sim.plant]` of `kind` and any of `BalboaParams`' fields under
/// their own names (`m_p_kg = 0.35`).
#[derive(Debug, Clone, PartialEq)]
pub struct SimPlant {
    /// `nonlinear` or `linear`.
    pub kind: PlantKind,
    /// The simulated robot's own values.
    pub overrides: PlantOverrides,
}

impl Serialize for SimPlant {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("kind", &self.kind)?;
        for (k, v) in self.overrides.iter() {
            m.serialize_entry(k.name(), &v)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for SimPlant {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{Error, MapAccess, Visitor, value::StrDeserializer};
        struct Either;
        impl<'de> Visitor<'de> for Either {
            type Value = SimPlant;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a plant kind or a table of `kind` and physical parameters")
            }
            fn visit_str<E: Error>(self, s: &str) -> Result<SimPlant, E> {
                Ok(SimPlant {
                    kind: PlantKind::deserialize(StrDeserializer::<E>::new(s))?,
                    overrides: PlantOverrides::default(),
                })
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SimPlant, A::Error> {
                let mut kind = None;
                let mut overrides = PlantOverrides::default();
                while let Some(name) = map.next_key::<String>()? {
                    match PlantKey::from_name(&name) {
                        _ if name == "kind" => {
                            if kind.is_some() {
                                return Err(A::Error::duplicate_field("kind"));
                            }
                            kind = Some(map.next_value()?);
                        }
                        Some(k) => {
                            if overrides.get(k).is_some() {
                                return Err(A::Error::duplicate_field(k.name()));
                            }
                            overrides.set(k, map.next_value()?);
                        }
                        None => return Err(A::Error::unknown_field(&name, &SIM_PLANT_KEYS)),
                    }
                }
                Ok(SimPlant {
                    kind: kind.ok_or_else(|| A::Error::missing_field("kind"))?,
                    overrides,
                })
            }
        }
        d.deserialize_any(Either)
    }
}

/// The keys of the `[sim.plant]` table: `kind`, then [`PlantKey::NAMES`].
const SIM_PLANT_KEYS: [&str; 12] = {
    let mut keys = ["kind"; 12];
    let mut i = 0;
    while i < PlantKey::NAMES.len() {
        keys[i + 1] = PlantKey::NAMES[i];
        i += 1;
    }
    keys
};

/// `\[estimator\]`: which estimator turns the raw measurement into x̂ (the same code for the
/// simulated robot and the serial one, `poise_control::estimator`), the motor friction it
/// takes off the command to get the model input, and the Kalman filter's covariances (as
/// standard deviations). The sensor constants and the starting values (gyro bias, pitch
/// zero, the complementary filter's τ) stay in `\[driver\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorSection {
    /// `raw`, `complementary` or `kalman`.
    pub kind: poise_control::EstimatorKind,
    /// Viscous friction b of the motor \[V/(rad/s)\]: v = u − b·φ̂̇ − c·sgn φ̂̇.
    pub friction_b_v_per_radps: f64,
    /// Coulomb friction c of the motor \[V\].
    pub friction_c_v: f64,
    /// Kalman: σ of the encoder angle \[counts\] (quantization: 1/√12).
    pub encoder_sigma_counts: f64,
    /// Kalman: σ of the gyro's white noise \[deg/s\].
    pub gyro_sigma_dps: f64,
    /// Kalman: σ of the accelerometer's pitch \[rad\].
    pub accel_pitch_sigma_rad: f64,
    /// Kalman: σ of the model input per tick \[V\].
    pub input_sigma_v: f64,
    /// Kalman: σ of a body torque per tick, as the pitch whose gravity torque it equals
    /// \[rad\].
    pub body_disturbance_rad: f64,
    /// Kalman: random walk of the gyro bias \[deg/s per √s\].
    pub gyro_bias_walk_dps_per_sqrt_s: f64,
    /// Kalman: random walk of the pitch zero \[rad per √s\].
    pub pitch_zero_walk_rad_per_sqrt_s: f64,
    /// Kalman: the IMU's height above the axle along the body axis \[m\].
    pub imu_height_m: f64,
}

impl Default for EstimatorSection {
    fn default() -> Self {
        let e = poise_control::EstimatorConfig::default();
        let k = e.kalman;
        EstimatorSection {
            kind: poise_control::EstimatorKind::default(),
            friction_b_v_per_radps: e.friction_b_v_per_radps,
            friction_c_v: e.friction_c_v,
            encoder_sigma_counts: k.encoder_sigma_rad * e.counts_per_rad,
            gyro_sigma_dps: k.gyro_sigma_radps.to_degrees(),
            accel_pitch_sigma_rad: k.accel_pitch_sigma_rad,
            input_sigma_v: k.input_sigma_v,
            body_disturbance_rad: k.body_disturbance_rad,
            gyro_bias_walk_dps_per_sqrt_s: k.gyro_bias_walk_radps_per_sqrt_s.to_degrees(),
            pitch_zero_walk_rad_per_sqrt_s: k.pitch_zero_walk_rad_per_sqrt_s,
            imu_height_m: k.imu_height_m,
        }
    }
}

/// Which model gains are designed and validated on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// From the physical parameters (`BalboaParams`).
    Physical,
    /// The reference work's rounded A, B.
    Reference,
}

/// `\[model\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `physical` or `reference`.
    pub kind: ModelKind,
}

/// A plugin parameter value as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// `true` / `false`.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// A string.
    Text(String),
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Bool(v) => write!(f, "{v}"),
            ParamValue::Int(v) => write!(f, "{v}"),
            ParamValue::Float(v) => write!(f, "{v}"),
            ParamValue::Text(v) => write!(f, "{v}"),
        }
    }
}

/// `\[controller\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Plugin name (`lqr`, `bessel`, …) or path.
    pub plugin: String,
    /// Parameters handed to the plugin's create and design.
    #[serde(default)]
    pub params: BTreeMap<String, ParamValue>,
    /// Explicit gains K1..K4; when absent the plugin designs them from `params`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gains: Option<Vec<f64>>,
    /// Start with `gains` even if the model calls them unstable (for experiments).
    #[serde(default)]
    pub force: bool,
}

impl ControllerConfig {
    /// The parameters as the plugin ABI's "key=value" lines.
    pub fn params_text(&self) -> String {
        params_text(&self.params)
    }
}

/// Plugin parameters as the plugin ABI's "key=value" lines.
pub fn params_text(params: &BTreeMap<String, ParamValue>) -> String {
    params.iter().map(|(k, v)| format!("{k}={v}\n")).collect()
}

/// `\[plugins\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginsConfig {
    /// Directory of `libpoise_plugin_*.so`; empty = the executable's directory.
    pub dir: String,
}

/// `\[safety\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Arm at the first tick (if the supervisor allows it).
    pub arm_at_start: bool,
    /// Arm only when |θ| is below this \[deg\].
    pub arm_max_deg: f64,
    /// Disarm when |θ| passes this \[deg\].
    pub fall_deg: f64,
    /// Motor voltage saturation \[V\].
    pub u_max_v: f64,
    /// Largest |gain| accepted without `force`.
    pub gain_bound: f64,
    /// Slowest closed-loop decay accepted on the model \[1/s\].
    pub min_decay_per_s: f64,
    /// Largest step in u at a controller switch counted as bumpless \[V\].
    pub bumpless_v: f64,
    /// Largest excitation added to u \[V\]: a request above it is refused and its every
    /// value clamped to ±this; `[sim] excitation_v` (σ) must not exceed it.
    #[serde(default = "default_excite_max_v")]
    pub excite_max_v: f64,
}

fn default_excite_max_v() -> f64 {
    1.5
}

/// `\[trial\]`: a trial swap reverts when |θ| or |u| passes these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialConfig {
    /// Bound on |θ| during a trial \[deg\].
    pub theta_max_deg: f64,
    /// Bound on |u| during a trial \[V\].
    pub u_max_v: f64,
}

/// `\[realtime\]`: asked for, and degraded to a warning without the right.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Run the loop thread (and the serial reader) SCHED_FIFO.
    pub sched_fifo: bool,
    /// Its SCHED_FIFO priority.
    pub priority: i32,
    /// Lock the process's memory.
    pub mlockall: bool,
    /// CPU to pin the loop thread to (-1 = none).
    pub cpu: i32,
    /// The loop thread's timer slack \[ns\] (`PR_SET_TIMERSLACK`); 0 = the kernel's 50 µs.
    #[serde(default)]
    pub timer_slack_ns: u64,
    /// With two or more CPUs, give the loop thread a CPU of its own (`cpu`, or the last
    /// one) and keep every other thread of the daemon on the rest.
    #[serde(default)]
    pub isolate_loop: bool,
    /// Hold `/dev/cpu_dma_latency` at this many µs while the daemon runs (what cyclictest
    /// does, at 0): keeps the CPUs out of idle states slower to leave. -1 = leave it.
    #[serde(default = "no_dma_latency")]
    pub cpu_dma_latency_us: i32,
    /// With `mlockall`: before the first tick, touch [`crate::rt::PREFAULT_STACK_KB`] of
    /// the loop thread's stack and write the buffers the loop fills, so no tick takes a
    /// page fault on its way.
    #[serde(default = "yes")]
    pub prefault: bool,
    /// The service thread's SCHED_FIFO priority (0 = SCHED_OTHER). It answers control
    /// requests: in the FIFO class a swap reaches the mailbox within tens of µs even on a
    /// loaded machine, so it is applied by the next tick. Below `priority`: the loop
    /// always goes first.
    #[serde(default)]
    pub service_priority: i32,
}

fn no_dma_latency() -> i32 {
    -1
}

fn yes() -> bool {
    true
}

/// `\[ipc\]`: empty keys mean iceoryx2's global configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcSection {
    /// Private iceoryx2 prefix.
    pub prefix: String,
    /// Private iceoryx2 root directory.
    pub root: String,
    /// iceoryx2 config file to load; empty = iceoryx2's own search path, else its defaults.
    #[serde(default)]
    pub iceoryx2_config: String,
}

impl IpcSection {
    /// The iceoryx2 configuration of `instance` under this section: iceoryx2's global one
    /// (as deployed) when both keys are empty, else a private one for test isolation —
    /// prefix `poise_` and root `$TMPDIR/poise-iox2` standing in for an empty key. The
    /// daemon and the tools (`POISE_IPC_PREFIX` / `POISE_IPC_ROOT`) derive it here alike.
    pub fn ipc_config(&self, instance: &str) -> poise_ipc::IpcConfig {
        poise_ipc::IpcConfig::from_settings(
            instance,
            &self.prefix,
            &self.root,
            &self.iceoryx2_config,
        )
    }
}

/// The reference r(t) the loop starts with (and takes on a reload that changes it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceKind {
    /// Hold `value_rad`.
    #[default]
    Hold,
    /// The reference work's 40 s tracking scenario.
    ThesisTracking,
}

/// `\[reference\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSection {
    /// `hold` or `thesis-tracking`.
    pub mode: ReferenceKind,
    /// The held wheel angle \[rad\].
    pub value_rad: f64,
}

impl ReferenceSection {
    /// The reference r(t) this section describes.
    pub fn to_reference(&self) -> poise_control::Reference {
        match self.mode {
            ReferenceKind::Hold => poise_control::Reference::Hold {
                value_rad: self.value_rad,
            },
            ReferenceKind::ThesisTracking => poise_control::Reference::ThesisTracking,
        }
    }
}

/// `\[service\]`: what the service thread keeps, bounded so a daemon that runs for months
/// stays flat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceSection {
    /// Gain sets the gain history keeps, the newest; older ones are dropped (and counted).
    pub history_len: usize,
    /// The service thread's longest sleep \[ms\]: a control request wakes it at once; the
    /// rest (signals, the tick's events, statistics, the watchdog) is served at least this
    /// often.
    pub idle_ms: u64,
}

impl ServiceSection {
    /// The default `history_len`.
    pub const HISTORY_LEN: usize = 1000;
    /// The default `idle_ms`.
    pub const IDLE_MS: u64 = 10;
}

impl Default for ServiceSection {
    fn default() -> Self {
        ServiceSection {
            history_len: Self::HISTORY_LEN,
            idle_ms: Self::IDLE_MS,
        }
    }
}

/// Who may send control requests that change the loop (see `access.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ControlAccess {
    /// Anyone who can open the control service.
    #[default]
    Anyone,
    /// The daemon's own user, root, `users` and members of `groups`.
    Listed,
}

/// `\[control\]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    /// `anyone` or `listed`.
    pub allow: ControlAccess,
    /// Users allowed under `listed`.
    #[serde(default)]
    pub users: Vec<String>,
    /// Groups whose members are allowed under `listed`.
    #[serde(default)]
    pub groups: Vec<String>,
}

/// A configuration error: which file, and what was wrong in it.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{origin}: cannot read: {error}")]
    Read {
        /// The file.
        origin: String,
        /// What the OS said.
        #[source]
        error: std::io::Error,
    },
    /// The text is not TOML, or not a configuration (a syntax error points into the text).
    #[error("{origin}: {error}")]
    Syntax {
        /// The file (or `embedded default`) the configuration came from.
        origin: String,
        /// What the TOML parser said, naming the key and the line.
        #[source]
        error: toml::de::Error,
    },
    /// The file laid over the default does not fit the types (an unknown key, a bad
    /// variant). The parser's message has no useful span here, so it is said on one line.
    #[error("{origin}: {}", one_line(error))]
    Schema {
        /// The file the configuration came from.
        origin: String,
        /// What the TOML parser said, naming the key.
        #[source]
        error: toml::de::Error,
    },
    /// A value is out of range.
    #[error("{origin}: {error}")]
    Invalid {
        /// The file (or `embedded default`) the configuration came from.
        origin: String,
        /// Which key, which value, which rule.
        #[source]
        error: InvalidKey,
    },
}

impl ConfigError {
    /// The key and rule, when a value was out of range.
    pub fn invalid_key(&self) -> Option<&InvalidKey> {
        match self {
            ConfigError::Invalid { error, .. } => Some(error),
            _ => None,
        }
    }
}

fn one_line(e: &toml::de::Error) -> String {
    e.to_string().trim().replace('\n', " ")
}

/// One value [`Config::validate`] refused: `key = value: problem`, or `key: problem` when the
/// rule is about the key as a whole.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}{}: {problem}", value.as_ref().map(|v| format!(" = {v}")).unwrap_or_default())]
pub struct InvalidKey {
    /// The dotted key, e.g. `safety.fall_deg` (or a CLI flag a command put in its place).
    pub key: String,
    /// The value as written in the message, when the rule is about the value.
    pub value: Option<String>,
    /// The rule the value breaks.
    pub problem: Problem,
}

impl InvalidKey {
    fn new(key: impl Into<String>, value: Option<String>, problem: Problem) -> Self {
        InvalidKey {
            key: key.into(),
            value,
            problem,
        }
    }

    /// The same error said under another name (a command's flag for the key it sets).
    pub fn renamed(self, key: impl Into<String>) -> Self {
        InvalidKey {
            key: key.into(),
            ..self
        }
    }
}

/// The rule a configuration value breaks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    /// Not a finite number in `[lo, hi]`.
    #[error("must be a number in [{lo}, {hi}]")]
    OutOfRange {
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// Not a finite positive number.
    #[error("must be a positive number")]
    NotPositive,
    /// Not a finite number ≥ 0.
    #[error("must be a number >= 0")]
    Negative,
    /// `controller.gains` has the wrong length.
    #[error("{given} values given, K has 4")]
    GainCount {
        /// How many gains the file gives.
        given: usize,
    },
    /// A `control.users`/`control.groups` entry cannot be a name.
    #[error("{0:?} is not a user or group name")]
    NotAName(String),
    /// Any other rule, said in full.
    #[error("{0}")]
    Rule(&'static str),
}

impl From<ValueProblem> for Problem {
    fn from(p: ValueProblem) -> Self {
        match p {
            ValueProblem::Negative => Problem::Negative,
            ValueProblem::NotPositive => Problem::NotPositive,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Config::from_toml(DEFAULT_TOML, "embedded default").expect("the embedded default is valid")
    }
}

/// Lay `over` onto `base`, table by table, so a file only needs the keys it changes.
/// `controller.params` is replaced whole: a new plugin's parameters do not mix with the old.
fn overlay(base: &mut toml::Table, over: toml::Table, path: &str) {
    for (key, value) in over {
        let here = if path.is_empty() {
            key.clone()
        } else {
            format!("{path}.{key}")
        };
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if here != "controller.params" => {
                overlay(b, o, &here)
            }
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

impl Config {
    /// Parse a complete configuration (every key present) and validate it.
    pub fn from_toml(text: &str, source: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|error| ConfigError::Syntax {
            origin: source.to_string(),
            error,
        })?;
        cfg.validate().map_err(|error| ConfigError::Invalid {
            origin: source.to_string(),
            error,
        })?;
        Ok(cfg)
    }

    /// Parse a partial configuration laid over the embedded default, and validate it.
    pub fn from_partial_toml(text: &str, source: &str) -> Result<Config, ConfigError> {
        let origin = || source.to_string();
        // Parse the user's text on its own first, so syntax errors point into it.
        let user: toml::Table = toml::from_str(text).map_err(|error| ConfigError::Syntax {
            origin: origin(),
            error,
        })?;
        let mut merged: toml::Table = toml::from_str(DEFAULT_TOML).expect("default parses");
        // A different plugin without params must not inherit the default plugin's params.
        if let Some(toml::Value::Table(c)) = user.get("controller")
            && c.contains_key("plugin")
            && !c.contains_key("params")
            && let Some(toml::Value::Table(mc)) = merged.get_mut("controller")
        {
            mc.insert("params".into(), toml::Value::Table(toml::Table::new()));
        }
        overlay(&mut merged, user, "");
        let cfg: Config = merged.try_into().map_err(|error| ConfigError::Schema {
            origin: origin(),
            error,
        })?;
        cfg.validate().map_err(|error| ConfigError::Invalid {
            origin: origin(),
            error,
        })?;
        Ok(cfg)
    }

    /// Read a partial configuration file over the embedded default, and validate it.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            origin: path.display().to_string(),
            error,
        })?;
        Config::from_partial_toml(&text, &path.display().to_string())
    }

    /// The configuration as complete TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serializes")
    }

    /// Range checks; the message names the key and the rule.
    ///
    /// # Errors
    /// The first [`InvalidKey`], in file order.
    pub fn validate(&self) -> Result<(), InvalidKey> {
        fn range(key: &'static str, v: f64, lo: f64, hi: f64) -> Result<(), InvalidKey> {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(InvalidKey::new(
                    key,
                    Some(v.to_string()),
                    Problem::OutOfRange { lo, hi },
                ))
            }
        }
        fn positive(key: &'static str, v: f64) -> Result<(), InvalidKey> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(InvalidKey::new(
                    key,
                    Some(v.to_string()),
                    Problem::NotPositive,
                ))
            }
        }
        // A rule about the key as a whole: `key: rule`.
        let whole =
            |key: &'static str, rule: &'static str| InvalidKey::new(key, None, Problem::Rule(rule));
        // A rule about its value: `key = value: rule`.
        let value = |key: &str, v: String, rule: &'static str| {
            InvalidKey::new(key, Some(v), Problem::Rule(rule))
        };
        poise_ipc_instance_ok(&self.instance)
            .map_err(|rule| value("instance", format!("{:?}", self.instance), rule))?;
        range("loop.rate_hz", self.loop_.rate_hz, 1.0, 10_000.0)?;
        if self.driver.kind == DriverKind::Serial
            && self.driver.path.is_empty()
            && (self.driver.vid.is_none() || self.driver.pid.is_none())
        {
            return Err(whole(
                "driver.path",
                "a serial driver needs a path or both driver.vid and driver.pid",
            ));
        }
        if self.driver.baud == 0 {
            return Err(value("driver.baud", "0".into(), "must be positive"));
        }
        if self.driver.stale_ticks == 0 {
            return Err(value(
                "driver.stale_ticks",
                "0".into(),
                "must be at least 1",
            ));
        }
        positive("driver.counts_per_rad", self.driver.counts_per_rad)?;
        positive("driver.gyro_dps_per_lsb", self.driver.gyro_dps_per_lsb)?;
        range(
            "driver.gyro_bias_dps",
            self.driver.gyro_bias_dps,
            -100.0,
            100.0,
        )?;
        range("driver.accel_tau_s", self.driver.accel_tau_s, 0.01, 1000.0)?;
        range(
            "driver.pitch_zero_deg",
            self.driver.pitch_zero_deg,
            -45.0,
            45.0,
        )?;
        range("sim.theta0_deg", self.sim.theta0_deg, -45.0, 45.0)?;
        range(
            "sim.measurement_noise_deg",
            self.sim.measurement_noise_deg,
            0.0,
            45.0,
        )?;
        range(
            "sim.process_noise_deg",
            self.sim.process_noise_deg,
            0.0,
            45.0,
        )?;
        range(
            "sim.pitch_offset_deg",
            self.sim.pitch_offset_deg,
            -45.0,
            45.0,
        )?;
        range("sim.input_delay_ms", self.sim.input_delay_ms, 0.0, 1000.0)?;
        range("sim.disturbance_nm", self.sim.disturbance_nm, 0.0, 1.0)?;
        range("sim.gyro_noise_dps", self.sim.gyro_noise_dps, 0.0, 100.0)?;
        range("sim.gyro_bias_dps", self.sim.gyro_bias_dps, -100.0, 100.0)?;
        positive("sim.encoder_ticks_per_rad", self.sim.encoder_ticks_per_rad)?;
        range("sim.excitation_v", self.sim.excitation_v, 0.0, 10.0)?;
        range(
            "sim.gyro_bias_walk_dps_per_sqrt_s",
            self.sim.gyro_bias_walk_dps_per_sqrt_s,
            0.0,
            10.0,
        )?;
        range("sim.accel_noise_g", self.sim.accel_noise_g, 0.0, 2.0)?;
        range("sim.accel_bias_g[0]", self.sim.accel_bias_g[0], -2.0, 2.0)?;
        range("sim.accel_bias_g[1]", self.sim.accel_bias_g[1], -2.0, 2.0)?;
        range("sim.imu_height_m", self.sim.imu_height_m, -1.0, 1.0)?;
        range(
            "sim.encoder_jitter_counts",
            self.sim.encoder_jitter_counts,
            0.0,
            100.0,
        )?;
        for (k, v) in self.sim.plant.overrides.iter() {
            k.check(v).map_err(|problem| {
                InvalidKey::new(
                    format!("sim.plant.{k}"),
                    Some(v.to_string()),
                    problem.into(),
                )
            })?;
        }
        let e = &self.estimator;
        range(
            "estimator.friction_b_v_per_radps",
            e.friction_b_v_per_radps,
            0.0,
            100.0,
        )?;
        range("estimator.friction_c_v", e.friction_c_v, 0.0, 100.0)?;
        // Covariances: a zero or negative one has no meaning (and breaks the design).
        positive("estimator.encoder_sigma_counts", e.encoder_sigma_counts)?;
        positive("estimator.gyro_sigma_dps", e.gyro_sigma_dps)?;
        positive("estimator.accel_pitch_sigma_rad", e.accel_pitch_sigma_rad)?;
        positive("estimator.input_sigma_v", e.input_sigma_v)?;
        positive("estimator.body_disturbance_rad", e.body_disturbance_rad)?;
        positive(
            "estimator.gyro_bias_walk_dps_per_sqrt_s",
            e.gyro_bias_walk_dps_per_sqrt_s,
        )?;
        positive(
            "estimator.pitch_zero_walk_rad_per_sqrt_s",
            e.pitch_zero_walk_rad_per_sqrt_s,
        )?;
        range("estimator.imu_height_m", e.imu_height_m, -1.0, 1.0)?;
        if self.controller.plugin.is_empty() {
            return Err(whole("controller.plugin", "must name a plugin"));
        }
        if let Some(g) = &self.controller.gains {
            if g.len() != 4 {
                return Err(InvalidKey::new(
                    "controller.gains",
                    None,
                    Problem::GainCount { given: g.len() },
                ));
            }
            if let Some(i) = g.iter().position(|v| !v.is_finite()) {
                return Err(value(
                    &format!("controller.gains[{i}]"),
                    g[i].to_string(),
                    "must be finite",
                ));
            }
        }
        range("safety.arm_max_deg", self.safety.arm_max_deg, 0.0, 90.0)?;
        range("safety.fall_deg", self.safety.fall_deg, 0.1, 90.0)?;
        positive("safety.u_max_v", self.safety.u_max_v)?;
        positive("safety.gain_bound", self.safety.gain_bound)?;
        range(
            "safety.min_decay_per_s",
            self.safety.min_decay_per_s,
            0.0,
            50.0,
        )?;
        positive("safety.bumpless_v", self.safety.bumpless_v)?;
        positive("safety.excite_max_v", self.safety.excite_max_v)?;
        if self.sim.excitation_v > self.safety.excite_max_v {
            return Err(value(
                "sim.excitation_v",
                self.sim.excitation_v.to_string(),
                "must not exceed safety.excite_max_v",
            ));
        }
        positive("trial.theta_max_deg", self.trial.theta_max_deg)?;
        positive("trial.u_max_v", self.trial.u_max_v)?;
        if self.realtime.sched_fifo && !(1..=99).contains(&self.realtime.priority) {
            return Err(value(
                "realtime.priority",
                self.realtime.priority.to_string(),
                "SCHED_FIFO takes 1..=99",
            ));
        }
        if !self.reference.value_rad.is_finite() {
            return Err(value(
                "reference.value_rad",
                self.reference.value_rad.to_string(),
                "must be finite",
            ));
        }
        for (key, names) in [
            ("control.users", &self.control.users),
            ("control.groups", &self.control.groups),
        ] {
            if let Some(n) = names
                .iter()
                .find(|n| n.is_empty() || n.contains(['\0', ':', '/']))
            {
                return Err(InvalidKey::new(key, None, Problem::NotAName(n.clone())));
            }
        }
        if self.service.history_len < 2 {
            return Err(InvalidKey::new(
                "service.history_len",
                Some(self.service.history_len.to_string()),
                Problem::Rule(
                    "must be at least 2 (`poise gains revert` needs the set before the active one)",
                ),
            ));
        }
        if !(0..=99).contains(&self.realtime.service_priority)
            || (self.realtime.sched_fifo
                && self.realtime.service_priority >= self.realtime.priority)
        {
            return Err(InvalidKey::new(
                "realtime.service_priority",
                Some(self.realtime.service_priority.to_string()),
                Problem::Rule("0 (SCHED_OTHER) or 1..=99, below realtime.priority"),
            ));
        }
        if !(1..=1000).contains(&self.service.idle_ms) {
            return Err(InvalidKey::new(
                "service.idle_ms",
                Some(self.service.idle_ms.to_string()),
                Problem::Rule("must be 1..=1000 ms"),
            ));
        }
        if self.loop_.publisher_wake_ticks == 0 {
            return Err(InvalidKey::new(
                "loop.publisher_wake_ticks",
                Some("0".into()),
                Problem::Rule("must be at least 1"),
            ));
        }
        if self.ipc.prefix.len() > 32 {
            return Err(whole("ipc.prefix", "at most 32 characters"));
        }
        Ok(())
    }

    /// The estimator's constants: `\[driver\]`'s sensor constants and starting values
    /// (`pitch_zero_deg` is where the Kalman filter's pitch zero starts), `\[estimator\]`'s
    /// friction and covariances, the configured model's wheel radius and gravity, at the
    /// loop period.
    pub fn estimator_config(&self) -> poise_control::EstimatorConfig {
        let (d, e) = (&self.driver, &self.estimator);
        let p = poise_control::BalboaParams::default();
        poise_control::EstimatorConfig {
            counts_per_rad: d.counts_per_rad,
            period_s: 1.0 / self.loop_.rate_hz,
            gyro_bias_radps: d.gyro_bias_dps.to_radians(),
            pitch_zero_rad: d.pitch_zero_deg.to_radians(),
            accel_tau_s: d.accel_tau_s,
            kalman: poise_control::KalmanConfig {
                encoder_sigma_rad: e.encoder_sigma_counts / d.counts_per_rad,
                gyro_sigma_radps: e.gyro_sigma_dps.to_radians(),
                accel_pitch_sigma_rad: e.accel_pitch_sigma_rad,
                input_sigma_v: e.input_sigma_v,
                body_disturbance_rad: e.body_disturbance_rad,
                gyro_bias_walk_radps_per_sqrt_s: e.gyro_bias_walk_dps_per_sqrt_s.to_radians(),
                pitch_zero_walk_rad_per_sqrt_s: e.pitch_zero_walk_rad_per_sqrt_s,
                imu_height_m: e.imu_height_m,
                wheel_radius_m: p.r_m,
                g_mps2: p.g_mps2,
            },
            friction_b_v_per_radps: e.friction_b_v_per_radps,
            friction_c_v: e.friction_c_v,
        }
    }

    /// The simulated robot's physical parameters: the nominal ones with `[sim.plant]`'s
    /// overrides. Only the simulated robot is built from them; the model, the designs and
    /// the estimator keep `BalboaParams::default()`.
    pub fn plant_params(&self) -> poise_control::BalboaParams {
        self.sim
            .plant
            .overrides
            .apply(&poise_control::BalboaParams::default())
    }

    /// The parameters in which the simulated robot differs from the model, for the
    /// start log: none on a serial driver, where `[sim]` means nothing.
    pub fn plant_differences(&self) -> Vec<crate::plant::params::Difference> {
        if self.driver.kind != DriverKind::Sim {
            return Vec::new();
        }
        self.sim
            .plant
            .overrides
            .differences(&poise_control::BalboaParams::default())
    }

    /// The loop period \[ns\].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.loop_.rate_hz).round() as u64
    }

    /// The number of ticks in `duration_s` of loop time (nearest).
    pub fn ticks_in(&self, duration_s: f64) -> u64 {
        (duration_s / (self.period_ns() as f64 * 1e-9)).round() as u64
    }

    /// The plugin directory: configured, or the directory of the running executable.
    pub fn plugin_dir(&self) -> PathBuf {
        if !self.plugins.dir.is_empty() {
            return PathBuf::from(&self.plugins.dir);
        }
        std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."))
    }
}

/// Instance names become part of shared-memory names: keep them to a safe alphabet.
fn poise_ipc_instance_ok(name: &str) -> Result<(), &'static str> {
    if name.is_empty() || name.len() > 32 {
        return Err("must be 1 to 32 characters");
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err("only letters, digits, '-' and '_'");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_default_is_the_documented_one() {
        let c = Config::default();
        assert_eq!(c.instance, "default");
        assert_eq!(c.driver.kind, DriverKind::Sim);
        assert_eq!(c.sim.plant.kind, PlantKind::Nonlinear);
        assert!(c.sim.plant.overrides.is_empty());
        assert_eq!(c.controller.plugin, "lqr");
        assert_eq!(
            c.controller.params.get("cost_factor"),
            Some(&ParamValue::Float(4.0))
        );
        assert!(c.safety.arm_at_start);
        // The serial driver ticks on the robot's frames unless told otherwise; the
        // simulation has no input delay.
        assert!(c.driver.paced_by_frames);
        assert_eq!(c.sim.input_delay_ms, 0.0);
        assert_eq!(c.period_ns(), 10_000_000);
        // What --print-config prints parses back to the same thing.
        assert_eq!(Config::from_toml(&c.to_toml(), "round trip").unwrap(), c);
    }

    #[test]
    fn a_partial_file_changes_only_its_keys() {
        let c = Config::from_partial_toml("[safety]\nfall_deg = 30\n", "t").unwrap();
        assert_eq!(c.safety.fall_deg, 30.0);
        assert_eq!(c.safety.u_max_v, 7.2);
        let c = Config::from_partial_toml("[controller]\nplugin = \"bessel\"\n", "t").unwrap();
        assert!(c.controller.params.is_empty(), "{:?}", c.controller.params);
    }

    #[test]
    fn unknown_keys_are_named() {
        let e = Config::from_partial_toml("[safety]\nfall_dgr = 30\n", "my.toml").unwrap_err();
        assert!(e.to_string().contains("fall_dgr"), "{e}");
        assert!(e.to_string().starts_with("my.toml"), "{e}");
        let e = Config::from_partial_toml("bogus = 1\n", "t").unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        for (text, key) in [
            ("[safety]\nfall_deg = -3\n", "safety.fall_deg"),
            ("[loop]\nrate_hz = 0\n", "loop.rate_hz"),
            ("[sim]\nseed = \"x\"\n", "seed"),
            ("[driver]\nkind = \"usb\"\n", "usb"),
            ("[driver]\nkind = \"serial\"\n", "driver.path"),
            ("instance = \"a/b\"\n", "instance"),
            ("[controller]\ngains = [1.0, 2.0]\n", "controller.gains"),
            (
                "[realtime]\nsched_fifo = true\npriority = 0\n",
                "realtime.priority",
            ),
            (
                "[realtime]\nsched_fifo = true\nservice_priority = 80\n",
                "realtime.service_priority",
            ),
            (
                "[realtime]\nservice_priority = 100\n",
                "realtime.service_priority",
            ),
            ("[service]\nidle_ms = 0\n", "service.idle_ms"),
            (
                "[loop]\npublisher_wake_ticks = 0\n",
                "loop.publisher_wake_ticks",
            ),
            ("[safety\n", "TOML parse error"),
            ("[reference]\nmode = \"zigzag\"\n", "zigzag"),
            ("[sim]\nestimate = \"kalman\"\n", "kalman"),
            (
                "[sim]\nmeasurement_noise_deg = -1\n",
                "sim.measurement_noise_deg",
            ),
            ("[sim]\nprocess_noise_deg = nan\n", "sim.process_noise_deg"),
            ("[sim]\nnoise_deg = 0.5\n", "noise_deg"),
            (
                "[estimator]\nkind = \"ekf\"\n",
                "unknown variant `ekf`, expected one of `raw`, `complementary`, `kalman`",
            ),
            (
                "[estimator]\ngyro_sigma_dps = 0\n",
                "estimator.gyro_sigma_dps = 0: must be a positive number",
            ),
            (
                "[estimator]\ninput_sigma_v = -0.1\n",
                "estimator.input_sigma_v = -0.1: must be a positive number",
            ),
            (
                "[estimator]\npitch_zero_walk_rad_per_sqrt_s = nan\n",
                "estimator.pitch_zero_walk_rad_per_sqrt_s = NaN: must be a positive number",
            ),
            ("[estimator]\nbogus = 1\n", "bogus"),
            ("[sim]\naccel_noise_g = -1\n", "sim.accel_noise_g"),
        ] {
            let e = Config::from_partial_toml(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text:?} gave {e}");
        }
    }

    #[test]
    fn the_estimator_section_reaches_the_estimator_config() {
        let c = Config::default();
        assert_eq!(c.estimator.kind, poise_control::EstimatorKind::Kalman);
        // The embedded default's covariances are the library's defaults.
        let e = c.estimator_config();
        let want = poise_control::EstimatorConfig::default();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
        assert!(close(
            e.kalman.encoder_sigma_rad,
            want.kalman.encoder_sigma_rad
        ));
        assert!(close(
            e.kalman.gyro_sigma_radps,
            want.kalman.gyro_sigma_radps
        ));
        assert!(close(
            e.kalman.gyro_bias_walk_radps_per_sqrt_s,
            want.kalman.gyro_bias_walk_radps_per_sqrt_s
        ));
        assert_eq!(e.kalman.input_sigma_v, want.kalman.input_sigma_v);
        assert_eq!(e.friction_c_v, want.friction_c_v);
        // driver.pitch_zero_deg is the Kalman filter's starting pitch zero.
        let c = Config::from_partial_toml(
            "[driver]\npitch_zero_deg = 8.45\n[estimator]\nkind = \"raw\"\ngyro_sigma_dps = 0.5\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.estimator.kind, poise_control::EstimatorKind::Raw);
        let e = c.estimator_config();
        assert_eq!(e.pitch_zero_rad, 8.45f64.to_radians());
        assert_eq!(e.kalman.gyro_sigma_radps, 0.5f64.to_radians());
        let e =
            Config::from_partial_toml("[estimator]\ngyro_sigma_dps = 0\n", "my.toml").unwrap_err();
        assert_eq!(e.invalid_key().unwrap().key, "estimator.gyro_sigma_dps");
        assert!(e.to_string().starts_with("my.toml: "), "{e}");
    }

    #[test]
    fn sim_plant_overrides_only_the_parameters_it_names() {
        let nominal = poise_control::BalboaParams::default();
        // Nothing overridden: exactly the nominal robot.
        assert_eq!(Config::default().plant_params(), nominal);
        let c =
            Config::from_partial_toml("[sim.plant]\nm_p_kg = 0.4\nmotor_c_v = 0\n", "t").unwrap();
        assert_eq!(c.sim.plant.kind, PlantKind::Nonlinear);
        let p = c.plant_params();
        assert_eq!((p.m_p_kg, p.motor_c_v), (0.4, 0.0));
        assert_eq!(
            poise_control::BalboaParams {
                m_p_kg: nominal.m_p_kg,
                motor_c_v: nominal.motor_c_v,
                ..p
            },
            nominal
        );
        // --print-config's form parses back to the same thing.
        assert_eq!(Config::from_toml(&c.to_toml(), "round trip").unwrap(), c);
        // The kind alone, in [sim] as before [sim.plant] was a table.
        let c = Config::from_partial_toml("[sim]\nplant = \"linear\"\n", "t").unwrap();
        assert_eq!(c.sim.plant.kind, PlantKind::Linear);
        assert!(c.sim.plant.overrides.is_empty());
        let c =
            Config::from_partial_toml("[sim.plant]\nkind = \"linear\"\nl_m = 0.03\n", "t").unwrap();
        assert_eq!(c.sim.plant.kind, PlantKind::Linear);
        assert_eq!(c.plant_params().l_m, 0.03);
        assert_eq!(c.plant_params().r_m, nominal.r_m);
        // [model] stays nominal.
        assert_eq!(
            crate::model::Models::from_config(&c).c,
            crate::model::Models::from_config(&Config::default()).c
        );
    }

    #[test]
    fn sim_plant_refuses_unknown_and_non_physical_parameters_by_name() {
        for (text, key) in [
            ("[sim.plant]\nm_q_kg = 0.4\n", "m_q_kg"),
            ("[sim.plant]\nkind = \"stiff\"\n", "stiff"),
            ("[sim]\nplant = \"stiff\"\n", "stiff"),
            ("[sim.plant]\nm_p_kg = \"heavy\"\n", "m_p_kg"),
        ] {
            let e = Config::from_partial_toml(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text:?} gave {e}");
        }
        for (text, key, problem) in [
            ("m_p_kg = 0", "sim.plant.m_p_kg", Problem::NotPositive),
            ("m_w_kg = -0.1", "sim.plant.m_w_kg", Problem::NotPositive),
            ("l_m = 0", "sim.plant.l_m", Problem::NotPositive),
            ("r_m = -1", "sim.plant.r_m", Problem::NotPositive),
            ("i_p_kgm2 = 0", "sim.plant.i_p_kgm2", Problem::NotPositive),
            ("i_w_kgm2 = -1e-6", "sim.plant.i_w_kgm2", Problem::Negative),
            ("g_mps2 = 0", "sim.plant.g_mps2", Problem::NotPositive),
            (
                "motor_a_v_per_nm = 0",
                "sim.plant.motor_a_v_per_nm",
                Problem::NotPositive,
            ),
            (
                "motor_b_v_per_radps = -0.19",
                "sim.plant.motor_b_v_per_radps",
                Problem::Negative,
            ),
            ("motor_c_v = nan", "sim.plant.motor_c_v", Problem::Negative),
            (
                "battery_v = inf",
                "sim.plant.battery_v",
                Problem::NotPositive,
            ),
            ("m_p_kg = nan", "sim.plant.m_p_kg", Problem::NotPositive),
        ] {
            let e = Config::from_partial_toml(&format!("[sim.plant]\n{text}\n"), "my.toml")
                .unwrap_err();
            let k = e.invalid_key().unwrap_or_else(|| panic!("{text}: {e}"));
            assert_eq!((k.key.as_str(), &k.problem), (key, &problem), "{text}");
            assert!(
                e.to_string().starts_with(&format!("my.toml: {key} = ")),
                "{e}"
            );
        }
        // 0 is physical for the wheels' inertia and the friction terms.
        Config::from_partial_toml(
            "[sim.plant]\ni_w_kgm2 = 0\nmotor_b_v_per_radps = 0\nmotor_c_v = 0\n",
            "t",
        )
        .unwrap();
        assert_eq!(&SIM_PLANT_KEYS[1..], &PlantKey::NAMES);
    }

    #[test]
    fn params_become_key_value_lines() {
        let c = Config::default();
        assert_eq!(c.controller.params_text(), "cost_factor=4\n");
    }
}
