//! `poise_zenoh`, the `poise-zenoh` binary (`poise zenoh`): one daemon instance on Zenoh, for remote observers, remote records and a
//! fleet of robots; and the remote side of `poise watch|record|status --remote`.
//!
//! ```text
//! poise zenoh --robot balboa-1 --listen tcp/0.0.0.0:7447       # on the lab PC
//! poise watch --remote tcp/labpc:7447 --robot balboa-1          # on a laptop
//! poise record --remote tcp/labpc:7447 --robot '*' --out runs/  # every robot it sees
//! ```
//!
//! Key expressions are `poise/<robot>/<instance>/<topic>`:
//! - `state` (every tick), `gains` (each gain set as it took effect), `stats` (about 1 Hz),
//!   published; `gains` and `stats` are also queryables answering with the latest gain
//!   sets and statistics, so a subscriber that joins late knows the gains in use;
//! - `status`, a queryable answering with `poise status --json`'s object;
//! - `control`, a queryable forwarding requests to the daemon's control service, only with
//!   `--allow-control` ([`control`] says what it takes and answers).
//!
//! `<robot>` defaults to the host name; it is one key-expression chunk (see
//! [`keys::check_robot`]). Two encodings ([`codec`]): `json` (default), the message of the
//! MCAP channel, and `raw`, the `#[repr(C)]` payload bytes with the type name as schema.
//!
//! Access control is Zenoh's own: a `--config FILE` (JSON5, Zenoh's configuration format)
//! with `transport/auth/usrpwd` (users and passwords) and `access_control` (which user may
//! query which key); `deploy/zenoh-bridge.json5` is a working example that lets `operator`
//! use `control` and `observer` only read. Without `--config`, the bridge is a peer that
//! listens on `tcp/127.0.0.1:7447` only (nowhere with only `--connect`) and does no
//! multicast scouting.
//!
//! The bridge reads the daemon's shared memory with plain subscribers: a slow network or a
//! vanished peer never reaches the loop (the state publisher drops, it does not block).
//!
//! `poise` hands `poise zenoh …`, `poise bench zenoh …` and every `--remote` call of
//! `watch`, `record` and `status` to `poise-zenoh`, so it links no Zenoh code itself.
//!
//! The modules, each using only those listed before it: [`session`] (the session and
//! [`ZenohError`]), [`keys`], [`codec`], [`error`] (the commands' error), [`control`] (the
//! control queryable's requests), [`bridge`], [`remote`] (the `--remote` readers),
//! [`bench`] and [`attach`] (`bench zenoh` and `bench daemon --attach zenoh`). What a
//! bridge may depend on: `poise-client` to reach the daemon and `poise-record` for the
//! messages and the recorder, never the CLI (`poise-tools`) or another bridge.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text, where a
// placeholder ("poise/<robot>/<instance>/…") is what a reader of `--help` expects.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

pub mod attach;
pub mod bench;
pub mod bridge;
pub mod codec;
pub mod control;
pub mod error;
pub mod keys;
pub mod remote;
pub mod session;

pub use error::Error;
pub use session::{SessionSpec, ZenohError};
