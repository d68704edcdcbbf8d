"""The iceoryx2 layer, as ``shared/r4-bus/src/ipc.rs`` and ``wait.rs`` do it in Rust.

:class:`Bus` removes what dead processes left, creates the node ``{namespace}/{role}`` with
iceoryx2's signal handling disabled (signals stay the process's business), and opens ports
with the settings of :mod:`r4_client.services`. Samples are copied out of shared memory at
once and their loans returned, so a subscriber never holds more than one
(``SUBSCRIBER_MAX_BORROWED`` is 2). :class:`Waiter` is the poll-then-block wait.
"""

import ctypes
import os
import time
from typing import Callable, List, NamedTuple, Optional, Type, TypeVar

import iceoryx2 as iox

from . import services
from .samples import _Sample
from .services import Event, Topic

#: Environment variable that sets iceoryx2's own log level (as for the Rust processes).
LOG_ENV = "R4_IOX_LOG"
#: Longest single sleep of a wait: a rare lost wake-up of iceoryx2 is seen within it (see
#: ``WAIT_SLICE`` in ipc.rs). iceoryx2's Python ``timed_wait`` rounds short timeouts up to
#: the scheduler tick (a 50 µs timeout sleeps about 8 ms), which a slice of 10 ms absorbs.
WAIT_SLICE_S = 0.010

T = TypeVar("T", bound=_Sample)

_LEVELS = {
    "trace": iox.LogLevel.Trace,
    "debug": iox.LogLevel.Debug,
    "info": iox.LogLevel.Info,
    "warn": iox.LogLevel.Warn,
    "warning": iox.LogLevel.Warn,
    "fatal": iox.LogLevel.Fatal,
    "off": iox.LogLevel.Fatal,
}


class BusError(Exception):
    """A failure of the bus, naming the service or node."""


class RoleTaken(BusError):
    """Another live process holds this role in this namespace (one process per name)."""

    def __init__(self, r: str, namespace: str, pid: Optional[int]):
        self.role, self.namespace, self.pid = r, namespace, pid
        holder = f" (process {pid})" if pid is not None else ""
        super().__init__(
            f"`{r}` already runs in namespace {namespace}{holder}: "
            "stop it first, or use another name or namespace"
        )


class NodeInfo(NamedTuple):
    """A node seen on the bus: its role within the namespace, pid, and whether it lives."""

    role: str
    pid: Optional[int]
    alive: bool


def init_logging() -> None:
    """Sets iceoryx2's log level: Error unless ``R4_IOX_LOG`` says otherwise."""
    level = os.environ.get(LOG_ENV, "").lower()
    iox.set_log_level(_LEVELS.get(level, iox.LogLevel.Error))


def process_exists(pid: Optional[int]) -> bool:
    """Does process ``pid`` exist (a zombie counts until it is reaped)?"""
    if pid is None or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _details(state):
    """(name, pid) of a listed node, or None when iceoryx2 cannot read its details."""
    details = state._0.details
    if details is None:
        return None
    return details.name.as_str(), details.process_id


def remove_dead_nodes() -> int:
    """Removes the resources of every dead node (of every namespace) whose process is gone,
    as ``Bus::open`` does; returns how many. A node being created can look dead to
    iceoryx2: its process exists, so it is left alone."""
    removed = 0
    for state in iox.Node.list(iox.ServiceType.Ipc, iox.config.global_config()):
        if not isinstance(state, iox.NodeState.Dead):
            continue
        d = _details(state)
        if d is not None and process_exists(d[1]):
            continue
        try:
            if state._0.try_remove_stale_resources():
                removed += 1
        except Exception:
            # another process is removing it, or it is gone already, or not ours
            pass
    return removed


def _cause(e: Exception) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


def _copy_out(sample_type, ptr):
    """A copy of the sample at ``ptr`` in shared memory, so its loan can go back at once."""
    out = sample_type()
    ctypes.memmove(ctypes.addressof(out), ptr, ctypes.sizeof(sample_type))
    return out


class Publisher:
    """Publishes samples of one topic."""

    def __init__(self, port, service: str):
        self._port = port
        self.service = service

    def send(self, sample: _Sample) -> None:
        """Copies ``sample`` into shared memory and delivers it to every subscriber."""
        try:
            self._port.send_copy(sample)
        except Exception as e:
            raise BusError(f"cannot send on {self.service}: {_cause(e)}") from e


class Subscriber:
    """Receives samples of one topic, each copied out of shared memory at once."""

    def __init__(self, port, sample_type: Type[T], service: str):
        self._port = port
        self._type = sample_type
        self.service = service

    def receive(self):
        """The oldest sample not yet received, as a copy; None when the queue is empty."""
        try:
            s = self._port.receive()
        except Exception as e:
            raise BusError(f"cannot receive on {self.service}: {_cause(e)}") from e
        if s is None:
            return None
        out = _copy_out(self._type, s.payload_ptr)
        s.delete()
        return out

    def drain(self, on_sample: Callable[[T], None]) -> int:
        """Hands every queued sample to ``on_sample``, oldest first; returns how many."""
        n = 0
        while True:
            s = self.receive()
            if s is None:
                return n
            on_sample(s)
            n += 1


class Notifier:
    """Wakes the listeners of an event."""

    def __init__(self, port, service: str):
        self._port = port
        self.service = service

    def notify(self) -> None:
        """Wakes every listener."""
        try:
            self._port.notify()
        except Exception as e:
            raise BusError(f"cannot notify on {self.service}: {_cause(e)}") from e


class Waiter:
    """A subscriber and the listener of its ready event, waited on by poll-then-block
    (``shared/r4-bus/src/wait.rs``): spin on the subscriber for ``poll_s``, then block on the
    event in slices of at most :data:`WAIT_SLICE_S`, re-checking the subscriber after each.

    Publishers send, then notify. Before each block the waiter consumes pending
    notifications and looks at the subscriber once more: a sample that came before that look
    is found by it, one that comes after it comes with a notification that ends the block.
    """

    def __init__(self, subscriber: Subscriber, listener, service: str, poll_s: float = 0.0):
        self.subscriber = subscriber
        self._listener = listener
        self._service = service
        self.poll_s = poll_s

    def next(self, timeout_s: float):
        """The next sample, waiting up to ``timeout_s``; None when none came."""
        got = []

        def take(s):
            got.append(s)
            return True

        self.wait_until(time.monotonic() + timeout_s, take)
        return got[0] if got else None

    def wait_until(self, deadline: float, on_sample: Callable[[T], bool]) -> bool:
        """Hands each sample, oldest first, to ``on_sample`` until it returns True (done) or
        the monotonic clock passes ``deadline``; returns whether it was done."""
        if self._take(on_sample):
            return True
        if self.poll_s > 0.0:
            poll_end = min(time.monotonic() + self.poll_s, deadline)
            while True:
                if self._take(on_sample):
                    return True
                if time.monotonic() >= poll_end:
                    break
        while True:
            self._drain_notifications()
            if self._take(on_sample):
                return True
            now = time.monotonic()
            if now >= deadline:
                return False
            self._sleep(min(deadline - now, WAIT_SLICE_S))

    def _take(self, on_sample) -> bool:
        while True:
            s = self.subscriber.receive()
            if s is None:
                return False
            if on_sample(s):
                return True

    def _drain_notifications(self) -> None:
        try:
            self._listener.try_wait()
        except Exception as e:
            raise BusError(f"cannot wait on {self._service}: {_cause(e)}") from e

    def _sleep(self, seconds: float) -> None:
        try:
            self._listener.timed_wait(iox.Duration.from_secs_f64(seconds))
        except Exception as e:
            # a signal (SIGTERM, SIGINT) interrupted the wait: the caller looks at its flag
            if "Interrupt" not in _cause(e):
                raise BusError(f"cannot wait on {self._service}: {_cause(e)}") from e


class Server:
    """The serving side of a request-response service: takes requests without blocking and
    answers each, at once or later (a request may be kept until its answer is known)."""

    def __init__(self, port, request_type, service: str):
        self._port = port
        self._type = request_type
        self.service = service

    def receive(self):
        """(request copy, active request to answer) of the oldest waiting request, or None."""
        try:
            active = self._port.receive()
        except Exception as e:
            raise BusError(f"cannot receive on {self.service}: {_cause(e)}") from e
        if active is None:
            return None
        return _copy_out(self._type, active.payload_ptr), active

    def answer(self, active, response: _Sample) -> None:
        """Sends ``response`` to the client of ``active`` and lets the request go. A client
        that gave up (timed out) is gone: its answer is lost, not an error."""
        try:
            active.loan_uninit().write_payload(response).send()
        except Exception:
            pass
        finally:
            active.delete()


class Bus:
    """One process's connection to the bus of one namespace.

    Opening it removes the resources of dead processes first (every namespace, as the Rust
    processes do), then creates the node ``{namespace}/{role}``.
    """

    def __init__(self, namespace: str, r: str):
        init_logging()
        self.namespace = services.validate_namespace(namespace)
        self.role = services.validate_role(r)
        self.stale_removed = remove_dead_nodes()
        name = services.node_name(namespace, r)
        try:
            self._node = (
                iox.NodeBuilder.new()
                .name(iox.NodeName.new(name))
                # iceoryx2 would otherwise catch SIGINT/SIGTERM for Node.wait, unused here
                .signal_handling_mode(iox.SignalHandlingMode.Disabled)
                .create(iox.ServiceType.Ipc)
            )
        except Exception as e:
            raise BusError(f"cannot create the node {name}: {_cause(e)}") from e

    @property
    def pid(self) -> int:
        """This process's id."""
        return os.getpid()

    def _service_name(self, suffix: str):
        name = services.service_name(self.namespace, suffix)
        return name, iox.ServiceName.new(name)

    def _pubsub(self, t: Topic):
        name, sn = self._service_name(t.suffix)
        q = t.qos
        try:
            factory = (
                self._node.service_builder(sn)
                .publish_subscribe(t.type)
                .history_size(q.history_size)
                .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
                .subscriber_max_borrowed_samples(services.SUBSCRIBER_MAX_BORROWED)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(q.max_nodes)
                # a slow reader loses its oldest samples; it never blocks a publisher
                .enable_safe_overflow(services.SAFE_OVERFLOW)
                .open_or_create()
            )
        except Exception as e:
            cause = _cause(e)
            if "IncompatibleTypes" in cause:
                raise BusError(
                    f"cannot open {name}: the stack uses another layout of "
                    f"{t.type.__name__} than this r4_client ({t.type.type_name()}, "
                    f"{ctypes.sizeof(t.type)} bytes); install the r4_client of the stack's "
                    "version (python3 -m r4_client.schema_check compares them)"
                ) from e
            raise BusError(f"cannot open {name}: {cause}") from e
        return name, factory

    def _event(self, event: Event):
        name, sn = self._service_name(event.suffix)
        q = event.qos
        try:
            factory = (
                self._node.service_builder(sn)
                .event()
                .max_notifiers(q.max_notifiers)
                .max_listeners(q.max_listeners)
                .max_nodes(q.max_nodes)
                .open_or_create()
            )
        except Exception as e:
            raise BusError(f"cannot open {name}: {_cause(e)}") from e
        return name, factory

    def param_server(self, name: str) -> Server:
        """Controller ``name``'s side of ``{namespace}/params/{name}`` (as Rust
        ``Bus::param_server``); one per instance."""
        from .samples import ParamRequest, ParamResponse

        sname, sn = self._service_name(services.param_suffix(name))
        q = services.PARAMS_QOS
        try:
            factory = (
                self._node.service_builder(sn)
                .request_response(ParamRequest, ParamResponse)
                .max_servers(q.max_servers)
                .max_clients(q.max_clients)
                .max_nodes(q.max_nodes)
                .max_active_requests_per_client(q.max_active_requests_per_client)
                .max_response_buffer_size(q.max_response_buffer_size)
                .enable_safe_overflow_for_requests(q.safe_overflow)
                .enable_safe_overflow_for_responses(q.safe_overflow)
                .open_or_create()
            )
            port = factory.server_builder().create()
        except Exception as e:
            raise BusError(f"cannot serve {sname}: {_cause(e)}") from e
        return Server(port, ParamRequest, sname)

    def control_client(self):
        """A client port of the driver's ``{namespace}/control`` (as Rust
        ``Bus::control_client``), opened with the control service's limits; the
        (service name, iceoryx2 client port) pair. :mod:`r4_client.control` asks through it."""
        from .samples import ControlRequest, ControlResponse

        sname, sn = self._service_name(services.CONTROL_SUFFIX)
        q = services.CONTROL_QOS
        try:
            factory = (
                self._node.service_builder(sn)
                .request_response(ControlRequest, ControlResponse)
                .max_servers(q.max_servers)
                .max_clients(q.max_clients)
                .max_nodes(q.max_nodes)
                .max_active_requests_per_client(q.max_active_requests_per_client)
                .max_response_buffer_size(q.max_response_buffer_size)
                .enable_safe_overflow_for_requests(q.safe_overflow)
                .enable_safe_overflow_for_responses(q.safe_overflow)
                .open_or_create()
            )
        except Exception as e:
            cause = _cause(e)
            if "IncompatibleRequestOrResponseType" in cause or "IncompatibleTypes" in cause:
                raise BusError(
                    f"cannot open {sname}: the driver uses another layout of ControlRequest or "
                    f"ControlResponse than this r4_client ({ControlRequest.type_name()}, "
                    f"{ControlResponse.type_name()}); install the r4_client of the stack's "
                    "version (python3 -m r4_client.schema_check compares them)"
                ) from e
            raise BusError(f"cannot open {sname}: {cause}") from e
        try:
            port = factory.client_builder().create()
        except Exception as e:
            cause = _cause(e)
            if "ExceedsMaxSupportedClients" in cause:
                raise BusError(
                    f"cannot ask {sname}: {q.max_clients} clients already use it"
                ) from e
            raise BusError(f"cannot ask {sname}: {cause}") from e
        return sname, port

    def publisher(self, sample_type: Type[T]) -> Publisher:
        """Publisher of ``sample_type`` on its topic."""
        name, factory = self._pubsub(services.topic(sample_type))
        try:
            port = (
                factory.publisher_builder()
                .max_loaned_samples(services.PUBLISHER_MAX_LOANED)
                .create()
            )
        except Exception as e:
            raise BusError(f"cannot publish on {name}: {_cause(e)}") from e
        return Publisher(port, name)

    def subscriber(self, sample_type: Type[T], buffer: int) -> Subscriber:
        """Subscriber of ``sample_type`` with a queue of ``buffer`` samples per publisher."""
        t = services.topic(sample_type)
        name, factory = self._pubsub(t)
        if buffer > t.qos.subscriber_max_buffer_size:
            raise BusError(
                f"{name} allows queues of at most {t.qos.subscriber_max_buffer_size} "
                f"samples, not {buffer}"
            )
        try:
            port = factory.subscriber_builder().buffer_size(max(buffer, 1)).create()
        except Exception as e:
            raise BusError(f"cannot subscribe to {name}: {_cause(e)}") from e
        return Subscriber(port, sample_type, name)

    def notifier(self, event: Event) -> Notifier:
        """Notifier of ``event``."""
        name, factory = self._event(event)
        try:
            return Notifier(factory.notifier_builder().create(), name)
        except Exception as e:
            raise BusError(f"cannot notify on {name}: {_cause(e)}") from e

    def listener(self, event: Event):
        """Listener of ``event`` (an iceoryx2 port)."""
        name, factory = self._event(event)
        try:
            return factory.listener_builder().create()
        except Exception as e:
            raise BusError(f"cannot listen on {name}: {_cause(e)}") from e

    def waiter(self, sample_type: Type[T], buffer: int, poll_s: float = 0.0) -> Waiter:
        """A subscriber of ``sample_type`` and a listener of its ready event."""
        t = services.topic(sample_type)
        if t.ready is None:
            raise BusError(f"{t.suffix} has no ready event to block on")
        sub = self.subscriber(sample_type, buffer)
        return Waiter(sub, self.listener(t.ready), sub.service, poll_s)

    def claim_role(self):
        """Claims this process's role while the returned port lives: a second live process
        of the same role in the namespace gets :class:`RoleTaken` (a notifier on
        ``{ns}/claim/{role}``, an event service that allows one: iceoryx2 decides)."""
        name = services.claim_service(self.namespace, self.role)
        q = services.CLAIM_QOS
        try:
            factory = (
                self._node.service_builder(iox.ServiceName.new(name))
                .event()
                .max_notifiers(q.max_notifiers)
                .max_listeners(q.max_listeners)
                .max_nodes(q.max_nodes)
                .open_or_create()
            )
        except Exception as e:
            raise BusError(f"cannot open {name}: {_cause(e)}") from e
        try:
            return factory.notifier_builder().create()
        except Exception as e:
            if "ExceedsMaxSupportedNotifiers" not in _cause(e):
                raise BusError(f"cannot claim {name}: {_cause(e)}") from e
            own = os.getpid()
            holder = next(
                (
                    n.pid
                    for n in self.nodes_with_prefix(self.role)
                    if n.alive and n.role == self.role and n.pid != own
                ),
                None,
            )
            raise RoleTaken(self.role, self.namespace, holder) from None

    def nodes_with_prefix(self, prefix: str) -> List[NodeInfo]:
        """The nodes of this namespace whose role starts with ``prefix``, alive or dead."""
        full = f"{self.namespace}/{prefix}"
        cut = len(self.namespace) + 1
        found = []
        for state in iox.Node.list(iox.ServiceType.Ipc, iox.config.global_config()):
            alive = isinstance(state, iox.NodeState.Alive)
            if not (alive or isinstance(state, iox.NodeState.Dead)):
                continue
            d = _details(state)
            if d is not None and d[0].startswith(full):
                found.append(NodeInfo(d[0][cut:], d[1], alive))
        return found

    def is_alive(self, r: str) -> bool:
        """True when a live node of this namespace has exactly role ``r``."""
        return any(n.alive and n.role == r for n in self.nodes_with_prefix(r))
