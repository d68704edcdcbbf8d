"""A Python controller's own live gains, served as a built-in law's are.

The rules are those of ``shared/r4-stack/src/tuning.rs`` and ``shared/r4-client/src/params.rs``:
the program declares its gains (:class:`Gain`: key, unit, default bounds of a change); their
values come from the controller file's ``[params]`` (else the program's defaults), the bounds
from its ``[tunable]`` (else the table's). ``r4 param`` and ``r4 foxglove`` ask the service
``{namespace}/params/{name}``; a change is checked (known key, finite, in bounds, ramp at most
100 000 ticks), starts at the next State the controller computes and moves linearly over its
ramp, one step per tick; each start is published on ``{namespace}/events`` (the MCAP's
``/r4/events``) and logged. A change the loop could not start within 1.5 s (no driver ticks
this controller) is refused as "not ticking": nothing changed.

Everything runs on the controller's own thread, between two batches of States
(:meth:`Gains.serve`), so a law sees its gains change only at tick boundaries.
"""

import logging
import math
import time
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

from . import services
from .samples import ParamEvent, ParamRequest, ParamResponse, make_name, name_str

log = logging.getLogger("r4_client")

#: Most gains a program may declare (Rust ``MAX_GAINS``).
MAX_GAINS = 12
#: A change the loop has not started within this is refused (Rust ``ACCEPT_WITHIN``).
ACCEPT_WITHIN_S = 1.5
#: Changes waiting for the next tick; more are refused as busy.
PENDING = 8


class Gain(NamedTuple):
    """One live gain a program declares: key as in ``[params]``, unit, default bounds."""

    key: str
    unit: str
    min: float
    max: float


class GainError(ValueError):
    """A gain table, ``[params]`` or ``[tunable]`` that does not fit, naming the key."""


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class _Pending(NamedTuple):
    gain: int
    target: float
    ramp: int
    origin: str
    active: object  # the iceoryx2 ActiveRequest to answer once the change starts
    taken_tick: int
    until: float


class _Ramp:
    __slots__ = ("start", "end", "length", "done")

    def __init__(self, start: float, end: float, length: int):
        self.start, self.end, self.length, self.done = start, end, length, 0


def _message(r: ParamResponse, text: str) -> None:
    b = text.encode()[: len(r.message)]
    while b:
        try:
            b.decode()
            break
        except UnicodeDecodeError:
            b = b[:-1]
    r.message[: len(b)] = list(b)


class Gains:
    """The live gains of one controller: values, bounds, ramps, the service that changes them.

    ``gains["kp"]`` or ``gains.values`` (table order) give the values for the tick in hand.
    """

    def __init__(
        self,
        table: Sequence[Gain],
        defaults: Sequence[float],
        params: Dict[str, object],
        tunable: Dict[str, Tuple[float, float]],
        controller: str,
    ):
        table = [Gain(*g) for g in table]
        if len(table) > MAX_GAINS:
            raise GainError(f"the gain table has {len(table)} gains: at most {MAX_GAINS}")
        if len(defaults) != len(table):
            raise GainError("give one default value per gain of the table")
        keys = [g.key for g in table]
        for i, g in enumerate(table):
            if not 0 < len(g.key.encode()) <= 32:
                raise GainError(f"`{g.key}` is not a gain key: 1 to 32 bytes")
            if g.key in keys[:i]:
                raise GainError(f"`{g.key}` is declared twice in the gain table")
            if not (_finite(g.min) and _finite(g.max) and g.min <= g.max):
                raise GainError(f"`{g.key}` has bounds out of order in the gain table")
        for k, (lo, hi) in tunable.items():
            if k not in keys:
                raise GainError(
                    f"`tunable.{k}` is not a gain of this program: one of {', '.join(keys)}"
                )
            # live bounds may only narrow the table's range (as Rust's Gain::check_bounds)
            g = table[keys.index(k)]
            if not (_finite(lo) and _finite(hi) and g.min <= lo <= hi <= g.max):
                raise GainError(
                    f"`tunable.{k}` = [{lo}, {hi}] must lie within {k}'s valid range "
                    f"[{g.min}, {g.max}] {g.unit} (live bounds may only narrow it)"
                )
        for k in params:
            # a typo in the file (`kpp = 1.0`) would otherwise leave the gain at its default
            if k not in keys:
                raise GainError(
                    f"`params.{k}` in controllers/{controller}.toml is not a parameter of this "
                    f"program: its keys are {', '.join(keys)}"
                )
        self.table = table
        self.controller = controller
        self._name = make_name(controller)
        self.bounds = [tunable.get(g.key, (g.min, g.max)) for g in table]
        values = []
        for i, g in enumerate(table):
            v = params.get(g.key, defaults[i])
            if not _finite(v):
                raise GainError(f"parameter `{g.key}` must be a finite number, not {v!r}")
            lo, hi = self.bounds[i]
            if not lo <= v <= hi:
                raise GainError(
                    f"parameter `{g.key}` is {v}, outside its live bounds [{lo}, {hi}] {g.unit}"
                )
            values.append(float(v))
        #: The values in use, in table order.
        self.values: List[float] = values
        self.configured = list(values)
        self._index = {k: i for i, k in enumerate(keys)}
        self._ramps: List[Optional[_Ramp]] = [None] * len(table)
        self._pending: List[_Pending] = []
        self._started: List[Tuple[_Pending, ParamEvent]] = []
        self._seq = 0
        self._last_tick: Optional[int] = None
        self._server = None
        self._events = None

    def __getitem__(self, key: str) -> float:
        return self.values[self._index[key]]

    def serve(self, bus) -> None:
        """Opens the parameter service and the events publisher on ``bus``."""
        self._server = bus.param_server(self.controller)
        self._events = bus.publisher(ParamEvent)

    # --- on the loop ----------------------------------------------------------------------

    def advance(self, tick: int, t: float) -> None:
        """At State(k), before the law computes: starts the waiting changes, moves every
        ramp one tick."""
        self._last_tick = tick
        pending, self._pending = self._pending, []
        for p in pending:
            old = self.values[p.gain]
            self._ramps[p.gain] = _Ramp(old, p.target, max(p.ramp, 1))
            self._seq += 1
            e = ParamEvent(
                tick=tick,
                t=t,
                controller=self._name,
                key=make_name(self.table[p.gain].key),
                old=old,
                new=p.target,
                ramp_ticks=p.ramp,
                origin=make_name(p.origin),
                seq=self._seq,
            )
            self._started.append((p, e))
        for i, r in enumerate(self._ramps):
            if r is None:
                continue
            r.done += 1
            if r.done >= r.length:
                self.values[i] = r.end
                self._ramps[i] = None
            else:
                self.values[i] = r.start + (r.end - r.start) * (r.done / r.length)

    def between_ticks(self) -> None:
        """Between two batches: answers and publishes the changes started, refuses the ones
        no tick came for, and takes new requests (a change waits for the next tick)."""
        if self._server is None:
            return
        for p, e in self._started:
            self._publish(e)
            self._server.answer(p.active, self._started_answer(p, e))
        self._started.clear()
        now = time.monotonic()
        keep = []
        for p in self._pending:
            if now > p.until:
                r = self._refused(
                    services.param_op.SET,
                    services.param_refusal.NOT_TICKING,
                    "the controller's loop did not take the request within 1.5 s (is a "
                    "driver ticking it?): nothing changed",
                )
                self._server.answer(p.active, r)
            else:
                keep.append(p)
        self._pending = keep
        while True:
            got = self._server.receive()
            if got is None:
                return
            req, active = got
            r = self._answer(req, active, now)
            if r is not None:
                self._server.answer(active, r)

    # --- answers --------------------------------------------------------------------------

    def _describe(self, op: int, i: int) -> ParamResponse:
        g = self.table[i]
        lo, hi = self.bounds[i]
        r = ParamResponse(
            ok=1,
            op=op,
            count=len(self.table),
            index=i,
            key=make_name(g.key),
            unit=make_name(g.unit),
            value=self.values[i],
            target=self._target(i),
            min=lo,
            max=hi,
            configured=self.configured[i],
        )
        return r

    def _target(self, i: int) -> float:
        for p in reversed(self._pending):
            if p.gain == i:
                return p.target
        r = self._ramps[i]
        return r.end if r is not None else self.values[i]

    def _refused(self, op: int, code: int, why: str, i: Optional[int] = None) -> ParamResponse:
        r = self._describe(op, i) if i is not None else ParamResponse(op=op)
        r.ok, r.refusal, r.count = 0, code, len(self.table)
        _message(r, why)
        return r

    def _answer(self, req: ParamRequest, active, now: float) -> Optional[ParamResponse]:
        """The answer now, or None for a change that waits for its tick."""
        ops, refusal = services.param_op, services.param_refusal
        key = name_str(req.key)
        i = self._index.get(key)
        if req.op == ops.LIST:
            if req.index < len(self.table):
                return self._describe(ops.LIST, req.index)
            return self._refused(ops.LIST, refusal.UNKNOWN_KEY, "no gain of that index")
        if req.op == ops.GET:
            if i is None:
                return self._refused(ops.GET, refusal.UNKNOWN_KEY, "no such gain")
            return self._describe(ops.GET, i)
        if req.op != ops.SET:
            return self._refused(req.op, refusal.BAD_REQUEST, "unknown operation")
        if i is None:
            return self._refused(ops.SET, refusal.UNKNOWN_KEY, "no such gain")
        lo, hi = self.bounds[i]
        if not math.isfinite(req.value):
            return self._refused(
                ops.SET, refusal.OUT_OF_BOUNDS, "the value is not a finite number", i
            )
        if not lo <= req.value <= hi:
            return self._refused(
                ops.SET, refusal.OUT_OF_BOUNDS, "the value is out of the gain's bounds", i
            )
        if req.ramp_ticks > services.MAX_RAMP_TICKS:
            return self._refused(
                ops.SET,
                refusal.BAD_REQUEST,
                "the ramp is too long: at most 100000 ticks (10 s)",
                i,
            )
        if len(self._pending) >= PENDING:
            return self._refused(
                ops.SET, refusal.BUSY, "too many changes are waiting for the next tick", i
            )
        taken = self._last_tick if self._last_tick is not None else 0
        self._pending.append(
            _Pending(
                i,
                float(req.value),
                int(req.ramp_ticks),
                name_str(req.origin),
                active,
                taken,
                now + ACCEPT_WITHIN_S,
            )
        )
        return None

    def _started_answer(self, p: _Pending, e: ParamEvent) -> ParamResponse:
        r = ParamResponse(
            ok=1,
            op=services.param_op.SET,
            count=len(self.table),
            index=p.gain,
            key=e.key,
            value=e.new if e.ramp_ticks <= 1 else e.old,
            target=e.new,
            old=e.old,
            applied_tick=e.tick,
            taken_tick=p.taken_tick,
            ramp_ticks=e.ramp_ticks,
        )
        _message(r, f"{e.old:g} -> {e.new:g} from tick {e.tick}")
        return r

    def _publish(self, e: ParamEvent) -> None:
        ramp = f" over {e.ramp_ticks} ticks" if e.ramp_ticks > 1 else ""
        log.info(
            "tick %d: controller %s gain %s: %g -> %g%s (from %s)",
            e.tick,
            self.controller,
            name_str(e.key),
            e.old,
            e.new,
            ramp,
            name_str(e.origin),
        )
        try:
            self._events.send(e)
        except Exception as err:  # the change is made; only its record is lost
            log.warning("cannot publish a gain change: %s", err)


__all__ = ["Gain", "GainError", "Gains", "MAX_GAINS"]
