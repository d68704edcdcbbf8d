//! Assembles ticks the way the in-process simulation sees them, for `r4 run`'s metrics and
//! trace hash and for `r4 report`, `r4 replay` and `r4 plot` on logs: tick k is complete when
//! State(k+1) has arrived (its `torque_prev` is the torque applied over tick k). Samples of
//! tick k are all published before State(k+1), so feeding the other topics first and the
//! States after never misses one — `r4 run`'s recorder drains the bus that way, and a log
//! holds each tick's samples before the next tick's State (see `r4_log::read`).

use std::collections::{HashMap, VecDeque};

use r4_bus::{Command, Name, Reference, State, Truth, segment};
use r4_stack::ReferenceWindow;

/// How many ticks of references the assembler keeps: the bus's deep queues.
pub const WINDOW: usize = r4_bus::services::DEEP_BUFFER;

/// One complete tick.
pub struct Tick<'a> {
    pub state: &'a State,
    /// Reference(k), or a HOLD placeholder when none was received.
    pub reference: &'a Reference,
    /// The torque applied over [t_k, t_k+1): State(k+1).torque_prev.
    pub applied: &'a [f64; 4],
    /// Who made `applied`, as State(k+1) tells.
    pub applied_by: AppliedBy,
    /// The command of the controller active at k.
    pub active: Option<&'a Command>,
    pub truth: Option<&'a Truth>,
}

/// The maker of the torque applied over a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AppliedBy {
    /// The controllers' command (the active one's, or blended with the outgoing one's).
    Controllers,
    /// The driver's: a repeat of the torque before (the command missed) or its hold.
    Driver,
    /// Not known: State(k+1) is missing, and `applied` is the torque of a later tick.
    Unknown,
}

impl AppliedBy {
    fn of(s: &State, next: &State) -> AppliedBy {
        if next.tick != s.tick + 1 || next.driver_epoch != s.driver_epoch {
            AppliedBy::Unknown
        } else if next.driver_flags & r4_bus::driver_flags::DRIVER_TORQUE_PREV != 0 {
            AppliedBy::Driver
        } else {
            AppliedBy::Controllers
        }
    }
}

/// Ticks from samples of any origin: feed references, commands and truths as they come, and
/// States in order; each State completes the tick before it.
pub struct TickAssembler {
    pending: VecDeque<State>,
    window: ReferenceWindow,
    cmds: HashMap<(u64, Name), Command>,
    truth: HashMap<u64, Truth>,
    next_tick: u64,
    /// State ticks missing between consecutive States.
    pub gaps: u64,
    /// Ticks completed without their Reference.
    pub missing_references: u64,
}

impl Default for TickAssembler {
    fn default() -> Self {
        TickAssembler::new()
    }
}

impl TickAssembler {
    pub fn new() -> TickAssembler {
        TickAssembler {
            pending: VecDeque::new(),
            window: ReferenceWindow::new(WINDOW),
            cmds: HashMap::new(),
            truth: HashMap::new(),
            next_tick: 0,
            gaps: 0,
            missing_references: 0,
        }
    }

    /// Ticks completed so far (the next tick expected).
    pub fn ticks(&self) -> u64 {
        self.next_tick
    }

    pub fn reference(&mut self, r: &Reference) {
        self.window.insert(r);
    }

    pub fn command(&mut self, c: &Command) {
        self.cmds.insert((c.tick, c.controller), *c);
    }

    pub fn truth(&mut self, t: &Truth) {
        self.truth.insert(t.tick, *t);
    }

    /// State(k): completes the tick before it (if its State is here) and hands it to `on_tick`.
    pub fn state(&mut self, s: &State, mut on_tick: impl FnMut(&Tick<'_>)) {
        if let Some(prev) = self.pending.back()
            && s.tick != prev.tick + 1
        {
            self.gaps += s.tick.saturating_sub(prev.tick + 1).max(1);
        }
        self.pending.push_back(*s);
        while self.pending.len() >= 2 {
            let s = self.pending.pop_front().unwrap_or_default();
            let next = self.pending.front().copied().unwrap_or_default();
            let by = AppliedBy::of(&s, &next);
            self.complete(&s, (&next.torque_prev, by), &mut on_tick);
        }
    }

    fn complete(
        &mut self,
        s: &State,
        (applied, applied_by): (&[f64; 4], AppliedBy),
        on_tick: &mut impl FnMut(&Tick<'_>),
    ) {
        let k = s.tick;
        if k != self.next_tick {
            // Only lost samples (or a log that starts late) make this happen; gaps are
            // counted in `state`.
            self.next_tick = k;
        }
        let reference = match self.window.get(k) {
            Some(r) => *r,
            None => {
                self.missing_references += 1;
                Reference {
                    tick: k,
                    segment: segment::HOLD,
                    ..Default::default()
                }
            }
        };
        let active = self.cmds.remove(&(k, s.active));
        self.cmds.retain(|(t, _), _| *t > k);
        let truth = self.truth.remove(&k);
        on_tick(&Tick {
            state: s,
            reference: &reference,
            applied,
            applied_by,
            active: active.as_ref(),
            truth: truth.as_ref(),
        });
        self.next_tick = k + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(tick: u64, torque_prev: f64, active: &str) -> State {
        State {
            tick,
            torque_prev: [torque_prev; 4],
            active: Name::new(active).unwrap_or(Name::NONE),
            driver_epoch: 7,
            ..Default::default()
        }
    }

    fn reference(tick: u64) -> Reference {
        Reference {
            tick,
            segment: 1,
            x_d: [tick as f64, 0.0, 0.0],
            ..Default::default()
        }
    }

    /// (tick, applied torque, applied by, reference's x, active command's tick) of each tick.
    type Seen = Vec<(u64, f64, AppliedBy, f64, Option<u64>)>;

    fn feed(asm: &mut TickAssembler, seen: &mut Seen, s: &State) {
        asm.state(s, |t| {
            seen.push((
                t.state.tick,
                t.applied[0],
                t.applied_by,
                t.reference.x_d[0],
                t.active.map(|c| c.tick),
            ))
        });
    }

    /// Tick k is complete at State(k+1), whose torque_prev is what was applied over k; the
    /// active controller's command is matched by name, a standby's is not taken for it.
    #[test]
    fn a_tick_completes_at_the_next_state_with_its_applied_torque_and_active_command() {
        let mut asm = TickAssembler::new();
        let mut seen = Seen::new();
        for k in 0..3 {
            asm.reference(&reference(k));
            let active = Name::new("a").unwrap_or(Name::NONE);
            let standby = Name::new("b").unwrap_or(Name::NONE);
            asm.command(&Command {
                tick: k,
                controller: standby,
                ..Default::default()
            });
            if k != 1 {
                asm.command(&Command {
                    tick: k,
                    controller: active,
                    ..Default::default()
                });
            }
            feed(&mut asm, &mut seen, &state(k, 10.0 * k as f64, "a"));
        }
        assert_eq!(
            seen,
            vec![
                (0, 10.0, AppliedBy::Controllers, 0.0, Some(0)),
                (1, 20.0, AppliedBy::Controllers, 1.0, None),
            ]
        );
        assert_eq!(asm.ticks(), 2, "tick 2 waits for State(3)");
        assert_eq!((asm.gaps, asm.missing_references), (0, 0));
    }

    /// A lost State is a gap: the tick before it cannot know its applied torque, the ticks
    /// after go on; a tick without its Reference gets a HOLD placeholder and is counted.
    #[test]
    fn lost_states_are_gaps_and_missing_references_are_counted() {
        let mut asm = TickAssembler::new();
        let mut seen = Seen::new();
        for k in [0, 1, 4, 5] {
            if k != 5 {
                asm.reference(&reference(k));
            }
            feed(&mut asm, &mut seen, &state(k, k as f64, "a"));
        }
        feed(&mut asm, &mut seen, &state(6, 6.0, "a"));
        let order: Vec<(u64, AppliedBy)> = seen.iter().map(|s| (s.0, s.2)).collect();
        assert_eq!(
            order,
            vec![
                (0, AppliedBy::Controllers),
                (1, AppliedBy::Unknown),
                (4, AppliedBy::Controllers),
                (5, AppliedBy::Controllers),
            ]
        );
        assert_eq!(asm.gaps, 2, "States 2 and 3");
        assert_eq!(asm.missing_references, 1, "tick 5");
        assert_eq!(asm.ticks(), 6);
    }

    /// The driver's own torque (a repeat after a miss) and a new driver run are told apart
    /// from the controllers' command.
    #[test]
    fn the_drivers_torque_and_a_restarted_driver_are_not_the_controllers() {
        let mut asm = TickAssembler::new();
        let mut seen = Seen::new();
        feed(&mut asm, &mut seen, &state(0, 0.0, "a"));
        let mut repeat = state(1, 0.0, "a");
        repeat.driver_flags = r4_bus::driver_flags::DRIVER_TORQUE_PREV;
        feed(&mut asm, &mut seen, &repeat);
        let mut restarted = state(2, 0.0, "a");
        restarted.driver_epoch = 8;
        feed(&mut asm, &mut seen, &restarted);
        let by: Vec<AppliedBy> = seen.iter().map(|s| s.2).collect();
        assert_eq!(by, vec![AppliedBy::Driver, AppliedBy::Unknown]);
    }
}
