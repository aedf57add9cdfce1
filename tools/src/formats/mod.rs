//! The recording formats: our CSV ([`csv`]) and MCAP ([`mcap`]) writers and readers,
//! [`rotation`], the names and retention of a recording split into many files, and
//! [`recording`], which recognises a file's format (ours, or the reference firmware's log)
//! and gives the analysis one column-wise view of it. Nothing here depends on a command.

pub mod csv;
pub mod mcap;
pub mod recording;
pub mod rotation;
