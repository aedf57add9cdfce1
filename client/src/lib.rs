//! `poise_client`: talk to a running `poised` from a Rust program, as the `poise` CLI and
//! the bridges do. Name the daemon with a [`Target`] (its instance and iceoryx2
//! configuration), send control requests with a [`Control`] connection (the daemon's
//! control socket when it serves one, else its iceoryx2 `control` service), and read its
//! state, gains and stats topics as a [`Feed`] ([`subscribe`], [`subscribe_state`]).
//!
//! ```no_run
//! use poise_client::{Control, Target, requests::set_gains_request};
//! use poise_ipc::{ControlKind, ControlRequest};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let daemon = Target::new("default");
//! let control = Control::connect(&daemon)?;
//! let status = control.request(&ControlRequest::new(ControlKind::Status))?;
//! println!("tick {}, gain set {}", status.status.tick, status.status.gain_id);
//! // A gain set the daemon validates, applied at a tick boundary.
//! let reply = control.request(&set_gains_request(&[-0.25, -5.25, -0.0914, -0.462], false, None)?)?;
//! if reply.is_ok() {
//!     println!("gain set {} applied at tick {}", reply.gain_id, reply.applied_tick);
//! }
//! # Ok(())
//! # }
//! ```
//!
//! The modules, each using only those listed before it:
//! - [`timing`]: `POISE_CLI_TIMING` stamps of a short-lived client;
//! - [`error`]: the typed errors;
//! - [`target`]: which daemon;
//! - [`control`]: the control connection and requests over it;
//! - [`cpu`]: keeping a reader off the loop's CPU;
//! - [`requests`] and [`reply`]: requests in the CLI's words, replies as it prints them;
//! - [`lease`]: the tuning lease, renewed by a thread of its own;
//! - [`feed`], [`subscribe`] and [`watch`]: streams of payloads, the shared-memory ones,
//!   and the live view of one.

#![deny(missing_docs)]
#![forbid(unsafe_code)]
// The doc comments of the argument structs are also clap's `--help` text, where a unit in
// brackets ("[s]") and a placeholder ("poise/<instance>/<topic>") are what a reader of
// `--help` expects; rustdoc would take them for a link and an HTML tag.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

pub mod control;
pub mod cpu;
pub mod error;
pub mod feed;
pub mod lease;
pub mod reply;
pub mod requests;
pub mod subscribe;
pub mod target;
pub mod timing;
pub mod watch;

pub use control::{Control, REQUEST_TIMEOUT, keep_connections, status_field};
pub use cpu::keep_off_loop_cpu;
pub use error::{ClientError, FeedError, NoReply, RequestError, SubscribeError};
pub use feed::{Feed, Global, RemoteArgs};
pub use subscribe::{StateFeed, Subs, subscribe, subscribe_state};
pub use target::Target;
pub use timing::{monotonic_ns, stage};
