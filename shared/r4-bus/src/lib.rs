//! The bus of r4: the one definition of every sample type, service name and quality-of-service
//! setting. Every process imports them from here, so no two processes can disagree.
//!
//! [`samples`] and [`control`] are plain data and compile without iceoryx2 (feature `ipc` off),
//! so the pure core uses the same types as the processes; [`layout`] describes each of them
//! field by field (offsets from `offset_of!`), for the log's schemas and `r4 schema`.
//!
//! With feature `ipc` (the default):
//! - [`services`]: namespaces, service names and QoS of every topic ([`services::Topic`]);
//! - [`ipc`]: [`ipc::Bus`], one per process, and its typed ports, including the driver's
//!   control server and client;
//! - [`wait`]: poll-then-block waiting for the processes on the critical path;
//! - [`error`]: [`error::BusError`], errors that read as sentences and name the service.

pub mod control;
pub mod layout;
pub mod param;
pub mod samples;

#[cfg(feature = "ipc")]
pub mod error;
#[cfg(feature = "ipc")]
pub mod ipc;
#[cfg(feature = "ipc")]
pub mod schema;
#[cfg(feature = "ipc")]
pub mod services;
#[cfg(feature = "ipc")]
pub mod wait;

pub use control::*;
pub use param::{ParamEvent, ParamRequest, ParamResponse};
pub use samples::*;

#[cfg(feature = "ipc")]
pub use error::BusError;
#[cfg(feature = "ipc")]
pub use ipc::{
    Bus, ControlClient, ControlServer, Listener, NodeInfo, Notifier, ParamClient, ParamServer,
    Publisher, RoleClaim, RpcServer, Subscriber, deadline_for, loans_on_this_thread, monotonic_ns,
};
#[cfg(feature = "ipc")]
pub use services::{Event, Namespace, Qos, Topic};
#[cfg(feature = "ipc")]
pub use wait::{Flow, Waited, Waiter};
