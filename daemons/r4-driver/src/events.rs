//! What the driver's loop reports: handed to the logging thread (r4_daemon::events), never
//! logged on the control thread, and folded to at most one line per kind per second.

use r4_bus::{Name, fallback};
use r4_daemon::events::{Level, LoopEvent};

#[derive(Clone, Copy, Debug)]
pub enum DriverEvent {
    /// The driver entered its hold (a `fallback` code) at `tick`; `from` was active.
    Hold { tick: u64, reason: u64, from: Name },
    /// It left the hold: `to` is active again from `tick`.
    Resume { tick: u64, to: Name },
    /// A controller's process died (`active`: it was the active one).
    Died { tick: u64, name: Name, active: bool },
    /// A lockstep driver gave up waiting for a controller's command.
    Lost {
        tick: u64,
        name: Name,
        waited_ms: u64,
    },
    /// Auto-activation of the configured controller was scheduled.
    AutoActivate { at: u64, name: Name },
    /// The robot faulted: the simulated plate left its workspace, or the bus lost a drive
    /// (kind, slave and code as DriverStatus carries them).
    Fault {
        tick: u64,
        kind: u64,
        slave: u64,
        code: u64,
    },
    /// A swap was decided (switched, refused by the shadow gate) or rolled back by the guard.
    Swap(r4_bus::SwapRecord),
    /// The safety supervisor latched a stop (the cause as DriverStatus carries it).
    SafetyStop {
        tick: u64,
        kind: u64,
        joint: u64,
        value: f64,
        limit: f64,
        category: u64,
    },
    /// A safety stop was cleared (`r4 reset`).
    SafetyReset { tick: u64 },
}

impl LoopEvent for DriverEvent {
    fn kind(&self) -> &'static str {
        match self {
            DriverEvent::Hold { .. } => "hold",
            DriverEvent::Resume { .. } => "resume",
            DriverEvent::Died { .. } => "died",
            DriverEvent::Lost { .. } => "lost",
            DriverEvent::AutoActivate { .. } => "auto-activate",
            DriverEvent::Fault { .. } => "fault",
            DriverEvent::Swap(_) => "swap",
            DriverEvent::SafetyStop { .. } => "safety-stop",
            DriverEvent::SafetyReset { .. } => "safety-reset",
        }
    }

    fn level(&self) -> Level {
        match self {
            DriverEvent::Resume { .. } | DriverEvent::AutoActivate { .. } => Level::Info,
            DriverEvent::SafetyStop { .. } => Level::Warn,
            DriverEvent::Swap(r) if r.outcome == r4_bus::swap_outcome::SWITCHED => Level::Info,
            DriverEvent::Died { active: false, .. } => Level::Info,
            _ => Level::Warn,
        }
    }

    fn describe(&self) -> String {
        match *self {
            DriverEvent::Hold { tick, reason, from } if from.is_none() => {
                format!("tick {tick}: holding: {}", why(reason))
            }
            DriverEvent::Hold { tick, reason, from } => {
                format!("tick {tick}: holding: {} ({from} was active)", why(reason))
            }
            DriverEvent::Resume { tick, to } => {
                format!("tick {tick}: hold ends, {to} is active")
            }
            DriverEvent::Died {
                tick,
                name,
                active: true,
            } => {
                format!("tick {tick}: the active controller {name} died: holding")
            }
            DriverEvent::Died { name, .. } => format!("controller {name} is gone"),
            DriverEvent::Lost {
                tick,
                name,
                waited_ms,
            } => format!(
                "tick {tick}: no Command({tick}) from {name} within {waited_ms} ms: taken as lost"
            ),
            DriverEvent::AutoActivate { at, name } => {
                format!("auto-activating {name} at tick {at}")
            }
            DriverEvent::Fault {
                tick,
                kind,
                slave,
                code,
            } => {
                let what = r4_bus::fault_kind::describe(kind, slave, code);
                format!(
                    "tick {tick}: the robot faulted ({what}): holding until the driver restarts"
                )
            }
            DriverEvent::Swap(r) => r.sentence().replacen("last swap", "swap", 1),
            DriverEvent::SafetyStop {
                tick,
                kind,
                joint,
                value,
                limit,
                category,
            } => format!(
                "tick {tick}: SAFETY STOP (category {category}): {}; latched until `r4 reset`",
                r4_bus::safety_kind::describe(kind, joint, value, limit)
            ),
            DriverEvent::SafetyReset { tick } => {
                format!("tick {tick}: safety stop reset: holding until a controller is activated")
            }
        }
    }
}

fn why(reason: u64) -> &'static str {
    match reason {
        fallback::MISSED_DEADLINES => "the active controller missed its deadlines",
        fallback::CONTROLLER_DIED => "the active controller died",
        fallback::IDLE_HOLD => "no controller is active (operator hold)",
        fallback::FAULT => "the robot faulted",
        fallback::REJECTED_COMMANDS => "the active controller's commands were rejected",
        fallback::ROLLED_BACK => "the guard rolled back a switch out of the hold",
        fallback::SAFETY_STOP => "the safety supervisor stopped the robot",
        _ => "unknown reason",
    }
}
