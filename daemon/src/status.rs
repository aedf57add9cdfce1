//! One snapshot of the running loop — the tick's latest values from the mailbox and what the
//! service thread knows (armed, controller, active gain set, window statistics) — written two
//! ways: the live terminal status line and systemd's one-line `STATUS=`.

use crate::service::Service;
use poise_engine::engine::{LatestSnapshot, Mailbox};
use std::fmt::Write as _;
use std::sync::atomic::Ordering;

/// Everything either status text shows.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusSnapshot {
    /// The last completed tick.
    pub tick: u64,
    /// Whether the supervisor is armed.
    pub armed: bool,
    /// The active controller's name.
    pub controller: String,
    /// The active gain set's id.
    pub gain_id: u64,
    /// The active gains.
    pub gains: Vec<f64>,
    /// The tick's latest values.
    pub latest: LatestSnapshot,
    /// The newest statistics window: wake-up latency p99 \[µs\] and total overruns.
    pub timing: Option<(f64, u64)>,
}

impl StatusSnapshot {
    /// Take the snapshot now.
    pub fn take(m: &Mailbox, s: &Service) -> StatusSnapshot {
        let active = s.active();
        StatusSnapshot {
            tick: m.last_tick.load(Ordering::Acquire),
            armed: s.armed(),
            controller: active.controller.clone(),
            gain_id: active.gain_id,
            gains: active.values.clone(),
            latest: m.latest.snapshot(),
            timing: s
                .last_stats()
                .map(|st| (st.window.latency_p99_ns as f64 / 1e3, st.total.overruns)),
        }
    }

    /// The one-line summary systemd shows (`systemctl status`).
    pub fn systemd_text(&self) -> String {
        let mut t = format!(
            "tick {}, {}, controller {}, gain set {}",
            self.tick,
            if self.armed { "armed" } else { "disarmed" },
            self.controller,
            self.gain_id,
        );
        if let Some((p99, overruns)) = self.timing {
            let _ = write!(t, ", wake p99 {p99:.0} us, overruns {overruns}");
        }
        t
    }

    /// The live status line (it starts by returning to the line's start and clearing it).
    pub fn terminal_line(&self) -> String {
        let l = &self.latest;
        let gains: Vec<f64> = self
            .gains
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect();
        let mut t = format!(
            "\r\x1b[2Ktick {:>7} {} {} | φ {:+7.2} rad  θ {:+6.2}°  u {:+5.2} V  r {:+6.2} | gains #{} {:?}",
            self.tick,
            if self.armed { "ARMED   " } else { "disarmed" },
            self.controller,
            l.x[0],
            l.x[1].to_degrees(),
            l.u_v,
            l.r_rad,
            self.gain_id,
            gains,
        );
        if let Some((p99, overruns)) = self.timing {
            let _ = write!(t, " | wake p99 {p99:.0} µs, overruns {overruns}");
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_texts_come_from_one_snapshot() {
        let s = StatusSnapshot {
            tick: 42,
            armed: true,
            controller: "lqr".into(),
            gain_id: 3,
            gains: vec![-0.25, -5.2512, -0.0914, -0.462],
            latest: LatestSnapshot {
                x: [1.5, 0.01, 0.0, 0.0],
                r_rad: 2.0,
                u_v: -0.5,
                flags: 0,
            },
            timing: Some((123.4, 2)),
        };
        assert_eq!(
            s.systemd_text(),
            "tick 42, armed, controller lqr, gain set 3, wake p99 123 us, overruns 2"
        );
        let line = s.terminal_line();
        assert!(line.starts_with("\r\x1b[2Ktick      42 ARMED    lqr | φ   +1.50 rad"));
        assert!(
            line.contains("gains #3 [-0.25, -5.251, -0.091, -0.462] | wake p99 123 µs, overruns 2")
        );
        let quiet = StatusSnapshot {
            timing: None,
            armed: false,
            ..s
        };
        assert_eq!(
            quiet.systemd_text(),
            "tick 42, disarmed, controller lqr, gain set 3"
        );
    }
}
