//! `poise ros2`'s options, the ROS 2 environment it honours, and why it refuses to start.

use clap::Args;

/// The largest DDS domain id whose ports fit in 16 bits (7400 + 250·d + 11 ≤ 65535).
pub const MAX_DOMAIN_ID: u16 = 232;
/// With no `cmd_vel` for this long the robot holds where it is [s].
pub const CMD_VEL_TIMEOUT_S: f64 = 0.5;

/// `poise ros2 [--namespace NS] [--domain-id N] [--allow-control] …`
#[derive(Args, Debug, Clone)]
pub struct Ros2Args {
    /// The node and its topics' namespace; `/poise/<instance>` by default. The node is
    /// its last segment (`ros2 node list` shows the namespace itself).
    #[arg(long, value_name = "NS")]
    pub namespace: Option<String>,
    /// The DDS domain (0–232); `ROS_DOMAIN_ID` by default, else 0.
    #[arg(long, value_name = "N")]
    pub domain_id: Option<u16>,
    /// Let ROS drive the robot: `cmd_vel`, and the parameters gains, controller and
    /// armed, each through the daemon's control service and its validation.
    #[arg(long)]
    pub allow_control: bool,
    /// Take `cmd_vel` as plain geometry_msgs/Twist (the default is TwistStamped, what
    /// Jazzy's diff_drive_controller takes).
    #[arg(long)]
    pub cmd_vel_unstamped: bool,
    /// `cmd_vel` speeds are clamped to ± this [m/s].
    #[arg(
        long,
        default_value_t = 0.5,
        value_name = "M_PER_S",
        allow_hyphen_values = true
    )]
    pub max_speed: f64,
    /// Discovery on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, or
    /// ROS_LOCALHOST_ONLY=1 as Humble says it, do the same).
    #[arg(long)]
    pub localhost_only: bool,
}

/// Why `poise ros2` could not start; each is exit status 2.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// `--namespace` is not a ROS 2 namespace.
    #[error(
        "--namespace {given:?}: {why}; a namespace is /-separated names, each a letter or _ then letters, digits or _ (e.g. /poise/default)"
    )]
    Namespace {
        /// As given.
        given: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A domain id past [`MAX_DOMAIN_ID`], or a `ROS_DOMAIN_ID` that is not a number.
    #[error("{source_name} {given:?}: a DDS domain id is 0–{MAX_DOMAIN_ID} (ROS 2 suggests 0–101)")]
    DomainId {
        /// `--domain-id` or `ROS_DOMAIN_ID`.
        source_name: &'static str,
        /// As given.
        given: String,
    },
    /// A ROS_AUTOMATIC_DISCOVERY_RANGE this bridge does not know.
    #[error(
        "ROS_AUTOMATIC_DISCOVERY_RANGE={0:?}: poise ros2 knows SUBNET (the default), SYSTEM_DEFAULT and LOCALHOST (RustDDS cannot turn discovery OFF)"
    )]
    DiscoveryRange(String),
    /// `--max-speed` not positive and finite.
    #[error("--max-speed {0}: it must be a positive speed [m/s]")]
    MaxSpeed(f64),
    /// The domain's discovery port is held by a socket that does not share it.
    #[error(
        "DDS port {port} (the discovery port of domain {domain}) is in use by another program that does not share it; free it or choose another --domain-id"
    )]
    PortInUse {
        /// The UDP port.
        port: u16,
        /// The domain.
        domain: u16,
    },
    /// RustDDS could not create the participant, node or a topic.
    #[error("DDS: cannot create {what}: {detail}")]
    Dds {
        /// The participant, the node, a topic…
        what: String,
        /// What RustDDS said.
        detail: String,
    },
    /// The daemon's loop period is needed for the filter's variances.
    #[error("the message variances: {0}")]
    Variances(#[from] poise_ros2_msgs::convert::VarianceError),
}

impl Ros2Error {
    /// [`Ros2Error::Dds`]: `what` could not be created, as `detail` says.
    pub fn dds(what: impl Into<String>, detail: impl std::fmt::Display) -> Ros2Error {
        Ros2Error::Dds {
            what: what.into(),
            detail: detail.to_string(),
        }
    }
}

/// How far discovery reaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// The local network (multicast): ROS 2's default.
    Subnet,
    /// This host only.
    Localhost,
}

/// The checked settings the bridge runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// The namespace, `/a/b`.
    pub namespace: String,
    /// The node's namespace (`/a`) and name (`b`).
    pub node_namespace: String,
    /// The node's name.
    pub node_name: String,
    /// The DDS domain.
    pub domain_id: u16,
    /// Discovery's reach.
    pub discovery: DiscoveryRange,
    /// `--allow-control`.
    pub allow_control: bool,
    /// `--cmd-vel-unstamped`.
    pub cmd_vel_unstamped: bool,
    /// `--max-speed` [m/s].
    pub max_speed_mps: f64,
}

/// A ROS 2 namespace: absolute, names of `[A-Za-z_][A-Za-z0-9_]*`, at least one.
///
/// # Errors
/// [`Ros2Error::Namespace`] saying what is wrong.
pub fn check_namespace(ns: &str) -> Result<(), Ros2Error> {
    let bad = |why| Ros2Error::Namespace {
        given: ns.to_string(),
        why,
    };
    let rest = ns.strip_prefix('/').ok_or(bad("it must start with /"))?;
    if rest.is_empty() {
        return Err(bad("the root / holds no node name"));
    }
    if rest.ends_with('/') {
        return Err(bad("it must not end with /"));
    }
    for part in rest.split('/') {
        let mut chars = part.chars();
        match chars.next() {
            None => return Err(bad("it has an empty name (//)")),
            Some(c) if c.is_ascii_digit() => return Err(bad("a name starts with a digit")),
            Some(c) if !(c.is_ascii_alphabetic() || c == '_') => {
                return Err(bad(
                    "a name holds a character other than A–Z, a–z, 0–9 and _",
                ));
            }
            _ => {}
        }
        if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad(
                "a name holds a character other than A–Z, a–z, 0–9 and _",
            ));
        }
        if part.contains("__") {
            return Err(bad(
                "a name holds a double underscore (__), which ROS 2 reserves",
            ));
        }
    }
    Ok(())
}

impl Ros2Args {
    /// The settings for `instance`, with the environment `env` (ROS_DOMAIN_ID,
    /// ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_LOCALHOST_ONLY) where an option is not given.
    ///
    /// # Errors
    /// A [`Ros2Error`] naming the option or variable.
    pub fn settings(
        &self,
        instance: &str,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Settings, Ros2Error> {
        let namespace = self
            .namespace
            .clone()
            .unwrap_or_else(|| poise_ros2_msgs::default_namespace(instance));
        check_namespace(&namespace)?;
        let (node_namespace, node_name) = namespace.rsplit_once('/').unwrap_or(("", ""));
        let node_namespace = if node_namespace.is_empty() {
            "/".to_string()
        } else {
            node_namespace.to_string()
        };
        let domain_id = match (self.domain_id, env("ROS_DOMAIN_ID")) {
            (Some(d), _) => d,
            (None, Some(s)) if !s.trim().is_empty() => {
                s.trim().parse().map_err(|_| Ros2Error::DomainId {
                    source_name: "ROS_DOMAIN_ID",
                    given: s.clone(),
                })?
            }
            _ => 0,
        };
        if domain_id > MAX_DOMAIN_ID {
            return Err(Ros2Error::DomainId {
                source_name: if self.domain_id.is_some() {
                    "--domain-id"
                } else {
                    "ROS_DOMAIN_ID"
                },
                given: domain_id.to_string(),
            });
        }
        let discovery = if self.localhost_only {
            DiscoveryRange::Localhost
        } else {
            match env("ROS_AUTOMATIC_DISCOVERY_RANGE")
                .as_deref()
                .map(str::trim)
            {
                Some("LOCALHOST") => DiscoveryRange::Localhost,
                Some("SUBNET" | "SYSTEM_DEFAULT" | "") => DiscoveryRange::Subnet,
                Some(other) => return Err(Ros2Error::DiscoveryRange(other.to_string())),
                None if env("ROS_LOCALHOST_ONLY").as_deref().map(str::trim) == Some("1") => {
                    DiscoveryRange::Localhost
                }
                None => DiscoveryRange::Subnet,
            }
        };
        if !(self.max_speed.is_finite() && self.max_speed > 0.0) {
            return Err(Ros2Error::MaxSpeed(self.max_speed));
        }
        Ok(Settings {
            node_namespace,
            node_name: node_name.to_string(),
            namespace,
            domain_id,
            discovery,
            allow_control: self.allow_control,
            cmd_vel_unstamped: self.cmd_vel_unstamped,
            max_speed_mps: self.max_speed,
        })
    }
}

/// The UDP port of domain `d`'s multicast discovery (RTPS 2.5 9.6.2.3: PB + DG·d + d0).
pub fn discovery_port(domain: u16) -> u16 {
    7400 + 250 * domain
}

/// Whether this process could share domain `d`'s discovery port as DDS participants do
/// (SO_REUSEADDR); RustDDS alone would run on, deaf to every other participant.
///
/// # Errors
/// [`Ros2Error::PortInUse`].
pub fn check_discovery_port(domain: u16) -> Result<(), Ros2Error> {
    use socket2::{Domain, Socket, Type};
    let port = discovery_port(domain);
    let Ok(sock) = Socket::new(Domain::IPV4, Type::DGRAM, None) else {
        return Ok(()); // No socket at all: RustDDS will say so itself.
    };
    if sock.set_reuse_address(true).is_err() {
        return Ok(());
    }
    let addr = std::net::SocketAddr::from(([0, 0, 0, 0], port));
    match sock.bind(&addr.into()) {
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => {
            Err(Ros2Error::PortInUse { port, domain })
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> Ros2Args {
        Ros2Args {
            namespace: None,
            domain_id: None,
            allow_control: false,
            cmd_vel_unstamped: false,
            max_speed: 0.5,
            localhost_only: false,
        }
    }

    fn no_env(_: &str) -> Option<String> {
        None
    }

    #[test]
    fn the_default_namespace_is_poise_instance_and_the_node_its_last_name() {
        let s = args().settings("default", no_env).unwrap();
        assert_eq!(s.namespace, "/poise/default");
        assert_eq!(
            (s.node_namespace.as_str(), s.node_name.as_str()),
            ("/poise", "default")
        );
        assert_eq!(s.domain_id, 0);
        assert_eq!(s.discovery, DiscoveryRange::Subnet);
        let mut a = args();
        a.namespace = Some("/robot1".into());
        let s = a.settings("x", no_env).unwrap();
        assert_eq!(
            (s.node_namespace.as_str(), s.node_name.as_str()),
            ("/", "robot1")
        );
    }

    #[test]
    fn a_bad_namespace_is_refused_saying_why() {
        for (ns, why) in [
            ("poise", "start with /"),
            ("/", "root"),
            ("/poise/", "end with /"),
            ("/poise//x", "empty name"),
            ("/9lives", "starts with a digit"),
            ("/poise/robot-1", "character other than"),
            ("/poise/rob ot", "character other than"),
            ("/poise/a__b", "double underscore"),
        ] {
            let mut a = args();
            a.namespace = Some(ns.into());
            let e = a.settings("default", no_env).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--namespace {ns:?}")), "{e}");
            assert!(e.contains(why), "{ns}: {e}");
        }
    }

    #[test]
    fn the_domain_comes_from_the_option_else_ros_domain_id_and_stays_in_range() {
        let env = |k: &str| (k == "ROS_DOMAIN_ID").then(|| "42".to_string());
        assert_eq!(args().settings("d", env).unwrap().domain_id, 42);
        let mut a = args();
        a.domain_id = Some(7);
        assert_eq!(a.settings("d", env).unwrap().domain_id, 7);
        a.domain_id = Some(233);
        let e = a.settings("d", env).unwrap_err().to_string();
        assert!(
            e.starts_with("--domain-id \"233\": a DDS domain id is 0–232"),
            "{e}"
        );
        let env = |k: &str| (k == "ROS_DOMAIN_ID").then(|| "seven".to_string());
        let e = args().settings("d", env).unwrap_err().to_string();
        assert!(e.starts_with("ROS_DOMAIN_ID \"seven\""), "{e}");
    }

    #[test]
    fn localhost_discovery_is_read_from_either_ros_variable() {
        let range = |k: &str, v: &str| {
            let (k, v) = (k.to_string(), v.to_string());
            args().settings("d", move |name| (name == k).then(|| v.clone()))
        };
        assert_eq!(
            range("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
                .unwrap()
                .discovery,
            DiscoveryRange::Localhost
        );
        assert_eq!(
            range("ROS_LOCALHOST_ONLY", "1").unwrap().discovery,
            DiscoveryRange::Localhost
        );
        for bad in ["LAN", "OFF"] {
            let e = range("ROS_AUTOMATIC_DISCOVERY_RANGE", bad).unwrap_err();
            assert!(e.to_string().contains(&format!("{bad:?}")), "{e}");
        }
    }

    #[test]
    fn a_discovery_port_held_without_sharing_is_named() {
        // Domain 231's port, held the way a program that is not DDS would hold it.
        let held = std::net::UdpSocket::bind(("0.0.0.0", discovery_port(231)));
        if held.is_err() {
            eprintln!("SKIPPED: port {} is not free here", discovery_port(231));
            return;
        }
        let e = check_discovery_port(231).unwrap_err().to_string();
        assert!(
            e.starts_with("DDS port 65150 (the discovery port of domain 231) is in use"),
            "{e}"
        );
        drop(held);
        check_discovery_port(231).unwrap();
    }
}
