//! r4 over Zenoh: what a cell publishes beyond its machine, and how a remote tool reads it.
//!
//! A *cell* is one stack (one driver, one namespace) on one control PC. `r4-bridge` attaches
//! to it the way the logger does (the driver's tick log, the references, the statuses; never
//! the 10 kHz State and Command topics) and publishes under `r4/<cell>/…` ([`keys`]) in the
//! bus's own byte layouts ([`wire`]). Remote tools open a Zenoh session ([`session`]), read
//! the same samples through [`stream::Stream`] (which also wraps a local iceoryx2 subscriber,
//! so the logger and the monitor have one code path for both), and send the driver's control
//! requests and the controllers' parameter requests as Zenoh queries ([`control`]), which the
//! bridge answers only when started with an allow-list that it turns into Zenoh's own access
//! control.

pub mod control;
pub mod keys;
pub mod session;
pub mod stream;
pub mod wire;

pub use keys::{Cell, Keys};
pub use session::{RemoteArgs, ZenohArgs};
pub use stream::{Link, LinkState, Stream};

/// What can go wrong with Zenoh or with the bytes it carries.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("`{0}` is not a valid cell name: use letters, digits, `-` and `_` (1 to 64)")]
    BadCell(String),
    #[error("Zenoh configuration: {0}")]
    Config(String),
    #[error("reading the Zenoh configuration {path}: {why}")]
    ConfigFile { path: String, why: String },
    #[error("Zenoh: {what}: {why}")]
    Zenoh { what: String, why: String },
    #[error(transparent)]
    Wire(#[from] wire::WireError),
    #[error(transparent)]
    Bus(#[from] r4_bus::BusError),
}

impl RemoteError {
    pub(crate) fn zenoh(what: impl Into<String>, why: impl std::fmt::Display) -> RemoteError {
        RemoteError::Zenoh {
            what: what.into(),
            why: why.to_string(),
        }
    }
}
