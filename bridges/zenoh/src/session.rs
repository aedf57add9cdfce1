//! A Zenoh session as the bridge and the remote readers open it, and why they stop.

use std::path::PathBuf;

/// Why the bridge or a remote reader stopped or refused.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// A robot name that is not one literal key-expression chunk.
    #[error("--robot {name:?}: {why}")]
    Robot {
        /// The name as given.
        name: String,
        /// The rule it breaks.
        why: &'static str,
    },
    /// A message that could not be decoded.
    #[error("{key}: {problem}")]
    Decode {
        /// Its key expression.
        key: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The Zenoh configuration file could not be read.
    #[error("--config {file}: {source}")]
    Config {
        /// The file.
        file: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// An endpoint that Zenoh does not take (`tcp/HOST:PORT`).
    #[error("--{flag} {endpoint}: {source} (an endpoint is like tcp/127.0.0.1:7447)")]
    Endpoint {
        /// `listen`, `connect` or `remote`.
        flag: &'static str,
        /// The endpoint as given.
        endpoint: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// The session could not be opened (nothing answers at the endpoint, a port in use,
    /// refused credentials).
    #[error("cannot open a Zenoh session {what}: {source}")]
    Open {
        /// Where it tried.
        what: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// A publisher, subscriber or queryable could not be declared.
    #[error("cannot declare {what}: {source}")]
    Declare {
        /// What and on which key.
        what: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// A query failed.
    #[error("query {key}: {problem}")]
    Query {
        /// Its key expression.
        key: String,
        /// What went wrong.
        problem: String,
    },
}

/// How a session is opened: a `--config` file, then the endpoints of the flags.
#[derive(Debug, Clone, Default)]
pub struct SessionSpec {
    /// Zenoh's JSON5 configuration file.
    pub config: Option<PathBuf>,
    /// `client` or `peer` (overrides the file's `mode` when set).
    pub mode: Option<&'static str>,
    /// `--listen` endpoints.
    pub listen: Vec<String>,
    /// `--connect` (or `--remote`) endpoints, with the flag that named them.
    pub connect: Vec<String>,
    /// The flag of `connect` in messages.
    pub connect_flag: &'static str,
}

impl SessionSpec {
    /// The Zenoh configuration: the file (or Zenoh's defaults with multicast scouting off
    /// and a loopback listener for a bridge), then the flags' endpoints; an endpoint to
    /// connect to must answer within 3 s at start, and is retried after.
    ///
    /// # Errors
    /// [`ZenohError::Config`] for a file Zenoh refuses, [`ZenohError::Endpoint`] for an
    /// endpoint it cannot parse.
    pub fn config(&self) -> Result<zenoh::Config, ZenohError> {
        let mut c = match &self.config {
            Some(f) => zenoh::Config::from_file(f).map_err(|source| ZenohError::Config {
                file: f.display().to_string(),
                source,
            })?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "scouting/multicast/enabled", "false");
                c
            }
        };
        if let Some(m) = self.mode {
            set(&mut c, "mode", &format!("{m:?}"));
        }
        for (flag, key, list) in [
            ("listen", "listen/endpoints", &self.listen),
            (self.connect_flag, "connect/endpoints", &self.connect),
        ] {
            if list.is_empty() {
                continue;
            }
            for e in list {
                e.parse::<zenoh::config::EndPoint>()
                    .map_err(|source| ZenohError::Endpoint {
                        flag,
                        endpoint: e.clone(),
                        source,
                    })?;
            }
            let v = serde_json::to_string(list).expect("strings serialize");
            c.insert_json5(key, &v)
                .map_err(|source| ZenohError::Endpoint {
                    flag,
                    endpoint: list.join(","),
                    source,
                })?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/timeout_ms", "3000");
            set(&mut c, "connect/exit_on_failure", "true");
        }
        // A bridge on its own listens on loopback; one that connects need not listen.
        if self.config.is_none()
            && self.listen.is_empty()
            && self.connect.is_empty()
            && self.mode == Some("peer")
        {
            set(&mut c, "listen/endpoints", r#"["tcp/127.0.0.1:7447"]"#);
        }
        Ok(c)
    }

    /// Where the session goes, for messages.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.connect.is_empty() {
            parts.push(format!("to {}", self.connect.join(", ")));
        }
        if !self.listen.is_empty() {
            parts.push(format!("listening on {}", self.listen.join(", ")));
        }
        if let Some(f) = &self.config {
            parts.push(format!("with {}", f.display()));
        }
        parts.join(" ")
    }

    /// Open the session.
    ///
    /// # Errors
    /// As [`SessionSpec::config`], and [`ZenohError::Open`] when Zenoh cannot open it.
    pub fn open(&self) -> Result<zenoh::Session, ZenohError> {
        use zenoh::Wait;
        let c = self.config()?;
        zenoh::open(c).wait().map_err(|source| ZenohError::Open {
            what: self.describe(),
            source,
        })
    }
}

/// Set one key of our own choosing: a value Zenoh refuses is a bug here, not bad input.
fn set(c: &mut zenoh::Config, key: &str, value: &str) {
    if let Err(e) = c.insert_json5(key, value) {
        panic!("zenoh config {key} = {value}: {e}");
    }
}
