"""Service names, quality of service and node roles, mirrored from
``shared/r4-bus/src/services.rs`` (the reasons for each number are written there).

Every service of a stack is ``{namespace}/{suffix}``. iceoryx2 refuses to open a service whose
settings differ from the ones it was created with, and a Python controller may be the first
process of a stack, so :mod:`r4_client.bus` opens every service with ``open_or_create`` and
exactly these settings, as ``Bus::pubsub`` and ``Bus::event`` do in Rust.
"""

import re
from dataclasses import dataclass
from typing import Dict, Optional, Type

from . import samples

#: The namespace used when none is configured.
DEFAULT_NAMESPACE = "r4"
#: Longest namespace, bytes.
MAX_NAMESPACE_LEN = 32
#: Longest role of a node within its namespace, bytes.
MAX_ROLE_LEN = 64
#: Samples a subscriber may hold at once (r4 copies each sample out at once).
SUBSCRIBER_MAX_BORROWED = 2
#: Samples a publisher may loan at once.
PUBLISHER_MAX_LOANED = 1
#: Every publish-subscribe service of r4 drops a full queue's oldest sample.
SAFE_OVERFLOW = True
#: 1.6 s at 10 kHz: the depth of the readers that want every tick (Reference).
DEEP_BUFFER = 16_384
#: Deepest queue on the topics of the 10 kHz path (State, Command, Truth): 12.8 ms.
SHALLOW_BUFFER = 128


@dataclass(frozen=True)
class Qos:
    """Quality of service of one publish-subscribe service."""

    history_size: int
    subscriber_max_buffer_size: int
    max_publishers: int
    max_subscribers: int
    max_nodes: int


@dataclass(frozen=True)
class EventQos:
    """Quality of service of one event service."""

    max_notifiers: int
    max_listeners: int
    max_nodes: int


@dataclass(frozen=True)
class Event:
    """A wake-up event: a notifier pokes every listener after publishing."""

    suffix: str
    qos: EventQos


#: The driver published State(k).
STATE_READY = Event("state_ready", EventQos(2, 16, 20))
#: A controller published Command(k).
COMMAND_READY = Event("command_ready", EventQos(16, 8, 26))
#: The trajectory generator published references.
REFERENCE_READY = Event("reference_ready", EventQos(2, 16, 20))

#: Every event service, by suffix.
EVENTS: Dict[str, Event] = {e.suffix: e for e in (STATE_READY, COMMAND_READY, REFERENCE_READY)}


@dataclass(frozen=True)
class Topic:
    """A sample type and its service (Rust ``impl Topic for T``)."""

    type: Type[samples._Sample]
    suffix: str
    qos: Qos
    ready: Optional[Event]


#: Every topic of the stack, by the sample type's name.
TOPICS: Dict[str, Topic] = {
    t.type.__name__: t
    for t in (
        Topic(samples.State, "state", Qos(1, SHALLOW_BUFFER, 1, 16, 20), STATE_READY),
        Topic(
            samples.Reference,
            "reference",
            Qos(4096, DEEP_BUFFER, 2, 16, 20),
            REFERENCE_READY,
        ),
        Topic(samples.Command, "command", Qos(0, SHALLOW_BUFFER, 16, 8, 26), COMMAND_READY),
        Topic(samples.Truth, "truth", Qos(0, SHALLOW_BUFFER, 1, 4, 8), None),
        Topic(
            samples.TickLog,
            "tick_log",
            Qos(0, DEEP_BUFFER // samples.TICKS_PER_LOG, 1, 4, 8),
            None,
        ),
        Topic(samples.DriverStatus, "driver_status", Qos(1, 32, 1, 16, 20), None),
        Topic(samples.LoggerStatus, "logger_status", Qos(1, 64, 2, 8, 12), None),
        Topic(samples.ParamEvent, "events", Qos(16, 256, 16, 8, 26), None),
    )
}


@dataclass(frozen=True)
class RpcQos:
    """Limits of a request-response service (every process must ask for the same)."""

    max_servers: int
    max_clients: int
    max_nodes: int
    max_active_requests_per_client: int
    max_response_buffer_size: int
    safe_overflow: bool


#: A controller's parameter service, ``{namespace}/params/{name}`` (Rust ``param_qos``): one
#: server (the controller), ``r4 param`` and ``r4 foxglove`` as clients.
PARAM_SUFFIX_PREFIX = "params/"
PARAMS_QOS = RpcQos(1, 8, 10, 2, 2, True)


def param_suffix(name: str) -> str:
    """The service suffix of controller ``name``'s parameters: ``params/{name}``."""
    return f"{PARAM_SUFFIX_PREFIX}{name}"


#: The driver's control service, ``{namespace}/control`` (Rust ``control_qos``): one server
#: (the driver), up to eight clients (``r4`` tools, scenario runners, Python clients) at once.
CONTROL_SUFFIX = "control"
CONTROL_QOS = RpcQos(1, 8, 10, 2, 2, True)


class request_kind:
    """Codes of ``ControlRequest.kind`` (Rust ``r4_bus::control::request_kind``)."""

    SWAP = 1
    STATUS = 2
    HOLD = 3
    SET_PAYLOAD = 4
    #: The safety supervisor's operator stop (latched until RESET).
    STOP = 5
    #: Clear a safety stop (refused while its cause persists).
    RESET = 6


class refusal:
    """Codes of ``ControlResponse.refusal`` (Rust ``r4_bus::control::refusal``)."""

    NONE = 0
    UNKNOWN_CONTROLLER = 1
    NOT_HEALTHY = 2
    ALREADY_ACTIVE = 3
    DRIVER_FAULT = 4
    BAD_REQUEST = 5
    UNSUPPORTED = 6
    BUSY = 7
    SHADOW_GATE = 8
    EXPIRED = 9
    LOST = 10
    SAFETY_STOP = 11
    CAUSE_PERSISTS = 12

    _LABELS = {
        NONE: "accepted",
        UNKNOWN_CONTROLLER: "unknown controller",
        NOT_HEALTHY: "controller not healthy",
        ALREADY_ACTIVE: "controller already active",
        DRIVER_FAULT: "driver in fault",
        BAD_REQUEST: "bad request",
        UNSUPPORTED: "unsupported",
        BUSY: "driver busy",
        SHADOW_GATE: "refused by the shadow gate",
        EXPIRED: "expired before the driver took it",
        LOST: "controller lost",
        SAFETY_STOP: "safety stop",
        CAUSE_PERSISTS: "reset refused: the cause persists",
    }

    @staticmethod
    def label(code: int) -> str:
        """The Rust ``refusal::label`` of a code."""
        return refusal._LABELS.get(code, "unknown refusal")


#: ``ControlRequest.blend_ticks`` meaning "the driver's default" (Rust ``DEFAULT_BLEND``).
DEFAULT_BLEND = 2**64 - 1
#: ``ControlRequest.category`` meaning "robot.toml's stop_category" (``CONFIGURED_CATEGORY``).
CONFIGURED_CATEGORY = 2**64 - 1
#: The IEC 60204-1 stop categories an operator's stop may ask for.
STOP_CATEGORIES = (0, 1, 2)


class safety_state:
    """Codes of ``DriverStatus.safety_state`` (Rust ``r4_bus::safety_state``)."""

    OK = 0
    #: A category 1 stop in its controlled phase (the damped hold), torque off after it.
    STOPPING = 1
    #: Stopped: the damped hold (category 2) or no torque (0, and 1 after its controlled phase).
    STOPPED = 2

    _LABELS = {OK: "ok", STOPPING: "stopping", STOPPED: "stopped"}

    @staticmethod
    def label(code: int) -> str:
        return safety_state._LABELS.get(code, "unknown")


def _fixed(v: float, digits: int) -> str:
    """``v`` with ``digits`` decimals as Rust's ``{:.N}`` writes it (a NaN is "NaN")."""
    return "NaN" if v != v else f"{v:.{digits}f}"


class safety_kind:
    """Codes of ``DriverStatus.safety_kind``: what the supervisor stopped for (Rust
    ``r4_bus::safety_kind``)."""

    NONE = 0
    JOINT_POSITION = 1
    JOINT_SPEED = 2
    WORKSPACE = 3
    TRACKING = 4
    REFERENCE = 5
    OPERATOR = 6
    ESTOP = 7
    #: The coordinates a WORKSPACE or REFERENCE stop names in ``safety_joint``.
    AXIS_RADIUS = 0
    AXIS_HEIGHT = 2

    _LABELS = {
        NONE: "none",
        JOINT_POSITION: "joint_position",
        JOINT_SPEED: "joint_speed",
        WORKSPACE: "workspace",
        TRACKING: "tracking",
        REFERENCE: "reference",
        OPERATOR: "operator",
        ESTOP: "estop",
    }

    @staticmethod
    def label(code: int) -> str:
        """The name ``r4 status --json`` gives the code."""
        return safety_kind._LABELS.get(code, "unknown")

    @staticmethod
    def describe(kind: int, joint: int, value: float, limit: float) -> str:
        """One sentence naming a stop's cause, as Rust ``safety_kind::describe`` writes it
        (``joint`` 0-based, ``2**64 - 1`` when none)."""
        j = (joint + 1) % 2**64
        axis = "height z" if joint == safety_kind.AXIS_HEIGHT else "radius"
        v, lim = value, limit
        if kind == safety_kind.JOINT_POSITION:
            return (
                f"joint {j} would reach {_fixed(v, 3)} rad while braking, beyond its limit "
                f"{_fixed(lim, 3)} rad"
            )
        if kind == safety_kind.JOINT_SPEED:
            return f"joint {j} at {_fixed(v, 2)} rad/s, beyond its limit ±{_fixed(lim, 2)} rad/s"
        if kind == safety_kind.WORKSPACE:
            return (
                f"the plate's {axis} would reach {_fixed(v, 4)} m while braking, beyond the "
                f"workspace's {_fixed(lim, 4)} m"
            )
        if kind == safety_kind.TRACKING:
            return f"tracking error {_fixed(v * 1e3, 1)} mm, beyond {_fixed(lim * 1e3, 1)} mm"
        if kind == safety_kind.REFERENCE:
            return (
                f"a reference point's {axis} at {_fixed(v, 4)} m, beyond the workspace's "
                f"{_fixed(lim, 4)} m"
            )
        if kind == safety_kind.OPERATOR:
            return "stopped by an operator"
        if kind == safety_kind.ESTOP:
            return "the emergency-stop input was pressed"
        return "no stop"


#: Codes of ``ParamRequest.op`` (Rust ``r4_bus::param::op``).
class param_op:
    LIST = 1
    GET = 2
    SET = 3


#: Codes of ``ParamResponse.refusal`` (Rust ``r4_bus::param::param_refusal``).
class param_refusal:
    NONE = 0
    UNKNOWN_KEY = 1
    OUT_OF_BOUNDS = 2
    BAD_REQUEST = 3
    NOT_TICKING = 4
    BUSY = 5


#: The longest ramp a change may ask for: 10 s at 10 kHz (Rust ``MAX_RAMP_TICKS``).
MAX_RAMP_TICKS = 100_000


def topic(sample_type: Type[samples._Sample]) -> Topic:
    """The topic of a sample type; KeyError for a type that has no service of its own."""
    return TOPICS[sample_type.__name__]


class role:
    """Roles of the stack's nodes within a namespace (Rust ``r4_bus::services::role``)."""

    DRIVER = "driver"
    DRIVER_WATCH = "driver-watch"
    DRIVER_CONTROL = "driver-control"
    TRAJGEN = "trajgen"
    LOGGER = "logger"
    CONTROLLER_PREFIX = "controller/"

    @staticmethod
    def controller(name: str) -> str:
        """The role of controller instance ``name``: ``controller/{name}``."""
        return f"{role.CONTROLLER_PREFIX}{name}"


#: The role claim (Rust ``Bus::claim_role``): an event service that admits one notifier.
CLAIM_QOS = EventQos(max_notifiers=1, max_listeners=1, max_nodes=4)

#: The spellings ``r4 schema --json`` lists under "roles".
ROLES: Dict[str, object] = {
    "node": "{namespace}/{role}",
    "claim_service": "{namespace}/claim/{role}",
    "claim": {
        "max_notifiers": CLAIM_QOS.max_notifiers,
        "max_listeners": CLAIM_QOS.max_listeners,
        "max_nodes": CLAIM_QOS.max_nodes,
    },
    "driver": role.DRIVER,
    "trajgen": role.TRAJGEN,
    "logger": role.LOGGER,
    "controller": role.controller("{name}"),
}

_NAMESPACE = re.compile(r"[A-Za-z0-9_-]+")
_ROLE = re.compile(r"[A-Za-z0-9_./-]+")


def validate_namespace(namespace: str) -> str:
    """Returns ``namespace`` if it is 1 to 32 bytes of ``[A-Za-z0-9_-]``; ValueError otherwise
    (the rules of Rust ``Namespace::new``)."""
    if not namespace:
        raise ValueError("the namespace is empty")
    if len(namespace.encode()) > MAX_NAMESPACE_LEN:
        raise ValueError(f"the namespace {namespace!r} is longer than 32 bytes")
    if not _NAMESPACE.fullmatch(namespace):
        raise ValueError(
            f"the namespace {namespace!r} is not valid: "
            "only letters, digits, '_' and '-' are allowed"
        )
    return namespace


def validate_role(r: str) -> str:
    """Returns role ``r`` if it is 1 to 64 bytes of ``[A-Za-z0-9_./-]`` not starting with '/'."""
    if not r or len(r.encode()) > MAX_ROLE_LEN or r.startswith("/"):
        raise ValueError(f"the node name {r!r} is not valid: 1 to 64 bytes, not starting with '/'")
    if not _ROLE.fullmatch(r):
        raise ValueError(
            f"the node name {r!r} is not valid: "
            "only letters, digits, '_', '-', '.' and '/' are allowed"
        )
    return r


def service_name(namespace: str, suffix: str) -> str:
    """``{namespace}/{suffix}``."""
    return f"{namespace}/{suffix}"


def node_name(namespace: str, r: str) -> str:
    """The iceoryx2 node name of a process in role ``r``: ``{namespace}/{role}``."""
    return f"{namespace}/{r}"


def claim_service(namespace: str, r: str) -> str:
    """The event service whose single notifier is the claim on role ``r``."""
    return f"{namespace}/claim/{r}"
