//! Fixed-size samples exchanged on the bus.
//!
//! Every type is `#[repr(C)]`, made only of 8-byte fields (or arrays of bytes whose length is a
//! multiple of 8), so it has no padding: the compile-time assertions at the bottom check the size
//! against the sum of the fields. Every sample carries the driver's tick `k` and time `t_k`.
//!
//! The type names carry a version (`r4.State.v1`): iceoryx2 compares name, size and alignment
//! when a process opens a service, so a process built with another layout is refused.
//! Bump the version whenever a field changes.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// Number of actuated joints (motors) of R4.
pub const N_JOINTS: usize = 4;
/// Number of Cartesian degrees of freedom of the travelling plate.
pub const N_DOF: usize = 3;
/// Room for a controller's on-line estimates in a [`Command`] (θ̂ of the adaptive laws).
pub const MAX_ESTIMATES: usize = 12;
/// Most controllers the driver tracks at once.
pub const MAX_CONTROLLERS: usize = 8;
/// Bytes of a controller name (UTF-8, zero padded).
pub const NAME_LEN: usize = 32;

/// A short UTF-8 name, zero padded, fixed size so it can travel in a sample.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
pub struct Name(pub [u8; NAME_LEN]);

impl Name {
    /// The empty name: "no controller".
    pub const NONE: Name = Name([0; NAME_LEN]);

    /// Builds a name; `None` when `s` is empty, longer than [`NAME_LEN`] bytes or contains NUL.
    pub fn new(s: &str) -> Option<Name> {
        let b = s.as_bytes();
        if b.is_empty() || b.len() > NAME_LEN || b.contains(&0) {
            return None;
        }
        let mut n = [0u8; NAME_LEN];
        n[..b.len()].copy_from_slice(b);
        Some(Name(n))
    }

    pub fn is_none(&self) -> bool {
        self.0[0] == 0
    }

    /// The name as text (lossy for invalid UTF-8 received from a foreign process).
    pub fn as_str(&self) -> &str {
        let len = self.0.iter().position(|&c| c == 0).unwrap_or(NAME_LEN);
        std::str::from_utf8(&self.0[..len]).unwrap_or("<invalid utf-8>")
    }
}

impl std::fmt::Debug for Name {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl Name {
    /// The name as one side of a switch in a sentence: the empty name is the driver's hold.
    pub fn or_hold(&self) -> &str {
        if self.is_none() {
            "hold"
        } else {
            self.as_str()
        }
    }
}

impl std::fmt::Display for Name {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.is_none() { "-" } else { self.as_str() })
    }
}

/// Bits of [`State::driver_flags`].
pub mod driver_flags {
    /// The driver applies its built-in damped hold, not a controller's command.
    pub const HOLD: u64 = 1 << 0;
    /// The driver runs in lockstep (it waits for the active controller every tick).
    pub const LOCKSTEP: u64 = 1 << 1;
    /// The driver is blending from an outgoing to the active controller.
    pub const BLENDING: u64 = 1 << 2;
    /// `torque_prev` was the driver's, not the controllers': the active controller's command
    /// for the previous tick missed its deadline and the driver repeated the torque before it,
    /// or it applied its hold (no controller active, or one that fell silent) or a blend out of
    /// the hold.
    pub const DRIVER_TORQUE_PREV: u64 = 1 << 3;
}

/// State(k): what the driver measured at t_k, published at the start of tick k.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.State.v1"))]
pub struct State {
    pub tick: u64,
    /// Driver time t_k = k·Δt, seconds.
    pub t: f64,
    /// Measured joint positions (encoder), rad.
    pub q: [f64; N_JOINTS],
    /// Joint velocities estimated by the driver from the encoder, rad/s.
    pub q_dot: [f64; N_JOINTS],
    /// Plate position from forward kinematics of `q`, m.
    pub x: [f64; N_DOF],
    /// Plate velocity H·q̇, m/s.
    pub x_dot: [f64; N_DOF],
    /// Torque applied over the previous interval [t_{k-1}, t_k), N·m.
    pub torque_prev: [f64; N_JOINTS],
    /// The controller whose Command(k) the driver will apply ([`Name::NONE`]: hold).
    pub active: Name,
    /// Tick at which `active` took over.
    pub active_since: u64,
    /// A controller the driver will activate at `switch_tick` ([`Name::NONE`]: no swap pending).
    /// It tells the candidate to get onto the critical path (poll) before its first active tick.
    pub next_active: Name,
    pub switch_tick: u64,
    /// [`driver_flags`] bits.
    pub driver_flags: u64,
    /// Identifies this run of the driver, so a peer can tell a restarted driver.
    pub driver_epoch: u64,
}

/// What a [`Reference`] sample marks for the gripper at its tick.
pub mod gripper {
    pub const NONE: u64 = 0;
    /// Close the gripper: the payload is attached from this tick on.
    pub const PICK: u64 = 1;
    /// Open the gripper: the payload is released from this tick on.
    pub const PLACE: u64 = 2;
}

/// Segment codes of [`Reference::segment`] besides the moves 1..=4 of a cycle.
pub mod segment {
    /// The slow approach from the measured position to the cycle's start point.
    pub const APPROACH: u64 = 0;
    /// Holding the last point after the plan ended (or while no plan runs).
    pub const HOLD: u64 = 99;
}

/// Reference(k): the desired motion at t_k, published ahead of time by the trajectory generator.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.Reference.v1"))]
pub struct Reference {
    pub tick: u64,
    pub t: f64,
    /// Desired plate position, velocity and acceleration.
    pub x_d: [f64; N_DOF],
    pub x_dot_d: [f64; N_DOF],
    pub x_ddot_d: [f64; N_DOF],
    /// The same in joint space: q_d = IK(x_d), q̇_d = J_m ẋ_d, q̈_d = J_m ẍ_d + J̇_m ẋ_d.
    pub q_d: [f64; N_JOINTS],
    pub q_dot_d: [f64; N_JOINTS],
    pub q_ddot_d: [f64; N_JOINTS],
    /// [`segment`] code, or the move 1..=4 within a cycle.
    pub segment: u64,
    /// Cycle index from 0 (0 during the approach).
    pub cycle: u64,
    /// [`gripper`] event at this tick.
    pub gripper: u64,
    /// Identifies the plan (changes when a trajectory generator restarts and re-plans).
    pub plan_epoch: u64,
    /// Last tick of the plan; the reference holds its final point afterwards.
    pub plan_end_tick: u64,
}

/// Bits of [`Command::flags`].
pub mod command_flags {
    /// The controller believed itself active when it computed this command.
    pub const ACTIVE: u64 = 1 << 0;
    /// No reference was available for this tick: the controller held its last reference point.
    pub const REFERENCE_HELD: u64 = 1 << 1;
}

/// Command(k): one controller's torque for the interval [t_k, t_k+1).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.Command.v1"))]
pub struct Command {
    pub tick: u64,
    /// t_k of the State this command answers.
    pub t: f64,
    /// Motor torques, N·m.
    pub torque: [f64; N_JOINTS],
    /// The controller instance that computed it.
    pub controller: Name,
    /// The controller's on-line estimates θ̂ (first `n_estimates` entries are valid).
    pub estimates: [f64; MAX_ESTIMATES],
    pub n_estimates: u64,
    /// [`command_flags`] bits.
    pub flags: u64,
    /// Time the controller spent computing, ns (0 where it is not measured).
    pub compute_ns: u64,
    /// [`gripper`] action for this tick, forwarded from Reference(k); the driver acts on the
    /// active controller's only.
    pub gripper: u64,
}

impl Command {
    /// Whether its controller found no Reference(k) in time and computed it on its last point
    /// held ([`command_flags::REFERENCE_HELD`]): it followed no reference the driver can
    /// compare with.
    pub fn on_held_reference(&self) -> bool {
        self.flags & command_flags::REFERENCE_HELD != 0
    }
}

/// Simulation truth, published by a simulated driver only: what no real sensor gives.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.Truth.v1"))]
pub struct Truth {
    pub tick: u64,
    pub t: f64,
    /// True plate position and velocity.
    pub x: [f64; N_DOF],
    pub x_dot: [f64; N_DOF],
    /// True joint positions (before quantisation).
    pub q: [f64; N_JOINTS],
    /// True moving mass M_tot (plate, half forearms, payload if attached), kg.
    pub m_tot: f64,
    /// True I_tot, kg·m².
    pub i_tot: f64,
    /// Payload currently carried, kg.
    pub payload: f64,
}

/// Health of one controller as the driver sees it.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
pub struct ControllerEntry {
    pub name: Name,
    /// [`controller_state`] code.
    pub state: u64,
    /// Valid commands received on time in a row.
    pub consecutive_valid: u64,
    /// Tick of the newest valid command.
    pub last_tick: u64,
    /// Commands of this controller rejected so far.
    pub rejected: u64,
    /// Why the newest rejected command was rejected ([`reject_reason`] code).
    pub last_reject: u64,
}

/// Codes of [`ControllerEntry::last_reject`].
pub mod reject_reason {
    pub const NONE: u64 = 0;
    /// For a tick already finished (and too old to count for a standby controller's health).
    pub const STALE: u64 = 1;
    /// For a tick that has not started.
    pub const FUTURE: u64 = 2;
    /// NaN or infinity in the torque.
    pub const NOT_FINITE: u64 = 3;
    /// A second command for the same tick.
    pub const DUPLICATE: u64 = 4;
    /// Empty or invalid name, or no room for another controller.
    pub const UNKNOWN: u64 = 5;

    pub fn label(code: u64) -> &'static str {
        match code {
            NONE => "-",
            STALE => "stale tick",
            FUTURE => "future tick",
            NOT_FINITE => "not finite",
            DUPLICATE => "duplicate",
            UNKNOWN => "unknown controller",
            _ => "unknown",
        }
    }
}

/// Codes of [`ControllerEntry::state`].
pub mod controller_state {
    pub const STANDBY: u64 = 0;
    pub const ACTIVE: u64 = 1;
    /// Not heard from within the driver's liveness window, or its process died.
    pub const LOST: u64 = 2;

    pub fn label(code: u64) -> &'static str {
        match code {
            STANDBY => "standby",
            ACTIVE => "active",
            LOST => "lost",
            _ => "unknown",
        }
    }
}

/// Codes of [`DriverStatus::mode`].
pub mod driver_mode {
    pub const LOCKSTEP: u64 = 0;
    pub const REALTIME: u64 = 1;

    pub fn label(code: u64) -> &'static str {
        match code {
            LOCKSTEP => "lockstep",
            REALTIME => "realtime",
            _ => "unknown",
        }
    }
}

/// Codes of [`DriverStatus::backend`].
pub mod backend {
    pub const SIM: u64 = 0;
    pub const ETHERCAT: u64 = 1;

    pub fn label(code: u64) -> &'static str {
        match code {
            SIM => "sim",
            ETHERCAT => "ethercat",
            _ => "unknown",
        }
    }
}

/// Codes of [`DriverStatus::fault_kind`].
pub mod fault_kind {
    pub const NONE: u64 = 0;
    /// The working counter came back short (a slave and those after it are gone).
    pub const WORKING_COUNTER: u64 = 1;
    /// Process-data frames stopped coming back.
    pub const LOST_FRAMES: u64 = 2;
    /// A drive reports a fault (code = its 0x603F).
    pub const DRIVE_FAULT: u64 = 3;
    /// A drive left Operation Enabled by itself (code = its statusword).
    pub const DRIVE_DISABLED: u64 = 4;
    /// A slave left OP (code = AL state).
    pub const AL_STATE: u64 = 5;
    /// The simulated robot left its workspace.
    pub const LEFT_WORKSPACE: u64 = 16;
    pub const OTHER: u64 = 17;

    pub fn label(code: u64) -> &'static str {
        match code {
            NONE => "none",
            WORKING_COUNTER => "working counter short (link down)",
            LOST_FRAMES => "frames lost",
            DRIVE_FAULT => "drive fault",
            DRIVE_DISABLED => "drive disabled itself",
            AL_STATE => "slave left OP",
            LEFT_WORKSPACE => "left the workspace",
            _ => "other",
        }
    }

    /// One sentence naming a fault: where on the bus, and its code (the one text of a fault,
    /// for the driver's log, `r4 status` and `PlantError`'s message).
    pub fn describe(kind: u64, slave: u64, code: u64) -> String {
        match kind {
            LEFT_WORKSPACE => "the simulated plate left its workspace".into(),
            WORKING_COUNTER => format!(
                "slave {slave} and those after it stopped answering (link down? working counter {code})"
            ),
            LOST_FRAMES => format!("process-data frames stopped coming back ({code} in a row)"),
            DRIVE_FAULT => format!("drive at slave {slave} is in fault: error code {code:#06x}"),
            DRIVE_DISABLED => format!(
                "drive at slave {slave} left Operation Enabled by itself (statusword {code:#06x})"
            ),
            AL_STATE => format!("slave {slave} left OP (AL state {:#04x})", code & 0xFF),
            _ => "a robot fault".into(),
        }
    }
}

/// Codes of [`DriverStatus::fallback`].
pub mod fallback {
    /// A controller's commands are applied.
    pub const NONE: u64 = 0;
    /// No controller was ever active: holding.
    pub const IDLE_HOLD: u64 = 1;
    /// The active controller missed too many deadlines: holding.
    pub const MISSED_DEADLINES: u64 = 2;
    /// The active controller's process died: holding.
    pub const CONTROLLER_DIED: u64 = 3;
    /// The robot faulted (the simulated plate left its workspace; a drive's fault): holding
    /// until the driver restarts.
    pub const FAULT: u64 = 4;
    /// The active controller's commands were rejected (not finite) too many ticks in a row:
    /// holding until an operator swaps.
    pub const REJECTED_COMMANDS: u64 = 5;
    /// A switch out of the hold (forced past the gate) that the guard rolled back: holding
    /// until an operator swaps again.
    pub const ROLLED_BACK: u64 = 6;
    /// The safety supervisor stopped the robot (see [`DriverStatus::safety_state`]): no
    /// controller's torque is applied until `r4 reset`.
    pub const SAFETY_STOP: u64 = 7;

    pub fn label(code: u64) -> &'static str {
        match code {
            SAFETY_STOP => "safety stop",
            REJECTED_COMMANDS => "hold (commands rejected)",
            ROLLED_BACK => "hold (swap rolled back)",
            NONE => "none",
            IDLE_HOLD => "hold (no controller)",
            MISSED_DEADLINES => "hold (missed deadlines)",
            CONTROLLER_DIED => "hold (controller died)",
            FAULT => "hold (robot fault)",
            _ => "unknown",
        }
    }
}

/// Codes of [`DriverStatus::safety_state`]: the safety supervisor's latched state.
pub mod safety_state {
    pub const OK: u64 = 0;
    /// A category 1 stop in its controlled phase (the damped hold), torque off after it.
    pub const STOPPING: u64 = 1;
    /// Stopped: the damped hold (category 2) or no torque (0, and 1 after its controlled phase).
    pub const STOPPED: u64 = 2;

    pub fn label(code: u64) -> &'static str {
        match code {
            OK => "ok",
            STOPPING => "stopping",
            STOPPED => "stopped",
            _ => "unknown",
        }
    }
}

/// Codes of [`DriverStatus::safety_kind`]: what the safety supervisor stopped for.
pub mod safety_kind {
    pub const NONE: u64 = 0;
    /// A joint's position (plus its braking distance) beyond its limit.
    pub const JOINT_POSITION: u64 = 1;
    /// A joint's speed beyond its limit.
    pub const JOINT_SPEED: u64 = 2;
    /// The measured plate (plus its braking distance) outside the workspace.
    pub const WORKSPACE: u64 = 3;
    /// The tracking error |x_d − x| beyond its bound while a controller's torque was applied.
    pub const TRACKING: u64 = 4;
    /// A reference point outside the workspace.
    pub const REFERENCE: u64 = 5;
    /// An operator's stop (`r4 stop`, Foxglove, the Python client, Zenoh).
    pub const OPERATOR: u64 = 6;
    /// The drives' emergency-stop input.
    pub const ESTOP: u64 = 7;

    /// The name `r4 status --json` and `r4 run --json` give it.
    pub fn label(code: u64) -> &'static str {
        match code {
            NONE => "none",
            JOINT_POSITION => "joint_position",
            JOINT_SPEED => "joint_speed",
            WORKSPACE => "workspace",
            TRACKING => "tracking",
            REFERENCE => "reference",
            OPERATOR => "operator",
            ESTOP => "estop",
            _ => "unknown",
        }
    }

    /// One sentence naming a stop's cause (`joint` is `u64::MAX` when none): the one text of a
    /// stop, for the driver's log, `r4 status`, `r4 run` and the monitor. A `Display` value, so
    /// the driver's loop can write it into a fixed buffer without allocating.
    pub fn describe(kind: u64, joint: u64, value: f64, limit: f64) -> Describe {
        Describe {
            kind,
            joint,
            value,
            limit,
        }
    }

    /// The workspace's coordinates a [`WORKSPACE`] or [`REFERENCE`] stop names in its `joint`.
    pub const AXIS_RADIUS: u64 = 0;
    pub const AXIS_HEIGHT: u64 = 2;

    fn axis(code: u64) -> &'static str {
        if code == AXIS_HEIGHT {
            "height z"
        } else {
            "radius"
        }
    }

    /// See [`describe`].
    #[derive(Clone, Copy, Debug)]
    pub struct Describe {
        kind: u64,
        joint: u64,
        value: f64,
        limit: f64,
    }

    impl std::fmt::Display for Describe {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            let (j, value, limit) = (self.joint.wrapping_add(1), self.value, self.limit);
            match self.kind {
                JOINT_POSITION => write!(
                    f,
                    "joint {j} would reach {value:.3} rad while braking, beyond its limit \
                     {limit:.3} rad"
                ),
                JOINT_SPEED => write!(
                    f,
                    "joint {j} at {value:.2} rad/s, beyond its limit ±{limit:.2} rad/s"
                ),
                WORKSPACE => write!(
                    f,
                    "the plate's {} would reach {value:.4} m while braking, beyond the \
                     workspace's {limit:.4} m",
                    axis(self.joint)
                ),
                TRACKING => write!(
                    f,
                    "tracking error {:.1} mm, beyond {:.1} mm",
                    value * 1e3,
                    limit * 1e3
                ),
                REFERENCE => write!(
                    f,
                    "a reference point's {} at {value:.4} m, beyond the workspace's {limit:.4} m",
                    axis(self.joint)
                ),
                OPERATOR => f.write_str("stopped by an operator"),
                ESTOP => f.write_str("the emergency-stop input was pressed"),
                _ => f.write_str("no stop"),
            }
        }
    }
}

/// Codes of [`SafetyEvent::event`].
pub mod safety_event {
    /// The supervisor latched a stop.
    pub const STOP: u64 = 1;
    /// An operator cleared the stop (`r4 reset`).
    pub const RESET: u64 = 2;

    pub fn label(code: u64) -> &'static str {
        match code {
            STOP => "stop",
            RESET => "reset",
            _ => "unknown",
        }
    }
}

/// Bytes of [`SafetyEvent::text`].
pub const SAFETY_TEXT_LEN: usize = 128;

/// A safety stop or its reset, as a log records it (`/NS/events`, beside the gain changes).
/// Never on the bus: the logger makes it from the driver's [`DriverStatus`] (its `safety_*`
/// fields), so the fields are the status's and `r4 status`'s.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyEvent {
    /// A stop: the tick it was found at; a reset: the tick of the driver's first status
    /// after it (the driver carries a reset out between ticks and reports it at once). Its
    /// time t_k, s.
    pub tick: u64,
    pub t: f64,
    /// [`safety_event`] code.
    pub event: u64,
    /// A stop's cause: [`safety_kind`] code, and its name (`joint_speed`: readable without
    /// the code table). A reset keeps the cause of the stop it cleared.
    pub kind: u64,
    pub kind_name: Name,
    /// The joint, 1-based, for a joint's position or speed; 0 otherwise (as `r4 status --json`
    /// gives it, where it is null).
    pub joint: u64,
    /// The figure and its limit (NaN when the kind has none).
    pub value: f64,
    pub limit: f64,
    /// The IEC 60204-1 stop category applied.
    pub category: u64,
    /// Stops since the driver started, this one included.
    pub stops: u64,
    pub driver_epoch: u64,
    /// The stop's cause in the words of `r4 status` (UTF-8, zero padded).
    pub text: [u8; SAFETY_TEXT_LEN],
}

impl Default for SafetyEvent {
    fn default() -> Self {
        SafetyEvent {
            tick: 0,
            t: 0.0,
            event: 0,
            kind: safety_kind::NONE,
            kind_name: Name::NONE,
            joint: 0,
            value: 0.0,
            limit: 0.0,
            category: 0,
            stops: 0,
            driver_epoch: 0,
            text: [0; SAFETY_TEXT_LEN],
        }
    }
}

impl SafetyEvent {
    /// The event `event` at `tick` (of period `dt`, s) of the newest stop `s` reports.
    pub fn of(event: u64, tick: u64, dt: f64, s: &DriverStatus) -> SafetyEvent {
        use safety_kind as k;
        let names_joint = matches!(s.safety_kind, k::JOINT_POSITION | k::JOINT_SPEED);
        let mut e = SafetyEvent {
            tick,
            t: tick as f64 * dt,
            event,
            kind: s.safety_kind,
            kind_name: Name::new(k::label(s.safety_kind)).unwrap_or(Name::NONE),
            joint: if names_joint && s.safety_joint != u64::MAX {
                s.safety_joint + 1
            } else {
                0
            },
            value: s.safety_value,
            limit: s.safety_limit,
            category: s.safety_category,
            stops: s.safety_stops,
            driver_epoch: s.driver_epoch,
            ..Default::default()
        };
        let text = k::describe(
            s.safety_kind,
            s.safety_joint,
            s.safety_value,
            s.safety_limit,
        );
        let text = text.to_string();
        let mut n = text.len().min(SAFETY_TEXT_LEN);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        e.text[..n].copy_from_slice(&text.as_bytes()[..n]);
        e
    }

    pub fn text(&self) -> &str {
        let n = self
            .text
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(SAFETY_TEXT_LEN);
        std::str::from_utf8(&self.text[..n]).unwrap_or("<invalid utf-8>")
    }
}

/// Codes of [`SwapRecord::outcome`].
pub mod swap_outcome {
    pub const NONE: u64 = 0;
    /// The candidate took over (through the shadow gate, or forced past it).
    pub const SWITCHED: u64 = 1;
    /// The shadow gate refused the candidate: nothing changed.
    pub const REFUSED: u64 = 2;
    /// The candidate took over, and the guard switched back to the previous controller.
    pub const ROLLED_BACK: u64 = 3;

    pub fn label(code: u64) -> &'static str {
        match code {
            SWITCHED => "switched",
            REFUSED => "refused",
            ROLLED_BACK => "rolled_back",
            _ => "none",
        }
    }
}

/// Codes of [`SwapRecord::reason`]: what the gate or the guard measured against its bound.
pub mod swap_reason {
    pub const NONE: u64 = 0;
    /// The candidate's standby commands differ from the applied torque by more than the bound
    /// (figure in N·m, on `joint`).
    pub const SHADOW_DIFF: u64 = 1;
    /// The candidate's standby commands saturated within the gate's window (figure: ticks).
    pub const SHADOW_SATURATED: u64 = 2;
    /// Commands of the candidate were rejected within the gate's window (figure: how many).
    pub const SHADOW_REJECTED: u64 = 3;
    /// After the switch: tracking error |x_d − x| over the bound (figure in m).
    pub const TRACKING_ERROR: u64 = 4;
    /// After the switch: a torque rate |Γ(k) − Γ(k−1)|/Δt over the bound (figure in N·m/s,
    /// `joint`).
    pub const TORQUE_RATE: u64 = 5;
    /// After the switch: more missed deadlines than the bound (figure: ticks).
    pub const DEADLINE_MISSES: u64 = 6;
    /// Switched without the gate (`--force`).
    pub const FORCED: u64 = 7;
    /// No standby command of the candidate could be compared within the gate's window.
    pub const SHADOW_UNSEEN: u64 = 8;
    /// At the switch tick of a scheduled swap the candidate had too few valid commands in a
    /// row (figure: how many; bound: how many are needed).
    pub const NOT_HEALTHY: u64 = 9;
    /// At the switch tick of a scheduled swap the candidate was taken as lost.
    pub const LOST: u64 = 10;

    pub fn label(code: u64) -> &'static str {
        match code {
            NONE => "",
            SHADOW_DIFF => "differs from the applied torque",
            SHADOW_SATURATED => "saturated in standby",
            SHADOW_REJECTED => "had commands rejected",
            TRACKING_ERROR => "tracking error",
            TORQUE_RATE => "torque rate",
            DEADLINE_MISSES => "missed deadlines",
            FORCED => "forced past the shadow gate",
            SHADOW_UNSEEN => "sent no standby command to compare",
            NOT_HEALTHY => "not healthy",
            LOST => "lost: its commands stopped reaching the driver",
            _ => "unknown",
        }
    }
}

/// The newest swap decisions [`DriverStatus::swaps`] keeps.
pub const SWAP_RECORDS: usize = 8;

/// One swap decision of the driver: switched, refused by the shadow gate, or switched and then
/// rolled back by the guard.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
pub struct SwapRecord {
    /// The switch tick, or the tick the gate refused at.
    pub tick: u64,
    pub from: Name,
    pub to: Name,
    /// [`swap_outcome`] code.
    pub outcome: u64,
    /// [`swap_reason`] code.
    pub reason: u64,
    /// The figure behind the reason and its bound, in the reason's unit.
    pub figure: f64,
    pub bound: f64,
    /// The joint of a torque figure, 1 to 4 (0: none).
    pub joint: u64,
    /// The shadow gate's figures: the largest |candidate − applied| over its window, N·m, on
    /// `shadow_joint`, and the ticks compared (0: not gated, e.g. out of the hold or forced).
    pub shadow_max_diff_nm: f64,
    pub shadow_joint: u64,
    pub shadow_ticks: u64,
    /// The tick the guard switched back at (0: not rolled back).
    pub rollback_tick: u64,
}

impl SwapRecord {
    /// Why a swap was refused or rolled back, with its figure and bound.
    pub fn reason_text(&self) -> String {
        let r = self;
        use swap_reason as w;
        let label = w::label(r.reason);
        match r.reason {
            w::SHADOW_DIFF => format!(
                "{} {label} by {:.1} N·m on joint {} (bound {:.1})",
                r.to, r.figure, r.joint, r.bound
            ),
            w::TORQUE_RATE => format!(
                "{label} {:.0} N·m/s on joint {} > {:.0} N·m/s",
                r.figure, r.joint, r.bound
            ),
            w::TRACKING_ERROR => {
                format!("{label} {:.1} mm > {:.1} mm", r.figure * 1e3, r.bound * 1e3)
            }
            w::DEADLINE_MISSES => format!("{:.0} {label} > {:.0}", r.figure, r.bound),
            w::SHADOW_SATURATED | w::SHADOW_REJECTED => {
                format!("{} {label}: {:.0} commands in the window", r.to, r.figure)
            }
            w::NOT_HEALTHY => format!(
                "{} {label}: {:.0} valid commands in a row, {:.0} needed",
                r.to, r.figure, r.bound
            ),
            w::LOST => format!("{} {label}", r.to),
            _ => label.to_string(),
        }
    }

    /// `last swap: …`, for the driver's journal, `r4 status` and `r4 swap`.
    pub fn sentence(&self) -> String {
        let r = self;
        use swap_outcome as o;
        let shadow = if r.shadow_ticks > 0 {
            format!(
                "; shadow gate: largest difference {:.1} N·m on joint {} over {} ticks",
                r.shadow_max_diff_nm, r.shadow_joint, r.shadow_ticks
            )
        } else {
            String::new()
        };
        match r.outcome {
            o::REFUSED => format!(
                "last swap: {} → {} refused at tick {}: {}",
                r.from.or_hold(),
                r.to.or_hold(),
                r.tick,
                r.reason_text()
            ),
            o::ROLLED_BACK => format!(
                "last swap: {} → {} at tick {}, rolled back at tick {}: {}{shadow}",
                r.from.or_hold(),
                r.to.or_hold(),
                r.tick,
                r.rollback_tick,
                r.reason_text()
            ),
            _ => format!(
                "last swap: {} → {} at tick {}{}{shadow}",
                r.from.or_hold(),
                r.to.or_hold(),
                r.tick,
                if r.reason == swap_reason::FORCED {
                    " (forced past the shadow gate)"
                } else {
                    ""
                }
            ),
        }
    }
}

/// DriverStatus: the driver's counters and its view of the controllers, published at a low rate.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.DriverStatus.v4"))]
pub struct DriverStatus {
    pub tick: u64,
    pub t: f64,
    /// [`driver_mode`] code.
    pub mode: u64,
    pub active: Name,
    /// [`fallback`] code.
    pub fallback: u64,
    pub missed_ticks: u64,
    pub rejected_commands: u64,
    pub saturated_commands: u64,
    /// Tick jitter (wake-up minus deadline) since the driver started, ns (real time only).
    pub jitter_p50_ns: u64,
    pub jitter_p99_ns: u64,
    pub jitter_p999_ns: u64,
    pub jitter_max_ns: u64,
    /// State(k) published → the active Command(k) received, since the driver started, ns.
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_p999_ns: u64,
    pub latency_max_ns: u64,
    /// Ticks the driver itself overran (its own deadline passed before it woke).
    pub overruns: u64,
    pub driver_epoch: u64,
    /// The latest completed swap: tick, outgoing and incoming controller, and the largest
    /// per-motor torque step |Γ(k) − Γ(k−1)| at the switch tick, N·m.
    pub last_swap_tick: u64,
    pub last_swap_from: Name,
    pub last_swap_to: Name,
    pub last_swap_step_nm: f64,
    /// Largest per-motor tick-to-tick torque change seen so far outside swaps, N·m.
    pub max_tracking_step_nm: f64,
    /// Ticks from the active controller's loss (death or missed deadlines) to the hold.
    pub last_loss_to_hold_ticks: u64,
    /// [`backend`] code: the robot the driver moves.
    pub backend: u64,
    /// Fieldbus counters since the driver started (zero for the simulator): slaves on the
    /// bus, process-data exchanges, exchanges with a short working counter or no answer,
    /// faults reported.
    pub bus_slaves: u64,
    pub bus_cycles: u64,
    pub bus_wkc_errors: u64,
    pub bus_faults: u64,
    /// The robot's fault (with `fallback` = FAULT): [`fault_kind`] code, the slave's position
    /// on the bus, and the kind's code (a drive's 0x603F, an AL status, a working counter).
    pub fault_kind: u64,
    pub fault_slave: u64,
    pub fault_code: u64,
    /// The tick whose torque the robot could not take (the fault's first tick).
    pub fault_tick: u64,
    /// The safety supervisor: [`safety_state`] code, and the latched stop's cause
    /// ([`safety_kind`] code, the joint (0-based) or for the workspace the coordinate
    /// ([`safety_kind::AXIS_RADIUS`], [`safety_kind::AXIS_HEIGHT`]) or `u64::MAX`, the figure
    /// and its limit, the tick it
    /// was found at, the IEC 60204-1 stop category applied); `safety_stops` counts every stop
    /// since the driver started. A cleared stop keeps its cause until the next one.
    pub safety_state: u64,
    pub safety_kind: u64,
    pub safety_joint: u64,
    pub safety_value: f64,
    pub safety_limit: f64,
    pub safety_tick: u64,
    pub safety_category: u64,
    pub safety_stops: u64,
    /// Swap decisions so far, of which refused by the shadow gate and rolled back by the guard;
    /// `swaps` keeps the newest [`SWAP_RECORDS`], oldest first.
    pub n_swaps: u64,
    pub swaps_refused: u64,
    pub rollbacks: u64,
    pub swaps: [SwapRecord; SWAP_RECORDS],
    pub n_controllers: u64,
    pub controllers: [ControllerEntry; MAX_CONTROLLERS],
}

/// LoggerStatus: what the logger has written and lost, published about 10 times a second so
/// `r4 status` and `r4 monitor` can show it. Counts are since the logger started.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.LoggerStatus.v1"))]
pub struct LoggerStatus {
    /// Newest State tick received (everything up to it will be in the file).
    pub tick: u64,
    /// t_k of `tick`, s.
    pub t: f64,
    /// First State tick the logger saw (it records from the moment it attaches).
    pub started_tick: u64,
    /// Messages handed to the MCAP writer, all topics.
    pub samples_written: u64,
    /// Samples lost on the way to the logger (tick gaps while its queue could have
    /// overflowed), per topic; commands are counted per controller and summed here.
    pub lost_state: u64,
    pub lost_reference: u64,
    pub lost_command: u64,
    pub lost_truth: u64,
    pub lost_driver_status: u64,
    /// Sum of the five above.
    pub lost_total: u64,
    /// Tick gaps that are not losses: the publisher did not send those ticks (a standby
    /// controller that only sends its newest command, a restarted peer).
    pub skipped: u64,
    /// Bytes of finished MCAP output so far (all files).
    pub bytes_written: u64,
    /// Index of the current file (0, then 1, 2, ... after each rotation).
    pub file_index: u64,
    /// FNV-1a 64 of the current file's name, so a watcher can tell files apart.
    pub file_name_hash: u64,
    /// Batches waiting for the writer thread (a growing backlog: the disk is too slow).
    pub writer_backlog: u64,
    /// Identifies this run of the logger.
    pub logger_epoch: u64,
}

/// Ticks in one [`TickLog`] sample.
pub const TICKS_PER_LOG: usize = 16;
/// Commands one [`TickLog`] sample holds: ten per tick on average, so eight controllers never
/// fill it in steady state (an early send would land on the tick's critical stretch). When
/// more reach the driver (a queue drained after a stall), the sample goes out early.
pub const LOG_COMMANDS: usize = 160;

/// One tick as the driver saw it: State(k) and the simulation's Truth(k) (when `has_truth` is 1).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
pub struct TickRecord {
    pub state: State,
    pub truth: Truth,
    pub has_truth: u64,
}

impl TickRecord {
    /// Truth(k), when the driver simulates its robot.
    pub fn truth(&self) -> Option<&Truth> {
        (self.has_truth != 0).then_some(&self.truth)
    }
}

/// Up to [`TICKS_PER_LOG`] consecutive ticks of the driver and every Command that reached it
/// meanwhile (valid or not, in arrival order, each with its own tick), for readers that want
/// every tick: the logger, `r4 run`'s recorder, monitors. They read this batched path, not
/// State and Command: every reader of a topic makes its publisher's data segment larger, and
/// iceoryx2 0.10 walks that whole segment when a reader leaves, inside the publisher's next
/// send. A reader of 16 384 ticks on State cost the driver 1.3 ms per detach; on this path the
/// same depth is 1 024 samples, sent at the end of a tick.
///
/// A command of tick k may come in the sample before the one holding State(k) (the sample went
/// out early, or while the driver waited): readers complete tick k when State(k+1) is there.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.TickLog.v1"))]
pub struct TickLog {
    /// Valid entries of `records`, in tick order.
    pub n: u64,
    /// Valid entries of `commands`.
    pub n_commands: u64,
    pub records: [TickRecord; TICKS_PER_LOG],
    pub commands: [Command; LOG_COMMANDS],
}

impl Default for TickLog {
    fn default() -> Self {
        TickLog {
            n: 0,
            n_commands: 0,
            records: [TickRecord::default(); TICKS_PER_LOG],
            commands: [Command::default(); LOG_COMMANDS],
        }
    }
}

impl TickLog {
    /// The valid records.
    pub fn records(&self) -> &[TickRecord] {
        &self.records[..(self.n as usize).min(TICKS_PER_LOG)]
    }

    /// The valid commands.
    pub fn commands(&self) -> &[Command] {
        &self.commands[..(self.n_commands as usize).min(LOG_COMMANDS)]
    }
}

// No padding anywhere: each size equals the sum of its fields.
const _: () = assert!(std::mem::size_of::<Name>() == NAME_LEN);
const _: () =
    assert!(std::mem::size_of::<State>() == 8 * (2 + 4 + 4 + 3 + 3 + 4 + 4) + 2 * NAME_LEN);
const _: () = assert!(std::mem::size_of::<Reference>() == 8 * (2 + 3 * 3 + 4 * 3 + 5));
const _: () = assert!(std::mem::size_of::<Command>() == 8 * (2 + 4 + MAX_ESTIMATES + 4) + NAME_LEN);
const _: () = assert!(std::mem::size_of::<Truth>() == 8 * (2 + 3 + 3 + 4 + 3));
const _: () = assert!(std::mem::size_of::<ControllerEntry>() == 8 * 5 + NAME_LEN);
const _: () = assert!(std::mem::size_of::<SwapRecord>() == 8 * 10 + 2 * NAME_LEN);
const _: () = assert!(
    std::mem::size_of::<DriverStatus>()
        == 8 * (2 + 1 + 1 + 3 + 9 + 2 + 4 + 9 + 8 + 3)
            + 3 * NAME_LEN
            + SWAP_RECORDS * std::mem::size_of::<SwapRecord>()
            + MAX_CONTROLLERS * (8 * 5 + NAME_LEN)
);
const _: () = assert!(std::mem::size_of::<LoggerStatus>() == 8 * 16);
const _: () = assert!(std::mem::size_of::<SafetyEvent>() == 8 * 10 + NAME_LEN + SAFETY_TEXT_LEN);
const _: () = assert!(
    std::mem::size_of::<TickRecord>()
        == std::mem::size_of::<State>() + std::mem::size_of::<Truth>() + 8
);
const _: () = assert!(
    std::mem::size_of::<TickLog>()
        == 16
            + TICKS_PER_LOG * std::mem::size_of::<TickRecord>()
            + LOG_COMMANDS * std::mem::size_of::<Command>()
);
