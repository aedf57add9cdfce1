//! poise-ipc: the `#[repr(C)]` shared-memory payloads of poise, their service names, and
//! helpers to open each iceoryx2 port (iceoryx2 0.10, `ipc::Service`).
//!
//! # Example: subscribe to `state`
//!
//! A running `poised` publishes one [`StateSample`] per tick on `poise/<instance>/state`;
//! a subscriber opens a node on the same configuration and reads them. Here the example
//! publishes one sample itself, on a private iceoryx2 configuration (its own prefix and
//! root in a temporary directory), so it runs anywhere without a daemon. Against a
//! deployed daemon, use `IpcConfig::deployed("balboa")` instead and leave out the
//! publisher.
//!
//! ```
//! use poise_ipc::{IpcConfig, StateSample};
//! use std::time::Duration;
//!
//! let root = tempfile::tempdir()?;
//! let prefix = format!("doc{}_", std::process::id());
//! let config = IpcConfig::isolated("doc", &prefix, root.path());
//! {
//!     // The daemon's side: it creates the service and publishes every tick.
//!     let daemon = config.open_node("doc-daemon")?;
//!     let publisher = daemon.state_publisher()?;
//!
//!     // The subscriber's side.
//!     let node = config.open_node("doc-subscriber")?;
//!     let state = node.state_subscriber()?;
//!
//!     let sample = StateSample { tick: 42, x: [0.0, 0.01, 0.0, 0.0], ..Default::default() };
//!     publisher.publish(&sample)?;
//!
//!     // Sleep on the per-tick event instead of polling, then drain the buffer.
//!     state.wait(Duration::from_secs(1))?;
//!     let got = state.receive()?.expect("one sample");
//!     println!("tick {} θ = {:.3} rad", got.tick, got.x[1]);
//!     assert_eq!(got.tick, 42);
//! } // every port and node closes here
//! config.remove_private_shm()?; // a private prefix leaves one small segment behind
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! * [`payload`]: [`StateSample`] (every tick), [`GainSet`] (current gains),
//!   [`LoopStats`] (timing, about 1 Hz).
//! * [`control`]: [`ControlRequest`] / [`ControlReply`] for request-response.
//! * [`names`]: `poise/<instance>/<topic>` from [`service_name`].
//! * [`node`]: [`IpcConfig`] → [`IpcNode`] → publishers, subscribers, control server and
//!   client, with every service setting in one place (see that module for buffer sizes
//!   and the no-blocking policy).
//!
//! # Heap use on the publish path (measured, `tests/alloc.rs`)
//!
//! In iceoryx2 0.10 every `Publisher::loan_uninit` (and so `send_copy`) allocates one
//! 48-byte `Rc` for the loaned chunk's shared state and frees it at `send`: **one heap
//! allocation and one free per published sample**. `write_payload`, `send`,
//! `Notifier::notify`, `Subscriber::receive` and `Listener::timed_wait` allocate nothing
//! in steady state. The `send` right after a new subscriber appears also sets up that
//! connection on the caller's thread (26 allocations measured, plus shm open/mmap
//! syscalls). So [`TopicPublisher::publish`] is *not* allocation-free; a tick that must
//! not allocate has to hand the sample to a non-real-time publisher thread (e.g. through
//! a preallocated `ArrayQueue<StateSample>`).
//!
//! # Wire layout (for a Python `ctypes` mirror)
//!
//! All types are `#[repr(C)]`, little-endian on the targets poise runs on, aligned to 8,
//! with no implicit padding (the `_pad*` fields are explicit and zero). Text fields are
//! UTF-8, NUL-padded, always with at least one NUL written. iceoryx2 matches a service's
//! payload by type name, size and alignment, so a mirror must use the same type name
//! (ctypes: set the iceoryx2 Python binding's type name to the string below). Offsets
//! are checked against `core::mem::offset_of!` in `tests/layout.rs`.
//!
//! `StateSample` — `poise::StateSample::v3`, 184 bytes:
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | tick | u64 |
//! | 8 | time_ns | u64 |
//! | 16 | x | f64\[4\] (φ, θ, φ̇, θ̇) |
//! | 48 | x_true | f64\[4\] (NaN on hardware) |
//! | 80 | r_rad | f64 |
//! | 88 | u_v | f64 |
//! | 96 | u_raw_v | f64 |
//! | 104 | gain_id | u64 |
//! | 112 | controller_id | u32 |
//! | 116 | flags | u32 ([`state_flags`]: bit 0 ARMED, 1 SATURATED, 2 FELL, 3 NONFINITE_OUTPUT, 4 PLUGIN_FAULT, 5 STALE_SENSOR, 6 TRIAL_ACTIVE, 7 TRIAL_REVERTED, 8 GAINS_CHANGED, 9 CONTROLLER_CHANGED, 10 OVERRUN, 11 EXCITING) |
//! | 120 | wake_latency_ns | i64 |
//! | 128 | compute_ns | u32 |
//! | 132 | _pad0 | u32 |
//! | 136 | excitation_v | f64 |
//! | 144 | enc_counts | i32\[2\] (raw encoder counts, left and right, wrapping) |
//! | 152 | gyro_radps | f64 (raw gyro pitch rate, bias and noise included) |
//! | 160 | accel_lsb | i16\[2\] (raw accelerometer x, z; 0.061 mg per LSB) |
//! | 164 | board_time_us | u32 (board time of the raw measurement, wrapping) |
//! | 168 | u_fb_v | f64 (controller output before its compensation, excitation, transfer and limits; NaN if the plugin does not report it) |
//! | 176 | x_int | f64 (integral state x₅ the controller used \[rad·s\]; NaN without integral action) |
//!
//! `GainSet` — `poise::GainSet::v1`, 184 bytes:
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | gain_id | u64 |
//! | 8 | applied_tick | u64 |
//! | 16 | len | u32 |
//! | 20 | source | u32 ([`GainSource`]: 0 Config, 1 Cli, 2 Tune, 3 Revert, 4 TrialRevert, 5 Reload) |
//! | 24 | values | f64\[16\] |
//! | 152 | controller | u8\[32\] |
//!
//! `LoopWindow` — `poise::LoopWindow::v1`, 304 bytes (nested in `LoopStats`):
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | ticks | u64 |
//! | 8 | overruns | u64 |
//! | 16 | latency_p50_ns | i64 |
//! | 24 | latency_p99_ns | i64 |
//! | 32 | latency_max_ns | i64 |
//! | 40 | compute_max_ns | u64 |
//! | 48 | histogram | u64\[32\] (edges: [`LATENCY_BUCKET_EDGES_NS`]) |
//!
//! `LoopStats` — `poise::LoopStats::v1`, 632 bytes:
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | tick | u64 |
//! | 8 | time_ns | u64 |
//! | 16 | period_ns | u64 |
//! | 24 | window | LoopWindow |
//! | 328 | total | LoopWindow |
//!
//! `ControlRequest` — `poise::ControlRequest::v1`, 512 bytes:
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | kind | u32 ([`ControlKind`]: 1 SetGains, 2 RevertGains, 3 GainHistory, 4 ListPlugins, 5 SwitchController, 6 Arm, 7 Disarm, 8 SetReference, 9 Status) |
//! | 4 | flags | u32 (bit 0 FORCE) |
//! | 8 | trial_ms | u32 |
//! | 12 | len | u32 |
//! | 16 | gain_id | u64 |
//! | 24 | values | f64\[16\] |
//! | 152 | ref_mode | u32 ([`ReferenceMode`]: 0 Hold, 1 Ramp, 2 Sine, 3 Square, 4 Scenario) |
//! | 156 | _pad0 | u32 |
//! | 160 | ref_value_rad | f64 |
//! | 168 | ref_rate_rad_s | f64 |
//! | 176 | ref_amplitude_rad | f64 |
//! | 184 | ref_period_s | f64 |
//! | 192 | name | u8\[64\] |
//! | 256 | params | u8\[256\] |
//!
//! `ControlStatus` — `poise::ControlStatus::v1`, 184 bytes (nested in `ControlReply`):
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | tick | u64 |
//! | 8 | gain_id | u64 |
//! | 16 | armed | u32 |
//! | 20 | k_len | u32 |
//! | 24 | k | f64\[16\] |
//! | 152 | controller | u8\[32\] |
//!
//! `ControlReply` — `poise::ControlReply::v2`, 1672 bytes:
//!
//! | offset | field | type |
//! |---:|---|---|
//! | 0 | ok | u32 |
//! | 4 | kind | u32 |
//! | 8 | gain_id | u64 |
//! | 16 | applied_tick | u64 |
//! | 24 | pole_count | u32 |
//! | 28 | _pad0 | u32 |
//! | 32 | poles | f64\[16\]\[2\] (re, im) |
//! | 288 | status | ControlStatus |
//! | 472 | error | u8\[160\] |
//! | 632 | text | u8\[1024\] |
//! | 1656 | received_ns | u64 |
//! | 1664 | queued_ns | u64 |
//!
//! The publish-subscribe and request-response services use no user header (`()`).

#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod control;
pub mod error;
pub mod names;
pub mod node;
pub mod payload;
pub mod socket;
pub mod text;

pub use control::{
    ControlKind, ControlReply, ControlRequest, ControlStatus, ReferenceCommand, ReferenceMode,
    request_flags,
};
pub use error::{IpcError, PublishError, Result};
pub use names::{Topic, service_name, service_name_string, validate_instance};
pub use node::{
    ControlClient, ControlServer, GAINS_BUFFER, GainsPublisher, GainsSubscriber, IpcConfig,
    IpcNode, MAX_CONTROL_CLIENTS, MAX_SUBSCRIBERS, RequestOrigin, STATE_BUFFER, STATS_BUFFER,
    StatePublisher, StateSubscriber, StatsPublisher, StatsSubscriber, Svc, TopicPublisher,
    TopicSubscriber, Topical, iceoryx2_config_search_path,
};
pub use payload::{
    CONTROLLER_NAME_LEN, GainSet, GainSource, LATENCY_BUCKET_EDGES_NS, LATENCY_BUCKETS, LoopStats,
    LoopWindow, MAX_GAIN_VALUES, StateSample, latency_bucket, latency_bucket_edges_ns, state_flags,
};
