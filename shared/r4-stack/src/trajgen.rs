//! The trajectory generator's state machine: which reference is published for each tick, as
//! the driver runs, holds and comes back. `r4-trajgen` is a loop over it (wake, take the
//! newest State, [`Generator::follow`], publish what [`Generator::next_due`] gives).
//!
//! On the first State it sees (and after a driver restart) it plans from the measured
//! position; while the driver holds, the references hold where the robot stopped; when a
//! controller is active again a new plan starts from the held point, so the reference never
//! jumps. Pure: the plan's epoch comes from the caller, planning is the only allocation and
//! happens on events.

use r4_bus::{Reference, State};
use r4_config::{RobotConfig, Scenario};
use r4_trajectory::{Plan, PlanError, held};

use crate::sim::plan_from;

/// What is worth a log line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GenEvent {
    /// The driver held again before the new plan started: the references keep holding.
    HoldsAgain { tick: u64, plan_start: u64 },
    /// The driver holds: the references hold where the robot is.
    Holds { tick: u64, at: [f64; 3] },
    /// A new plan from the robot's position.
    Planned {
        tick: u64,
        from: [f64; 3],
        approach_ticks: u64,
        end_tick: u64,
        peak_accel: f64,
    },
    /// A restarted generator continues after an earlier one's newest reference.
    Continues { last_tick: u64, at: [f64; 3] },
}

impl GenEvent {
    /// The kind of event, for folding repeats into one line.
    pub fn kind(&self) -> &'static str {
        match self {
            GenEvent::HoldsAgain { .. } | GenEvent::Holds { .. } => "hold",
            GenEvent::Planned { .. } => "plan",
            GenEvent::Continues { .. } => "continue",
        }
    }
}

impl std::fmt::Display for GenEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            GenEvent::HoldsAgain { tick, plan_start } => write!(
                f,
                "tick {tick}: the driver holds again before the plan started (tick {plan_start}): \
                 references keep holding"
            ),
            GenEvent::Holds { tick, at } => {
                write!(
                    f,
                    "tick {tick}: the driver holds: references hold too, at {at:?}"
                )
            }
            GenEvent::Planned {
                tick,
                from,
                approach_ticks,
                end_tick,
                peak_accel,
            } => {
                // a plan with no end (cycles until stopped) ends at u64::MAX
                let end = if end_tick == u64::MAX {
                    "runs until stopped".to_string()
                } else {
                    format!("ends at tick {end_tick}")
                };
                write!(
                    f,
                    "tick {tick}: planned from the robot's position {from:?} (approach \
                     {approach_ticks} ticks, {end}, peak {peak_accel:.1} m/s²)"
                )
            }
            GenEvent::Continues { last_tick, at } => write!(
                f,
                "continuing after the references of an earlier generator (last tick \
                 {last_tick}, at {at:?})"
            ),
        }
    }
}

/// The generator's state between wake-ups.
#[derive(Clone, Debug)]
pub struct Generator {
    plan: Option<Plan>,
    /// Next tick to publish.
    next: u64,
    /// The newest reference published.
    last: Option<Reference>,
    /// The point the held references hold at: while the driver holds, and after it until the
    /// robot starts the next plan (its references before the plan's start tick hold there).
    hold_at: Option<[f64; 3]>,
    driver_epoch: u64,
}

impl Generator {
    /// A generator that publishes from tick `next` on, for the driver run `driver_epoch`.
    pub fn new(next: u64, driver_epoch: u64) -> Generator {
        Generator {
            plan: None,
            next,
            last: None,
            hold_at: None,
            driver_epoch,
        }
    }

    /// The plan being published, if the driver is not holding.
    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    /// Whether it publishes references (a plan's or held ones), i.e. has seen an active driver.
    pub fn publishing(&self) -> bool {
        self.plan.is_some() || self.hold_at.is_some()
    }

    /// Follows the driver: a new driver run starts afresh; while the driver holds (no active
    /// controller) the plan is dropped and the references hold where the robot stopped; when a
    /// controller is active again, a new plan starts from the held point, with the epoch
    /// `epoch()` gives.
    ///
    /// A hold overwrites only the references that would move: a robot that had not yet started
    /// its plan when the driver held again (a stall soon after a re-activation) keeps the held
    /// references it has, and only the plan's, from its first tick on, are replaced. So a storm
    /// of short holds costs a few references each instead of a whole window each.
    ///
    /// Returns what is worth a log line.
    pub fn follow(
        &mut self,
        state: &State,
        robot: &RobotConfig,
        scenario: &Scenario,
        epoch: impl FnOnce() -> u64,
    ) -> Result<Option<GenEvent>, PlanError> {
        if state.driver_epoch != self.driver_epoch {
            *self = Generator::new(state.tick, state.driver_epoch);
        }
        self.next = self.next.max(state.tick);
        if state.active.is_none() {
            return Ok(self.hold(state));
        }
        if self.plan.is_some() {
            return Ok(None);
        }
        // From the held point (or, at start, the measured position), at the first tick not
        // yet published: the reference never jumps.
        let from = match (self.hold_at, self.last) {
            (Some(h), _) => h,
            (None, Some(r)) => r.x_d,
            (None, None) => state.x,
        };
        let start = State {
            tick: self.next,
            x: from,
            ..*state
        };
        let p = plan_from(robot, scenario, &start, epoch())?;
        let planned = GenEvent::Planned {
            tick: self.next,
            from,
            approach_ticks: p.cycles_start_tick() - p.start_tick(),
            end_tick: p.end_tick(),
            peak_accel: p.peak_accel(),
        };
        self.plan = Some(p);
        Ok(Some(planned))
    }

    /// The driver holds at `state`: the references hold too.
    fn hold(&mut self, state: &State) -> Option<GenEvent> {
        match (&self.plan, self.hold_at) {
            // Already holding: nothing changes.
            (None, Some(_)) => None,
            // Held again before the plan started: only the plan's references are replaced.
            (Some(p), Some(_)) if state.tick < p.start_tick() => {
                let plan_start = p.start_tick();
                self.plan = None;
                self.next = self.next.min(plan_start);
                Some(GenEvent::HoldsAgain {
                    tick: state.tick,
                    plan_start,
                })
            }
            _ => {
                // Hold where the robot is (the driver's hold keeps it there), from the next
                // tick on: the references already published ahead belong to the dropped plan
                // and are overwritten, so a controller activated during the hold never tracks
                // a plan that moved on without the robot.
                self.plan = None;
                self.hold_at = Some(state.x);
                self.next = state.tick + 1;
                Some(GenEvent::Holds {
                    tick: state.tick,
                    at: state.x,
                })
            }
        }
    }

    /// Continues after an earlier generator's newest reference `r`: the next plan starts where
    /// that one's references end (or, if the controller already holds that point, now).
    pub fn resume_after(&mut self, state: &State, r: Reference) {
        self.driver_epoch = state.driver_epoch;
        self.next = state.tick.max(r.tick + 1);
        self.last = Some(r);
    }

    /// Reference(next) if it is due (next ≤ `until`), then advances.
    pub fn next_due(&mut self, until: u64, robot: &RobotConfig) -> Option<Reference> {
        (self.next <= until).then(|| self.reference(robot))
    }

    /// Reference(next), then advances.
    fn reference(&mut self, robot: &RobotConfig) -> Reference {
        let k = self.next;
        let r = match (&self.plan, self.hold_at) {
            (Some(p), _) => p.reference(k),
            (None, Some(at)) => {
                let base = Reference {
                    x_d: at,
                    plan_epoch: self.last.map_or(0, |l| l.plan_epoch),
                    ..Default::default()
                };
                held(&robot.robot(), &base, k, robot.dt())
            }
            (None, None) => Reference {
                tick: k,
                ..Default::default()
            },
        };
        self.last = Some(r);
        self.next += 1;
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::with_cycles;
    use r4_bus::Name;
    use r4_config::{ConfigSource, DEFAULT_SCENARIO};

    const WINDOW: u64 = 1000;

    struct Fixture {
        robot: RobotConfig,
        scenario: Scenario,
        generator: Generator,
        /// The newest reference published for each tick.
        refs: std::collections::BTreeMap<u64, Reference>,
        epochs: u64,
    }

    impl Fixture {
        fn new() -> Fixture {
            let src = ConfigSource::builtin();
            let robot = src.robot().unwrap();
            let scenario = with_cycles(&src.scenario(DEFAULT_SCENARIO, &robot).unwrap(), Some(0));
            Fixture {
                robot,
                scenario,
                generator: Generator::new(0, 1),
                refs: Default::default(),
                epochs: 0,
            }
        }

        fn state(&self, tick: u64, active: bool, driver_epoch: u64) -> State {
            let x = self
                .refs
                .get(&tick)
                .map_or(self.scenario.initial_position, |r| r.x_d);
            State {
                tick,
                x,
                driver_epoch,
                active: if active {
                    Name::new("a").unwrap()
                } else {
                    Name::NONE
                },
                ..Default::default()
            }
        }

        /// One wake of the generator's loop on State(tick): what it publishes.
        fn wake(&mut self, tick: u64, active: bool) -> u64 {
            self.wake_in(tick, active, 1).1
        }

        /// The same in driver run `driver_epoch`: the event and the references published.
        fn wake_in(
            &mut self,
            tick: u64,
            active: bool,
            driver_epoch: u64,
        ) -> (Option<GenEvent>, u64) {
            let state = self.state(tick, active, driver_epoch);
            let epochs = &mut self.epochs;
            let event = self
                .generator
                .follow(&state, &self.robot, &self.scenario, || {
                    *epochs += 1;
                    *epochs
                })
                .unwrap();
            let mut n = 0;
            while let Some(r) = self.generator.next_due(tick + WINDOW, &self.robot) {
                self.refs.insert(r.tick, r);
                n += 1;
            }
            (event, n)
        }

        /// A hold 20 ticks after the re-activation at `k`, before the robot reached the plan
        /// starting at `plan_start`, then a re-activation 10 ticks later: the hold rewrites
        /// only what the plan had published, the next plan starts a window after the hold.
        /// Returns the new (k, plan_start).
        fn stall_and_recover(&mut self, k: u64, plan_start: u64, at: [f64; 3]) -> (u64, u64) {
            let k = k + 20;
            // From the plan's first tick to the end of the window (the window also moved on).
            let (e, n) = self.wake_in(k, false, 1);
            assert_eq!(
                e,
                Some(GenEvent::HoldsAgain {
                    tick: k,
                    plan_start
                })
            );
            assert_eq!(
                n,
                k + WINDOW + 1 - plan_start,
                "a hold rewrites only the plan's references"
            );
            assert!(n < 100, "{n} references for one hold");
            assert!(
                self.refs
                    .range(plan_start..=k + WINDOW)
                    .all(|(_, r)| r.x_d == at && r.segment == r4_bus::segment::HOLD)
            );
            let held_until = k + WINDOW;
            self.wake(k + 10, true);
            assert_eq!(
                self.plan_start(),
                held_until + 1,
                "the next plan starts where the held references end"
            );
            (k + 10, self.plan_start())
        }

        fn plan_start(&self) -> u64 {
            self.generator.plan().expect("a plan").start_tick()
        }

        /// The published reference moves between these ticks.
        fn moves(&self, from: u64, to: u64) -> bool {
            let a = self.refs[&from].x_d;
            self.refs.range(from..=to).any(|(_, r)| r.x_d != a)
        }
    }

    #[test]
    fn nothing_is_published_before_a_controller_is_active_then_a_plan_from_the_robot() {
        let mut f = Fixture::new();
        assert_eq!(
            f.wake_in(0, false, 1),
            (
                Some(GenEvent::Holds {
                    tick: 0,
                    at: f.scenario.initial_position
                }),
                WINDOW
            )
        );
        let (e, n) = f.wake_in(10, true, 1);
        assert!(
            matches!(e, Some(GenEvent::Planned { tick: 1001, .. })),
            "{e:?}"
        );
        assert_eq!(n, 10, "the window moved on by 10 ticks");
        assert_eq!(f.refs[&1001].plan_epoch, 1, "the epoch the caller gave");
        // every further wake while active only tops the window up
        assert_eq!(f.wake_in(20, true, 1), (None, 10));
    }

    #[test]
    fn a_hold_while_moving_replaces_the_window_with_held_references() {
        let mut f = Fixture::new();
        // Active from the start; the approach moves within the first window.
        for k in (0..3000).step_by(10) {
            f.wake(k, true);
        }
        assert!(f.moves(2000, 3000 + WINDOW), "the plan moves");
        // The driver holds at 3000: everything ahead is rewritten to hold where the robot is.
        let n = f.wake(3000, false);
        assert_eq!(n, WINDOW, "the whole window is replaced");
        let at = f.refs[&3000].x_d;
        assert!(
            f.refs
                .range(3001..=3000 + WINDOW)
                .all(|(_, r)| r.x_d == at && r.segment == r4_bus::segment::HOLD)
        );
        // Holding on: nothing is rewritten, the window is only topped up.
        assert_eq!(f.wake_in(3010, false, 1), (None, 10));
    }

    #[test]
    fn a_storm_of_holds_before_the_plan_starts_costs_only_the_plans_references() {
        let mut f = Fixture::new();
        for k in (0..3000).step_by(10) {
            f.wake(k, true);
        }
        assert_eq!(f.wake(3000, false), WINDOW);
        let at = f.refs[&3001].x_d;
        // Re-activated 30 ticks later: the new plan starts after the held window, and its
        // first references come out at once.
        let mut k = 3030;
        f.wake(k, true);
        let mut plan_start = f.plan_start();
        assert_eq!(plan_start, 3001 + WINDOW);
        // Ten stall-and-recover cycles, all before the robot reaches the plan.
        for _ in 0..10 {
            (k, plan_start) = f.stall_and_recover(k, plan_start, at);
        }
        // The references from the first hold to the plan's start still hold at the first
        // hold's point, and the plan starts from it: no jump anywhere.
        assert!(f.refs.range(3001..plan_start).all(|(_, r)| r.x_d == at));
        let first = f.refs[&plan_start].x_d;
        let d: f64 = (0..3)
            .map(|i| (first[i] - at[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(d < 1e-6, "the plan starts {d} m from the held point");
        // The robot reaches the plan and moves; a hold then replaces the window again.
        for j in (k..plan_start + 500).step_by(10) {
            f.wake(j, true);
        }
        assert!(
            f.moves(plan_start, plan_start + 500),
            "the plan moves after its start"
        );
        assert_eq!(f.wake(plan_start + 500, false), WINDOW);
    }

    #[test]
    fn a_new_driver_run_starts_afresh_from_its_first_tick() {
        let mut f = Fixture::new();
        for k in (0..3000).step_by(10) {
            f.wake(k, true);
        }
        // The driver restarted (a new epoch) at tick 0: a new plan from where the robot is,
        // published from tick 0, not after the old run's window.
        let (e, n) = f.wake_in(0, true, 2);
        assert!(
            matches!(e, Some(GenEvent::Planned { tick: 0, .. })),
            "{e:?}"
        );
        assert_eq!(n, WINDOW + 1);
        assert_eq!(f.plan_start(), 0);
    }

    /// A restarted generator continues after the newest reference an earlier one published.
    #[test]
    fn a_resumed_generator_plans_after_the_earlier_references() {
        let mut f = Fixture::new();
        let mut earlier = Reference {
            tick: 1500,
            ..Default::default()
        };
        earlier.x_d = [0.05, -0.05, -0.55];
        let state = f.state(1000, true, 1);
        f.generator.resume_after(&state, earlier);
        let (e, n) = f.wake_in(1000, true, 1);
        match e {
            Some(GenEvent::Planned { tick, from, .. }) => {
                assert_eq!((tick, from), (1501, earlier.x_d));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(n, 2000 - 1501 + 1);
        assert_eq!(
            f.refs.keys().next(),
            Some(&1501),
            "nothing before it is rewritten"
        );
    }
}
