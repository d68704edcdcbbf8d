//! The iceoryx2 layer: one [`Bus`] per process, typed ports over it.
//!
//! [`Bus::open`] removes what dead processes left behind, then creates the process's iceoryx2
//! node `{namespace}/{role}`. Ports are created from the bus with the settings of
//! [`crate::services`] and wrap iceoryx2's ports so that the per-sample calls
//! ([`Publisher::send`], [`Subscriber::receive`], [`Notifier::notify`],
//! [`Listener::timed_wait`]) allocate nothing of their own and report failures as
//! [`BusError`]s that name the service. One exception sits inside iceoryx2 0.10: every loan
//! (each `send`, and each request a [`ControlServer`] answers) heap-allocates a 48-byte `Rc`
//! (upstream issue eclipse-iceoryx/iceoryx2#101); `tests/no_allocation.rs` pins that count.
//! The daemons' control threads serve it from a block pool set aside at start-up
//! (`r4_rt::alloc_counter::use_pool_on_this_thread`), so it never reaches the system allocator.
//!
//! Ports of iceoryx2's `ipc` service variant are single-threaded (`!Send`): create them on the
//! thread that uses them.

use std::sync::{Arc, Once};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;

use crate::control::{ControlRequest, ControlResponse, Request, refusal};
use crate::error::{BusError, IoFailure, PortKind};
use crate::param::{PARAM_SUFFIX_PREFIX, ParamRequest, ParamResponse};
use crate::samples::DriverStatus;
use crate::services::{
    CONTROL_SUFFIX, Event, Namespace, PUBLISHER_MAX_LOANED, SUBSCRIBER_MAX_BORROWED, Topic,
    control_qos, param_qos, validate_role,
};
use crate::wait::Waiter;

/// Environment variable that sets iceoryx2's own log level: `error` (default), `warn`, `info`,
/// `debug`, `trace` or `fatal`.
pub const LOG_ENV: &str = "R4_IOX_LOG";

static LOG_INIT: Once = Once::new();

/// Longest single sleep of a [`Listener`] wait; between sleeps the listener drains and looks
/// again. It costs an idle waiter 100 wake-ups per second and bounds how late a rare lost
/// wake-up is seen: iceoryx2's notifier writes to the listener's socket only while a shared
/// flag says "idle", and a drain resets the flag. A notifier preempted between marking its
/// event and writing can leave the flag "notified" with the socket already emptied; its next
/// notify then writes nothing, and only the next drain sees the event.
pub const WAIT_SLICE: Duration = Duration::from_millis(10);

/// Sets iceoryx2's log level once per process: `Error` unless [`LOG_ENV`] says otherwise.
///
/// Without it iceoryx2 prints a warning at start when it finds no config file, and warnings
/// about expected events (a subscriber that went away). [`Bus::open`] calls it; call it earlier
/// only if the process uses iceoryx2 before opening the bus.
pub fn init_iceoryx_logging() {
    LOG_INIT.call_once(|| {
        let level = match std::env::var(LOG_ENV)
            .as_deref()
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Ok("trace") => LogLevel::Trace,
            Ok("debug") => LogLevel::Debug,
            Ok("info") => LogLevel::Info,
            Ok("warn") | Ok("warning") => LogLevel::Warn,
            Ok("fatal") | Ok("off") => LogLevel::Fatal,
            _ => LogLevel::Error,
        };
        set_log_level(level);
    });
}

/// One process's connection to the bus of one namespace.
pub struct Bus {
    node: Node<ipc::Service>,
    namespace: Namespace,
    /// Shared with the control client's errors, so building one never allocates.
    namespace_arc: Arc<str>,
    role: String,
    stale_removed: u64,
}

/// A node seen on the bus (see [`Bus::nodes`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeInfo {
    /// The node's role within the namespace ("driver", "controller/adaptive").
    pub role: String,
    /// iceoryx2's id of the node (names its files under /tmp/iceoryx2/nodes).
    pub id: u128,
    pub pid: i32,
    /// False when the process died and its resources are not yet removed.
    pub alive: bool,
}

impl Bus {
    /// Opens the bus of `namespace` for a process in role `role` ("driver",
    /// "controller/adaptive"). Removes the resources of dead processes first (of every
    /// namespace: a crash never requires deleting files by hand), then creates the iceoryx2
    /// node `{namespace}/{role}`.
    pub fn open(namespace: &str, role: &str) -> Result<Bus, BusError> {
        init_iceoryx_logging();
        let namespace = Namespace::new(namespace)?;
        validate_role(role)?;
        let stale_removed = remove_dead_nodes(Config::global_config())?;

        let node_name = format!("{namespace}/{role}");
        let name = NodeName::new(&node_name).map_err(|e| BusError::Node {
            node: node_name.clone(),
            cause: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            // iceoryx2 would otherwise catch SIGINT/SIGTERM for `Node::wait`, which r4 does
            // not use: signals stay the process's business.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                node: node_name.clone(),
                cause: format!("{e:?}"),
            })?;
        Ok(Bus {
            node,
            namespace_arc: Arc::from(namespace.as_str()),
            namespace,
            role: role.to_string(),
            stale_removed,
        })
    }

    pub fn namespace(&self) -> &Namespace {
        &self.namespace
    }

    /// This process's role within the namespace.
    pub fn role(&self) -> &str {
        &self.role
    }

    /// iceoryx2's id of this process's node.
    pub fn node_id(&self) -> u128 {
        self.node.id().value()
    }

    /// Dead nodes whose resources [`Bus::open`] removed.
    pub fn stale_nodes_removed(&self) -> u64 {
        self.stale_removed
    }

    /// Publisher of `T` on `{ns}/{T::SUFFIX}`.
    pub fn publisher<T: Topic>(&self) -> Result<Publisher<T>, BusError> {
        let (service, factory) = self.pubsub::<T>()?;
        use iceoryx2::port::publisher::PublisherCreateError as E;
        let created = factory
            .publisher_builder()
            .max_loaned_samples(PUBLISHER_MAX_LOANED)
            .create();
        let port = self.port(
            &service,
            PortKind::Publisher,
            T::QOS.max_publishers,
            created,
            |e| matches!(e, E::ExceedsMaxSupportedPublishers),
        )?;
        Ok(Publisher {
            port,
            factory,
            service: Arc::from(service.as_str()),
        })
    }

    /// Subscriber of `T` with a queue of `buffer` samples per publisher (at most
    /// `T::QOS.subscriber_max_buffer_size`). A subscriber of a topic with history receives
    /// up to `min(history, buffer)` samples already published, at the publisher's next send.
    pub fn subscriber<T: Topic>(&self, buffer: usize) -> Result<Subscriber<T>, BusError> {
        let (service, factory) = self.pubsub::<T>()?;
        let max = T::QOS.subscriber_max_buffer_size;
        if buffer > max {
            return Err(BusError::BufferTooLarge {
                service,
                asked: buffer,
                max,
            });
        }
        use iceoryx2::port::subscriber::SubscriberCreateError as E;
        let created = factory
            .subscriber_builder()
            .buffer_size(buffer.max(1))
            .create();
        let port = self.port(
            &service,
            PortKind::Subscriber,
            T::QOS.max_subscribers,
            created,
            |e| matches!(e, E::ExceedsMaxSupportedSubscribers),
        )?;
        Ok(Subscriber {
            port,
            service: Arc::from(service.as_str()),
        })
    }

    /// Notifier of `event`.
    pub fn notifier(&self, event: Event) -> Result<Notifier, BusError> {
        let (service, factory) = self.event(event)?;
        use iceoryx2::port::notifier::NotifierCreateError as E;
        let created = factory.notifier_builder().create();
        let port = self.port(
            &service,
            PortKind::Notifier,
            event.qos.max_notifiers,
            created,
            |e| matches!(e, E::ExceedsMaxSupportedNotifiers),
        )?;
        Ok(Notifier {
            port,
            service: Arc::from(service.as_str()),
        })
    }

    /// Listener of `event`.
    pub fn listener(&self, event: Event) -> Result<Listener, BusError> {
        let (service, factory) = self.event(event)?;
        use iceoryx2::port::listener::ListenerCreateError as E;
        let created = factory.listener_builder().create();
        let port = self.port(
            &service,
            PortKind::Listener,
            event.qos.max_listeners,
            created,
            |e| matches!(e, E::ExceedsMaxSupportedListeners),
        )?;
        Ok(Listener {
            port,
            service: Arc::from(service.as_str()),
        })
    }

    /// A subscriber of `T` and a listener of its ready event, for the poll-then-block wait of
    /// [`crate::wait`]. `poll` is the spin window before blocking (zero: block only).
    pub fn waiter<T: Topic>(&self, buffer: usize, poll: Duration) -> Result<Waiter<T>, BusError> {
        let Some(event) = T::READY else {
            return Err(BusError::Open {
                service: self.namespace.service(T::SUFFIX),
                cause: "this topic has no ready event to block on; poll its subscriber instead"
                    .into(),
            });
        };
        Ok(Waiter::new(
            self.subscriber::<T>(buffer)?,
            self.listener(event)?,
            poll,
        ))
    }

    /// The driver's side of `{ns}/control`. Only one per namespace.
    pub fn control_server(&self) -> Result<ControlServer, BusError> {
        Ok(ControlServer {
            rpc: self.rpc_server(CONTROL_SUFFIX, &CONTROL_LIMITS)?,
            last_status: DriverStatus::default(),
        })
    }

    /// A client of `{ns}/control` (the `r4` tool, a scenario runner).
    pub fn control_client(&self) -> Result<ControlClient, BusError> {
        Ok(ControlClient {
            rpc: self.rpc_client(CONTROL_SUFFIX, &CONTROL_LIMITS)?,
            namespace: self.namespace_arc.clone(),
        })
    }

    /// Controller `name`'s side of `{ns}/params/{name}`. Only one per instance.
    pub fn param_server(&self, name: &str) -> Result<ParamServer, BusError> {
        let suffix = format!("{PARAM_SUFFIX_PREFIX}{name}");
        self.rpc_server(&suffix, &PARAM_LIMITS)
    }

    /// A client of controller `name`'s parameters (`r4 param`, the Foxglove bridge).
    pub fn param_client(&self, name: &str) -> Result<ParamClient, BusError> {
        let suffix = format!("{PARAM_SUFFIX_PREFIX}{name}");
        Ok(ParamClient {
            rpc: self.rpc_client(&suffix, &PARAM_LIMITS)?,
            name: Arc::from(name),
            namespace: self.namespace_arc.clone(),
        })
    }

    fn rpc_server<Req: Wire, Resp: Wire>(
        &self,
        suffix: &str,
        limits: &RpcLimits,
    ) -> Result<RpcServer<Req, Resp>, BusError> {
        let (service, factory) = self.request_response::<Req, Resp>(suffix, limits)?;
        use iceoryx2::service::port_factory::server::ServerCreateError as E;
        let created = factory.server_builder().create();
        let port = self.port(&service, PortKind::Server, limits.servers, created, |e| {
            matches!(e, E::ExceedsMaxSupportedServers)
        })?;
        Ok(RpcServer {
            port,
            service: Arc::from(service.as_str()),
        })
    }

    fn rpc_client<Req: Wire, Resp: Wire>(
        &self,
        suffix: &str,
        limits: &RpcLimits,
    ) -> Result<RpcClient<Req, Resp>, BusError> {
        let (service, factory) = self.request_response::<Req, Resp>(suffix, limits)?;
        use iceoryx2::service::port_factory::client::ClientCreateError as E;
        let created = factory.client_builder().create();
        let port = self.port(&service, PortKind::Client, limits.clients, created, |e| {
            matches!(e, E::ExceedsMaxSupportedClients)
        })?;
        Ok(RpcClient {
            port,
            service: Arc::from(service.as_str()),
        })
    }

    /// Every node of this namespace, alive or dead, including this process's own. A process
    /// whose node is absent or not alive has died (its node disappears once its resources are
    /// removed). Allocates and reads files: call it from a non-real-time thread.
    pub fn nodes(&self) -> Result<Vec<NodeInfo>, BusError> {
        self.nodes_with_prefix("")
    }

    /// The nodes of this namespace whose role starts with `prefix` (e.g. `"controller/"`).
    pub fn nodes_with_prefix(&self, prefix: &str) -> Result<Vec<NodeInfo>, BusError> {
        let full_prefix = format!("{}/{}", self.namespace, prefix);
        let ns_len = self.namespace.as_str().len() + 1;
        let mut found = Vec::new();
        Node::<ipc::Service>::list(self.node.config(), |state| {
            let (view_details, id, alive) = match &state {
                NodeState::Alive(v) => (v.details().clone(), v.id().value(), true),
                NodeState::Dead(v) => (v.details().clone(), v.id().value(), false),
                // no readable details: not ours to judge
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                    return CallbackProgression::Continue;
                }
            };
            if let Some(d) = view_details {
                let name = d.name().as_str();
                if name.starts_with(&full_prefix) {
                    found.push(NodeInfo {
                        role: name[ns_len..].to_string(),
                        id,
                        pid: d.process_id().value(),
                        alive,
                    });
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| BusError::NodeList {
            cause: format!("{e:?}"),
        })?;
        Ok(found)
    }

    /// True when a live node of this namespace has exactly this role.
    pub fn is_alive(&self, role: &str) -> Result<bool, BusError> {
        Ok(self
            .nodes_with_prefix(role)?
            .iter()
            .any(|n| n.alive && n.role == role))
    }

    /// Claims this process's role for as long as the returned claim lives: a second live
    /// process of the same role in the namespace gets [`BusError::RoleTaken`]. The claim is a
    /// notifier on `{ns}/claim/{role}`, an event service that allows one: iceoryx2 decides,
    /// so two processes starting at the same moment cannot both win, and a dead holder's
    /// notifier goes with its node's resources (removed by [`Bus::open`]).
    pub fn claim_role(&self) -> Result<RoleClaim, BusError> {
        let (service, name) = self.service_name(&format!(
            "{}{}",
            crate::services::CLAIM_SUFFIX_PREFIX,
            self.role
        ))?;
        let q = crate::services::CLAIM_QOS;
        let factory = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(q.max_notifiers)
            .max_listeners(q.max_listeners)
            .max_nodes(q.max_nodes)
            .open_or_create()
            .map_err(|e| BusError::Open {
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        use iceoryx2::port::notifier::NotifierCreateError as E;
        match factory.notifier_builder().create() {
            Ok(port) => Ok(RoleClaim { _port: port }),
            Err(E::ExceedsMaxSupportedNotifiers) => {
                let own = self.node_id();
                let pid = self
                    .nodes_with_prefix(&self.role)
                    .ok()
                    .and_then(|v| {
                        v.into_iter()
                            .find(|n| n.alive && n.role == self.role && n.id != own)
                    })
                    .map(|n| n.pid);
                Err(BusError::RoleTaken {
                    role: self.role.clone(),
                    namespace: self.namespace.to_string(),
                    pid,
                })
            }
            Err(e) => Err(port_error(&service, PortKind::Notifier, e)),
        }
    }

    /// Removes the resources of every dead node (of any namespace). Returns how many.
    pub fn cleanup_dead_nodes(&self) -> Result<u64, BusError> {
        remove_dead_nodes(self.node.config())
    }

    /// A port from its builder's result: "too many ports" (iceoryx2 has one error type per port
    /// kind, told apart by `too_many`) says the limit and the namespace, any other failure its
    /// cause.
    fn port<P, E: std::fmt::Debug>(
        &self,
        service: &str,
        kind: PortKind,
        max: usize,
        created: Result<P, E>,
        too_many: impl FnOnce(&E) -> bool,
    ) -> Result<P, BusError> {
        created.map_err(|e| {
            if too_many(&e) {
                self.too_many(service, kind, max)
            } else {
                port_error(service, kind, e)
            }
        })
    }

    fn too_many(&self, service: &str, kind: PortKind, max: usize) -> BusError {
        BusError::TooManyPorts {
            service: service.to_string(),
            kind,
            max,
            namespace: self.namespace.to_string(),
        }
    }

    fn service_name(&self, suffix: &str) -> Result<(String, ServiceName), BusError> {
        let service = self.namespace.service(suffix);
        let name = ServiceName::new(&service).map_err(|e| BusError::Open {
            service: service.clone(),
            cause: format!("invalid service name: {e:?}"),
        })?;
        Ok((service, name))
    }

    fn pubsub<T: Topic>(
        &self,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        ),
        BusError,
    > {
        let (service, name) = self.service_name(T::SUFFIX)?;
        let q = T::QOS;
        let factory = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .history_size(q.history_size)
            .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(q.max_nodes)
            // a slow reader loses its oldest samples; it never blocks a publisher
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| self.pubsub_error::<T>(&service, &name, e))?;
        Ok((service, factory))
    }

    fn pubsub_error<T: Topic>(
        &self,
        service: &str,
        name: &ServiceName,
        e: PublishSubscribeOpenOrCreateError,
    ) -> BusError {
        use PublishSubscribeOpenError as O;
        let open = match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(o) => o,
            other => {
                return BusError::Open {
                    service: service.to_string(),
                    cause: format!("{other:?}"),
                };
            }
        };
        let what = match open {
            O::IncompatibleTypes => {
                return BusError::IncompatibleLayout {
                    service: service.to_string(),
                    ours: T::layout_name(),
                    ours_size: std::mem::size_of::<T>(),
                    theirs: self.existing_payload(name),
                };
            }
            O::DoesNotSupportRequestedMinBufferSize => "a smaller subscriber buffer",
            O::DoesNotSupportRequestedMinHistorySize => "a shorter history",
            O::DoesNotSupportRequestedAmountOfPublishers => "fewer publishers",
            O::DoesNotSupportRequestedAmountOfSubscribers => "fewer subscribers",
            O::DoesNotSupportRequestedAmountOfNodes => "fewer nodes",
            O::DoesNotSupportRequestedMinSubscriberBorrowedSamples => "fewer borrowed samples",
            O::IncompatibleOverflowBehavior => "another overflow behaviour",
            O::IncompatibleMessagingPattern => "another messaging pattern",
            O::VersionMismatch => "another iceoryx2 version",
            O::ExceedsMaxNumberOfNodes => {
                return BusError::Open {
                    service: service.to_string(),
                    cause: format!(
                        "it is already open in the {} processes it allows",
                        T::QOS.max_nodes
                    ),
                };
            }
            other => {
                return BusError::Open {
                    service: service.to_string(),
                    cause: format!("{other:?}"),
                };
            }
        };
        BusError::IncompatibleSettings {
            service: service.to_string(),
            what,
        }
    }

    /// The payload type name and size of an existing publish-subscribe service, for messages.
    fn existing_payload(&self, name: &ServiceName) -> Option<(String, usize)> {
        let details = <ipc::Service as iceoryx2::service::Service>::details(
            name,
            self.node.config(),
            MessagingPattern::PublishSubscribe,
        )
        .ok()??;
        match details.static_details.messaging_pattern() {
            StaticPattern::PublishSubscribe(cfg) => {
                let p = &cfg.message_type_details().payload;
                Some((p.type_name().to_string(), p.size()))
            }
            _ => None,
        }
    }

    fn event(
        &self,
        event: Event,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        BusError,
    > {
        let (service, name) = self.service_name(event.suffix)?;
        let factory = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(event.qos.max_notifiers)
            .max_listeners(event.qos.max_listeners)
            .max_nodes(event.qos.max_nodes)
            .open_or_create()
            .map_err(|e| {
                use EventOpenError as O;
                let what = match e {
                    EventOpenOrCreateError::EventOpenError(
                        O::DoesNotSupportRequestedAmountOfNotifiers,
                    ) => "fewer notifiers",
                    EventOpenOrCreateError::EventOpenError(
                        O::DoesNotSupportRequestedAmountOfListeners,
                    ) => "fewer listeners",
                    EventOpenOrCreateError::EventOpenError(
                        O::DoesNotSupportRequestedAmountOfNodes,
                    ) => "fewer nodes",
                    EventOpenOrCreateError::EventOpenError(O::IncompatibleMessagingPattern) => {
                        "another messaging pattern"
                    }
                    EventOpenOrCreateError::EventOpenError(O::VersionMismatch) => {
                        "another iceoryx2 version"
                    }
                    other => {
                        return BusError::Open {
                            service: service.clone(),
                            cause: format!("{other:?}"),
                        };
                    }
                };
                BusError::IncompatibleSettings {
                    service: service.clone(),
                    what,
                }
            })?;
        Ok((service, factory))
    }

    fn request_response<Req: Wire, Resp: Wire>(
        &self,
        suffix: &str,
        limits: &RpcLimits,
    ) -> Result<(String, RpcFactory<Req, Resp>), BusError> {
        let (service, name) = self.service_name(suffix)?;
        let factory = self
            .node
            .service_builder(&name)
            .request_response::<Req, Resp>()
            .max_servers(limits.servers)
            .max_clients(limits.clients)
            .max_nodes(limits.nodes)
            .max_active_requests_per_client(limits.active_requests_per_client)
            .max_response_buffer_size(limits.response_buffer)
            .enable_safe_overflow_for_requests(true)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(|e| {
                use RequestResponseOpenError as O;
                let what = match e {
                    RequestResponseOpenOrCreateError::RequestResponseOpenError(
                        O::IncompatibleRequestOrResponseType,
                    ) => {
                        return BusError::IncompatibleLayout {
                            service: service.clone(),
                            ours: crate::services::type_name_of::<Req>(),
                            ours_size: std::mem::size_of::<Req>(),
                            theirs: None,
                        };
                    }
                    RequestResponseOpenOrCreateError::RequestResponseOpenError(
                        O::VersionMismatch,
                    ) => "another iceoryx2 version",
                    RequestResponseOpenOrCreateError::RequestResponseOpenError(
                        O::IncompatibleMessagingPattern,
                    ) => "another messaging pattern",
                    RequestResponseOpenOrCreateError::RequestResponseOpenError(
                        O::DoesNotSupportRequestedAmountOfServers
                        | O::DoesNotSupportRequestedAmountOfClients
                        | O::DoesNotSupportRequestedAmountOfNodes
                        | O::DoesNotSupportRequestedResponseBufferSize
                        | O::DoesNotSupportRequestedAmountOfActiveRequestsPerClient,
                    ) => "smaller limits",
                    other => {
                        return BusError::Open {
                            service: service.clone(),
                            cause: format!("{other:?}"),
                        };
                    }
                };
                BusError::IncompatibleSettings {
                    service: service.clone(),
                    what,
                }
            })?;
        Ok((service, factory))
    }
}

type RpcFactory<Req, Resp> =
    iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, Req, (), Resp, ()>;

/// A request or response type: plain data with an iceoryx2 type name.
pub trait Wire: ZeroCopySend + Copy + std::fmt::Debug + 'static {}
impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> Wire for T {}

/// Limits of a request-response service (every process must ask for the same).
struct RpcLimits {
    servers: usize,
    clients: usize,
    nodes: usize,
    active_requests_per_client: usize,
    response_buffer: usize,
}

const CONTROL_LIMITS: RpcLimits = RpcLimits {
    servers: control_qos::MAX_SERVERS,
    clients: control_qos::MAX_CLIENTS,
    nodes: control_qos::MAX_NODES,
    active_requests_per_client: control_qos::MAX_ACTIVE_REQUESTS_PER_CLIENT,
    response_buffer: control_qos::MAX_RESPONSE_BUFFER,
};

const PARAM_LIMITS: RpcLimits = RpcLimits {
    servers: param_qos::MAX_SERVERS,
    clients: param_qos::MAX_CLIENTS,
    nodes: param_qos::MAX_NODES,
    active_requests_per_client: param_qos::MAX_ACTIVE_REQUESTS_PER_CLIENT,
    response_buffer: param_qos::MAX_RESPONSE_BUFFER,
};

fn port_error(service: &str, kind: PortKind, e: impl std::fmt::Debug) -> BusError {
    BusError::Port {
        service: service.to_string(),
        kind,
        cause: format!("{e:?}"),
    }
}

/// Does process `pid` exist (a zombie counts until its parent reaps it)?
pub fn process_exists(pid: i32) -> bool {
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 only checks for existence and permission.
    let rc = unsafe { libc::kill(pid, 0) };
    let exists = rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH);
    exists && !is_zombie(pid)
}

/// A process that has ended but was not reaped yet by its parent (state `Z` in
/// /proc/PID/stat): it runs nothing any more.
fn is_zombie(pid: i32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // "PID (COMM) STATE ...": COMM may hold spaces and parentheses, the state follows the last ')'
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .is_some_and(|state| state == "Z")
}

/// Removes the resources of every dead node; a node another process is cleaning, or already
/// cleaned, is not a failure.
fn remove_dead_nodes(config: &Config) -> Result<u64, BusError> {
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::NodeList {
        cause: match e {
            iceoryx2::node::NodeListFailure::InsufficientPermissions => access_denied(config),
            e => format!("{e:?}"),
        },
    })?;
    let mut removed = 0;
    for view in dead {
        // iceoryx2 judges a node dead when its owner lock is not held; a node that another
        // process is creating at this very moment can look like that too. Its process exists:
        // leave it (a dead process's node is removed by the next start, or the driver's watch).
        let pid = view.details().as_ref().map(|d| d.process_id().value());
        if pid.is_some_and(process_exists) {
            continue;
        }
        if view.try_remove_stale_resources().is_ok() {
            removed += 1;
        }
        // Err: another process is removing it, or it is gone already, or it belongs to
        // another user or iceoryx2 version: none of it stops this process.
    }
    Ok(removed)
}

/// Why another user cannot use the bus, naming its owner. iceoryx2 0.10 creates its
/// directories 0750 and every file, shared memory segment and socket 0600 (0400 when
/// read-only) for the creating user, and has no group setting (only the `dev_permissions`
/// feature, which opens everything to everyone): one user owns a stack.
fn access_denied(config: &Config) -> String {
    use std::os::unix::fs::MetadataExt;
    let root = config.global.root_path().to_string();
    let owner = std::fs::metadata(&root).ok().map(|m| m.uid()).map(|uid| {
        // /etc/passwd is enough to name a local system user; the uid otherwise.
        std::fs::read_to_string("/etc/passwd")
            .ok()
            .and_then(|p| {
                p.lines().find_map(|l| {
                    let f: Vec<&str> = l.split(':').collect();
                    (f.len() > 2 && f[2] == uid.to_string()).then(|| f[0].to_string())
                })
            })
            .unwrap_or_else(|| format!("uid {uid}"))
    });
    match owner {
        Some(owner) => format!(
            "permission denied: the stack's shared memory and {root} belong to user {owner}, and only \
             that user may read its samples or send it requests; run this as {owner} \
             (e.g. sudo -u {owner} r4 status)"
        ),
        None => format!("permission denied on {root}: the stack belongs to another user"),
    }
}

thread_local! {
    static LOANS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// Samples loaned from iceoryx2 by the calling thread so far ([`Publisher::send`]). Each loan
/// costs one heap allocation inside iceoryx2 0.10; a loop that proves it allocates nothing of
/// its own compares its allocation count against this.
pub fn loans_on_this_thread() -> u64 {
    LOANS.try_with(std::cell::Cell::get).unwrap_or(0)
}

/// Publishes samples of `T`.
pub struct Publisher<T: Topic> {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    service: Arc<str>,
}

impl<T: Topic> Publisher<T> {
    /// Copies `sample` into shared memory and delivers it to every subscriber; returns how
    /// many received it. Connects newly appeared subscribers first (that call costs more).
    /// Allocates nothing of its own; iceoryx2's loan allocates one 48-byte `Rc` (see the
    /// module documentation).
    pub fn send(&mut self, sample: &T) -> Result<usize, BusError> {
        let slot = self
            .port
            .loan_uninit()
            .map_err(|e| self.io(IoFailure::Loan(e)))?;
        let _ = LOANS.try_with(|n| n.set(n.get() + 1));
        slot.write_payload(*sample)
            .send()
            .map_err(|e| self.io(IoFailure::Send(e)))
    }

    /// Does any subscriber of this service exist now (one atomic read of the service's shared
    /// state)? A sample without history that nobody reads need not be loaned and copied.
    pub fn has_subscribers(&self) -> bool {
        self.factory.dynamic_config().number_of_subscribers() > 0
    }

    /// Connects subscribers that appeared since the last send (and delivers them the history)
    /// without sending.
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.port.update_connections().map_err(|e| {
            self.io(IoFailure::Send(iceoryx2::port::SendError::ConnectionError(
                e,
            )))
        })
    }

    /// The service name, `{ns}/{suffix}`.
    pub fn service(&self) -> &str {
        &self.service
    }

    fn io(&self, failure: IoFailure) -> BusError {
        BusError::Io {
            service: self.service.clone(),
            failure,
        }
    }
}

/// Receives samples of `T`.
pub struct Subscriber<T: Topic> {
    port: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    service: Arc<str>,
}

impl<T: Topic> Subscriber<T> {
    /// The oldest sample not yet received, copied out; `None` when the queue is empty.
    pub fn receive(&mut self) -> Result<Option<T>, BusError> {
        match self.port.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(self.io(e)),
        }
    }

    /// Hands every queued sample to `f`, oldest first; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&T)) -> Result<usize, BusError> {
        let mut n = 0;
        loop {
            match self.port.receive() {
                Ok(Some(sample)) => {
                    f(sample.payload());
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    /// True when a sample is queued.
    pub fn has_samples(&self) -> Result<bool, BusError> {
        self.port
            .has_samples()
            .map_err(|e| self.io(iceoryx2::port::ReceiveError::ConnectionFailure(e)))
    }

    /// The queue depth per publisher this subscriber got.
    pub fn buffer_size(&self) -> usize {
        self.port.buffer_size()
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    fn io(&self, e: iceoryx2::port::ReceiveError) -> BusError {
        BusError::Io {
            service: self.service.clone(),
            failure: IoFailure::Receive(e),
        }
    }
}

/// Holds a role (see [`Bus::claim_role`]); dropping it releases the role.
pub struct RoleClaim {
    _port: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

/// Wakes the listeners of an event.
pub struct Notifier {
    port: iceoryx2::port::notifier::Notifier<ipc::Service>,
    service: Arc<str>,
}

impl Notifier {
    /// Wakes every listener; returns how many were notified. A listener already woken and not
    /// yet drained costs no system call.
    pub fn notify(&self) -> Result<usize, BusError> {
        self.port.notify().map_err(|e| BusError::Io {
            service: self.service.clone(),
            failure: IoFailure::Notify(e),
        })
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Sleeps until an event is notified.
pub struct Listener {
    port: iceoryx2::port::listener::Listener<ipc::Service>,
    service: Arc<str>,
}

impl Listener {
    /// Consumes every pending notification without blocking; returns how many.
    pub fn try_wait_all(&self) -> Result<u64, BusError> {
        self.port.try_wait(|_| {}).map_err(|e| self.io(e))
    }

    /// Blocks until a notification arrives or `timeout` passes, then consumes every pending
    /// notification; returns how many (0: timed out). A notification pending before the call
    /// returns at once.
    ///
    /// Waits with `ppoll` on the listener's socket, then consumes with `try_wait` (the pattern
    /// of iceoryx2's WaitSet), rather than with iceoryx2's `timed_wait`, whose socket receive
    /// timeout is counted in scheduler ticks: a 50 µs timeout slept 6–10 ms here, against
    /// about 0.15 ms with `ppoll` (high-resolution timer plus the thread's timer slack, 50 µs
    /// by default, 0 under SCHED_FIFO). Sleeps at most [`WAIT_SLICE`] at a time.
    pub fn timed_wait(&self, timeout: Duration) -> Result<u64, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let n = self.try_wait_all()?;
            if n > 0 {
                return Ok(n);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(0);
            }
            self.wait_readable(deadline - now)?;
        }
    }

    /// Sleeps until the listener's socket is readable or `timeout` (cut to [`WAIT_SLICE`],
    /// whose documentation says why) passes; consumes nothing. Call
    /// [`Listener::try_wait_all`] right before and after.
    pub(crate) fn wait_readable(&self, timeout: Duration) -> Result<bool, BusError> {
        let timeout = timeout.min(WAIT_SLICE);
        if timeout.is_zero() {
            return Ok(false);
        }
        // SAFETY: the descriptor is owned by the listener port, which outlives this call.
        let fd = unsafe { self.port.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        match unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) } {
            0 => Ok(false),
            r if r > 0 => Ok(true),
            _ => {
                let interrupted =
                    std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR);
                Err(self.io(if interrupted {
                    iceoryx2::port::listener::ListenerWaitError::InterruptSignal
                } else {
                    iceoryx2::port::listener::ListenerWaitError::InternalFailure
                }))
            }
        }
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    fn io(&self, e: iceoryx2::port::listener::ListenerWaitError) -> BusError {
        BusError::Io {
            service: self.service.clone(),
            failure: IoFailure::Wait(e),
        }
    }
}

/// The serving side of a request-response service: answers without blocking.
pub struct RpcServer<Req: Wire, Resp: Wire> {
    port: iceoryx2::port::server::Server<ipc::Service, Req, (), Resp, ()>,
    service: Arc<str>,
}

/// A controller's side of its parameter service.
pub type ParamServer = RpcServer<ParamRequest, ParamResponse>;

impl<Req: Wire, Resp: Wire> RpcServer<Req, Resp> {
    /// Answers every pending request with `handle`'s response, without blocking; returns how
    /// many were answered. It allocates nothing of its own (iceoryx2 allocates two small
    /// `Rc`s per request answered): call it from a thread of its own, not the control loop.
    pub fn poll(&mut self, mut handle: impl FnMut(&Req) -> Resp) -> Result<usize, BusError> {
        let mut answered = 0;
        loop {
            let active = match self.port.receive() {
                Ok(Some(a)) => a,
                Ok(None) => return Ok(answered),
                Err(e) => return Err(self.io(IoFailure::Receive(e))),
            };
            let response = handle(active.payload());
            let slot = active
                .loan_uninit()
                .map_err(|e| self.io(IoFailure::Loan(e)))?;
            // A client that gave up (timed out) is gone: its answer is lost, not an error.
            let _ = slot.write_payload(response).send();
            answered += 1;
        }
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    fn io(&self, failure: IoFailure) -> BusError {
        BusError::Io {
            service: self.service.clone(),
            failure,
        }
    }
}

/// The asking side of a request-response service.
pub struct RpcClient<Req: Wire, Resp: Wire> {
    port: iceoryx2::port::client::Client<ipc::Service, Req, (), Resp, ()>,
    service: Arc<str>,
}

/// What became of a request.
enum Asked<Resp> {
    Answered(Resp),
    NoServer,
    TimedOut,
}

impl<Req: Wire, Resp: Wire> RpcClient<Req, Resp> {
    /// Sends `request` and waits up to `timeout` for the answer.
    fn ask(&mut self, request: Req, timeout: Duration) -> Result<Asked<Resp>, BusError> {
        let slot = self
            .port
            .loan_uninit()
            .map_err(|e| self.io(IoFailure::Loan(e)))?;
        let pending = slot.write_payload(request).send().map_err(|e| match e {
            iceoryx2::port::client::RequestSendError::SendError(s) => self.io(IoFailure::Send(s)),
            other => BusError::Open {
                service: self.service.to_string(),
                cause: format!("{other:?}"),
            },
        })?;
        if pending.number_of_server_connections() == 0 {
            return Ok(Asked::NoServer);
        }
        let deadline = Instant::now() + timeout;
        loop {
            match pending.receive() {
                Ok(Some(response)) => return Ok(Asked::Answered(*response.payload())),
                Ok(None) => {}
                Err(e) => return Err(self.io(IoFailure::Receive(e))),
            }
            if Instant::now() >= deadline {
                return Ok(Asked::TimedOut);
            }
            // servers answer within a tick or a status period; no event needed here
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    fn io(&self, failure: IoFailure) -> BusError {
        BusError::Io {
            service: self.service.clone(),
            failure,
        }
    }
}

/// The driver's side of the control service.
pub struct ControlServer {
    rpc: RpcServer<ControlRequest, ControlResponse>,
    /// Status of the newest answer, sent along with refusals of undecodable requests.
    last_status: DriverStatus,
}

impl ControlServer {
    /// Answers every pending request with `handle`'s response, without blocking; returns how
    /// many were answered. `handle` gets the request and its deadline
    /// ([`ControlRequest::deadline_ns`], `CLOCK_MONOTONIC` ns). Requests that do not decode
    /// are refused with [`refusal::BAD_REQUEST`] and requests whose deadline has passed with
    /// [`refusal::EXPIRED`], without calling `handle`. Call it once per tick or less; it
    /// allocates nothing of its own (iceoryx2 allocates two small `Rc`s per request answered).
    pub fn poll(
        &mut self,
        mut handle: impl FnMut(Request, u64) -> ControlResponse,
    ) -> Result<usize, BusError> {
        let last_status = &mut self.last_status;
        self.rpc.poll(|request| match request.decode() {
            Ok(_) if request.deadline_ns == 0 => ControlResponse::refused(
                request.kind,
                refusal::BAD_REQUEST,
                last_status,
                "the request carries no deadline (is the tool older than the driver?)",
            ),
            Ok(_) if monotonic_ns() > request.deadline_ns => ControlResponse::refused(
                request.kind,
                refusal::EXPIRED,
                last_status,
                "expired: its client had given up before the driver took it; nothing was done",
            ),
            Ok(r) => {
                let resp = handle(r, request.deadline_ns);
                *last_status = resp.status;
                resp
            }
            Err(why) => {
                ControlResponse::refused(request.kind, refusal::BAD_REQUEST, last_status, why)
            }
        })
    }
}

/// `CLOCK_MONOTONIC` in ns: the clock of every request's deadline (the same as
/// `r4_rt::clock::now_ns`, which this crate does not depend on).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// The deadline of a request sent now by a client that waits `timeout`: a little before the
/// client gives up, so that the answer to a request carried out at its deadline still reaches
/// the client (a tenth of the timeout, at most 50 ms, is left for the way back).
pub fn deadline_for(timeout: Duration) -> u64 {
    let back = (timeout / 10).min(Duration::from_millis(50));
    let ns = timeout
        .saturating_sub(back)
        .as_nanos()
        .min(u64::MAX as u128) as u64;
    monotonic_ns().saturating_add(ns).max(1)
}

/// A client of the control service.
pub struct ControlClient {
    rpc: RpcClient<ControlRequest, ControlResponse>,
    namespace: Arc<str>,
}

impl ControlClient {
    /// Sends `request` and waits up to `timeout` for the driver's answer. Fails at once with
    /// [`BusError::NoDriver`] when no driver serves the namespace, and with
    /// [`BusError::NoAnswer`] when the driver does not answer in time. The request carries a
    /// deadline a little before `timeout` ends ([`deadline_for`]): a driver that takes it later
    /// (it was stopped, or its loop stalled) refuses it as expired instead of carrying it out.
    pub fn request(
        &mut self,
        request: Request,
        timeout: Duration,
    ) -> Result<ControlResponse, BusError> {
        let service = self.rpc.service.clone();
        let mut wire = ControlRequest::from(request);
        wire.timeout_ns = timeout.as_nanos().min(u64::MAX as u128) as u64;
        wire.deadline_ns = deadline_for(timeout);
        match self.rpc.ask(wire, timeout)? {
            Asked::Answered(r) => Ok(r),
            Asked::NoServer => Err(BusError::NoDriver {
                service,
                namespace: self.namespace.clone(),
            }),
            Asked::TimedOut => Err(BusError::NoAnswer {
                service,
                who: "the driver",
                timeout,
            }),
        }
    }
}

/// A client of one controller's parameter service.
pub struct ParamClient {
    rpc: RpcClient<ParamRequest, ParamResponse>,
    name: Arc<str>,
    namespace: Arc<str>,
}

impl ParamClient {
    /// Sends `request` and waits up to `timeout` for the controller's answer. Fails with
    /// [`BusError::NoController`] when no such controller runs, [`BusError::NoAnswer`] when it
    /// does not answer in time.
    pub fn request(
        &mut self,
        request: ParamRequest,
        timeout: Duration,
    ) -> Result<ParamResponse, BusError> {
        let service = self.rpc.service.clone();
        match self.rpc.ask(request, timeout)? {
            Asked::Answered(r) => Ok(r),
            Asked::NoServer => Err(BusError::NoController {
                service,
                name: self.name.clone(),
                namespace: self.namespace.clone(),
            }),
            Asked::TimedOut => Err(BusError::NoAnswer {
                service,
                who: "the controller",
                timeout,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    /// A child that ended and is not reaped yet is a zombie: it exists for kill(2), but runs
    /// nothing, so it does not count as a live process (a controller killed by `kill -9`
    /// whose parent has not reaped it yet is dead to the driver's watch).
    #[test]
    fn an_unreaped_child_does_not_exist_and_a_running_one_does() {
        let mut running = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        assert!(super::process_exists(running.id() as i32));
        running.kill().unwrap();
        let pid = running.id() as i32;
        let mut zombie = false;
        for _ in 0..200 {
            if !super::process_exists(pid) {
                zombie = true;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(zombie, "the killed, unreaped child still counts as running");
        running.wait().unwrap();
        assert!(!super::process_exists(pid));
    }
}
