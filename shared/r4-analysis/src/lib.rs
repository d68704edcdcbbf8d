//! What the stack's samples say, away from the bus: ticks reassembled the way the in-process
//! simulation sees them ([`ticks`]), logs grouped and scanned ([`logs`]), the metrics of
//! `r4 sim` recomputed from a log per controller segment ([`report`]), a log's ticks through
//! another law, open loop ([`replay`]), and the time series of the paper's figures ([`plot`]).
//!
//! Everything here is computed from samples, whatever carried them: `r4 run` feeds the
//! assembler from the bus, `r4 report`, `r4 replay` and `r4 plot` from MCAP files. The CLI
//! prints; this crate decides what there is to print.

pub mod logs;
pub mod plot;
pub mod replay;
pub mod report;
pub mod ticks;

#[cfg(test)]
mod testlog;

/// The name of a stretch of ticks in which no controller was active.
pub const HOLD: &str = "hold";

/// The label of the controller a State says was active: its name, or [`HOLD`].
pub fn active_label(active: &r4_bus::Name) -> String {
    if active.is_none() {
        HOLD.to_string()
    } else {
        active.as_str().to_string()
    }
}

/// Why a log cannot be analysed as asked.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Read(#[from] r4_log::read::ReadError),
    #[error(transparent)]
    Write(#[from] r4_log::writer::WriteError),
    #[error(transparent)]
    Config(#[from] r4_config::ConfigError),
    /// A file operation failed: what was attempted, on which path, and the system's error.
    #[error("{what}: {source}")]
    File {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// The input cannot be analysed as asked, in a sentence that says why.
    #[error("{0}")]
    Refused(String),
}
