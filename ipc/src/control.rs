//! The request-response payloads of `poise/<instance>/control`: [`ControlRequest`] and
//! [`ControlReply`]. Fixed-size, no heap; a zeroed request is invalid (kind 0), a zeroed
//! reply is a failure with no message.
//!
//! Build requests with the constructors (`ControlRequest::set_gains`, …) and read them
//! with the checked getters: lengths beyond the arrays, unknown kinds and invalid UTF-8
//! are errors, never panics, since the other side may be a Python mirror.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{IpcError, Result};
use crate::payload::{CONTROLLER_NAME_LEN, MAX_GAIN_VALUES, copy_values, used_values};
use crate::text;

/// Bytes of `ControlRequest::name` including its NUL.
pub const REQUEST_NAME_LEN: usize = 64;
/// Bytes of `ControlRequest::params` including its NUL.
pub const REQUEST_PARAMS_LEN: usize = 256;
/// Bytes of `ControlReply::error` including its NUL.
pub const REPLY_ERROR_LEN: usize = 160;
/// Bytes of `ControlReply::text` including its NUL.
pub const REPLY_TEXT_LEN: usize = 1024;
/// Most closed-loop poles a reply carries.
pub const MAX_POLES: usize = 16;

/// Bits of `ControlRequest::flags`.
pub mod request_flags {
    /// Apply even if the daemon's checks (e.g. an unstable closed loop) object.
    pub const FORCE: u32 = 1 << 0;
    /// `SetGains` on trial: revert unless kept (`KeepTrial`) within the trial, and when
    /// the sender's tuning lease lapses. The sender must hold the lease.
    pub const CONFIRM: u32 = 1 << 1;
    /// `SetGains`, `KeepTrial`: the set comes from `poise autotune` (its history names it).
    pub const AUTOTUNE: u32 = 1 << 2;
    /// `SetReference`: one of a stream of commands (ROS's `cmd_vel`, 10–50 a second), so
    /// the daemon logs it at DEBUG, not as the user's change of the reference.
    pub const STREAM: u32 = 1 << 3;
}

/// What a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// New gains in `values[..len]` (K then extras); `trial_ms > 0` makes it a trial that
    /// reverts unless confirmed.
    SetGains = 1,
    /// Back to gain set `gain_id` (0 = the previous one).
    RevertGains = 2,
    /// The gain history, as text in the reply.
    GainHistory = 3,
    /// The loadable plugins, as text in the reply.
    ListPlugins = 4,
    /// Switch to controller `name` with `params` (`key=value` pairs).
    SwitchController = 5,
    /// Drive the motors.
    Arm = 6,
    /// Stop driving the motors (u = 0).
    Disarm = 7,
    /// New reference per the `ref_*` fields.
    SetReference = 8,
    /// The status block of the reply.
    Status = 9,
    /// Take, renew (`trial_ms` = the lease \[ms\]) or with 0 give up the tuning lease:
    /// while one process holds it no other may excite or run a confirm-trial.
    Lease = 10,
    /// Add the excitation signal `name` (`gauss:σ`, `prbs:A[:band]`, `chirp:A:f0:f1`) to
    /// u for `excite_for_s`, ending early if the sender's lease lapses.
    Excite = 11,
    /// End the excitation running.
    ExciteStop = 12,
    /// Keep the gain set on a confirm-trial.
    KeepTrial = 13,
}

impl TryFrom<u32> for ControlKind {
    type Error = IpcError;
    fn try_from(v: u32) -> Result<Self> {
        use ControlKind::*;
        Ok(match v {
            1 => SetGains,
            2 => RevertGains,
            3 => GainHistory,
            4 => ListPlugins,
            5 => SwitchController,
            6 => Arm,
            7 => Disarm,
            8 => SetReference,
            9 => Status,
            10 => Lease,
            11 => Excite,
            12 => ExciteStop,
            13 => KeepTrial,
            value => {
                return Err(IpcError::UnknownDiscriminant {
                    what: "ControlKind",
                    value,
                });
            }
        })
    }
}

/// How the reference r(t) moves (`ControlRequest::ref_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ReferenceMode {
    /// Step to `value_rad` and hold.
    Hold = 0,
    /// Ramp from the current r to `value_rad` at `rate_rad_s`, then hold.
    Ramp = 1,
    /// `value_rad + amplitude_rad · sin(2π t / period_s)`.
    Sine = 2,
    /// `value_rad ± amplitude_rad`, switching every `period_s / 2`.
    Square = 3,
    /// The named scenario in `name` (e.g. `thesis-tracking`), started now.
    Scenario = 4,
}

impl TryFrom<u32> for ReferenceMode {
    type Error = IpcError;
    fn try_from(v: u32) -> Result<Self> {
        use ReferenceMode::*;
        Ok(match v {
            0 => Hold,
            1 => Ramp,
            2 => Sine,
            3 => Square,
            4 => Scenario,
            value => {
                return Err(IpcError::UnknownDiscriminant {
                    what: "ReferenceMode",
                    value,
                });
            }
        })
    }
}

/// A reference command as carried by a `SetReference` request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceCommand {
    /// The profile.
    pub mode: ReferenceMode,
    /// Target (hold, ramp) or offset (sine, square) \[rad\].
    pub value_rad: f64,
    /// Ramp speed [rad/s].
    pub rate_rad_s: f64,
    /// Amplitude of a sine or square wave \[rad\].
    pub amplitude_rad: f64,
    /// Period of a sine or square wave \[s\].
    pub period_s: f64,
}

/// A control request (client → daemon).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("poise::ControlRequest::v1")]
#[repr(C)]
pub struct ControlRequest {
    /// A [`ControlKind`] discriminant.
    pub kind: u32,
    /// Bits of [`request_flags`].
    pub flags: u32,
    /// Trial length for `SetGains` \[ms\]; 0 = permanent.
    pub trial_ms: u32,
    /// Used entries of `values`.
    pub len: u32,
    /// Target of `RevertGains` (0 = previous).
    pub gain_id: u64,
    /// Gains for `SetGains`: K, then extras.
    pub values: [f64; MAX_GAIN_VALUES],
    /// A [`ReferenceMode`] discriminant.
    pub ref_mode: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
    /// [`ReferenceCommand::value_rad`].
    pub ref_value_rad: f64,
    /// [`ReferenceCommand::rate_rad_s`].
    pub ref_rate_rad_s: f64,
    /// [`ReferenceCommand::amplitude_rad`].
    pub ref_amplitude_rad: f64,
    /// [`ReferenceCommand::period_s`].
    pub ref_period_s: f64,
    /// Controller name (`SwitchController`) or scenario name, NUL-padded.
    pub name: [u8; REQUEST_NAME_LEN],
    /// `key=value` pairs separated by whitespace or `;`, NUL-padded.
    pub params: [u8; REQUEST_PARAMS_LEN],
}

impl Default for ControlRequest {
    fn default() -> Self {
        Self {
            kind: 0,
            flags: 0,
            trial_ms: 0,
            len: 0,
            gain_id: 0,
            values: [0.0; MAX_GAIN_VALUES],
            ref_mode: 0,
            _pad0: 0,
            ref_value_rad: 0.0,
            ref_rate_rad_s: 0.0,
            ref_amplitude_rad: 0.0,
            ref_period_s: 0.0,
            name: [0; REQUEST_NAME_LEN],
            params: [0; REQUEST_PARAMS_LEN],
        }
    }
}

impl ControlRequest {
    /// An empty request of `kind`.
    pub fn new(kind: ControlKind) -> Self {
        ControlRequest {
            kind: kind as u32,
            ..Default::default()
        }
    }

    /// `SetGains` with `values` (≤ 16), a trial length (0 = permanent) and FORCE.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] for more than 16 values.
    pub fn set_gains(values: &[f64], trial_ms: u32, force: bool) -> Result<Self> {
        let mut r = Self::new(ControlKind::SetGains);
        r.len = copy_values(&mut r.values, values, "ControlRequest::values")?;
        r.trial_ms = trial_ms;
        if force {
            r.flags |= request_flags::FORCE;
        }
        Ok(r)
    }

    /// `RevertGains` to `gain_id` (0 = previous).
    pub fn revert_gains(gain_id: u64) -> Self {
        ControlRequest {
            gain_id,
            ..Self::new(ControlKind::RevertGains)
        }
    }

    /// `SwitchController` to `name` (≤ 63 bytes) with `params` (≤ 255 bytes).
    ///
    /// # Errors
    /// [`IpcError::TextTooLong`] / [`IpcError::TextContainsNul`] for a name or params that
    /// do not fit, [`IpcError::MalformedParam`] for a pair that is not `key=value`.
    pub fn switch_controller(name: &str, params: &str) -> Result<Self> {
        let mut r = Self::new(ControlKind::SwitchController);
        r.set_name(name)?;
        text::write_checked(&mut r.params, params, "ControlRequest::params")?;
        r.parse_params().try_for_each(|p| p.map(|_| ()))?;
        Ok(r)
    }

    /// `SetReference`; a `Scenario` needs `scenario` as its name.
    ///
    /// # Errors
    /// As [`ControlRequest::set_name`] for the scenario name.
    pub fn set_reference(cmd: ReferenceCommand, scenario: &str) -> Result<Self> {
        let mut r = Self::new(ControlKind::SetReference);
        r.ref_mode = cmd.mode as u32;
        r.ref_value_rad = cmd.value_rad;
        r.ref_rate_rad_s = cmd.rate_rad_s;
        r.ref_amplitude_rad = cmd.amplitude_rad;
        r.ref_period_s = cmd.period_s;
        r.set_name(scenario)?;
        Ok(r)
    }

    /// `Lease` for `lease_ms` (0 gives it up).
    pub fn lease(lease_ms: u32) -> Self {
        ControlRequest {
            trial_ms: lease_ms,
            ..Self::new(ControlKind::Lease)
        }
    }

    /// `Excite` with `signal` (its text, ≤ 63 bytes) for `for_s` seconds.
    ///
    /// # Errors
    /// As [`ControlRequest::set_name`] for the signal text.
    pub fn excite(signal: &str, for_s: f64) -> Result<Self> {
        let mut r = Self::new(ControlKind::Excite);
        r.set_name(signal)?;
        r.ref_period_s = for_s;
        Ok(r)
    }

    /// How long an `Excite` request's excitation runs \[s\] (it rides in `ref_period_s`).
    pub fn excite_for_s(&self) -> f64 {
        self.ref_period_s
    }

    /// True when `flag` (of [`request_flags`]) is set.
    pub fn has_flag(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }

    /// Sets `name` (≤ 63 bytes, no NUL).
    ///
    /// # Errors
    /// [`IpcError::TextTooLong`] or [`IpcError::TextContainsNul`].
    pub fn set_name(&mut self, name: &str) -> Result<()> {
        text::write_checked(&mut self.name, name, "ControlRequest::name")
    }

    /// The kind; errors on an unknown discriminant (including a zeroed request).
    ///
    /// # Errors
    /// [`IpcError::UnknownDiscriminant`].
    pub fn kind(&self) -> Result<ControlKind> {
        ControlKind::try_from(self.kind)
    }

    /// True when FORCE is set.
    pub fn force(&self) -> bool {
        self.flags & request_flags::FORCE != 0
    }

    /// The used gain values.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] when `len` is beyond the array (a corrupt request).
    pub fn values(&self) -> Result<&[f64]> {
        used_values(&self.values, self.len, "ControlRequest::values")
    }

    /// The name field.
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`].
    pub fn name(&self) -> Result<&str> {
        text::read(&self.name, "ControlRequest::name")
    }

    /// The raw params text.
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`].
    pub fn params(&self) -> Result<&str> {
        text::read(&self.params, "ControlRequest::params")
    }

    /// The params as `(key, value)` pairs; a pair without `=` or with an empty key is an
    /// error item.
    ///
    /// # Errors
    /// Each malformed pair is an [`IpcError::MalformedParam`] item; a params field that is
    /// not UTF-8 is one [`IpcError::InvalidUtf8`] item.
    pub fn parse_params(&self) -> impl Iterator<Item = Result<(&str, &str)>> {
        let (text, err) = match self.params() {
            Ok(t) => (t, None),
            Err(e) => ("", Some(e)),
        };
        err.map(Err).into_iter().chain(
            text.split(|c: char| c.is_whitespace() || c == ';')
                .filter(|p| !p.is_empty())
                .map(|p| match p.split_once('=') {
                    Some((k, v)) if !k.is_empty() => Ok((k, v)),
                    _ => Err(IpcError::MalformedParam {
                        pair: p.to_string(),
                    }),
                }),
        )
    }

    /// The reference command of a `SetReference` request.
    ///
    /// # Errors
    /// [`IpcError::UnknownDiscriminant`] for an unknown reference mode.
    pub fn reference(&self) -> Result<ReferenceCommand> {
        Ok(ReferenceCommand {
            mode: ReferenceMode::try_from(self.ref_mode)?,
            value_rad: self.ref_value_rad,
            rate_rad_s: self.ref_rate_rad_s,
            amplitude_rad: self.ref_amplitude_rad,
            period_s: self.ref_period_s,
        })
    }
}

/// The daemon's state as carried in every reply (`ControlReply::status`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("poise::ControlStatus::v1")]
#[repr(C)]
pub struct ControlStatus {
    /// Current tick.
    pub tick: u64,
    /// Id of the active gain set.
    pub gain_id: u64,
    /// 1 when armed, 0 otherwise.
    pub armed: u32,
    /// Used entries of `k`.
    pub k_len: u32,
    /// Active gains (K then extras).
    pub k: [f64; MAX_GAIN_VALUES],
    /// Active controller name, NUL-padded.
    pub controller: [u8; CONTROLLER_NAME_LEN],
}

impl Default for ControlStatus {
    fn default() -> Self {
        Self {
            tick: 0,
            gain_id: 0,
            armed: 0,
            k_len: 0,
            k: [0.0; MAX_GAIN_VALUES],
            controller: [0; CONTROLLER_NAME_LEN],
        }
    }
}

impl ControlStatus {
    /// A status block; errors when `k` has more than 16 entries or the name is too long.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] for more than 16 gains, [`IpcError::TextTooLong`] /
    /// [`IpcError::TextContainsNul`] for the controller name.
    pub fn new(tick: u64, gain_id: u64, armed: bool, controller: &str, k: &[f64]) -> Result<Self> {
        let mut s = ControlStatus {
            tick,
            gain_id,
            armed: armed as u32,
            ..Default::default()
        };
        s.k_len = copy_values(&mut s.k, k, "ControlStatus::k")?;
        text::write_checked(&mut s.controller, controller, "ControlStatus::controller")?;
        Ok(s)
    }

    /// Whether the daemon is armed.
    pub fn armed(&self) -> bool {
        self.armed != 0
    }

    /// The active gains.
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] when `k_len` is beyond the array (a corrupt reply).
    pub fn k(&self) -> Result<&[f64]> {
        used_values(&self.k, self.k_len, "ControlStatus::k")
    }

    /// The active controller's name.
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`] when the field is not UTF-8.
    pub fn controller(&self) -> Result<&str> {
        text::read(&self.controller, "ControlStatus::controller")
    }
}

/// A reply (daemon → client).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("poise::ControlReply::v2")]
#[repr(C)]
pub struct ControlReply {
    /// 1 on success, 0 on failure (then `error` says why).
    pub ok: u32,
    /// The request's kind, echoed.
    pub kind: u32,
    /// Gain set created or selected by the request (0 = none).
    pub gain_id: u64,
    /// Tick at which the request takes effect (0 = not applicable). A gain set's reply may
    /// leave before that tick runs, when the daemon is certain which tick takes it: any
    /// later request to the daemon sees it applied.
    pub applied_tick: u64,
    /// Used entries of `poles`.
    pub pole_count: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
    /// Closed-loop poles of the new gains as [re, im] (discrete, |z| < 1 is stable).
    pub poles: [[f64; 2]; MAX_POLES],
    /// The daemon's state after the request.
    pub status: ControlStatus,
    /// Error message, NUL-padded, truncated on a char boundary.
    pub error: [u8; REPLY_ERROR_LEN],
    /// Listing (plugins, gain history), NUL-padded, truncated on a char boundary.
    pub text: [u8; REPLY_TEXT_LEN],
    /// When the daemon's service thread took the request, CLOCK_MONOTONIC ns (the
    /// client's clock too: `poise bench swap` splits a swap's latency with it).
    pub received_ns: u64,
    /// When the request's command entered the tick's mailbox, CLOCK_MONOTONIC ns (0 for
    /// a request that sends the tick none, or was refused before).
    pub queued_ns: u64,
}

impl Default for ControlReply {
    fn default() -> Self {
        Self {
            ok: 0,
            kind: 0,
            gain_id: 0,
            applied_tick: 0,
            pole_count: 0,
            _pad0: 0,
            poles: [[0.0; 2]; MAX_POLES],
            status: ControlStatus::default(),
            error: [0; REPLY_ERROR_LEN],
            text: [0; REPLY_TEXT_LEN],
            received_ns: 0,
            queued_ns: 0,
        }
    }
}

impl ControlReply {
    /// A success reply to a request of `kind` (raw, so an unknown kind can be echoed).
    pub fn success(kind: u32) -> Self {
        ControlReply {
            ok: 1,
            kind,
            ..Default::default()
        }
    }

    /// A failure reply; the message is truncated to 159 bytes on a char boundary.
    pub fn failure(kind: u32, message: &str) -> Self {
        let mut r = ControlReply {
            kind,
            ..Default::default()
        };
        text::write_truncated(&mut r.error, message);
        r
    }

    /// Whether the request succeeded.
    pub fn is_ok(&self) -> bool {
        self.ok != 0
    }

    /// The error message (empty on success).
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`].
    pub fn error(&self) -> Result<&str> {
        text::read(&self.error, "ControlReply::error")
    }

    /// Sets the poles (≤ 16).
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] for more than 16 poles.
    pub fn set_poles(&mut self, poles: &[[f64; 2]]) -> Result<()> {
        if poles.len() > MAX_POLES {
            return Err(IpcError::TooManyValues {
                field: "ControlReply::poles",
                len: poles.len(),
                max: MAX_POLES,
            });
        }
        self.poles = [[0.0; 2]; MAX_POLES];
        self.poles[..poles.len()].copy_from_slice(poles);
        self.pole_count = poles.len() as u32;
        Ok(())
    }

    /// The used poles as \[re, im\].
    ///
    /// # Errors
    /// [`IpcError::TooManyValues`] when `pole_count` is beyond the array.
    pub fn poles(&self) -> Result<&[[f64; 2]]> {
        self.poles
            .get(..self.pole_count as usize)
            .ok_or(IpcError::TooManyValues {
                field: "ControlReply::poles",
                len: self.pole_count as usize,
                max: MAX_POLES,
            })
    }

    /// Sets the text payload, truncated to 1023 bytes on a char boundary; returns `true`
    /// when it was cut (callers should say so, e.g. end a listing with "…").
    pub fn set_text(&mut self, text: &str) -> bool {
        text::write_truncated(&mut self.text, text)
    }

    /// The text payload.
    ///
    /// # Errors
    /// [`IpcError::InvalidUtf8`].
    pub fn text(&self) -> Result<&str> {
        text::read(&self.text, "ControlReply::text")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_gains_round_trip_and_checks() {
        let k = [-1.0, -120.5, -2.25, -10.0];
        let r = ControlRequest::set_gains(&k, 5000, true).unwrap();
        assert_eq!(r.kind().unwrap(), ControlKind::SetGains);
        assert_eq!(r.values().unwrap(), &k);
        assert!(r.force());
        assert_eq!(r.trial_ms, 5000);
        assert!(matches!(
            ControlRequest::set_gains(&[0.0; 17], 0, false),
            Err(IpcError::TooManyValues {
                len: 17,
                max: 16,
                ..
            })
        ));
        // A foreign writer's bad length is reported, not a panic.
        let mut bad = r;
        bad.len = 99;
        assert!(bad.values().is_err());
        assert!(ControlRequest::default().kind().is_err());
    }

    #[test]
    fn switch_controller_params_parse() {
        let r =
            ControlRequest::switch_controller("bessel", "t_s=1.5; order=4\ndiscrete=true").unwrap();
        assert_eq!(r.name().unwrap(), "bessel");
        let pairs: Vec<_> = r.parse_params().collect::<Result<_>>().unwrap();
        assert_eq!(
            pairs,
            vec![("t_s", "1.5"), ("order", "4"), ("discrete", "true")]
        );
        assert!(matches!(
            ControlRequest::switch_controller("lqr", "r=1 novalue"),
            Err(IpcError::MalformedParam { .. })
        ));
        let long = "x".repeat(REQUEST_NAME_LEN);
        assert!(matches!(
            ControlRequest::switch_controller(&long, ""),
            Err(IpcError::TextTooLong { max: 63, .. })
        ));
    }

    #[test]
    fn reference_round_trip() {
        let cmd = ReferenceCommand {
            mode: ReferenceMode::Ramp,
            value_rad: 12.5,
            rate_rad_s: 2.5,
            amplitude_rad: 0.0,
            period_s: 0.0,
        };
        let r = ControlRequest::set_reference(cmd, "").unwrap();
        assert_eq!(r.reference().unwrap(), cmd);
        let mut bad = r;
        bad.ref_mode = 7;
        assert!(bad.reference().is_err());
    }

    #[test]
    fn reply_text_truncates_and_reports() {
        let mut r = ControlReply::success(ControlKind::GainHistory as u32);
        let long = "é".repeat(600); // 1200 bytes
        assert!(r.set_text(&long));
        let t = r.text().unwrap();
        assert_eq!(t.len(), 1022); // 511 whole "é" fit in 1023 bytes
        assert!(t.chars().all(|c| c == 'é'));
        let f = ControlReply::failure(2, &"e".repeat(500));
        assert!(!f.is_ok());
        assert_eq!(f.error().unwrap().len(), REPLY_ERROR_LEN - 1);
        let mut p = ControlReply::success(1);
        p.set_poles(&[[0.9, 0.1], [0.9, -0.1]]).unwrap();
        assert_eq!(p.poles().unwrap(), &[[0.9, 0.1], [0.9, -0.1]]);
        assert!(p.set_poles(&[[0.0; 2]; 17]).is_err());
    }

    #[test]
    fn status_block() {
        let s = ControlStatus::new(42, 7, true, "lqr", &[-1.0, -2.0, -3.0, -4.0]).unwrap();
        assert!(s.armed());
        assert_eq!(s.k().unwrap(), &[-1.0, -2.0, -3.0, -4.0]);
        assert_eq!(s.controller().unwrap(), "lqr");
        assert!(ControlStatus::new(0, 0, false, &"n".repeat(32), &[]).is_err());
    }
}
