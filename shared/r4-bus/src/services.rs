//! Service names and quality of service: the only definition.
//!
//! Every service of a stack is `{namespace}/{suffix}`; the namespace (default `"r4"`) keeps two
//! stacks on one machine (two robots, a simulation beside the real robot, tests in parallel)
//! apart. Each sample type names its service and its QoS through [`Topic`]; each wake-up event
//! is an [`Event`]. iceoryx2 refuses to open a service whose settings are smaller than the ones
//! asked for, so every process must take them from here.
//!
//! # Why these numbers
//!
//! - Buffers are per publisher–subscriber connection in iceoryx2, and a subscriber chooses its
//!   own depth up to `subscriber_max_buffer_size`. Readers on the 10 kHz path take each sample
//!   at once, so State, Command and Truth allow 128 (12.8 ms). Readers that want every tick and
//!   may stall (the logger, `r4 run`'s recorder, a monitor) read the driver's [`TickLog`]: 16
//!   ticks per sample (State, Truth, and the Commands that reached the driver), queues of 1 024
//!   samples = 16 384 ticks = 1.6 s, enough for a logger to ride out a compression stall.
//! - Why the split: iceoryx2 0.10 removes a departed reader's connection inside the publisher's
//!   next send, walking one entry per sample of the publisher's data segment (below). With
//!   16 384-deep queues on State that was 1.3 ms of the driver's tick at every detach; every
//!   publisher on the tick path now has at most [`MAX_SAMPLES_ON_THE_TICK_PATH`] samples.
//! - Safe overflow everywhere: a full queue drops its oldest sample, so a slow reader loses
//!   samples (the logger counts tick gaps) and never blocks or fails a publisher.
//! - A publisher's data segment is sized for the worst case, `max_subscribers ×
//!   (subscriber_max_buffer_size + 2) + history_size` samples of payload + 48 bytes of
//!   header, whatever the subscribers really ask for. That drives memory, so `max_subscribers`
//!   is kept to the readers a topic really has. Per publisher: TickLog 162 MB, Reference 72 MB,
//!   State 0.6 MB, Command 0.3 MB (each controller), Truth 0.1 MB, DriverStatus 0.5 MB. Pages are touched
//!   lazily (a stack with 8 controllers, a logger and a monitor mapped 242 MB and used 32 MB),
//!   but `mlockall(MCL_CURRENT)` makes every mapped page resident: lock with `MCL_ONFAULT`.
//!   Measure with `cargo run -p r4-bus --release --example shm_footprint`.
//! - One publisher where a second one would be a bug (State, Truth, DriverStatus, TickLog: one driver per
//!   namespace; iceoryx2 then refuses a second driver). Two for Reference, so a restarted
//!   trajectory generator can start while the old one is still shutting down. Sixteen for
//!   Command: eight controllers, room for restarts that overlap and for test publishers.
//!   Publishers of dead processes are removed by [`crate::ipc::Bus::open`] before it opens
//!   anything, so a crash never uses up a slot.
//! - Reference keeps a history of 4096 samples (0.41 s at 10 kHz, above the generator's window
//!   of ≤ 2048 ticks): a controller that joins late receives the window already published.
//!   DriverStatus keeps the newest sample so a monitor shows something at once.

use core::fmt::Debug;
use iceoryx2::prelude::ZeroCopySend;

use crate::param::ParamEvent;
use crate::samples::{
    Command, DriverStatus, LoggerStatus, Reference, State, TICKS_PER_LOG, TickLog, Truth,
};

/// The namespace used when none is configured.
pub const DEFAULT_NAMESPACE: &str = "r4";
/// Longest namespace, bytes.
pub const MAX_NAMESPACE_LEN: usize = 32;
/// Longest role of a node within its namespace ("driver", "controller/adaptive"), bytes.
pub const MAX_ROLE_LEN: usize = 64;
/// Service suffix of the driver's control interface.
pub const CONTROL_SUFFIX: &str = "control";

/// The roles of the stack's nodes within a namespace: one spelling, here, for the processes
/// that take a role and for those that look for it (`Bus::is_alive`, dead-node detection).
pub mod role {
    /// The driver's control loop (one per namespace: it claims the role).
    pub const DRIVER: &str = "driver";
    /// The driver's dead-controller watch thread.
    pub const DRIVER_WATCH: &str = "driver-watch";
    /// The driver's control-server thread.
    pub const DRIVER_CONTROL: &str = "driver-control";
    /// The trajectory generator (one per namespace).
    pub const TRAJGEN: &str = "trajgen";
    /// The logger.
    pub const LOGGER: &str = "logger";
    /// The Zenoh bridge (one per namespace).
    pub const BRIDGE: &str = "bridge";
    /// Controllers are `controller/NAME` (one per name).
    pub const CONTROLLER_PREFIX: &str = "controller/";

    /// The role of controller instance `name`.
    pub fn controller(name: &str) -> String {
        format!("{CONTROLLER_PREFIX}{name}")
    }

    /// A controller's parameter-service thread is `controller-params/NAME` (not under
    /// [`CONTROLLER_PREFIX`]: the driver's dead-controller watch lists that prefix).
    pub const CONTROLLER_PARAMS_PREFIX: &str = "controller-params/";

    pub fn controller_params(name: &str) -> String {
        format!("{CONTROLLER_PARAMS_PREFIX}{name}")
    }
}

/// Samples a subscriber may hold at once; [`crate::ipc::Subscriber`] copies each sample out
/// at once, so 2 is plenty.
pub const SUBSCRIBER_MAX_BORROWED: usize = 2;

/// Quality of service of one publish-subscribe service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Newest samples a publisher keeps for subscribers that connect later.
    pub history_size: usize,
    /// Deepest queue a subscriber may ask for (per publisher).
    pub subscriber_max_buffer_size: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Processes that may open the service at once (publishers and subscribers of distinct
    /// processes each count once).
    pub max_nodes: usize,
}

impl Qos {
    /// Samples in each publisher's data segment (iceoryx2 sizes it for the worst case).
    pub const fn samples_per_publisher(&self) -> usize {
        self.max_subscribers * (self.subscriber_max_buffer_size + SUBSCRIBER_MAX_BORROWED)
            + self.history_size
            + PUBLISHER_MAX_LOANED
    }
}

/// Samples a publisher may loan at once ([`crate::ipc::Publisher::send`] loans one).
pub const PUBLISHER_MAX_LOANED: usize = 1;

/// 1.6 s at 10 kHz, per connection: the depth of the readers that want every tick.
pub const DEEP_BUFFER: usize = 16_384;

/// Deepest queue on the topics of the 10 kHz path (State, Command, Truth): 12.8 ms at 10 kHz.
pub const SHALLOW_BUFFER: usize = 128;

/// A sample type and its service.
///
/// Implemented here for every topic of the stack. A test may implement it for its own type to
/// exercise a service; production code must not invent topics elsewhere.
pub trait Topic: Copy + Debug + ZeroCopySend + 'static {
    /// Service name after `{namespace}/`.
    const SUFFIX: &'static str;
    const QOS: Qos;
    /// The event that wakes readers of this topic, if its readers block.
    const READY: Option<Event>;

    /// The type name iceoryx2 compares when a service is opened (e.g. `r4.State.v1`).
    fn layout_name() -> &'static str {
        // SAFETY: reading the name has no precondition; the `unsafe` of the trait method is
        // about the promise the implementor makes, which `derive(ZeroCopySend)` upholds.
        unsafe { <Self as ZeroCopySend>::type_name() }
    }
}

impl Topic for State {
    const SUFFIX: &'static str = "state";
    const QOS: Qos = Qos {
        // A process that attaches late gets the newest State at once: a lockstep driver
        // waiting for its first command would otherwise never publish another.
        history_size: 1,
        // Readers on the 10 kHz path take every State at once; a standby controller that
        // wakes late skips to the newest. Deep readers read [`TickLog`].
        subscriber_max_buffer_size: SHALLOW_BUFFER,
        max_publishers: 1,
        // trajectory generator, up to 8 controllers, tools and tests
        max_subscribers: 16,
        max_nodes: 20,
    };
    const READY: Option<Event> = Some(Event::STATE_READY);
}

impl Topic for Reference {
    const SUFFIX: &'static str = "reference";
    const QOS: Qos = Qos {
        history_size: 4096,
        subscriber_max_buffer_size: DEEP_BUFFER,
        max_publishers: 2,
        max_subscribers: 16,
        max_nodes: 20,
    };
    const READY: Option<Event> = Some(Event::REFERENCE_READY);
}

impl Topic for Command {
    const SUFFIX: &'static str = "command";
    const QOS: Qos = Qos {
        history_size: 0,
        // The driver drains every tick; deep readers read the commands in [`TickLog`].
        subscriber_max_buffer_size: SHALLOW_BUFFER,
        max_publishers: 16,
        // the driver, tools and tests
        max_subscribers: 8,
        max_nodes: 26,
    };
    const READY: Option<Event> = Some(Event::COMMAND_READY);
}

/// The stack does not publish Truth on its own service: the driver's [`TickLog`] carries it (no
/// controller may read it). The service is defined for the log's topic name and for tools.
impl Topic for Truth {
    const SUFFIX: &'static str = "truth";
    const QOS: Qos = Qos {
        history_size: 0,
        subscriber_max_buffer_size: SHALLOW_BUFFER,
        max_publishers: 1,
        // tools and tests: no controller may read the truth
        max_subscribers: 4,
        max_nodes: 8,
    };
    const READY: Option<Event> = None;
}

impl Topic for TickLog {
    const SUFFIX: &'static str = "tick_log";
    const QOS: Qos = Qos {
        history_size: 0,
        // DEEP_BUFFER ticks: 1.6 s at 10 kHz
        subscriber_max_buffer_size: DEEP_BUFFER / TICKS_PER_LOG,
        max_publishers: 1,
        // a logger (and the next one starting while it finishes), `r4 run`, a monitor
        max_subscribers: 4,
        max_nodes: 8,
    };
    const READY: Option<Event> = None;
}

impl Topic for DriverStatus {
    const SUFFIX: &'static str = "driver_status";
    const QOS: Qos = Qos {
        history_size: 1,
        // published at a low rate (≤ 100 Hz): 32 samples are a third of a second of status
        // for readers that drain ten times a second
        subscriber_max_buffer_size: 32,
        max_publishers: 1,
        max_subscribers: 16,
        max_nodes: 20,
    };
    const READY: Option<Event> = None;
}

impl Topic for LoggerStatus {
    const SUFFIX: &'static str = "logger_status";
    const QOS: Qos = Qos {
        // the newest status, so `r4 status` and a monitor show the logger at once
        history_size: 1,
        // published at about 10 Hz: a few seconds of status
        subscriber_max_buffer_size: 64,
        // a logger, plus one starting while the previous one finishes its file
        max_publishers: 2,
        // r4 status, r4 run, monitors, tests
        max_subscribers: 8,
        max_nodes: 12,
    };
    const READY: Option<Event> = None;
}

impl Topic for ParamEvent {
    const SUFFIX: &'static str = "events";
    const QOS: Qos = Qos {
        // changes are rare: a late reader sees the last few at once
        history_size: 16,
        subscriber_max_buffer_size: 256,
        // one publisher per controller process (eight, with room for restarts)
        max_publishers: 16,
        // the logger, the Foxglove bridge, `r4 param`, monitors, tests
        max_subscribers: 8,
        max_nodes: 26,
    };
    const READY: Option<Event> = None;
}

/// Quality of service of one event service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EventQos {
    pub max_notifiers: usize,
    pub max_listeners: usize,
    pub max_nodes: usize,
}

/// A wake-up event: a notifier pokes every listener after publishing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Event {
    /// Service name after `{namespace}/`.
    pub suffix: &'static str,
    pub qos: EventQos,
}

impl Event {
    /// The driver published State(k).
    pub const STATE_READY: Event = Event {
        suffix: "state_ready",
        qos: EventQos {
            max_notifiers: 2,
            max_listeners: 16,
            max_nodes: 20,
        },
    };
    /// A controller published Command(k).
    pub const COMMAND_READY: Event = Event {
        suffix: "command_ready",
        qos: EventQos {
            max_notifiers: 16,
            max_listeners: 8,
            max_nodes: 26,
        },
    };
    /// The trajectory generator published references.
    pub const REFERENCE_READY: Event = Event {
        suffix: "reference_ready",
        qos: EventQos {
            max_notifiers: 2,
            max_listeners: 16,
            max_nodes: 20,
        },
    };
}

impl Event {
    /// Every wake-up event of a stack.
    pub const ALL: [Event; 3] = [
        Event::STATE_READY,
        Event::COMMAND_READY,
        Event::REFERENCE_READY,
    ];
}

/// The role claim `{ns}/claim/{role}` ([`crate::ipc::Bus::claim_role`]): an event service
/// that admits one notifier, the holder.
pub const CLAIM_SUFFIX_PREFIX: &str = "claim/";
pub const CLAIM_QOS: EventQos = EventQos {
    max_notifiers: 1,
    max_listeners: 1,
    max_nodes: 4,
};

/// One topic as a foreign client must open it (`r4 schema --json`): layout, iceoryx2 type name,
/// service suffix, QoS and wake-up event.
#[derive(Clone, Debug)]
pub struct TopicSpec {
    pub def: crate::layout::MsgDef,
    pub type_name: &'static str,
    pub suffix: &'static str,
    pub qos: Qos,
    pub ready: Option<Event>,
}

impl TopicSpec {
    fn of<T: Topic>(def: fn() -> crate::layout::MsgDef) -> TopicSpec {
        TopicSpec {
            def: def(),
            type_name: T::layout_name(),
            suffix: T::SUFFIX,
            qos: T::QOS,
            ready: T::READY,
        }
    }
}

/// Every publish-subscribe topic of a stack.
pub fn topics() -> Vec<TopicSpec> {
    use crate::layout as l;
    vec![
        TopicSpec::of::<State>(l::state),
        TopicSpec::of::<Reference>(l::reference),
        TopicSpec::of::<Command>(l::command),
        TopicSpec::of::<Truth>(l::truth),
        TopicSpec::of::<TickLog>(l::tick_log),
        TopicSpec::of::<DriverStatus>(l::driver_status),
        TopicSpec::of::<LoggerStatus>(l::logger_status),
        TopicSpec::of::<ParamEvent>(l::param_event),
    ]
}

/// The iceoryx2 type name of any payload type (a topic's, or the control service's).
pub fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: reading the name has no precondition (see [`Topic::layout_name`]).
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// Quality of service of the control service (`{ns}/control`).
pub mod control_qos {
    /// One driver per namespace: a second driver is refused.
    pub const MAX_SERVERS: usize = 1;
    /// `r4` tools, scenario runners, monitors at once.
    pub const MAX_CLIENTS: usize = 8;
    pub const MAX_NODES: usize = 10;
    pub const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 2;
    pub const MAX_RESPONSE_BUFFER: usize = 2;
}

/// Quality of service of a controller's parameter service (`{ns}/params/{name}`).
pub mod param_qos {
    /// The controller instance (its role claim keeps it to one process).
    pub const MAX_SERVERS: usize = 1;
    /// `r4 param` tools, the Foxglove bridge, tests at once.
    pub const MAX_CLIENTS: usize = 8;
    pub const MAX_NODES: usize = 10;
    pub const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 2;
    pub const MAX_RESPONSE_BUFFER: usize = 2;
}

/// A validated namespace: 1 to [`MAX_NAMESPACE_LEN`] bytes of `[A-Za-z0-9_-]`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Namespace(String);

/// Why a namespace or role was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BadName {
    pub what: &'static str,
    pub name: String,
    pub reason: &'static str,
}

impl std::fmt::Display for BadName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the {} {:?} is not valid: {}",
            self.what, self.name, self.reason
        )
    }
}

impl std::error::Error for BadName {}

impl Namespace {
    pub fn new(name: &str) -> Result<Namespace, BadName> {
        let bad = |reason| BadName {
            what: "namespace",
            name: name.to_string(),
            reason,
        };
        if name.is_empty() {
            return Err(bad("it is empty"));
        }
        if name.len() > MAX_NAMESPACE_LEN {
            return Err(bad("it is longer than 32 bytes"));
        }
        if !name
            .bytes()
            .all(|c| c.is_ascii_alphanumeric() || c == b'_' || c == b'-')
        {
            return Err(bad("only letters, digits, '_' and '-' are allowed"));
        }
        Ok(Namespace(name.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `{namespace}/{suffix}`.
    pub fn service(&self, suffix: &str) -> String {
        format!("{}/{}", self.0, suffix)
    }
}

impl Default for Namespace {
    fn default() -> Self {
        Namespace(DEFAULT_NAMESPACE.to_string())
    }
}

impl std::fmt::Display for Namespace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Checks a node's role within its namespace: 1 to [`MAX_ROLE_LEN`] bytes of
/// `[A-Za-z0-9_./-]`, not starting with '/'.
pub fn validate_role(role: &str) -> Result<(), BadName> {
    let bad = |reason| BadName {
        what: "node name",
        name: role.to_string(),
        reason,
    };
    if role.is_empty() {
        return Err(bad("it is empty"));
    }
    if role.len() > MAX_ROLE_LEN {
        return Err(bad("it is longer than 64 bytes"));
    }
    if role.starts_with('/') {
        return Err(bad("it must not start with '/'"));
    }
    if !role
        .bytes()
        .all(|c| c.is_ascii_alphanumeric() || b"_-./".contains(&c))
    {
        return Err(bad(
            "only letters, digits, '_', '-', '.' and '/' are allowed",
        ));
    }
    Ok(())
}

// A logger buffers at least one second at 10 kHz; a late controller gets a 2048-tick window.
const _: () = assert!(TickLog::QOS.subscriber_max_buffer_size * TICKS_PER_LOG >= 10_000);
const _: () = assert!(Reference::QOS.subscriber_max_buffer_size >= 10_000);
const _: () = assert!(Reference::QOS.history_size >= 2048);

/// Most samples in the data segment of a publisher on the 10 kHz path (driver, controllers).
/// A reader leaving costs its publisher's next send about 15 µs plus one atomic swap per sample
/// of the segment (about 5 ns each here: `cargo run -p r4-bus --release --example
/// detach_cost`), so this bounds what a logger, monitor or controller detaching costs a tick:
/// under 50 µs.
pub const MAX_SAMPLES_ON_THE_TICK_PATH: usize = 4_200;
const _: () = assert!(State::QOS.samples_per_publisher() <= MAX_SAMPLES_ON_THE_TICK_PATH);
const _: () = assert!(Command::QOS.samples_per_publisher() <= MAX_SAMPLES_ON_THE_TICK_PATH);
const _: () = assert!(Truth::QOS.samples_per_publisher() <= MAX_SAMPLES_ON_THE_TICK_PATH);
const _: () = assert!(DriverStatus::QOS.samples_per_publisher() <= MAX_SAMPLES_ON_THE_TICK_PATH);
const _: () = assert!(TickLog::QOS.samples_per_publisher() <= MAX_SAMPLES_ON_THE_TICK_PATH);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespaces_are_validated() {
        assert!(Namespace::new("r4").is_ok());
        assert!(Namespace::new("robot_2-sim").is_ok());
        assert!(Namespace::new(&"a".repeat(32)).is_ok());
        assert!(Namespace::new(&"a".repeat(33)).is_err());
        assert!(Namespace::new("").is_err());
        assert!(Namespace::new("r4/x").is_err());
        assert!(Namespace::new("r 4").is_err());
        assert_eq!(Namespace::default().service("state"), "r4/state");
    }

    #[test]
    fn roles_are_validated() {
        assert!(validate_role("controller/adaptive").is_ok());
        assert!(validate_role("/driver").is_err());
        assert!(validate_role("drïver").is_err());
    }

    #[test]
    fn every_topic_has_its_own_service() {
        let suffixes = [
            State::SUFFIX,
            Reference::SUFFIX,
            Command::SUFFIX,
            Truth::SUFFIX,
            DriverStatus::SUFFIX,
            LoggerStatus::SUFFIX,
            TickLog::SUFFIX,
        ];
        for (i, a) in suffixes.iter().enumerate() {
            assert!(suffixes[i + 1..].iter().all(|b| a != b));
        }
    }

    #[test]
    fn qos_is_consistent() {
        fn check<T: Topic>() {
            let q = T::QOS;
            assert!(
                q.subscriber_max_buffer_size >= q.history_size,
                "{}",
                T::SUFFIX
            );
            assert!(q.max_nodes > q.max_subscribers, "{}", T::SUFFIX);
        }
        check::<State>();
        check::<Reference>();
        check::<Command>();
        check::<Truth>();
        check::<DriverStatus>();
        check::<LoggerStatus>();
        check::<TickLog>();
    }
}
