"""Mirrors of r4's bus samples (``shared/r4-bus/src/samples.rs``) as ctypes structures.

Each class has the Rust type's fields in the Rust order, with the same element types: ``u64``
is ``c_uint64``, ``f64`` is ``c_double``, a :data:`Name` is 32 zero-padded UTF-8 bytes. Every
Rust type is ``#[repr(C)]`` and made of 8-byte fields, so there is no padding on either side.
iceoryx2 compares a service's type name, size and alignment when a process opens it: a mirror
that drifted from the Rust layout is refused by the bus, and ``python3 -m
r4_client.schema_check`` names the field first (see :mod:`r4_client.schema_check`).

The class attribute ``TYPE_NAME`` and the static method ``type_name()`` give the iceoryx2 type
name (``r4.State.v1``); ``None`` for types that never travel alone (``ControllerEntry``,
``TickRecord``).
"""

import ctypes
from typing import Dict, List, Optional, Tuple, Type

#: Number of actuated joints (motors) of R4.
N_JOINTS = 4
#: Number of Cartesian degrees of freedom of the travelling plate.
N_DOF = 3
#: Room for a controller's on-line estimates in a :class:`Command`.
MAX_ESTIMATES = 12
#: Most controllers the driver tracks at once.
MAX_CONTROLLERS = 8
#: Bytes of a controller name (UTF-8, zero padded).
NAME_LEN = 32
#: Ticks in one :class:`TickLog` sample.
TICKS_PER_LOG = 16
#: Commands one :class:`TickLog` sample holds.
LOG_COMMANDS = 160

u64 = ctypes.c_uint64
f64 = ctypes.c_double
u8 = ctypes.c_uint8

#: A short UTF-8 name, zero padded (Rust ``Name([u8; 32])``).
Name = u8 * NAME_LEN
Joints = f64 * N_JOINTS
Dofs = f64 * N_DOF


def make_name(text: str) -> "ctypes.Array[ctypes.c_uint8]":
    """Encodes ``text`` as a :data:`Name`; ValueError when it is empty, longer than
    :data:`NAME_LEN` bytes of UTF-8, or contains NUL (the rules of Rust ``Name::new``)."""
    b = text.encode("utf-8")
    if not b or len(b) > NAME_LEN or b"\0" in b:
        raise ValueError(f"the name {text!r} must be 1 to {NAME_LEN} bytes of UTF-8 without NUL")
    return Name(*b)


def name_str(name: "ctypes.Array[ctypes.c_uint8]") -> str:
    """The text of a :data:`Name` (empty for "no controller"; invalid UTF-8 is replaced)."""
    raw = bytes(name)
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


class driver_flags:
    """Bits of :attr:`State.driver_flags`."""

    #: The driver applies its built-in damped hold, not a controller's command.
    HOLD = 1 << 0
    #: The driver runs in lockstep (it waits for the active controller every tick).
    LOCKSTEP = 1 << 1
    #: The driver is blending from an outgoing to the active controller.
    BLENDING = 1 << 2
    #: ``torque_prev`` was the driver's, not the controllers': the active controller's command
    #: for the previous tick missed its deadline and the driver repeated the torque before it,
    #: or it applied its hold or a blend out of it.
    DRIVER_TORQUE_PREV = 1 << 3


class command_flags:
    """Bits of :attr:`Command.flags`."""

    #: The controller believed itself active when it computed this command.
    ACTIVE = 1 << 0
    #: No reference was available for this tick: the controller held its last point.
    REFERENCE_HELD = 1 << 1


class gripper:
    """What a :class:`Reference` marks for the gripper at its tick."""

    NONE = 0
    #: Close the gripper: the payload is attached from this tick on.
    PICK = 1
    #: Open the gripper: the payload is released from this tick on.
    PLACE = 2


class segment:
    """Codes of :attr:`Reference.segment` besides the moves 1..=4 of a cycle."""

    #: The slow approach from the measured position to the cycle's start point.
    APPROACH = 0
    #: Holding the last point after the plan ended (or while no plan runs).
    HOLD = 99


class _Sample(ctypes.Structure):
    """Base of the mirrors: the type name, and a readable repr for debugging."""

    TYPE_NAME: Optional[str] = None

    @classmethod
    def type_name(cls) -> Optional[str]:
        """The iceoryx2 type name of the Rust type (``r4.State.v1``), or None."""
        return cls.TYPE_NAME

    def copy(self):
        """A copy of this sample that owns its memory."""
        return type(self).from_buffer_copy(self)

    def __repr__(self) -> str:
        parts = []
        for field, _ in self._fields_:
            v = getattr(self, field)
            if isinstance(v, ctypes.Array) and v._type_ is u8:
                v = name_str(v)
            elif isinstance(v, ctypes.Array):
                v = list(v)
            parts.append(f"{field}={v!r}")
        return f"{type(self).__name__}({', '.join(parts)})"


class State(_Sample):
    """State(k): what the driver measured at t_k, published at the start of tick k."""

    TYPE_NAME = "r4.State.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),  # driver time t_k = k·Δt, s
        ("q", Joints),  # measured joint positions, rad
        ("q_dot", Joints),  # joint velocities from the encoder, rad/s
        ("x", Dofs),  # plate position from FK of q, m
        ("x_dot", Dofs),  # plate velocity H·q̇, m/s
        ("torque_prev", Joints),  # torque applied over [t_{k-1}, t_k), N·m
        ("active", Name),  # whose Command(k) the driver applies (empty: hold)
        ("active_since", u64),
        ("next_active", Name),  # the controller activated at switch_tick (empty: none)
        ("switch_tick", u64),
        ("driver_flags", u64),  # driver_flags bits
        ("driver_epoch", u64),  # identifies this run of the driver
    ]


class Reference(_Sample):
    """Reference(k): the desired motion at t_k, published ahead by the trajectory generator."""

    TYPE_NAME = "r4.Reference.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),
        ("x_d", Dofs),
        ("x_dot_d", Dofs),
        ("x_ddot_d", Dofs),
        ("q_d", Joints),  # IK(x_d)
        ("q_dot_d", Joints),  # J_m ẋ_d
        ("q_ddot_d", Joints),  # J_m ẍ_d + J̇_m ẋ_d
        ("segment", u64),  # segment code, or the move 1..=4 within a cycle
        ("cycle", u64),
        ("gripper", u64),  # gripper event at this tick
        ("plan_epoch", u64),  # changes when a generator restarts and re-plans
        ("plan_end_tick", u64),
    ]


class Command(_Sample):
    """Command(k): one controller's torque for the interval [t_k, t_k+1)."""

    TYPE_NAME = "r4.Command.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),  # t_k of the State this command answers
        ("torque", Joints),  # N·m
        ("controller", Name),  # the instance that computed it
        ("estimates", f64 * MAX_ESTIMATES),  # first n_estimates are valid
        ("n_estimates", u64),
        ("flags", u64),  # command_flags bits
        ("compute_ns", u64),
        ("gripper", u64),  # forwarded from Reference(k); the driver acts on the active one's
    ]


class Truth(_Sample):
    """Simulation truth, published by a simulated driver only (in the tick log)."""

    TYPE_NAME = "r4.Truth.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),
        ("x", Dofs),
        ("x_dot", Dofs),
        ("q", Joints),
        ("m_tot", f64),
        ("i_tot", f64),
        ("payload", f64),
    ]


class ControllerEntry(_Sample):
    """Health of one controller as the driver sees it (inside :class:`DriverStatus`)."""

    TYPE_NAME = None
    _fields_ = [
        ("name", Name),
        ("state", u64),
        ("consecutive_valid", u64),
        ("last_tick", u64),
        ("rejected", u64),
        ("last_reject", u64),
    ]


#: The newest swap decisions DriverStatus keeps.
SWAP_RECORDS = 8


class SwapRecord(_Sample):
    """One swap decision of the driver (inside :class:`DriverStatus`)."""

    TYPE_NAME = None
    _fields_ = [
        ("tick", u64),
        ("from", Name),
        ("to", Name),
        ("outcome", u64),
        ("reason", u64),
        ("figure", f64),
        ("bound", f64),
        ("joint", u64),
        ("shadow_max_diff_nm", f64),
        ("shadow_joint", u64),
        ("shadow_ticks", u64),
        ("rollback_tick", u64),
    ]


class DriverStatus(_Sample):
    """The driver's counters and its view of the controllers, published at a low rate."""

    TYPE_NAME = "r4.DriverStatus.v4"
    _fields_ = [
        ("tick", u64),
        ("t", f64),
        ("mode", u64),
        ("active", Name),
        ("fallback", u64),
        ("missed_ticks", u64),
        ("rejected_commands", u64),
        ("saturated_commands", u64),
        ("jitter_p50_ns", u64),
        ("jitter_p99_ns", u64),
        ("jitter_p999_ns", u64),
        ("jitter_max_ns", u64),
        ("latency_p50_ns", u64),
        ("latency_p99_ns", u64),
        ("latency_p999_ns", u64),
        ("latency_max_ns", u64),
        ("overruns", u64),
        ("driver_epoch", u64),
        ("last_swap_tick", u64),
        ("last_swap_from", Name),
        ("last_swap_to", Name),
        ("last_swap_step_nm", f64),
        ("max_tracking_step_nm", f64),
        ("last_loss_to_hold_ticks", u64),
        ("backend", u64),
        ("bus_slaves", u64),
        ("bus_cycles", u64),
        ("bus_wkc_errors", u64),
        ("bus_faults", u64),
        ("fault_kind", u64),
        ("fault_slave", u64),
        ("fault_code", u64),
        ("fault_tick", u64),
        ("safety_state", u64),
        ("safety_kind", u64),
        ("safety_joint", u64),
        ("safety_value", f64),
        ("safety_limit", f64),
        ("safety_tick", u64),
        ("safety_category", u64),
        ("safety_stops", u64),
        ("n_swaps", u64),
        ("swaps_refused", u64),
        ("rollbacks", u64),
        ("swaps", SwapRecord * SWAP_RECORDS),
        ("n_controllers", u64),
        ("controllers", ControllerEntry * MAX_CONTROLLERS),
    ]


class LoggerStatus(_Sample):
    """What the logger has written and lost, published about 10 times a second."""

    TYPE_NAME = "r4.LoggerStatus.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),
        ("started_tick", u64),
        ("samples_written", u64),
        ("lost_state", u64),
        ("lost_reference", u64),
        ("lost_command", u64),
        ("lost_truth", u64),
        ("lost_driver_status", u64),
        ("lost_total", u64),
        ("skipped", u64),
        ("bytes_written", u64),
        ("file_index", u64),
        ("file_name_hash", u64),
        ("writer_backlog", u64),
        ("logger_epoch", u64),
    ]


class TickRecord(_Sample):
    """One tick as the driver saw it (inside :class:`TickLog`)."""

    TYPE_NAME = None
    _fields_ = [
        ("state", State),
        ("truth", Truth),
        ("has_truth", u64),
    ]


class TickLog(_Sample):
    """Up to 16 consecutive ticks of the driver and every Command that reached it meanwhile."""

    TYPE_NAME = "r4.TickLog.v1"
    _fields_ = [
        ("n", u64),
        ("n_commands", u64),
        ("records", TickRecord * TICKS_PER_LOG),
        ("commands", Command * LOG_COMMANDS),
    ]


class ParamEvent(_Sample):
    """One applied change of a controller's live gain (``{ns}/events``, ``/r4/events`` in the MCAP)."""

    TYPE_NAME = "r4.ParamEvent.v1"
    _fields_ = [
        ("tick", u64),
        ("t", f64),
        ("controller", Name),
        ("key", Name),
        ("old", f64),
        ("new", f64),
        ("ramp_ticks", u64),
        ("origin", Name),
        ("seq", u64),
    ]


#: Bytes of :attr:`ParamResponse.message`.
PARAM_MESSAGE_LEN = 128


class ParamRequest(_Sample):
    """A request to a controller's parameter service ``{ns}/params/{name}`` (``r4 param``)."""

    TYPE_NAME = "r4.ParamRequest.v1"
    _fields_ = [
        ("op", u64),
        ("index", u64),
        ("key", Name),
        ("value", f64),
        ("ramp_ticks", u64),
        ("origin", Name),
    ]


class ParamResponse(_Sample):
    """A controller's answer: the gain as it is (after the change, for SET)."""

    TYPE_NAME = "r4.ParamResponse.v1"
    _fields_ = [
        ("ok", u64),
        ("refusal", u64),
        ("op", u64),
        ("count", u64),
        ("index", u64),
        ("key", Name),
        ("unit", Name),
        ("value", f64),
        ("target", f64),
        ("min", f64),
        ("max", f64),
        ("configured", f64),
        ("old", f64),
        ("applied_tick", u64),
        ("taken_tick", u64),
        ("ramp_ticks", u64),
        ("message", u8 * PARAM_MESSAGE_LEN),
    ]


#: Bytes of :attr:`ControlResponse.message` (Rust ``r4_bus::control::MESSAGE_LEN``).
CONTROL_MESSAGE_LEN = 160


class ControlRequest(_Sample):
    """A request to the driver's control service ``{ns}/control`` (Rust
    ``r4_bus::ControlRequest``, the wire form of ``Request``): see :mod:`r4_client.control`."""

    TYPE_NAME = "r4.ControlRequest.v4"
    _fields_ = [
        ("kind", u64),  # services.request_kind code
        ("name", Name),  # swap: the controller to activate
        ("blend_ticks", u64),  # swap: blend length, u64::MAX = the driver's default
        ("payload_kg", f64),  # set-payload: kg
        ("force", u64),  # swap: 1 to skip the shadow gate
        ("deadline_ns", u64),  # CLOCK_MONOTONIC ns after which it must not be carried out
        ("timeout_ns", u64),  # how long the asker waits, ns
        ("category", u64),  # stop: 0, 1 or 2, u64::MAX = the configured one
    ]


class ControlResponse(_Sample):
    """The driver's answer to a :class:`ControlRequest`, with its whole status after it."""

    TYPE_NAME = "r4.ControlResponse.v2"
    _fields_ = [
        ("ok", u64),  # 1 when carried out, 0 when refused
        ("refusal", u64),  # services.refusal code
        ("kind", u64),  # the request kind this answers
        ("switch_tick", u64),  # swap: the tick the new controller took over
        ("torque_step_max_abs", f64),  # swap: max |τ_after − τ_before|, N·m
        ("torque_step", Joints),  # swap: τ_after − τ_before per joint, N·m
        ("message", u8 * CONTROL_MESSAGE_LEN),  # a sentence for people (UTF-8, zero padded)
        ("status", DriverStatus),  # the driver's status right after handling the request
    ]


#: Every mirrored type, by its Rust name.
MIRRORS: Dict[str, Type[_Sample]] = {
    t.__name__: t
    for t in (
        State,
        Reference,
        Command,
        Truth,
        ControllerEntry,
        SwapRecord,
        DriverStatus,
        LoggerStatus,
        TickRecord,
        TickLog,
        ParamEvent,
        ParamRequest,
        ParamResponse,
        ControlRequest,
        ControlResponse,
    )
}

#: The constants as ``r4 schema --json`` lists them.
CONSTANTS: Dict[str, object] = {
    "N_JOINTS": N_JOINTS,
    "N_DOF": N_DOF,
    "MAX_ESTIMATES": MAX_ESTIMATES,
    "MAX_CONTROLLERS": MAX_CONTROLLERS,
    "NAME_LEN": NAME_LEN,
    "TICKS_PER_LOG": TICKS_PER_LOG,
    "LOG_COMMANDS": LOG_COMMANDS,
    "driver_flags": {
        "HOLD": driver_flags.HOLD,
        "LOCKSTEP": driver_flags.LOCKSTEP,
        "BLENDING": driver_flags.BLENDING,
        "DRIVER_TORQUE_PREV": driver_flags.DRIVER_TORQUE_PREV,
    },
    "command_flags": {
        "ACTIVE": command_flags.ACTIVE,
        "REFERENCE_HELD": command_flags.REFERENCE_HELD,
    },
    "gripper": {"NONE": gripper.NONE, "PICK": gripper.PICK, "PLACE": gripper.PLACE},
    "segment": {"APPROACH": segment.APPROACH, "HOLD": segment.HOLD},
}


def element_type_name(t) -> str:
    """The schema's name of a field's element type: ``u8``, ``u64``, ``f64`` or a mirror's
    class name."""
    if t is u64:
        return "u64"
    if t is f64:
        return "f64"
    if t is u8:
        return "u8"
    return t.__name__


def layout(t: Type[ctypes.Structure]) -> List[Tuple[str, int, int, str, Optional[int]]]:
    """Each field of ``t`` as (name, offset, size, element type, array length or None)."""
    out = []
    for field, ftype in t._fields_:
        desc = getattr(t, field)
        if issubclass(ftype, ctypes.Array):
            elem, n = ftype._type_, ftype._length_
        else:
            elem, n = ftype, None
        out.append((field, desc.offset, desc.size, element_type_name(elem), n))
    return out
