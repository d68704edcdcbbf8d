//! [`BusError`]: what went wrong on the bus, as a sentence that names the service.
//!
//! Errors of the per-sample calls (send, receive, notify, wait) carry the service name as an
//! `Arc<str>` and iceoryx2's own `Copy` error codes, so building one never allocates.

use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::notifier::NotifierNotifyError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};

use crate::services::BadName;

/// Which kind of port a process tried to create.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortKind {
    Publisher,
    Subscriber,
    Notifier,
    Listener,
    Server,
    Client,
}

impl PortKind {
    fn plural(self) -> &'static str {
        match self {
            PortKind::Publisher => "publishers",
            PortKind::Subscriber => "subscribers",
            PortKind::Notifier => "notifiers",
            PortKind::Listener => "listeners",
            PortKind::Server => "servers",
            PortKind::Client => "clients",
        }
    }

    fn singular(self) -> &'static str {
        match self {
            PortKind::Publisher => "publisher",
            PortKind::Subscriber => "subscriber",
            PortKind::Notifier => "notifier",
            PortKind::Listener => "listener",
            PortKind::Server => "server",
            PortKind::Client => "client",
        }
    }
}

/// A per-sample operation that failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IoFailure {
    Loan(LoanError),
    Send(SendError),
    Receive(ReceiveError),
    Notify(NotifierNotifyError),
    Wait(ListenerWaitError),
}

/// Everything that can go wrong on the bus.
#[derive(Clone, Debug)]
pub enum BusError {
    /// A namespace or node name was refused.
    BadName(BadName),
    /// The iceoryx2 node could not be created.
    Node { node: String, cause: String },
    /// Listing or cleaning up nodes failed.
    NodeList { cause: String },
    /// The service exists with another sample layout: a process is out of date.
    IncompatibleLayout {
        service: String,
        /// This build's type name.
        ours: &'static str,
        ours_size: usize,
        /// What the running service carries, when it could be read.
        theirs: Option<(String, usize)>,
    },
    /// The service exists with other quality-of-service settings: another build of r4-bus.
    IncompatibleSettings { service: String, what: &'static str },
    /// Opening or creating the service failed for another reason.
    Open { service: String, cause: String },
    /// The service already has as many ports of this kind as it allows.
    TooManyPorts {
        service: String,
        kind: PortKind,
        max: usize,
        namespace: String,
    },
    /// Another live process already holds this role in the namespace (a second controller of
    /// the same name, a second trajectory generator).
    RoleTaken {
        role: String,
        namespace: String,
        /// The holder's process id, when it could be found.
        pid: Option<i32>,
    },
    /// A subscriber asked for a deeper queue than the service allows.
    BufferTooLarge {
        service: String,
        asked: usize,
        max: usize,
    },
    /// Creating a port failed for another reason.
    Port {
        service: String,
        kind: PortKind,
        cause: String,
    },
    /// A send, receive, notify or wait failed.
    Io {
        service: Arc<str>,
        failure: IoFailure,
    },
    /// A control request found no driver serving the control service.
    NoDriver {
        service: Arc<str>,
        namespace: Arc<str>,
    },
    /// The driver did not answer a control request in time (or a controller a parameter
    /// request: `who`).
    NoAnswer {
        service: Arc<str>,
        who: &'static str,
        timeout: Duration,
    },
    /// No controller of that name serves its parameters.
    NoController {
        service: Arc<str>,
        name: Arc<str>,
        namespace: Arc<str>,
    },
}

impl std::error::Error for BusError {}

impl From<BadName> for BusError {
    fn from(b: BadName) -> Self {
        BusError::BadName(b)
    }
}

impl std::fmt::Display for BusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusError::BadName(b) => write!(f, "{b}"),
            BusError::Node { node, cause } => write!(
                f,
                "cannot create the iceoryx2 node {node:?} ({cause}); check that /dev/shm and \
                 /tmp/iceoryx2 are writable by this user"
            ),
            BusError::NodeList { cause } => write!(f, "cannot list the iceoryx2 nodes ({cause})"),
            BusError::IncompatibleLayout {
                service,
                ours,
                ours_size,
                theirs,
            } => {
                write!(
                    f,
                    "service {service} carries another sample layout than this build's {ours} \
                     ({ours_size} bytes): the process is out of date; rebuild it"
                )?;
                if let Some((name, size)) = theirs {
                    write!(f, " (the running service carries {name}, {size} bytes)")?;
                }
                Ok(())
            }
            BusError::IncompatibleSettings { service, what } => write!(
                f,
                "service {service} was created with other quality-of-service settings than this \
                 build asks for ({what}): the processes come from different versions of r4-bus; \
                 rebuild them"
            ),
            BusError::Open { service, cause } => {
                write!(f, "cannot open service {service} ({cause})")
            }
            BusError::RoleTaken {
                role,
                namespace,
                pid,
            } => {
                write!(f, "`{role}` already runs in namespace {namespace}")?;
                if let Some(pid) = pid {
                    write!(f, " (process {pid})")?;
                }
                f.write_str(": stop it first, or use another name or namespace")
            }
            BusError::TooManyPorts {
                service,
                kind,
                max,
                namespace,
            } => write!(
                f,
                "service {service} already has the {max} {} it allows: is another instance of \
                 this process running in namespace {namespace}?",
                if *max == 1 {
                    kind.singular()
                } else {
                    kind.plural()
                }
            ),
            BusError::BufferTooLarge {
                service,
                asked,
                max,
            } => write!(
                f,
                "a subscriber of {service} asks for a queue of {asked} samples but the service \
                 allows at most {max}"
            ),
            BusError::Port {
                service,
                kind,
                cause,
            } => {
                write!(
                    f,
                    "cannot create a {} on service {service} ({cause})",
                    kind.singular()
                )
            }
            BusError::Io { service, failure } => match failure {
                IoFailure::Loan(LoanError::OutOfMemory) => write!(
                    f,
                    "the publisher of {service} ran out of sample memory: a subscriber holds \
                     more samples than the service allows"
                ),
                IoFailure::Loan(e) => write!(f, "cannot loan a sample on {service} ({e:?})"),
                IoFailure::Send(e) => write!(f, "cannot send on {service} ({e:?})"),
                IoFailure::Receive(e) => write!(f, "cannot receive from {service} ({e:?})"),
                IoFailure::Notify(e) => {
                    write!(f, "cannot notify the listeners of {service} ({e:?})")
                }
                IoFailure::Wait(ListenerWaitError::InterruptSignal) => {
                    write!(f, "waiting on {service} was interrupted by a signal")
                }
                IoFailure::Wait(e) => write!(f, "cannot wait on {service} ({e:?})"),
            },
            BusError::NoDriver { service, namespace } => write!(
                f,
                "no driver serves {service}: is the driver running in namespace {namespace}?"
            ),
            BusError::NoAnswer {
                service,
                who,
                timeout,
            } => write!(
                f,
                "{who} serving {service} did not answer within {} ms",
                timeout.as_millis()
            ),
            BusError::NoController {
                service,
                name,
                namespace,
            } => write!(
                f,
                "no controller serves {service}: is controller {name} running in namespace \
                 {namespace}? (`r4 status` lists them)"
            ),
        }
    }
}

impl BusError {
    /// True when the error says another build's layout was refused.
    pub fn is_incompatible_layout(&self) -> bool {
        matches!(self, BusError::IncompatibleLayout { .. })
    }

    /// True when a wait was interrupted by a signal (the caller may retry or shut down).
    pub fn is_interrupt(&self) -> bool {
        matches!(
            self,
            BusError::Io {
                failure: IoFailure::Wait(ListenerWaitError::InterruptSignal),
                ..
            }
        )
    }
}
