//! The key expressions of the bridge, `poise/<robot>/<instance>/<topic>`, and the rule a
//! robot name follows: one Zenoh key-expression chunk.

use crate::session::ZenohError;

/// The topics the bridge publishes, and its two queryables.
pub const STATE: &str = "state";
/// The gain sets, each as it took effect.
pub const GAINS: &str = "gains";
/// The loop statistics, about 1 Hz.
pub const STATS: &str = "stats";
/// The queryable answering with `poise status --json`'s object.
pub const STATUS: &str = "status";
/// The queryable forwarding control requests (`--allow-control` only).
pub const CONTROL: &str = "control";

/// Longest robot name [bytes]: it is a file-name part of a fleet recording too.
pub const MAX_ROBOT_LEN: usize = 64;

/// Check a robot name: 1..=64 bytes of letters, digits, `-`, `_` and `.`, starting with a
/// letter or digit. That is a Zenoh key-expression chunk without wildcards (`*`, `**`,
/// `$*`), separators (`/`) or the reserved `?`, `#`, `$`, and a safe file-name part.
/// `wildcard` also lets the single-chunk wildcard `*` through (every robot).
///
/// # Errors
/// [`ZenohError::Robot`] with the rule the name breaks.
pub fn check_robot(name: &str, wildcard: bool) -> Result<(), ZenohError> {
    let bad = |why: &'static str| {
        Err(ZenohError::Robot {
            name: name.to_string(),
            why,
        })
    };
    if wildcard && name == "*" {
        return Ok(());
    }
    if name.is_empty() {
        return bad("empty");
    }
    if name.len() > MAX_ROBOT_LEN {
        return bad("longer than 64 bytes");
    }
    if name.contains('/') {
        return bad("'/' separates key-expression chunks: a robot name is one chunk");
    }
    if name.contains(['*', '$', '?', '#']) {
        return bad(if wildcard {
            "'*' alone means every robot; '*', '$', '?' and '#' are not allowed inside a name"
        } else {
            "'*', '$', '?' and '#' are Zenoh wildcards or reserved: a robot name is literal"
        });
    }
    if !name.as_bytes()[0].is_ascii_alphanumeric() {
        return bad("must start with a letter or digit");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
    {
        return bad("only letters, digits, '-', '_' and '.' are allowed");
    }
    Ok(())
}

/// This machine's host name (the default robot name), made a valid one: characters
/// outside the rule become `-`.
pub fn hostname() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let mut name: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '-'
            }
        })
        .take(MAX_ROBOT_LEN)
        .collect();
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        name.insert(0, 'r');
        name.truncate(MAX_ROBOT_LEN);
    }
    name
}

/// `poise/<robot>/<instance>/<topic>`.
pub fn key(robot: &str, instance: &str, topic: &str) -> String {
    format!("poise/{robot}/{instance}/{topic}")
}

/// (robot, instance, topic) of a key `poise/<robot>/<instance>/<topic>`.
pub fn split(key: &str) -> Option<(&str, &str, &str)> {
    let mut it = key.strip_prefix("poise/")?.split('/');
    let (robot, instance, topic) = (it.next()?, it.next()?, it.next()?);
    it.next().is_none().then_some((robot, instance, topic))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_chunk_rule() {
        for ok in ["balboa-1", "lab_pc.local", "R2", "a"] {
            check_robot(ok, false).unwrap();
        }
        for (bad, why) in [
            ("", "empty"),
            ("a/b", "'/'"),
            ("*", "wildcards"),
            ("r*", "wildcards"),
            ("**", "wildcards"),
            ("$*", "wildcards"),
            ("a?b", "reserved"),
            ("a#b", "reserved"),
            ("-r", "start with"),
            ("a b", "only letters"),
        ] {
            let e = check_robot(bad, false).unwrap_err().to_string();
            assert!(e.contains(why), "{bad:?}: {e}");
            assert!(e.contains(&format!("{bad:?}")), "names the value: {e}");
        }
        check_robot("*", true).unwrap();
        assert!(check_robot("r*", true).is_err());
        assert!(check_robot(&"x".repeat(65), false).is_err());
    }

    #[test]
    fn the_hostname_is_a_valid_robot_name() {
        check_robot(&hostname(), false).unwrap();
    }

    #[test]
    fn keys_split_back() {
        let k = key("r1", "default", STATE);
        assert_eq!(k, "poise/r1/default/state");
        assert_eq!(split(&k), Some(("r1", "default", "state")));
        assert_eq!(split("poise/r1/state"), None);
        assert_eq!(split("other/r1/i/state"), None);
    }
}
