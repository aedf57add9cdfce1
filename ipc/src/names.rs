//! Service names: `poise/<instance>/<topic>`, built in one place.

use iceoryx2::prelude::ServiceName;

use crate::error::{IpcError, Result};

/// Longest instance name accepted.
pub const MAX_INSTANCE_LEN: usize = 32;

/// The services of one daemon instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Publish-subscribe of [`StateSample`](crate::StateSample), one per tick.
    State,
    /// Event service notified once per published state sample.
    StateEvent,
    /// Publish-subscribe of [`GainSet`](crate::GainSet), history 1.
    Gains,
    /// Publish-subscribe of [`LoopStats`](crate::LoopStats).
    Stats,
    /// Request-response of [`ControlRequest`](crate::ControlRequest) /
    /// [`ControlReply`](crate::ControlReply).
    Control,
    /// Event service a control client notifies after sending a request, so the daemon's
    /// service thread wakes at once instead of polling.
    ControlEvent,
}

impl Topic {
    /// Every topic, for listings and cleanup.
    pub const ALL: [Topic; 6] = [
        Topic::State,
        Topic::StateEvent,
        Topic::Gains,
        Topic::Stats,
        Topic::Control,
        Topic::ControlEvent,
    ];

    /// The last path element of the service name.
    pub fn as_str(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::StateEvent => "state-event",
            Topic::Gains => "gains",
            Topic::Stats => "stats",
            Topic::Control => "control",
            Topic::ControlEvent => "control-event",
        }
    }
}

/// Checks an instance name: 1..=32 of `[A-Za-z0-9_-]`, starting with a letter or digit
/// (it becomes a path element, and must not be `.`/`..` or contain `/`).
///
/// # Errors
/// [`IpcError::InvalidInstance`] with the rule the name breaks.
pub fn validate_instance(instance: &str) -> Result<()> {
    let bad = |why| {
        Err(IpcError::InvalidInstance {
            name: instance.to_string(),
            why,
        })
    };
    if instance.is_empty() {
        return bad("empty");
    }
    if instance.len() > MAX_INSTANCE_LEN {
        return bad("longer than 32 bytes");
    }
    if !instance.as_bytes()[0].is_ascii_alphanumeric() {
        return bad("must start with a letter or digit");
    }
    if !instance
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return bad("only letters, digits, '_' and '-' are allowed");
    }
    Ok(())
}

/// `poise/<instance>/<topic>` as text.
///
/// # Errors
/// As [`validate_instance`].
pub fn service_name_string(instance: &str, topic: Topic) -> Result<String> {
    validate_instance(instance)?;
    Ok(format!("poise/{instance}/{}", topic.as_str()))
}

/// `poise/<instance>/<topic>` as an iceoryx2 [`ServiceName`].
///
/// # Errors
/// As [`validate_instance`]; [`IpcError::Iceoryx`] if iceoryx2 refuses the name.
pub fn service_name(instance: &str, topic: Topic) -> Result<ServiceName> {
    let name = service_name_string(instance, topic)?;
    ServiceName::new(&name).map_err(|e| IpcError::iceoryx("ServiceName::new", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_scheme() {
        assert_eq!(
            service_name_string("balboa", Topic::StateEvent).unwrap(),
            "poise/balboa/state-event"
        );
        let n = service_name("sim-2", Topic::Control).unwrap();
        assert_eq!(n.as_str(), "poise/sim-2/control");
        let all: Vec<_> = Topic::ALL.iter().map(|t| t.as_str()).collect();
        assert_eq!(
            all,
            [
                "state",
                "state-event",
                "gains",
                "stats",
                "control",
                "control-event"
            ]
        );
    }

    #[test]
    fn bad_instances_are_rejected() {
        for bad in ["", "-x", "_x", "a/b", "..", "a b", "ä", &"x".repeat(33)] {
            assert!(
                matches!(
                    validate_instance(bad),
                    Err(IpcError::InvalidInstance { .. })
                ),
                "{bad:?} accepted"
            );
        }
        for good in ["a", "balboa_1", "Sim-0", &"x".repeat(32)] {
            validate_instance(good).unwrap();
        }
    }
}
