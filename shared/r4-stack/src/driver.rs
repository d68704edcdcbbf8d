//! The driver's logic, one tick at a time: `begin_tick` → State(k); `offer` each Command(k)
//! received; `finish_tick` applies the chosen torque for [t_k, t_k+1).

use r4_bus::{
    Command, ControllerEntry, DriverStatus, MAX_CONTROLLERS, Name, Reference, SWAP_RECORDS, State,
    SwapRecord, Truth, command_flags, controller_state, driver_flags, driver_mode, fallback,
    swap_outcome, swap_reason,
};
use r4_config::DriverSettings;
use r4_control::{ControlInput, Controller, Hold};
use r4_model::{Robot, Vector3, Vector4};
use r4_plant::{Hardware, PlantError};

use crate::supervisor::{Action, Kind, Limits, SafetyState, StopCategory, Supervisor, Violation};
use crate::swapcheck::{Guard, RefPoints, Shadow, Verdict};

/// How many ticks late a standby controller's command may be and still count for its health
/// (100 ms: a blocked process's wake-up on a loaded shared machine was seen to take tens of ms).
pub const STANDBY_LATE_TICKS: u64 = 1000;

/// A stop's braking ends, and its hold keeps the pose, once the plate is slower than this
/// (chosen: 5 mm/s, where the damping's force is under 2 N).
pub const BRAKED_M_S: f64 = 0.005;

/// Fixed settings of a driver.
#[derive(Clone, Copy, Debug)]
pub struct DriverOptions {
    pub robot: Robot,
    pub dt: f64,
    pub torque_limit_nm: f64,
    pub settings: DriverSettings,
    /// The safety supervisor's limits (robot.toml `[safety]`).
    pub safety: Limits,
    /// Act on the active controller's gripper actions (simulated gripper scenarios).
    pub gripper: bool,
    /// [`driver_mode`] code, reported in State and DriverStatus.
    pub mode: u64,
    /// Identifies this driver run in every State.
    pub epoch: u64,
}

/// What became of an offered command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Offer {
    Accepted,
    /// Accepted, and at least one torque was beyond the limit (it will be saturated).
    Saturated,
    /// For another tick than the current one.
    Stale,
    Future,
    /// NaN or infinity in the torque.
    NotFinite,
    /// Empty or invalid name, or no room for another controller.
    UnknownController,
    /// A second command of the same controller for this tick.
    Duplicate,
    /// A standby controller's command for a recent past tick: not applied, counts for health.
    Late,
}

impl Offer {
    pub fn accepted(self) -> bool {
        matches!(self, Offer::Accepted | Offer::Saturated)
    }

    /// The bus code of a rejection ([`r4_bus::reject_reason`]).
    pub fn reason(self) -> u64 {
        use r4_bus::reject_reason as r;
        match self {
            Offer::Accepted | Offer::Saturated | Offer::Late => r::NONE,
            Offer::Stale => r::STALE,
            Offer::Future => r::FUTURE,
            Offer::NotFinite => r::NOT_FINITE,
            Offer::UnknownController => r::UNKNOWN,
            Offer::Duplicate => r::DUPLICATE,
        }
    }
}

/// The rules a command must pass on its own, at driver tick `tick` (the driver adds those that
/// need its memory: a known sender, one command per tick, the standby lateness window). Also
/// applied by `r4-client` before it sends, so a user's bug is named where it happens.
pub fn judge(cmd: &Command, tick: u64, torque_limit_nm: f64) -> Offer {
    if names_a_controller(cmd) {
        judge_tick_and_torque(cmd, tick, torque_limit_nm)
    } else {
        Offer::UnknownController
    }
}

/// A non-empty UTF-8 sender name.
fn names_a_controller(cmd: &Command) -> bool {
    !cmd.controller.is_none() && std::str::from_utf8(&cmd.controller.0).is_ok()
}

/// [`judge`] once the sender's name is known to be valid ([`DriverCore::offer`] checks it
/// first, to find the sender's slot).
fn judge_tick_and_torque(cmd: &Command, tick: u64, torque_limit_nm: f64) -> Offer {
    if cmd.tick < tick {
        Offer::Stale
    } else if cmd.tick > tick {
        Offer::Future
    } else if !cmd.torque.iter().all(|t| t.is_finite()) {
        Offer::NotFinite
    } else if cmd.torque.iter().any(|t| t.abs() > torque_limit_nm) {
        Offer::Saturated
    } else {
        Offer::Accepted
    }
}

/// Why a swap request was refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SwapRefusal {
    UnknownController,
    /// Known, but taken as lost: it sent nothing for a while (lagging, stopped, or dead).
    Lost,
    NotHealthy {
        valid: u64,
        needed: u64,
    },
    AlreadyActive,
    /// The robot faulted (left its workspace): only a restart clears it.
    DriverFault,
    /// The safety supervisor stopped the robot: only `r4 reset` clears it.
    SafetyStop,
    /// The blend asked for is longer than [`r4_bus::Request::MAX_BLEND_TICKS`].
    BlendTooLong {
        ticks: u64,
    },
    /// The shadow gate: the candidate's standby commands against the applied torque
    /// ([`swap_reason`] code, the figure and its bound, the joint of a torque figure).
    ShadowGate {
        to: Name,
        reason: u64,
        figure: f64,
        bound: f64,
        joint: u64,
        window: u64,
    },
}

impl std::fmt::Display for SwapRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SwapRefusal::UnknownController => {
                f.write_str("unknown controller: no commands from it have reached the driver")
            }
            SwapRefusal::Lost => f.write_str(
                "lost: its commands stopped reaching the driver in time (lagging, stopped or \
                 dead); it is back in standby with its next command",
            ),
            SwapRefusal::NotHealthy { valid, needed } => {
                write!(
                    f,
                    "not healthy: {valid} consecutive valid commands, {needed} needed"
                )
            }
            SwapRefusal::AlreadyActive => f.write_str("already active"),
            SwapRefusal::DriverFault => f.write_str("the driver is in fault"),
            SwapRefusal::SafetyStop => f.write_str(
                "the safety supervisor stopped the robot: `r4 reset` first (r4 status says why)",
            ),
            SwapRefusal::BlendTooLong { ticks } => write!(
                f,
                "a blend of {ticks} ticks is too long: at most {} ticks",
                r4_bus::Request::MAX_BLEND_TICKS
            ),
            SwapRefusal::ShadowGate {
                to,
                reason,
                figure,
                bound,
                joint,
                window,
            } => {
                let why = swap_reason::label(*reason);
                match *reason {
                    swap_reason::SHADOW_DIFF => write!(
                        f,
                        "{to} {why} by {figure:.1} N·m on joint {joint} (bound {bound:.1}), \
                         over the last {window} ticks (--force skips the gate)"
                    ),
                    _ => write!(
                        f,
                        "{to} {why}: {figure} in the last {window} ticks (--force skips the gate)"
                    ),
                }
            }
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Slot {
    name: Name,
    consecutive_valid: u64,
    last_tick: u64,
    rejected: u64,
    last_reject: u64,
    seen: bool,
    lost: bool,
    /// The tick it was taken as lost at: its commands for earlier ticks (a dead process's,
    /// still queued) do not bring it back.
    lost_at: u64,
    /// Registered upfront: a lockstep driver waits for it every tick.
    expected: bool,
    /// Command received for the current tick.
    cmd: Option<Command>,
    /// A command for the current tick came and was rejected (not finite): the controller's
    /// answer for this tick, as a valid one would be. The tick's fallback is counted as a
    /// rejection, not a missed deadline, and a lockstep driver goes on (issue 27: it waited its
    /// whole timeout for a command it had already rejected). A second command for the same
    /// tick is a duplicate, valid or not: the first one decides, so which of the two came
    /// before the driver moved on never decides a lockstep trace.
    rejected_now: bool,
}

impl Slot {
    /// Has it answered tick k (a valid command or a rejected one), or is it taken as lost?
    fn answered(&self) -> bool {
        self.cmd.is_some() || self.rejected_now || self.lost
    }
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    slot: usize,
    at_tick: u64,
    blend_ticks: u64,
    /// How the shadow gate stands for it.
    gate: Gate,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Gate {
    /// Passed when asked for (an operator's request), with these figures (`None`: there was
    /// no active controller to compare with).
    Passed(Option<Verdict>),
    /// To be judged at the switch tick (a scheduled swap).
    AtSwitch,
    /// Skipped: `--force`.
    Forced,
    /// The guard switching back: no gate, no guard.
    Rollback,
    /// The driver resuming, out of its missed-deadline hold, the controller that was active:
    /// not a swap (no gate, no guard, no record).
    Resume,
}

#[derive(Clone, Copy, Debug)]
struct Blend {
    /// The outgoing controller's slot; `None`: blending out of the built-in hold.
    from: Option<usize>,
    start: u64,
    ticks: u64,
}

/// A scheduled event (from a scenario or the command line).
#[derive(Clone, Debug)]
pub enum Scheduled {
    Swap {
        tick: u64,
        to: Name,
        blend_ticks: Option<u64>,
        /// Skip the shadow gate.
        force: bool,
    },
    Payload {
        tick: u64,
        kg: f64,
    },
}

impl Scheduled {
    fn tick(&self) -> u64 {
        match self {
            Scheduled::Swap { tick, .. } | Scheduled::Payload { tick, .. } => *tick,
        }
    }
}

/// The driver's state machine. Generic over the robot so a real drive can replace the simulator.
pub struct DriverCore<H: Hardware> {
    hw: H,
    o: DriverOptions,
    tick: u64,
    alpha: f64,
    q_prev: Vector4<f64>,
    q_dot: Vector4<f64>,
    x: Vector3<f64>,
    state: State,
    slots: [Slot; MAX_CONTROLLERS],
    active: Option<usize>,
    active_since: u64,
    pending: Option<Pending>,
    blend: Option<Blend>,
    hold: Hold,
    holding: bool,
    fallback: u64,
    /// The controller to resume once healthy after a missed-deadline hold.
    resume: Option<usize>,
    consecutive_missed: u64,
    loss_tick: Option<u64>,
    torque_prev: Vector4<f64>,
    /// `torque_prev` was the driver's (a repeat or its hold), not the controllers'.
    torque_prev_by_driver: bool,
    /// Ticks the torque before `torque_prev` was repeated for in a row (misses of the active
    /// controller): the guard's torque rate spreads the next change over them.
    repeats: u64,
    /// Missed ticks: the active controller's, and the driver's own overruns.
    missed: u64,
    /// Ticks the active controller's command did not come in time (what the guard counts).
    active_missed: u64,
    blend_fallbacks: u64,
    rejected: u64,
    saturated: u64,
    fault: Option<PlantError>,
    fault_tick: u64,
    schedule: Vec<Scheduled>,
    next_event: usize,
    status: DriverStatus,
    /// Ticks at which a swap or a hold transition happened (excluded from tracking steps).
    transition_until: u64,
    /// The shadow gate's window of applied and standby torques.
    shadow: Shadow,
    /// Reference points by tick, for the guard's tracking error.
    refs: RefPoints,
    /// The controller being watched after a switch.
    guard: Option<Guard>,
    /// The safety supervisor: every tick, after the command checks, before the write.
    supervisor: Supervisor,
    /// The stop's hold: the driver's hold with the stop's damping and the full torque.
    brake: Hold,
    /// The hardware's emergency-stop input, as last read.
    estop: bool,
    /// The tick after the last one whose active command followed a held reference.
    reference_held_until: u64,
    /// A stop's hold is braking (damping only, its pose following the robot) until the plate
    /// is at rest; then it holds that pose.
    braking: bool,
}

impl<H: Hardware> DriverCore<H> {
    pub fn new(hw: H, o: DriverOptions, mut schedule: Vec<Scheduled>) -> DriverCore<H> {
        let fc = o.settings.velocity_filter_hz;
        let alpha = if fc > 0.0 {
            1.0 - (-std::f64::consts::TAU * fc * o.dt).exp()
        } else {
            1.0
        };
        schedule.sort_by_key(|e| e.tick());
        let hold = Hold::new(o.robot, o.settings.hold);
        DriverCore {
            hw,
            o,
            tick: 0,
            alpha,
            q_prev: Vector4::zeros(),
            q_dot: Vector4::zeros(),
            x: Vector3::new(0.0, 0.0, -0.55),
            state: State::default(),
            slots: [Slot::default(); MAX_CONTROLLERS],
            active: None,
            active_since: 0,
            pending: None,
            blend: None,
            hold,
            holding: true,
            fallback: fallback::IDLE_HOLD,
            resume: None,
            consecutive_missed: 0,
            loss_tick: None,
            torque_prev: Vector4::zeros(),
            torque_prev_by_driver: true,
            repeats: 0,
            missed: 0,
            active_missed: 0,
            blend_fallbacks: 0,
            rejected: 0,
            saturated: 0,
            fault: None,
            fault_tick: 0,
            schedule,
            next_event: 0,
            status: DriverStatus {
                mode: o.mode,
                driver_epoch: o.epoch,
                ..Default::default()
            },
            transition_until: 0,
            shadow: Shadow::new(o.settings.swap_gate.window_ticks),
            refs: RefPoints::new(),
            guard: None,
            supervisor: Supervisor::new(o.safety),
            brake: Hold::new(
                o.robot,
                r4_control::HoldParams {
                    kd: o.safety.stop_damping_n_s_m,
                    torque_limit_nm: o.torque_limit_nm,
                    ..o.settings.hold
                },
            ),
            estop: false,
            reference_held_until: 0,
            braking: false,
        }
    }

    pub fn hardware(&self) -> &H {
        &self.hw
    }

    pub fn hardware_mut(&mut self) -> &mut H {
        &mut self.hw
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn options(&self) -> &DriverOptions {
        &self.o
    }

    fn slot_of(&self, name: &Name) -> Option<usize> {
        self.slots.iter().position(|s| s.seen && s.name == *name)
    }

    fn slot_or_register(&mut self, name: &Name) -> Option<usize> {
        if let Some(i) = self.slot_of(name) {
            return Some(i);
        }
        // Reuse a lost slot before giving up.
        let free = self.slots.iter().position(|s| !s.seen).or_else(|| {
            self.slots
                .iter()
                .enumerate()
                .position(|(i, s)| s.lost && Some(i) != self.active)
        })?;
        self.slots[free] = Slot {
            name: *name,
            seen: true,
            ..Default::default()
        };
        Some(free)
    }

    /// Makes a controller known before it has sent anything. A lockstep driver waits for the
    /// Command(k) of every controller registered this way (see [`DriverCore::has_needed`]), so
    /// that standby controllers see every tick and the run stays deterministic.
    pub fn register(&mut self, name: Name) -> bool {
        if name.is_none() {
            return false;
        }
        match self.slot_or_register(&name) {
            Some(i) => {
                self.slots[i].expected = true;
                true
            }
            None => false,
        }
    }

    /// Makes `name` active from tick 0 (before the first `begin_tick`), as a lockstep run or
    /// the in-process simulation does.
    pub fn activate_at_start(&mut self, name: Name) -> bool {
        if self.tick != 0 || !self.register(name) {
            return false;
        }
        self.active = self.slot_of(&name);
        self.active_since = 0;
        self.holding = false;
        self.fallback = fallback::NONE;
        true
    }

    /// Has every controller a lockstep driver waits for delivered Command(k)? Those are the
    /// active one, the outgoing one while blending, the candidate of a pending swap, and every
    /// registered one that is not lost.
    pub fn has_needed(&self) -> bool {
        let ok = |i: Option<usize>| i.is_none_or(|i| self.slots[i].answered());
        ok(self.active)
            && ok(self.blend.and_then(|b| b.from))
            && ok(self.pending.map(|p| p.slot))
            && (self.o.mode != driver_mode::LOCKSTEP
                || self.slots.iter().all(|s| !s.expected || s.answered()))
    }

    /// Does a lockstep driver wait for this controller's Command(k)?
    pub fn is_needed(&self, name: &Name) -> bool {
        let Some(i) = self.slot_of(name) else {
            return false;
        };
        let s = &self.slots[i];
        !s.lost
            && (s.expected
                || self.active == Some(i)
                || self.blend.is_some_and(|b| b.from == Some(i))
                || self.pending.is_some_and(|p| p.slot == i))
    }

    /// Counts ticks the driver itself could not run on time (real time overruns).
    pub fn add_missed(&mut self, n: u64) {
        self.missed += n;
    }

    /// Has a (not lost) controller of this name delivered Command(k)?
    pub fn has_command_from(&self, name: &Name) -> bool {
        self.slot_of(name)
            .is_some_and(|i| self.slots[i].cmd.is_some())
    }

    /// Is the active controller's Command(k) here?
    pub fn active_has_command(&self) -> bool {
        self.active.is_some_and(|i| self.slots[i].cmd.is_some())
    }

    /// The [`fallback`] code now (as in the status), without building the whole status.
    pub fn fallback(&self) -> u64 {
        if self.holding {
            self.fallback.max(fallback::IDLE_HOLD)
        } else {
            fallback::NONE
        }
    }

    pub fn active_name(&self) -> Name {
        self.active.map_or(Name::NONE, |i| self.slots[i].name)
    }

    pub fn is_holding(&self) -> bool {
        self.holding
    }

    pub fn fault(&self) -> Option<&PlantError> {
        self.fault.as_ref()
    }

    /// Asks for a swap to `name` at the next tick boundary after the lead time, through the
    /// shadow gate unless `force`. Returns the tick at which it will switch; a refusal by the
    /// gate is also recorded in the status's swap records.
    pub fn request_swap(
        &mut self,
        name: &Name,
        blend_ticks: Option<u64>,
        force: bool,
    ) -> Result<u64, SwapRefusal> {
        if let Some(ticks) = blend_ticks.filter(|&t| t > r4_bus::Request::MAX_BLEND_TICKS) {
            return Err(SwapRefusal::BlendTooLong { ticks });
        }
        self.check_swap(name, true)?;
        let slot = self.slot_of(name).ok_or(SwapRefusal::UnknownController)?;
        if let Some(p) = self.pending.filter(|p| p.slot == slot) {
            // Asking again does not postpone the switch.
            return Ok(p.at_tick);
        }
        let gate = if force {
            Gate::Forced
        } else {
            Gate::Passed(self.gate(slot)?)
        };
        let at_tick = self.tick + self.o.settings.swap_lead_ticks.max(1);
        self.pending = Some(Pending {
            slot,
            at_tick,
            blend_ticks: blend_ticks.unwrap_or(self.o.settings.default_blend_ticks),
            gate,
        });
        Ok(at_tick)
    }

    /// The shadow gate for slot `slot` now: its figures, or the refusal, recorded. Out of the
    /// hold there is no controller's torque to compare with (`Ok(None)`), but a candidate that
    /// saturated or had commands rejected in the window is refused all the same.
    fn gate(&mut self, slot: usize) -> Result<Option<Verdict>, SwapRefusal> {
        let g = self.o.settings.swap_gate;
        let v = self.shadow.verdict(slot, self.tick);
        let (reason, figure, bound, joint) = if v.rejected > 0 {
            (swap_reason::SHADOW_REJECTED, v.rejected as f64, 0.0, 0)
        } else if v.saturated > 0 {
            (swap_reason::SHADOW_SATURATED, v.saturated as f64, 0.0, 0)
        } else if self.active.is_none() {
            return Ok(None);
        } else if v.ticks == 0 {
            (swap_reason::SHADOW_UNSEEN, 0.0, 0.0, 0)
        } else if v.max_diff_nm > g.max_torque_diff_nm {
            let bound = g.max_torque_diff_nm;
            (swap_reason::SHADOW_DIFF, v.max_diff_nm, bound, v.joint)
        } else {
            return Ok(Some(v));
        };
        let to = self.slots[slot].name;
        self.record(SwapRecord {
            tick: self.tick,
            from: self.active_name(),
            to,
            outcome: swap_outcome::REFUSED,
            reason,
            figure,
            bound,
            joint,
            shadow_max_diff_nm: v.max_diff_nm,
            shadow_joint: v.joint,
            shadow_ticks: v.ticks,
            rollback_tick: 0,
        });
        Err(SwapRefusal::ShadowGate {
            to,
            reason,
            figure,
            bound,
            joint,
            window: self.shadow.window(),
        })
    }

    /// Adds a swap decision to the status (the newest [`SWAP_RECORDS`] are kept).
    fn record(&mut self, r: SwapRecord) {
        let s = &mut self.status;
        let n = (s.n_swaps as usize).min(SWAP_RECORDS);
        if n == SWAP_RECORDS {
            s.swaps.copy_within(1.., 0);
            s.swaps[SWAP_RECORDS - 1] = r;
        } else {
            s.swaps[n] = r;
        }
        s.n_swaps += 1;
        if r.outcome == swap_outcome::REFUSED {
            s.swaps_refused += 1;
        }
    }

    /// The reference point of `tick` (the driver's trajectory input, for the guard): fed with
    /// every Reference received.
    pub fn offer_reference(&mut self, r: &Reference) {
        self.refs.insert(r.tick, r.x_d);
    }

    /// Would a swap to `name` be accepted now? (`health`: also require it healthy now.)
    fn check_swap(&self, name: &Name, health: bool) -> Result<(), SwapRefusal> {
        if self.fault.is_some() {
            return Err(SwapRefusal::DriverFault);
        }
        if self.supervisor.state() != SafetyState::Ok {
            return Err(SwapRefusal::SafetyStop);
        }
        let Some(i) = self.slot_of(name) else {
            return Err(SwapRefusal::UnknownController);
        };
        if self.slots[i].lost {
            return Err(SwapRefusal::Lost);
        }
        if self.active == Some(i) {
            return Err(SwapRefusal::AlreadyActive);
        }
        if health && !self.healthy(i) {
            let needed = self.o.settings.min_healthy_ticks;
            let valid = if self.recent(i) {
                self.slots[i].consecutive_valid
            } else {
                0
            };
            return Err(SwapRefusal::NotHealthy { valid, needed });
        }
        Ok(())
    }

    /// Has slot i sent a command for a tick within the standby lateness window?
    fn recent(&self, i: usize) -> bool {
        let s = &self.slots[i];
        s.consecutive_valid > 0 && s.last_tick + STANDBY_LATE_TICKS >= self.tick
    }

    /// Enough valid commands in a row, the newest recent.
    fn healthy(&self, i: usize) -> bool {
        self.recent(i) && self.slots[i].consecutive_valid >= self.o.settings.min_healthy_ticks
    }

    /// Enters the built-in hold now (operator request).
    pub fn request_hold(&mut self) {
        if !self.holding {
            self.enter_hold(fallback::IDLE_HOLD);
        }
    }

    /// Sets the simulated payload.
    pub fn set_payload(&mut self, kg: f64) -> Result<(), PlantError> {
        self.hw.set_payload(kg)
    }

    /// The active controller's process is gone (dead-node detection): hold from the next tick.
    pub fn controller_died(&mut self, name: &Name) {
        let Some(i) = self.slot_of(name) else { return };
        self.slots[i].lost = true;
        self.slots[i].lost_at = self.tick;
        self.slots[i].consecutive_valid = 0;
        if self.active == Some(i) {
            self.loss_tick.get_or_insert(self.tick);
            self.enter_hold(fallback::CONTROLLER_DIED);
        }
        if self.resume == Some(i) {
            // Died after missing deadlines: the hold now waits for an operator.
            self.resume = None;
            self.fallback = fallback::CONTROLLER_DIED;
        }
        if self.pending.is_some_and(|p| p.slot == i) {
            self.pending = None;
        }
        if self.blend.is_some_and(|b| b.from == Some(i)) {
            self.blend = None;
        }
    }

    fn enter_hold(&mut self, why: u64) {
        self.resume = if why == fallback::MISSED_DEADLINES {
            self.active
        } else {
            None
        };
        self.active = None;
        self.blend = None;
        self.holding = true;
        self.fallback = why;
        self.transition_until = self.tick + 1;
        let input = ControlInput {
            state: &self.state,
            reference: &Reference::default(),
        };
        self.hold.activate(&input, &self.torque_prev);
        if let Some(t) = self.loss_tick.take() {
            self.status.last_loss_to_hold_ticks = self.tick.saturating_sub(t);
        }
    }

    fn run_schedule(&mut self) {
        while let Some(ev) = self.schedule.get(self.next_event) {
            let lead = self.o.settings.swap_lead_ticks.max(1);
            let due = match ev {
                // A scheduled swap is announced `lead` ticks ahead so the candidate gets ready.
                Scheduled::Swap { tick, .. } => tick.saturating_sub(lead),
                Scheduled::Payload { tick, .. } => *tick,
            };
            if due > self.tick {
                break;
            }
            match ev.clone() {
                Scheduled::Swap {
                    tick,
                    to,
                    blend_ticks,
                    force,
                } => {
                    // Judged when it happens: the candidate may still be warming up now.
                    if self.check_swap(&to, false).is_ok()
                        && let Some(slot) = self.slot_of(&to)
                    {
                        let blend_ticks =
                            blend_ticks.unwrap_or(self.o.settings.default_blend_ticks);
                        self.pending = Some(Pending {
                            slot,
                            at_tick: tick.max(self.tick),
                            blend_ticks,
                            gate: if force { Gate::Forced } else { Gate::AtSwitch },
                        });
                    }
                }
                Scheduled::Payload { kg, .. } => {
                    let _ = self.hw.set_payload(kg);
                }
            }
            self.next_event += 1;
        }
    }

    fn switch_if_due(&mut self) {
        // A hold entered because the active controller missed deadlines (not because it died)
        // ends by itself once that controller is healthy again: announced, then blended in.
        if self.holding
            && self.fallback == fallback::MISSED_DEADLINES
            && self.pending.is_none()
            && self.fault.is_none()
            && let Some(i) = self
                .resume
                .filter(|&i| !self.slots[i].lost && self.healthy(i))
        {
            let at_tick = self.tick + self.o.settings.swap_lead_ticks.max(1);
            self.pending = Some(Pending {
                slot: i,
                at_tick,
                blend_ticks: self.o.settings.default_blend_ticks,
                gate: Gate::Resume,
            });
        }
        let Some(p) = self.pending else { return };
        if p.at_tick > self.tick {
            return;
        }
        self.pending = None;
        if self.supervisor.state() != SafetyState::Ok {
            return; // nothing switches in while stopped (the stop dropped it already)
        }
        if self.slots[p.slot].lost || !self.healthy(p.slot) || self.fault.is_some() {
            if p.gate == Gate::Rollback && self.fault.is_none() {
                // the previous controller is gone too: the hold takes over
                self.enter_hold(fallback::IDLE_HOLD);
            }
            if matches!(p.gate, Gate::AtSwitch | Gate::Forced | Gate::Passed(_))
                && self.fault.is_none()
            {
                // A swap someone asked for that cannot happen at its tick is a decision too:
                // recorded with its reason, as the gate's refusals are.
                self.refuse_at_switch(p.slot);
            }
            return;
        }
        let verdict = match p.gate {
            Gate::AtSwitch => match self.gate(p.slot) {
                Ok(v) => v,
                Err(_) => return, // refused and recorded
            },
            Gate::Passed(v) => v,
            Gate::Forced | Gate::Rollback | Gate::Resume => None,
        };
        self.switch(p, verdict);
    }

    /// Records why slot `slot`'s swap could not happen at its switch tick: lost, or too few
    /// valid commands in a row.
    fn refuse_at_switch(&mut self, slot: usize) {
        let s = &self.slots[slot];
        let needed = self.o.settings.min_healthy_ticks;
        let (reason, figure) = if s.lost {
            (swap_reason::LOST, 0.0)
        } else {
            let valid = if self.recent(slot) {
                s.consecutive_valid
            } else {
                0
            };
            (swap_reason::NOT_HEALTHY, valid as f64)
        };
        self.record(SwapRecord {
            tick: self.tick,
            from: self.active_name(),
            to: s.name,
            outcome: swap_outcome::REFUSED,
            reason,
            figure,
            bound: needed as f64,
            ..Default::default()
        });
    }

    /// Switches to `p`'s controller now (the gate passed, or was skipped): records it and,
    /// unless it is a rollback, watches the new controller.
    fn switch(&mut self, p: Pending, verdict: Option<Verdict>) {
        let slot = &self.slots[p.slot];
        let from = self.active;
        if !matches!(p.gate, Gate::Rollback | Gate::Resume) {
            let v = verdict.unwrap_or_default();
            let r = SwapRecord {
                tick: self.tick,
                from: self.active_name(),
                to: slot.name,
                outcome: swap_outcome::SWITCHED,
                reason: if p.gate == Gate::Forced {
                    swap_reason::FORCED
                } else {
                    swap_reason::NONE
                },
                shadow_max_diff_nm: v.max_diff_nm,
                shadow_joint: v.joint,
                shadow_ticks: v.ticks,
                ..Default::default()
            };
            self.record(r);
            // Watched when it replaces a controller (which keeps computing in standby to switch
            // back to), and when forced out of the hold, past the gate it could not have passed
            // there (a trip returns to the hold). The first activation and a resume are the
            // driver's own missed-deadline rule's and the operator's.
            let w = self.o.settings.swap_guard;
            let watched = from.is_some() || p.gate == Gate::Forced;
            self.guard = (watched && w.window_ticks > 0).then(|| Guard {
                slot: p.slot,
                previous: from,
                blend_ticks: p.blend_ticks,
                until: self.tick + w.window_ticks,
                missed_at_switch: self.active_missed,
            });
        }
        let slot = &self.slots[p.slot];
        self.status.last_swap_tick = self.tick;
        self.status.last_swap_from = from.map_or(Name::NONE, |i| self.slots[i].name);
        self.status.last_swap_to = slot.name;
        self.active = Some(p.slot);
        self.active_since = self.tick;
        self.holding = false;
        self.fallback = fallback::NONE;
        self.consecutive_missed = 0;
        // Out of a controller or out of the hold alike: blend from what was applied.
        self.blend = (p.blend_ticks > 0).then_some(Blend {
            from,
            start: self.tick,
            ticks: p.blend_ticks,
        });
        self.transition_until = self.tick + 1 + self.blend.map_or(0, |b| b.ticks);
    }

    /// Starts tick k: scheduled events, a due swap, then the robot is sampled. Returns State(k).
    pub fn begin_tick(&mut self) -> State {
        self.run_schedule();
        self.switch_if_due();
        for s in self.slots.iter_mut() {
            s.cmd = None;
            s.rejected_now = false;
        }
        let q = self.hw.read();
        self.estop = self.hw.estop_pressed();
        if self.estop {
            self.stop_for(Kind::Estop, None);
        }
        if self.tick == 0 {
            self.q_prev = q;
            if let Some(t) = self.hw.truth() {
                self.x = Vector3::from(t.x);
            }
        }
        let q_dot_raw = (q - self.q_prev) / self.o.dt;
        self.q_dot += (q_dot_raw - self.q_dot) * self.alpha;
        self.q_prev = q;
        if let Ok(x) = self.o.robot.fk(&q, &self.x) {
            self.x = x;
        }
        let x_dot = match self.o.robot.jm(&q, &self.x) {
            Ok(jm) => Robot::h(&jm) * self.q_dot,
            Err(_) => Vector3::zeros(),
        };
        let mut flags = 0;
        if self.holding {
            flags |= driver_flags::HOLD;
        }
        if self.o.mode == driver_mode::LOCKSTEP {
            flags |= driver_flags::LOCKSTEP;
        }
        if self.blend.is_some() {
            flags |= driver_flags::BLENDING;
        }
        if self.torque_prev_by_driver {
            flags |= driver_flags::DRIVER_TORQUE_PREV;
        }
        let (next_active, switch_tick) = match self.pending {
            Some(p) => (self.slots[p.slot].name, p.at_tick),
            None => (Name::NONE, 0),
        };
        self.state = State {
            tick: self.tick,
            t: self.tick as f64 * self.o.dt,
            q: q.into(),
            q_dot: self.q_dot.into(),
            x: self.x.into(),
            x_dot: x_dot.into(),
            torque_prev: self.torque_prev.into(),
            active: self.active_name(),
            active_since: self.active_since,
            next_active,
            switch_tick,
            driver_flags: flags,
            driver_epoch: self.o.epoch,
        };
        self.state
    }

    /// The State of the current tick (as returned by `begin_tick`).
    pub fn state(&self) -> &State {
        &self.state
    }

    pub fn truth(&self) -> Option<Truth> {
        self.hw.truth()
    }

    /// Offers a received command. Never trusts it: wrong tick, non-finite values and unknown
    /// names are rejected and counted; over-limit torques are accepted and saturated later.
    pub fn offer(&mut self, cmd: &Command) -> Offer {
        let slot = if names_a_controller(cmd) {
            self.slot_or_register(&cmd.controller)
        } else {
            None
        };
        let Some(i) = slot else {
            self.rejected += 1;
            return Offer::UnknownController;
        };
        let is_active = Some(i) == self.active;
        let verdict = if cmd.tick < self.tick
            && cmd.tick + STANDBY_LATE_TICKS >= self.tick
            && !is_active
            && cmd.torque.iter().all(|t| t.is_finite())
        {
            // A standby controller (off the critical path, it only blocks) may answer after the
            // driver moved on: not applied, but an unbroken run of ticks proves it healthy,
            // and the shadow gate compares it with what was applied at its tick. Most of a
            // standby controller's commands come so: one taken as lost is back with them.
            self.reattach(i, cmd.tick);
            self.credit(i, cmd.tick);
            if !cmd.on_held_reference() {
                let limit = self.o.torque_limit_nm;
                self.shadow.standby(i, cmd.tick, &cmd.torque, limit);
            }
            return Offer::Late;
        } else {
            match judge_tick_and_torque(cmd, self.tick, self.o.torque_limit_nm) {
                v if v.accepted()
                    && (self.slots[i].cmd.is_some() || self.slots[i].rejected_now) =>
                {
                    Offer::Duplicate
                }
                v => v,
            }
        };
        self.reattach(i, cmd.tick);
        let s = &mut self.slots[i];
        if verdict.accepted() {
            s.cmd = Some(*cmd);
            self.credit(i, cmd.tick);
        } else {
            s.rejected += 1;
            s.last_reject = verdict.reason();
            s.consecutive_valid = 0;
            s.rejected_now |= cmd.tick == self.tick;
            self.rejected += 1;
            self.shadow.rejected(i, self.tick);
        }
        verdict
    }

    /// A lost controller heard from again (restarted, or silent for a while) re-attaches in
    /// standby, with a command for a tick from its loss on.
    fn reattach(&mut self, i: usize, tick: u64) {
        let s = &mut self.slots[i];
        if s.lost && tick >= s.lost_at {
            s.lost = false;
            s.consecutive_valid = 0;
        }
    }

    /// Counts a valid command for health: the ticks covered without a break. A standby
    /// controller that woke late sends only its newest command, so a gap up to the standby
    /// lateness window keeps the run unbroken; a longer one starts it again.
    fn credit(&mut self, i: usize, tick: u64) {
        let s = &mut self.slots[i];
        if s.consecutive_valid > 0 && tick > s.last_tick && tick - s.last_tick <= STANDBY_LATE_TICKS
        {
            s.consecutive_valid += tick - s.last_tick;
        } else if !(s.consecutive_valid > 0 && tick <= s.last_tick) {
            s.consecutive_valid = 1;
        }
        s.last_tick = s.last_tick.max(tick);
    }

    /// While blending in at tick k, the outgoing controller's Command(k), when it came.
    fn outgoing_command(&self, k: u64) -> Option<Command> {
        let b = self.blend.filter(|b| k < b.start + b.ticks)?;
        self.slots[b.from?].cmd
    }

    /// Ticks of a blend that applied the outgoing controller's command because the incoming
    /// one's was late (see [`DriverCore::finish_tick`]).
    pub fn blend_fallbacks(&self) -> u64 {
        self.blend_fallbacks
    }

    /// Ends tick k: picks the torque (active command, blend, repeat, or hold), saturates it,
    /// applies it to the robot for [t_k, t_k+1), and advances. Returns the applied torque.
    pub fn finish_tick(&mut self) -> Result<[f64; 4], PlantError> {
        let k = self.tick;
        let (gamma, gripper, by_controllers) = self.pick_torque(k);
        let repeated = !by_controllers && !self.holding && self.consecutive_missed > 0;
        let lim = self.o.torque_limit_nm;
        let gamma = gamma.map(|t| t.clamp(-lim, lim));
        let (gamma, by_controllers) = self.supervise(k, gamma, by_controllers);
        self.shadow_tick(k, &gamma, by_controllers);
        self.watch(k, &gamma);
        let step = (gamma - self.torque_prev).amax();
        if k == self.status.last_swap_tick && !self.status.last_swap_to.is_none() {
            self.status.last_swap_step_nm = step;
        } else if k >= self.transition_until && k > 0 && !self.holding {
            self.status.max_tracking_step_nm = self.status.max_tracking_step_nm.max(step);
        }
        if self.o.gripper && !self.holding {
            self.hw.gripper(gripper);
        }
        let result = if self.supervisor.action() == Action::TorqueOff {
            self.hw.torque_off()
        } else {
            self.hw.write(&gamma)
        };
        self.torque_prev = gamma;
        self.torque_prev_by_driver = !by_controllers;
        self.repeats = if repeated { self.repeats + 1 } else { 0 };
        self.tick += 1;
        if let Err(e) = &result
            && self.fault.is_none()
        {
            self.fault = Some(e.clone());
            self.fault_tick = k;
            self.enter_hold(fallback::FAULT);
        }
        result.map(|_| gamma.into())
    }

    /// The safety supervisor's turn at tick k, after the command checks and saturation and
    /// before the write: what it lets through of `gamma` (the controllers' torque, the hold's,
    /// or none), and whether that is still the controllers'. The reference is judged while a
    /// controller is active (its Reference(k) is what it followed; in lockstep it is always
    /// there, so the stop's tick does not depend on timing); the tracking error too, on ticks
    /// of the controllers' own torque (not a repeat) settled after the last transition (in
    /// real time the generator's re-plan after a hold reaches the driver late).
    fn supervise(
        &mut self,
        k: u64,
        gamma: Vector4<f64>,
        by_controllers: bool,
    ) -> (Vector4<f64>, bool) {
        let followed = self.active.and_then(|_| self.refs.get(k));
        // A controller that found no Reference(k) in time held its last point (the command
        // says so): it followed no reference the driver could compare with, and the plan's
        // next points come as a jump for it; judged again a settling time after.
        let held = self
            .active
            .and_then(|a| self.slots[a].cmd)
            .is_some_and(|c| c.on_held_reference());
        if held {
            self.reference_held_until = k + 1;
        }
        let since = self.transition_until.max(self.reference_held_until);
        let track = by_controllers && k >= since + self.o.safety.tracking_settle_ticks;
        let was_ok = self.supervisor.state() == SafetyState::Ok;
        let action = self.supervisor.tick(&self.state, followed.as_ref(), track);
        if was_ok && self.supervisor.state() != SafetyState::Ok {
            self.safety_stopped();
        }
        match action {
            Action::Pass => (gamma, by_controllers),
            Action::Hold => {
                let input = ControlInput {
                    state: &self.state,
                    reference: &Reference::default(),
                };
                if self.braking {
                    // Brake by damping alone, the pose where the robot is: a stop does not
                    // pull the robot back to where it was found. At rest, that pose is held.
                    self.brake.activate(&input, &self.torque_prev);
                    self.braking = Vector3::from(self.state.x_dot).norm() > BRAKED_M_S;
                }
                (
                    self.brake
                        .update(&input)
                        .unwrap_or_else(|_| Vector4::zeros()),
                    false,
                )
            }
            Action::TorqueOff => (Vector4::zeros(), false),
        }
    }

    /// A stop latched: no controller is active from now on, nothing switches in, and the
    /// driver's hold (or no torque) takes over until `reset_safety`.
    fn safety_stopped(&mut self) {
        self.pending = None;
        self.guard = None;
        let input = ControlInput {
            state: &self.state,
            reference: &Reference::default(),
        };
        self.brake.activate(&input, &self.torque_prev);
        self.braking = true;
        if !self.holding || self.fallback != fallback::FAULT {
            self.enter_hold(fallback::SAFETY_STOP);
        }
        self.resume = None;
    }

    /// An operator's stop (`r4 stop`), of `category` (the configured one when None); from
    /// the tick in progress on. While stopped, a more severe category escalates the stop.
    pub fn request_stop(&mut self, category: Option<StopCategory>) {
        self.stop_for(Kind::Operator, category);
    }

    /// The hardware's emergency-stop input was found pressed.
    fn stop_for(&mut self, kind: Kind, category: Option<StopCategory>) {
        let was_ok = self.supervisor.state() == SafetyState::Ok;
        self.supervisor.request_stop(kind, category, self.tick);
        if was_ok {
            self.safety_stopped();
        }
    }

    /// Clears a safety stop (`r4 reset`), refused with the cause that persists. The driver
    /// then holds the current pose until a controller is activated again (make before
    /// break: through the swap's gate and blend, out of the hold).
    pub fn reset_safety(&mut self) -> Result<(), Violation> {
        if self.supervisor.state() == SafetyState::Ok {
            return Ok(());
        }
        self.supervisor.reset(&self.state, self.estop)?;
        if self.fault.is_none() {
            self.enter_hold(fallback::IDLE_HOLD);
        }
        Ok(())
    }

    /// The safety supervisor's latched state.
    pub fn safety(&self) -> SafetyState {
        self.supervisor.state()
    }

    /// The safety supervisor (its state, the newest stop's cause and category, the count).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// The torque of tick k before saturation, the gripper action, and whether the torque is
    /// the controllers' own: the active one's Command(k), blended with the outgoing one's or
    /// standing in for it; not a repeat of the last torque, nor the hold's, nor blended with it.
    fn pick_torque(&mut self, k: u64) -> (Vector4<f64>, u64, bool) {
        let mut gamma = self.torque_prev;
        let mut gripper = r4_bus::gripper::NONE;
        let mut by_controllers = false;
        if let Some(a) = self.active {
            match self.slots[a].cmd {
                Some(c) => {
                    self.consecutive_missed = 0;
                    gamma = Vector4::from(c.torque);
                    gripper = c.gripper;
                    by_controllers = true;
                    if c.torque.iter().any(|t| t.abs() > self.o.torque_limit_nm) {
                        self.saturated += 1;
                    }
                    if let Some(b) = self.blend {
                        let outgoing = match b.from {
                            Some(f) => self.slots[f].cmd.map(|c| Vector4::from(c.torque)),
                            None => self.hold_torque(),
                        };
                        match outgoing {
                            Some(out) if k < b.start + b.ticks => {
                                let alpha = (k - b.start + 1) as f64 / (b.ticks + 1) as f64;
                                gamma = out * (1.0 - alpha) + gamma * alpha;
                                by_controllers = b.from.is_some();
                            }
                            _ => self.blend = None,
                        }
                    }
                }
                None if let Some(c) = self.outgoing_command(k) => {
                    // Make before break, tick by tick: while blending in, a tick whose incoming
                    // command is late applies the outgoing controller's (healthy a moment ago,
                    // computed from this tick's State). A valid command, not a miss; the late
                    // one is rejected as stale when it comes and resets its sender's health.
                    gamma = Vector4::from(c.torque);
                    gripper = c.gripper;
                    by_controllers = true;
                    self.consecutive_missed = 0;
                    self.blend_fallbacks += 1;
                }
                None => {
                    // Missed, or rejected (counted as a rejection, not a miss): repeat the last
                    // torque (zero-order hold of the actuator set-point) for a few ticks, then
                    // the damped hold, with the reason.
                    let rejected = self.slots[a].rejected_now;
                    if !rejected {
                        self.missed += 1;
                        self.active_missed += 1;
                    }
                    self.consecutive_missed += 1;
                    self.loss_tick.get_or_insert(k);
                    if self.consecutive_missed >= self.o.settings.missed_ticks_to_hold {
                        self.enter_hold(if rejected {
                            fallback::REJECTED_COMMANDS
                        } else {
                            fallback::MISSED_DEADLINES
                        });
                    }
                }
            }
        }
        if self.active.is_some_and(|a| self.slots[a].cmd.is_some()) {
            self.loss_tick = None;
        }
        if self.holding {
            gamma = self.hold_torque().unwrap_or_else(Vector4::zeros);
            by_controllers = false;
        }
        (gamma, gripper, by_controllers)
    }

    /// The damped hold's torque for the current State.
    fn hold_torque(&mut self) -> Option<Vector4<f64>> {
        let input = ControlInput {
            state: &self.state,
            reference: &Reference::default(),
        };
        self.hold.update(&input).ok()
    }

    /// The shadow gate's record of tick k: the torque applied when it was the controllers' (a
    /// candidate is compared with what a controller did, not with the driver's hold or a
    /// repeated torque), and each standby controller's command for k (the active one's is what
    /// was applied, or blended into it; saturation counts either way) unless it was computed
    /// on a held reference: that one followed nothing the applied torque followed.
    fn shadow_tick(&mut self, k: u64, gamma: &Vector4<f64>, by_controllers: bool) {
        if by_controllers {
            let applied: [f64; 4] = (*gamma).into();
            self.shadow.applied(k, &applied);
        }
        let limit = self.o.torque_limit_nm;
        for i in 0..MAX_CONTROLLERS {
            if Some(i) != self.active
                && let Some(c) = self.slots[i].cmd
                && !c.on_held_reference()
            {
                self.shadow.standby(i, k, &c.torque, limit);
            }
        }
    }

    /// The guard, at tick k whose torque is `gamma`: the new controller's tracking error,
    /// torque step and missed deadlines against their bounds; the first crossed switches back
    /// to the previous controller (or the hold) at the next tick.
    fn watch(&mut self, k: u64, gamma: &Vector4<f64>) {
        let Some(g) = self.guard else { return };
        if self.active != Some(g.slot) || k >= g.until {
            // the window passed, or the hold or another swap ended it
            self.guard = None;
            return;
        }
        let w = self.o.settings.swap_guard;
        let missed = self.active_missed - g.missed_at_switch;
        // After missed ticks the change since the last fresh torque spans them too.
        let d = gamma - self.torque_prev;
        let joint = d.iamax();
        let rate = d[joint].abs() / (self.o.dt * (self.repeats + 1) as f64);
        let error = self
            .refs
            .get(k)
            .map(|x_d| (Vector3::from(x_d) - self.x).norm());
        // Out of the hold, missed deadlines are the driver's own rule's (a hold it resumes
        // from by itself), not a reason to stay in the hold for good.
        let tripped = if missed > w.max_missed_ticks && g.previous.is_some() {
            let bound = w.max_missed_ticks as f64;
            Some((swap_reason::DEADLINE_MISSES, missed as f64, bound, 0))
        } else if rate > w.max_torque_rate_nm_s {
            let bound = w.max_torque_rate_nm_s;
            Some((swap_reason::TORQUE_RATE, rate, bound, joint as u64 + 1))
        } else {
            let bound = w.max_tracking_error_m;
            error
                .filter(|&e| e > bound)
                .map(|e| (swap_reason::TRACKING_ERROR, e, bound, 0))
        };
        if let Some((reason, figure, bound, joint)) = tripped {
            self.roll_back(k, g, reason, figure, bound, joint);
        }
    }

    /// The guard tripped at tick k: the previous controller (computing in standby all along)
    /// takes over again at k + 1, with the same blend, or the hold does after a switch out of
    /// it; the swap's record says why.
    fn roll_back(&mut self, k: u64, g: Guard, reason: u64, figure: f64, bound: f64, joint: u64) {
        self.guard = None;
        self.status.rollbacks += 1;
        let name = self.slots[g.slot].name;
        let n = (self.status.n_swaps as usize).min(SWAP_RECORDS);
        if let Some(r) = self.status.swaps[..n]
            .iter_mut()
            .rev()
            .find(|r| r.to == name && r.outcome == swap_outcome::SWITCHED)
        {
            r.outcome = swap_outcome::ROLLED_BACK;
            (r.reason, r.figure, r.bound, r.joint) = (reason, figure, bound, joint);
            r.rollback_tick = k + 1;
        }
        match g.previous {
            Some(slot) => {
                self.pending = Some(Pending {
                    slot,
                    at_tick: k + 1,
                    blend_ticks: g.blend_ticks,
                    gate: Gate::Rollback,
                });
            }
            None => self.enter_hold(fallback::ROLLED_BACK),
        }
    }

    /// Swap decisions and rollbacks so far (cheap: for the loop to see that one happened).
    pub fn status_counts(&self) -> (u64, u64) {
        (self.status.n_swaps, self.status.rollbacks)
    }

    /// The newest swap decision, if any.
    pub fn last_swap_record(&self) -> Option<SwapRecord> {
        let n = (self.status.n_swaps as usize).min(SWAP_RECORDS);
        n.checked_sub(1).map(|i| self.status.swaps[i])
    }

    /// The driver's counters and its view of the controllers.
    pub fn status(&self) -> DriverStatus {
        let mut s = self.status;
        s.tick = self.tick;
        s.t = self.tick as f64 * self.o.dt;
        s.active = self.active_name();
        s.fallback = if self.holding {
            self.fallback.max(fallback::IDLE_HOLD)
        } else {
            fallback::NONE
        };
        s.missed_ticks = self.missed;
        s.rejected_commands = self.rejected;
        s.saturated_commands = self.saturated;
        let mut n = 0;
        for (i, slot) in self.slots.iter().enumerate().filter(|(_, s)| s.seen) {
            s.controllers[n] = ControllerEntry {
                name: slot.name,
                state: if slot.lost {
                    controller_state::LOST
                } else if self.active == Some(i) {
                    controller_state::ACTIVE
                } else {
                    controller_state::STANDBY
                },
                consecutive_valid: slot.consecutive_valid,
                last_tick: slot.last_tick,
                rejected: slot.rejected,
                last_reject: slot.last_reject,
            };
            n += 1;
        }
        s.n_controllers = n as u64;
        if let Some(b) = self.hw.bus() {
            s.backend = r4_bus::backend::ETHERCAT;
            s.bus_slaves = b.slaves;
            s.bus_cycles = b.cycles;
            s.bus_wkc_errors = b.wkc_errors;
            s.bus_faults = b.faults;
        }
        if let Some(f) = &self.fault {
            (s.fault_kind, s.fault_slave, s.fault_code) = f.status_codes();
            s.fault_tick = self.fault_tick;
        }
        self.safety_status(&mut s);
        s
    }

    fn safety_status(&self, s: &mut DriverStatus) {
        s.safety_state = match self.supervisor.state() {
            SafetyState::Ok => r4_bus::safety_state::OK,
            SafetyState::Stopping { .. } => r4_bus::safety_state::STOPPING,
            SafetyState::Stopped { .. } => r4_bus::safety_state::STOPPED,
        };
        s.safety_stops = self.supervisor.stops();
        if let Some(c) = self.supervisor.last_cause() {
            s.safety_kind = c.kind.code();
            s.safety_joint = c.joint.map_or(u64::MAX, |j| j as u64);
            s.safety_value = c.value;
            s.safety_limit = c.limit;
            s.safety_tick = c.tick;
            s.safety_category = self.supervisor.category().code();
        }
    }

    /// Right before the first tick: the hardware arms what must not run during set-up.
    pub fn start_hardware(&mut self) -> Result<(), PlantError> {
        self.hw.start()
    }

    /// Brings the robot to its safe, powerless state before the driver exits (the hardware's
    /// own shutdown: drives disabled, bus out of OP).
    pub fn shutdown_hardware(&mut self) -> Result<(), PlantError> {
        self.hw.shutdown()
    }

    /// Marks controllers not heard from for `seconds` as lost (real time, from the loop); the
    /// window is counted in ticks of this driver's period, so it lasts as long at any rate.
    pub fn expire_silent(&mut self, seconds: f64) {
        let window = (seconds / self.o.dt).ceil() as u64;
        let tick = self.tick;
        for s in self.slots.iter_mut().filter(|s| s.seen && !s.lost) {
            if tick > s.last_tick + window && tick > window {
                s.lost = true;
                s.lost_at = tick;
            }
        }
    }
}

/// Was this command computed by a controller that believed itself active?
pub fn believed_active(c: &Command) -> bool {
    c.flags & command_flags::ACTIVE != 0
}
