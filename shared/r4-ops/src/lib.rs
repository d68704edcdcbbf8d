//! Operating a stack from a tool: starting it ([`launch`], with the emulated EtherCAT segment of
//! [`emulator`]), recording a run from the bus ([`recorder`]), talking to its logger
//! ([`logger`]), its driver ([`status`], [`swap`]) and its controllers' gains ([`params`]). `r4 run`, `r4 status`, `r4 swap`, the
//! benchmarks, the Foxglove server and the system tests all go through here, so a stack is
//! started, watched and operated one way.

pub mod emulator;
pub mod launch;
pub mod logger;
pub mod params;
pub mod recorder;
pub mod status;
pub mod swap;

/// Why an operation on the stack failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Bus(#[from] r4_bus::BusError),
    #[error(transparent)]
    Wire(#[from] r4_wire::WireError),
    /// A process or file operation failed: what was attempted, and the system's error.
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// Whoever answers the driver's requests failed (a remote cell's bridge, say).
    #[error(transparent)]
    Answer(Box<dyn std::error::Error + Send + Sync>),
    /// The stack did not do what was asked, in a sentence that says why.
    #[error("{0}")]
    Refused(String),
}

impl Error {
    /// An [`Error::Io`] maker for `map_err`: `what` was being done.
    pub fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Error {
        let what = what.into();
        move |source| Error::Io { what, source }
    }
}
