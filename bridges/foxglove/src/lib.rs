//! `poise_foxglove`, the `poise-foxglove` binary (`poise foxglove`): a WebSocket server (the Foxglove SDK, subprotocol `foxglove.sdk.v1`)
//! that shows one daemon instance live in Foxglove and, with `--allow-control`, lets it be
//! tuned from Foxglove's Parameters panel.
//!
//! - Channels `/poise/<instance>/state` (every tick), `/poise/<instance>/gains` and
//!   `/poise/<instance>/stats`: JSON with a JSON Schema, the very messages and schemas of
//!   the MCAP recorder ([`poise_record::mcap`]), so a live view and a recording look the
//!   same. Log times are the bridge's wall clock; the daemon's clock is in `time_ns`.
//! - Parameters [`params::NAMES`]: read from the daemon's status (r from the newest
//!   sample); a write goes through the daemon's control service exactly as the CLI command
//!   of the same change, so the daemon's validation and access rule apply. A refused write
//!   leaves the value as it was, and the client gets the daemon's reason as an error status.
//! - The bridge is a subscriber like `poise record`: it never sits in the loop's path.
//!   Each client has its own queue (`--backlog`, [`BACKLOG_MESSAGES`]); a client that stops reading
//!   loses its own oldest messages (the SDK drops them), never slowing the bridge or others.
//! - A daemon that dies is reported (stderr, and a warning status to every client) and
//!   picked up again when it comes back.
//!
//! It listens on loopback unless `--listen` names another address: anyone who can reach
//! that port can then watch, and with `--allow-control` tune and arm the robot.
//!
//! ```text
//! poise foxglove --listen 127.0.0.1:8765 --allow-control   # poise runs poise-foxglove
//! poise bench foxglove --rates 100,1000                     # poise-foxglove bench
//! ```
//!
//! The modules, each using only those listed before it: [`params`] (the four `poise.*`
//! parameters), `worker` (the control worker), [`bridge`] (the server and the reader),
//! and [`bench`] (`bench foxglove` and `bench daemon --attach foxglove`). What
//! a bridge may depend on: `poise-client` to reach the daemon and `poise-record` for the
//! messages, never the CLI (`poise-tools`) or another bridge.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod bench;
pub mod bridge;
pub mod params;
mod worker;

pub use bridge::{BACKLOG_MESSAGES, FoxgloveArgs, FoxgloveError, LOST_AFTER, run, topic};
