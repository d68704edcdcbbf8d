"""Stopping the robot from Python: the driver's control service, as ``r4 stop``, ``r4 reset``
and ``r4 status`` ask it (``shared/r4-bus/src/ipc.rs``, ``ControlClient``).

    from r4_client.control import Driver, DriverRefused

    with Driver("r4") as driver:
        r = driver.stop(category=1)    # IEC 60204-1 category 0, 1 or 2; None: robot.toml's
        print(r.message, r.safety)     # {"state": "stopping", "kind": "operator", ...}
        driver.reset()                 # raises ResetRefused while the stop's cause persists

Each request travels over iceoryx2 request-response on ``{namespace}/control`` with the
service's limits (:data:`r4_client.services.CONTROL_QOS`) and carries a deadline on
``CLOCK_MONOTONIC`` (``time.monotonic_ns()``, the clock every process of the machine shares) a
little before the client gives up, stamped as the Rust client stamps it
(:func:`deadline_for`): a driver that takes the request later (it was stopped, or its loop
stalled) refuses it as expired instead of carrying it out after the caller has given up. The
driver refuses a request without a deadline.

Outcomes:

- accepted: a :class:`Result` (``ok``, ``message``, the driver's whole ``status`` after the
  request, and ``safety``, shaped like ``r4 status --json``'s ``driver.safety``);
- refused by the driver: :class:`StopRefused`, :class:`ResetRefused` (or, for the other
  requests, :class:`DriverRefused`, their base), carrying the driver's sentence and code;
- no driver in the namespace: :class:`NoDriver`, at once;
- no answer within the timeout: :class:`NoAnswer`, naming the namespace.

A stop category other than 0, 1, 2 (or None) is refused here with ``ValueError`` before
anything is sent. The supervisor itself is described in docs/safety.md: a stop is latched
until a reset, a reset is refused while the cause persists, and after a reset the driver holds
the current pose until a controller is activated again (``r4 swap NAME``).
"""

import ctypes
import numbers
import os
import time
from typing import Any, Dict, Optional

from . import services
from .bus import Bus, BusError
from .samples import ControlRequest, ControlResponse, DriverStatus

#: How long a request waits for the driver's answer unless told otherwise (``r4``'s
#: ``ANSWER_TIMEOUT``), s.
DEFAULT_TIMEOUT_S = 2.0
#: Between two looks for the answer (the driver answers within a tick or a status period).
POLL_S = 0.0002
#: The environment variable that names the namespace, as for every r4 process.
NAMESPACE_ENV = "R4_NAMESPACE"


class NoDriver(BusError):
    """No driver serves the namespace's control service."""

    def __init__(self, namespace: str, service: str):
        self.namespace, self.service = namespace, service
        super().__init__(
            f"no driver serves {service}: is the driver running in namespace {namespace}?"
        )


class NoAnswer(BusError):
    """The driver did not answer within the timeout (it is stopped, stalled or flooded). The
    request's deadline has passed by then, so a driver that takes it later does nothing."""

    def __init__(self, namespace: str, service: str, timeout_s: float):
        self.namespace, self.service, self.timeout_s = namespace, service, timeout_s
        super().__init__(
            f"the driver of namespace {namespace} did not answer on {service} within "
            f"{timeout_s * 1e3:.0f} ms (is it stopped or stalled?); the request had expired by "
            "then, so a driver that takes it later does nothing"
        )


class DriverRefused(Exception):
    """The driver refused a request: ``message`` is its sentence, ``refusal`` its code
    (:class:`r4_client.services.refusal`), ``reason`` the code's label and ``result`` the
    whole answer (the status and safety state at the refusal)."""

    def __init__(self, request: str, result: "Result"):
        self.request = request
        self.result = result
        self.refusal = result.refusal
        self.reason = services.refusal.label(result.refusal)
        self.message = result.message
        super().__init__(f"the driver refused the {request} ({self.reason}): {self.message}")


class StopRefused(DriverRefused):
    """The driver refused an operator's stop."""


class ResetRefused(DriverRefused):
    """The driver refused a reset (``refusal`` CAUSE_PERSISTS: the stop's cause persists, and
    the message names it)."""


def deadline_for(timeout_s: float, now_ns: Optional[int] = None) -> int:
    """The deadline (``CLOCK_MONOTONIC`` ns) of a request sent at ``now_ns`` (default: now) by
    a client that waits ``timeout_s``: a tenth of the timeout, at most 50 ms, before it ends,
    so the answer to a request carried out at its deadline still reaches the client (Rust
    ``r4_bus::ipc::deadline_for``). Never 0, which means "none"."""
    if now_ns is None:
        now_ns = time.monotonic_ns()
    timeout_ns = int(timeout_s * 1e9)
    back = min(timeout_ns // 10, 50_000_000)
    return max(now_ns + max(timeout_ns - back, 0), 1)


def check_category(category: Optional[int]) -> int:
    """``ControlRequest.category`` for a stop of ``category`` (None: robot.toml's
    ``[safety] stop_category``); ValueError for anything but 0, 1, 2 or None."""
    if category is None:
        return services.CONFIGURED_CATEGORY
    if (
        isinstance(category, bool)
        or not isinstance(category, numbers.Integral)
        or int(category) not in services.STOP_CATEGORIES
    ):
        raise ValueError(
            f"a stop's category is 0, 1 or 2 (IEC 60204-1), or None for robot.toml's; "
            f"not {category!r}"
        )
    return int(category)


def check_timeout(timeout_s: float) -> float:
    """``timeout_s`` if it is a finite number of seconds > 0; ValueError otherwise."""
    if (
        isinstance(timeout_s, bool)
        or not isinstance(timeout_s, numbers.Real)
        or not 0 < float(timeout_s) < 86_400
    ):
        raise ValueError(f"a timeout is a number of seconds > 0 and below a day, not {timeout_s!r}")
    return float(timeout_s)


def encode(
    kind: int,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    category: Optional[int] = None,
    now_ns: Optional[int] = None,
) -> ControlRequest:
    """The wire form of a request of ``kind`` (:class:`r4_client.services.request_kind`), with
    its ``timeout_ns`` and its deadline (:func:`deadline_for`); ``category`` is a stop's."""
    timeout_s = check_timeout(timeout_s)
    r = ControlRequest()
    r.kind = kind
    r.blend_ticks = services.DEFAULT_BLEND
    r.category = services.CONFIGURED_CATEGORY
    if kind == services.request_kind.STOP:
        r.category = check_category(category)
    r.timeout_ns = int(timeout_s * 1e9)
    r.deadline_ns = deadline_for(timeout_s, now_ns)
    return r


def message_of(r: ControlResponse) -> str:
    """The answer's sentence (zero padded UTF-8; invalid bytes replaced)."""
    return bytes(r.message).split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _finite(v: float) -> Optional[float]:
    return v if v == v and abs(v) != float("inf") else None


def safety_of(s: DriverStatus) -> Dict[str, Any]:
    """The supervisor's state and the newest stop's cause, shaped as ``r4 status --json``'s
    ``driver.safety``: ``state`` ("ok", "stopping", "stopped"), ``stops`` (how many so far),
    and for the newest stop (None before any) ``kind``, ``joint`` (1-based, for the joint
    kinds), ``value``, ``limit``, ``tick``, ``category`` and ``text``. The cause stays after a
    reset."""
    k = services.safety_kind
    stopped = s.safety_stops > 0
    joint = None
    if s.safety_joint != 2**64 - 1 and s.safety_kind in (k.JOINT_POSITION, k.JOINT_SPEED):
        joint = s.safety_joint + 1
    return {
        "state": services.safety_state.label(s.safety_state),
        "stops": s.safety_stops,
        "kind": k.label(s.safety_kind) if stopped else None,
        "joint": joint,
        "value": _finite(s.safety_value) if stopped else None,
        "limit": _finite(s.safety_limit) if stopped else None,
        "tick": s.safety_tick if stopped else None,
        "category": s.safety_category if stopped else None,
        "text": (
            k.describe(s.safety_kind, s.safety_joint, s.safety_value, s.safety_limit)
            if stopped
            else None
        ),
    }


class Result:
    """An accepted request: ``ok`` (True), ``message`` (the driver's sentence), ``kind``,
    ``refusal`` (0), ``status`` (the :class:`~r4_client.samples.DriverStatus` right after
    the request) and ``safety`` (:func:`safety_of` the status)."""

    def __init__(self, r: ControlResponse):
        self.ok = r.ok == 1
        self.refusal = int(r.refusal)
        self.kind = int(r.kind)
        self.message = message_of(r)
        self.status: DriverStatus = DriverStatus.from_buffer_copy(r.status)
        self.safety = safety_of(self.status)

    def as_dict(self) -> Dict[str, Any]:
        """``ok``, ``message`` and ``safety`` as ``r4 stop --json`` prints them (plus
        ``refusal`` and the driver's ``tick``)."""
        return {
            "ok": self.ok,
            "message": self.message,
            "refusal": self.refusal,
            "tick": self.status.tick,
            "safety": self.safety,
        }

    def __repr__(self) -> str:
        return f"Result({self.as_dict()!r})"


_REFUSALS = {
    services.request_kind.STOP: ("stop", StopRefused),
    services.request_kind.RESET: ("reset", ResetRefused),
    services.request_kind.STATUS: ("status request", DriverRefused),
    services.request_kind.HOLD: ("hold", DriverRefused),
}


def decode(kind: int, r: ControlResponse) -> Result:
    """The :class:`Result` of an accepted answer to a request of ``kind``; raises the kind's
    :class:`DriverRefused` for a refusal."""
    result = Result(r)
    if not result.ok:
        what, error = _REFUSALS.get(kind, ("request", DriverRefused))
        raise error(what, result)
    return result


class Driver:
    """A client of the driver of ``namespace`` (default: ``$R4_NAMESPACE``, else "r4"): its
    own node ``{namespace}/tool-py-{pid}`` on the bus and a client port of
    ``{namespace}/control``. ``timeout_s`` is each request's patience (a request may also say
    its own). Use it as a context manager, or call :meth:`close`."""

    def __init__(self, namespace: Optional[str] = None, timeout_s: float = DEFAULT_TIMEOUT_S):
        if namespace is None:
            namespace = os.environ.get(NAMESPACE_ENV) or services.DEFAULT_NAMESPACE
        self.timeout_s = check_timeout(timeout_s)
        self.namespace = services.validate_namespace(namespace)
        self._bus = Bus(self.namespace, f"tool-py-{os.getpid()}")
        self.service, self._port = self._bus.control_client()

    def status(self, timeout_s: Optional[float] = None) -> Result:
        """The driver's status (changes nothing)."""
        return self._ask(services.request_kind.STATUS, timeout_s)

    def stop(self, category: Optional[int] = None, timeout_s: Optional[float] = None) -> Result:
        """The supervisor's operator stop, of IEC 60204-1 ``category`` 0 (torque off at once),
        1 (the damped hold, then torque off) or 2 (the damped hold); None: robot.toml's
        ``[safety] stop_category``. Latched until :meth:`reset`; while stopped, a more severe
        category escalates the stop. ValueError for another category, before sending."""
        return self._ask(services.request_kind.STOP, timeout_s, category)

    def reset(self, timeout_s: Optional[float] = None) -> Result:
        """Clears a safety stop; :class:`ResetRefused` while its cause persists. The driver
        then holds the current pose until a controller is activated (``r4 swap NAME``)."""
        return self._ask(services.request_kind.RESET, timeout_s)

    def hold(self, timeout_s: Optional[float] = None) -> Result:
        """Enters the driver's built-in damped hold (as ``r4 hold``); no safety stop."""
        return self._ask(services.request_kind.HOLD, timeout_s)

    def close(self) -> None:
        """Lets the port and the node go."""
        port, self._port = self._port, None
        if port is not None:
            try:
                port.delete()
            except Exception:
                pass
        self._bus = None

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _ask(self, kind: int, timeout_s: Optional[float], category: Optional[int] = None):
        timeout_s = self.timeout_s if timeout_s is None else check_timeout(timeout_s)
        request = encode(kind, timeout_s, category)
        if self._port is None:
            raise BusError(f"this client of {self.service} is closed")
        return decode(kind, self._send(request, timeout_s))

    def _send(self, request: ControlRequest, timeout_s: float) -> ControlResponse:
        give_up = time.monotonic() + timeout_s
        try:
            pending = self._port.send_copy(request)
        except Exception as e:
            raise BusError(f"cannot send on {self.service}: {_cause(e)}") from e
        try:
            if pending.number_of_server_connections == 0:
                raise NoDriver(self.namespace, self.service)
            while True:
                try:
                    got = pending.receive()
                except Exception as e:
                    raise BusError(f"cannot receive on {self.service}: {_cause(e)}") from e
                if got is not None:
                    out = ControlResponse()
                    ctypes.memmove(
                        ctypes.addressof(out), got.payload_ptr, ctypes.sizeof(ControlResponse)
                    )
                    got.delete()
                    return out
                if time.monotonic() >= give_up:
                    raise NoAnswer(self.namespace, self.service, timeout_s)
                time.sleep(POLL_S)
        finally:
            pending.delete()


def _cause(e: Exception) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "Driver",
    "DriverRefused",
    "NoAnswer",
    "NoDriver",
    "ResetRefused",
    "Result",
    "StopRefused",
    "check_category",
    "deadline_for",
    "decode",
    "encode",
    "safety_of",
]
