"""A controller instance as its own process: the primitives of r4's controller host.

This mirrors the Rust host loop of ``daemons/r4-controller/src/main.rs`` (``Ctl``) and
``shared/r4-stack/src/host.rs`` (``ControllerHost``, ``ReferenceWindow``)::

    ctl = r4_client.Controller.open()          # namespace and name from the environment
    for tick in ctl.ticks():                   # every State, in order; ends when stopped
        if tick.new_run:
            law.reset()                        # the driver restarted (new driver_epoch)
        if tick.activated:
            law.activate(tick)                 # this instance just became active
        ctl.send(tick, law.update(tick))       # only the newest State's command goes out

Per wake-up the loop waits for State on the STATE_READY event (50 ms at a time, so SIGTERM
and SIGINT end it within 0.1 s), takes every queued State (the newest 128) and yields each in
order, so a law's integrators see every tick; only the command of the newest State is
published (older ticks are over for the driver). While this instance is on the critical path
(active, announced as the next active one, or blended out of) it spins for ``poll_us`` before
blocking; standby instances only block and may answer late.

The driver trusts nothing: it rejects NaN, stale and future ticks and unknown names and
counts them. :meth:`Controller.send` applies those rules first and raises
:class:`CommandRefused`, unless ``check=False`` (tests of the driver's own checks).
"""

import ctypes
import logging
import math
import signal
import time
from array import array
from typing import Dict, Iterator, List, Optional, Sequence

import numpy as np

from . import services, systemd
from .bus import Bus, BusError
from .env import ControllerEnv, from_environment
from .params import Gain, Gains
from .samples import (
    MAX_ESTIMATES,
    N_JOINTS,
    Command,
    Reference,
    State,
    command_flags,
    driver_flags,
    make_name,
    segment,
)

log = logging.getLogger("r4_client")

#: Room for the generator's look-ahead window (it publishes ≤ 2000 ticks ahead).
REFERENCE_WINDOW = 8192
#: States taken per wake-up: all the State topic allows (12.8 ms at 10 kHz).
STATE_BUFFER = services.SHALLOW_BUFFER
#: Lockstep: how long to wait for the first reference of a run (the generator may start late).
STARTUP_WAIT_S = 30.0
#: Lockstep: a generator whose node is gone for this long is not waited for.
GENERATOR_GONE_S = 0.2
#: One wait for State: SIGTERM/SIGINT are looked at in between.
STATE_WAIT_S = 0.050
#: One wait for Reference(k) in lockstep.
REFERENCE_SLICE_S = 0.010


class ControllerError(Exception):
    """The controller cannot go on (another Δt than the driver's, a bad configuration)."""


class CommandRefused(ValueError):
    """A command the driver would reject: not finite, not 4 torques, or not for this tick."""


class ReferenceWindow:
    """The references received so far, by tick, in a ring of fixed size: the generator
    publishes ahead of the driver, so Reference(k) is looked up when State(k) arrives. For
    the same tick, a newer plan (higher ``plan_epoch``: a restarted generator) wins."""

    def __init__(self, capacity: int = REFERENCE_WINDOW):
        self._ring: List[Optional[Reference]] = [None] * max(capacity, 1)
        self.newest: Optional[int] = None

    def insert(self, r: Reference) -> None:
        """Keeps ``r`` unless an equal tick of a newer plan is already there."""
        i = r.tick % len(self._ring)
        old = self._ring[i]
        if old is not None and old.tick == r.tick and old.plan_epoch > r.plan_epoch:
            return
        self._ring[i] = r
        self.newest = r.tick if self.newest is None else max(self.newest, r.tick)

    def get(self, tick: int) -> Optional[Reference]:
        """Reference(tick), if it was received and not overwritten."""
        r = self._ring[tick % len(self._ring)]
        return r if r is not None and r.tick == tick else None


def held_reference(base: Reference, tick: int, dt: float) -> Reference:
    """A reference that holds ``base``'s point at rest at ``tick``: the same x_d and q_d,
    zero velocities and accelerations, segment HOLD, no gripper event. Rust's ``held()``
    recomputes q_d = IK(x_d); ``base.q_d`` is that already (the generator fills it so), and
    before any reference the base is the measured pose, whose q is IK(x) within FK's
    tolerance."""
    return Reference(
        tick=tick,
        t=tick * dt,
        x_d=base.x_d,
        q_d=base.q_d,
        segment=segment.HOLD,
        cycle=base.cycle,
        plan_epoch=base.plan_epoch,
        plan_end_tick=base.plan_end_tick,
    )


def _f64_slices(t) -> Dict[str, slice]:
    """Where each f64 array field of sample type ``t`` lies in the sample seen as float64s
    (every field is 8 bytes wide, so offsets are multiples of 8)."""
    out = {}
    for name, ftype in t._fields_:
        if issubclass(ftype, ctypes.Array) and ftype._type_ is ctypes.c_double:
            start = getattr(t, name).offset // 8
            out[name] = slice(start, start + ftype._length_)
    return out


_STATE = _f64_slices(State)
_REFERENCE = _f64_slices(Reference)


class Tick:
    """One State(k) and what the host made of it, handed to the law.

    ``state`` and ``reference`` are the samples (a held reference when Reference(k) did not
    come); the numpy properties are float64 views into them, for the law's arithmetic.
    """

    __slots__ = (
        "state",
        "reference",
        "held",
        "active",
        "critical",
        "lockstep",
        "new_run",
        "activated",
        "deactivated",
        "newest",
        "started_ns",
        "sent",
        "_s",
        "_r",
    )

    def __init__(self, state: State, reference: Reference, held: bool):
        self.state = state
        self.reference = reference
        #: No Reference(k) came: ``reference`` holds the last point at rest.
        self.held = held
        #: The driver applies this instance's Command(k).
        self.active = False
        #: On the critical path: active, announced next, or blended out of.
        self.critical = False
        #: The driver runs in lockstep.
        self.lockstep = bool(state.driver_flags & driver_flags.LOCKSTEP)
        #: First State of a restarted driver (new driver_epoch): reset the law.
        self.new_run = False
        #: This instance just became active: take over bumplessly (see torque_prev).
        self.activated = False
        #: This instance just stopped being active.
        self.deactivated = False
        #: The newest State of this wake-up: only its command is published.
        self.newest = False
        self.started_ns = 0
        self.sent = False
        # the samples seen as float64 arrays, made on first use
        self._s: Optional[np.ndarray] = None
        self._r: Optional[np.ndarray] = None

    def _state(self, field: str) -> np.ndarray:
        if self._s is None:
            self._s = np.frombuffer(self.state, dtype=np.float64)
        return self._s[_STATE[field]]

    def _reference(self, field: str) -> np.ndarray:
        if self._r is None:
            self._r = np.frombuffer(self.reference, dtype=np.float64)
        return self._r[_REFERENCE[field]]

    @property
    def k(self) -> int:
        """The tick k."""
        return self.state.tick

    @property
    def t(self) -> float:
        """Driver time t_k, s."""
        return self.state.t

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions, rad."""
        return self._state("q")

    @property
    def q_dot(self) -> np.ndarray:
        """Joint velocities from the encoder, rad/s."""
        return self._state("q_dot")

    @property
    def x(self) -> np.ndarray:
        """Plate position (FK of q), m."""
        return self._state("x")

    @property
    def x_dot(self) -> np.ndarray:
        """Plate velocity H·q̇, m/s."""
        return self._state("x_dot")

    @property
    def torque_prev(self) -> np.ndarray:
        """Torque the driver applied over [t_{k-1}, t_k), N·m (the outgoing one at a swap)."""
        return self._state("torque_prev")

    @property
    def x_d(self) -> np.ndarray:
        """Desired plate position, m."""
        return self._reference("x_d")

    @property
    def x_dot_d(self) -> np.ndarray:
        """Desired plate velocity, m/s."""
        return self._reference("x_dot_d")

    @property
    def x_ddot_d(self) -> np.ndarray:
        """Desired plate acceleration, m/s²."""
        return self._reference("x_ddot_d")

    @property
    def q_d(self) -> np.ndarray:
        """Desired joint positions IK(x_d), rad."""
        return self._reference("q_d")

    @property
    def q_dot_d(self) -> np.ndarray:
        """Desired joint velocities, rad/s."""
        return self._reference("q_dot_d")

    @property
    def q_ddot_d(self) -> np.ndarray:
        """Desired joint accelerations, rad/s²."""
        return self._reference("q_ddot_d")

    def __repr__(self) -> str:
        return (
            f"Tick(k={self.k}, active={self.active}, critical={self.critical}, "
            f"lockstep={self.lockstep}, held={self.held})"
        )


def check_command(tick: Tick, torque: Sequence[float], stamp: Optional[int] = None) -> List[float]:
    """The driver's rules for a command (``DriverCore::offer``): 4 finite torques, stamped
    with this State's tick, one per tick. Returns the torques as floats; raises
    :class:`CommandRefused` naming the rule. Over-limit torques pass: the driver saturates
    them (and counts it)."""
    try:
        values = torque.tolist() if isinstance(torque, np.ndarray) else list(torque)
        values = [float(v) for v in values]
    except (TypeError, ValueError) as e:
        raise CommandRefused(f"tick {tick.k}: the torque is not numbers: {e}") from None
    if len(values) != N_JOINTS:
        raise CommandRefused(
            f"tick {tick.k}: {len(values)} torques, the robot has {N_JOINTS} motors"
        )
    if not all(math.isfinite(v) for v in values):
        raise CommandRefused(
            f"tick {tick.k}: the torque {values} is not finite (the driver rejects it)"
        )
    if stamp is not None and stamp != tick.k:
        raise CommandRefused(
            f"a command stamped tick {stamp} for State({tick.k}): the driver rejects "
            f"{'stale' if stamp < tick.k else 'future'} ticks"
        )
    if tick.sent:
        raise CommandRefused(
            f"tick {tick.k}: a second command for the same tick (the driver rejects it)"
        )
    return values


class LoopStats:
    """Ticks the loop published and the law's compute time per published command (from
    the tick's hand-over to ``send``), the newest 65 536 kept for percentiles."""

    KEEP = 65_536

    def __init__(self):
        self.published = 0
        self.first_ns: Optional[int] = None
        self.last_ns = 0
        self.first_tick = 0
        self.last_tick = 0
        self._compute = array("q")

    def record(self, tick: int, compute_ns: int) -> None:
        """Counts one published command."""
        now = time.perf_counter_ns()
        if self.first_ns is None:
            self.first_ns, self.first_tick = now, tick
        self.last_ns, self.last_tick = now, tick
        self.published += 1
        if len(self._compute) < self.KEEP:
            self._compute.append(compute_ns)
        else:
            self._compute[self.published % self.KEEP] = compute_ns

    def ticks_per_s(self) -> float:
        """Driver ticks per second of wall time between the first and last command."""
        if self.first_ns is None or self.last_ns <= self.first_ns:
            return 0.0
        return (self.last_tick - self.first_tick) / ((self.last_ns - self.first_ns) * 1e-9)

    def compute_percentile_us(self, p: float) -> float:
        """The p-th percentile (0..100) of the compute times kept, µs."""
        if not self._compute:
            return 0.0
        v = sorted(self._compute)
        return v[min(int(len(v) * p / 100.0), len(v) - 1)] * 1e-3

    def summary(self) -> str:
        """One line for the log."""
        return (
            f"{self.published} commands published, {self.ticks_per_s():.0f} ticks/s, "
            f"compute p50 {self.compute_percentile_us(50):.1f} µs, "
            f"p99 {self.compute_percentile_us(99):.1f} µs"
        )


class _FoldedLog:
    """At most one line per second, the rest counted into the next line, as the Rust
    daemons fold their loop events: a controller whose driver holds and resumes it hundreds
    of times a second (a stalled machine) must not flood its log."""

    def __init__(self, period_s: float = 1.0):
        self.period_s = period_s
        self._last = -math.inf
        self._folded = 0

    def event(self, fmt: str, *args) -> None:
        now = time.monotonic()
        if now - self._last < self.period_s:
            self._folded += 1
            return
        if self._folded:
            fmt += f" (and {self._folded} more like it in the last {now - self._last:.1f} s)"
        log.info(fmt, *args)
        self._last, self._folded = now, 0


class _StopFlag:
    """SIGTERM and SIGINT set it; the loop looks at it between waits."""

    def __init__(self):
        self.requested = False

    def install(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.requested = True


class Controller:
    """One controller instance on the bus: its ports, its role claim and what it remembers
    between wake-ups (the ``Ctl`` and ``ControllerHost`` of the Rust process)."""

    def __init__(self, env: ControllerEnv, install_signal_handlers: bool = True):
        self.env = env
        self.name = env.name
        self._name = make_name(env.name)
        self.dt = env.dt
        self.poll_s = env.poll_us * 1e-6
        self.lockstep_timeout_s = env.lockstep_timeout_ms * 1e-3
        self._stop = _StopFlag()
        if install_signal_handlers:
            self._stop.install()
        self.bus = Bus(env.namespace, services.role.controller(env.name))
        # One process per instance name: a second one would act as the same controller.
        self._claim = self.bus.claim_role()
        self._states = self.bus.waiter(State, STATE_BUFFER)
        self._refs = self.bus.waiter(Reference, services.DEEP_BUFFER)
        self._commands = self.bus.publisher(Command)
        self._ready = self.bus.notifier(services.COMMAND_READY)
        self.window = ReferenceWindow()
        self._epoch = 0
        self._dt_checked = 0
        self._active = False
        self._was_active_logged = False
        self._role_log = _FoldedLog()
        self._deactivated_at: Optional[int] = None
        self._last_reference: Optional[Reference] = None
        #: Ticks so far for which no reference came (the last point was held).
        self.held_ticks = 0
        #: What the loop measured: ticks, rate, compute times.
        self.stats = LoopStats()
        #: The program's live gains, once :meth:`serve_gains` was called.
        self.gains: Optional[Gains] = None
        # Under systemd (r4-controller@NAME.service is Type=notify): the instance is up.
        systemd.notify("READY=1")

    @classmethod
    def open(
        cls,
        argv: Optional[Sequence[str]] = None,
        env: Optional[ControllerEnv] = None,
        install_signal_handlers: bool = True,
    ) -> "Controller":
        """Opens the instance described by ``env`` or, by default, by the environment that
        ``r4-controller`` sets (``--namespace``/``--name`` in ``argv`` override it)."""
        if env is None:
            env = from_environment(argv)
        c = cls(env, install_signal_handlers)
        log.info(
            "controller %s up in namespace %s, standby until the driver activates it",
            env.name,
            env.namespace,
        )
        return c

    def serve_gains(self, table: Sequence[Gain], defaults: Sequence[float]) -> Gains:
        """Serves the program's own live gains: ``table`` declares them (key, unit, default
        bounds of a change), ``defaults`` are their values where the controller file's
        ``[params]`` does not give them; its ``[tunable]`` overrides the bounds. ``r4 param``
        and ``r4 foxglove`` then see and change them as a built-in law's, at tick boundaries;
        read them from the returned :class:`~r4_client.params.Gains` (``gains["kp"]``) at
        each tick. GainError names a key that does not fit."""
        g = Gains(table, defaults, self.env.params, self.env.tunable, self.name)
        g.serve(self.bus)
        self.gains = g
        return g

    @property
    def stop_requested(self) -> bool:
        """True once SIGTERM or SIGINT came (or :meth:`request_stop` was called)."""
        return self._stop.requested

    def request_stop(self) -> None:
        """Ends :meth:`ticks` at its next look."""
        self._stop.requested = True

    def ticks(self) -> Iterator[Tick]:
        """Every State, in order, as a :class:`Tick`; returns when a stop is requested, and
        logs how many ticks it computed and how long the law took (p50, p99)."""
        try:
            while not self._stop.requested:
                batch = self._take_batch()
                for i, state in enumerate(batch):
                    tick = self._step(state)
                    tick.newest = i == len(batch) - 1
                    tick.started_ns = time.perf_counter_ns()
                    yield tick
                if batch:
                    self._after_batch(tick)
                if self.gains is not None:
                    # between two batches: changes go out, requests come in
                    self.gains.between_ticks()
        finally:
            if self._stop.requested:
                systemd.notify("STOPPING=1")
            log.info("controller %s stopping: %s", self.name, self.stats.summary())

    def _take_batch(self) -> List[State]:
        """Waits up to 50 ms for a State, then takes every queued one (the newest 128)."""
        first = self._states.next(STATE_WAIT_S)
        if first is None:
            return []
        batch = [first]
        self._states.subscriber.drain(batch.append)
        return batch[-STATE_BUFFER:]

    def _step(self, state: State) -> Tick:
        """Follows the driver, finds Reference(k) (waiting for it in lockstep) and the role."""
        new_run = self._follow_driver(state)
        k = state.tick
        if self.gains is not None:
            # gain changes start at a tick boundary, before the law sees State(k)
            self.gains.advance(k, state.t)
        self._refs.subscriber.drain(self.window.insert)
        if state.driver_flags & driver_flags.LOCKSTEP and self.window.get(k) is None:
            self._wait_for_reference(k)
        r = self.window.get(k)
        held = r is None
        if held:
            self.held_ticks += 1
            base = self._last_reference
            if base is None:
                # Before any reference: hold the measured position.
                base = Reference(x_d=state.x, q_d=state.q)
            r = held_reference(base, k, self.dt)
        self._last_reference = r
        tick = Tick(state, r, held)
        tick.new_run = new_run
        now_active = bytes(state.active) == bytes(self._name)
        if now_active and not self._active:
            tick.activated = True
            self._deactivated_at = None
        elif not now_active and self._active:
            tick.deactivated = True
            self._deactivated_at = k
        elif not now_active and not state.driver_flags & driver_flags.BLENDING:
            self._deactivated_at = None
        self._active = now_active
        tick.active = now_active
        was_active_recently = now_active or self._deactivated_at is not None
        tick.critical = (
            now_active
            or bytes(state.next_active) == bytes(self._name)
            or (was_active_recently and bool(state.driver_flags & driver_flags.BLENDING))
        )
        return tick

    def _follow_driver(self, state: State) -> bool:
        """A new driver run resets the host; its Δt must be ours. True on a restart."""
        restarted = False
        if state.driver_epoch != self._epoch:
            if self._epoch != 0:
                log.info("tick %d: the driver restarted: controller state reset", state.tick)
                self._active = False
                self._last_reference = None
                self._deactivated_at = None
                restarted = True
            self._epoch = state.driver_epoch
            # One early notify connects this run's command listener now rather than at the
            # first activation (as the Rust host does; the driver drains what it finds).
            self._ready.notify()
        if self._dt_checked != self._epoch and state.tick > 0:
            # State carries t_k = k·Δt of the driver: another Δt (another robot.toml) would
            # make every integral and derivative of this controller wrong.
            driver_dt = state.t / state.tick
            if abs((driver_dt - self.dt) / self.dt) > 1e-6:
                raise ControllerError(
                    f"the driver runs at Δt = {driver_dt} s, this controller at {self.dt} s: "
                    "start both with the same robot.toml (--config-dir)"
                )
            self._dt_checked = self._epoch
        return restarted

    def _wait_for_reference(self, k: int) -> None:
        """Lockstep: results must not depend on timing, so wait for Reference(k). A
        generator whose node is gone (after 200 ms), or silent for the lockstep timeout once
        it has published, means holding the last point instead."""
        started = time.monotonic()
        deadline = started + max(self.lockstep_timeout_s, STARTUP_WAIT_S)
        window = self.window

        def take(r: Reference) -> bool:
            window.insert(r)
            return r.tick >= k

        while window.get(k) is None and not self._stop.requested:
            now = time.monotonic()
            if now >= deadline:
                break
            self._refs.wait_until(min(now + REFERENCE_SLICE_S, deadline), take)
            waited = time.monotonic() - started
            try:
                gone = waited > GENERATOR_GONE_S and not self.bus.is_alive(services.role.TRAJGEN)
            except Exception:
                gone = False  # cannot tell: keep waiting, as Rust's unwrap_or(true) does
            late = window.newest is not None and waited > self.lockstep_timeout_s
            if gone or late:
                break

    def _after_batch(self, newest: Tick) -> None:
        """Follows this instance's role and sets the poll window for the next wait."""
        if newest.active != self._was_active_logged:
            self._role_log.event(
                "tick %d: controller %s is now %s",
                newest.k,
                self.name,
                "active" if newest.active else "standby",
            )
            self._was_active_logged = newest.active
        self._states.poll_s = self.poll_s if newest.critical else 0.0

    def send(
        self,
        tick: Tick,
        torque: Sequence[float],
        estimates: Sequence[float] = (),
        *,
        check: bool = True,
        stamp: Optional[int] = None,
    ) -> bool:
        """Sends Command(k) for ``tick`` if it is the newest State of this wake-up (older
        ticks are over for the driver); returns whether it was published. Wakes the driver
        when on the critical path or in lockstep. ``estimates`` (at most 12) travel with the
        command for monitors and logs. The gripper action of the reference is forwarded: the
        driver acts on the active controller's.

        ``check=False`` skips the health rules and ``stamp`` overrides the command's tick:
        both only for tests of the driver's own checks.
        """
        if check:
            values = check_command(tick, torque, stamp)
        else:
            values = [float(v) for v in torque]
            values = (values + [0.0] * N_JOINTS)[:N_JOINTS]
        est = [float(v) for v in estimates]
        if len(est) > MAX_ESTIMATES:
            raise CommandRefused(f"{len(est)} estimates: a command carries at most {MAX_ESTIMATES}")
        tick.sent = True
        if not tick.newest:
            return False
        s, r = tick.state, tick.reference
        cmd = Command(
            tick=s.tick if stamp is None else stamp,
            t=s.t,
            controller=self._name,
            n_estimates=len(est),
            flags=(command_flags.ACTIVE if tick.active else 0)
            | (command_flags.REFERENCE_HELD if tick.held else 0),
            compute_ns=max(time.perf_counter_ns() - tick.started_ns, 0),
            gripper=r.gripper,
        )
        cmd.torque[:] = values
        cmd.estimates[: len(est)] = est
        self.stats.record(s.tick, cmd.compute_ns)
        self._commands.send(cmd)
        # Only the critical path wakes the driver; it drains standby commands every tick.
        if tick.critical or tick.lockstep:
            self._ready.notify()
        return True

    def close(self) -> None:
        """Releases the role claim and the ports (also done when the process exits)."""
        self._claim = None
        self._states = self._refs = self._commands = self._ready = None
        self.bus = None


__all__ = [
    "BusError",
    "CommandRefused",
    "Controller",
    "ControllerError",
    "Gain",
    "LoopStats",
    "ReferenceWindow",
    "Tick",
    "check_command",
    "held_reference",
]
