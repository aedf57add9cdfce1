//! Analysis of recordings and sweeps: the reference work's metrics as tables
//! ([`metrics`]), the sweep CSV and its means and optimum ([`sweep_table`]), and the
//! figures ([`plot`]). Depends on the formats, never on a command.

pub mod autotune_plot;
pub mod metrics;
pub mod plot;
pub mod sweep_table;
