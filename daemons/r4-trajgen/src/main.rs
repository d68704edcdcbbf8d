//! `r4-trajgen`: the pick-and-place plan as a process. On the first State it sees (and after a
//! driver restart) it plans from the measured position — an approach to the cycle's start, then
//! the cycles — and publishes Reference(j) for every tick up to `window` ticks ahead of the
//! driver. Off the critical path: it only blocks and works in batches. A restarted generator
//! re-plans from where the robot is, so the reference never jumps.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use r4_bus::{Bus, Event, Reference, State};
use r4_daemon::events::{Level, LoopEvent};
use r4_daemon::{CommonArgs, epoch_now, stop_requested};
use r4_stack::sim::{plan_from, with_cycles};
use r4_trajectory::{Plan, held};
use tracing::info;

#[derive(Parser)]
#[command(name = "r4-trajgen", version, about = "r4 trajectory generator")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of cycles (default: the scenario's); 0 repeats forever.
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=r4_config::MAX_CYCLES))]
    cycles: Option<u64>,
    /// How far ahead of the driver references are published, ticks.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=2000))]
    window: u64,
}

/// How often the generator wakes: the window (≤ 2000 ticks) stays full for a driver up to
/// 1 000 000 ticks/s (lockstep), and in real time (10 000 ticks/s) it is 10 ticks per wake.
const WAKE: Duration = Duration::from_millis(1);

// One thread-local increment per allocation, then the system allocator: the loop's heap use
// is audited on every run (logged at exit).
#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-trajgen", || run(Args::parse()))
}

/// What the generator's loop reports: handed to the logging thread (r4_daemon::events), so a
/// storm of holds costs a line a second, not two lines per hold.
#[derive(Clone, Copy, Debug, PartialEq)]
enum GenEvent {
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

impl LoopEvent for GenEvent {
    fn kind(&self) -> &'static str {
        match self {
            GenEvent::HoldsAgain { .. } | GenEvent::Holds { .. } => "hold",
            GenEvent::Planned { .. } => "plan",
            GenEvent::Continues { .. } => "continue",
        }
    }

    fn level(&self) -> Level {
        Level::Info
    }

    fn describe(&self) -> String {
        match *self {
            GenEvent::HoldsAgain { tick, plan_start } => format!(
                "tick {tick}: the driver holds again before the plan started (tick {plan_start}): \
                 references keep holding"
            ),
            GenEvent::Holds { tick, at } => {
                format!("tick {tick}: the driver holds: references hold too, at {at:?}")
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
                format!(
                    "tick {tick}: planned from the robot's position {from:?} (approach \
                     {approach_ticks} ticks, {end}, peak {peak_accel:.1} m/s²)"
                )
            }
            GenEvent::Continues { last_tick, at } => format!(
                "continuing after the references of an earlier generator (last tick \
                 {last_tick}, at {at:?})"
            ),
        }
    }
}

/// The generator's state between wake-ups.
struct Generator {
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
    fn new(next: u64, driver_epoch: u64) -> Generator {
        Generator {
            plan: None,
            next,
            last: None,
            hold_at: None,
            driver_epoch,
        }
    }

    /// Follows the driver: a new driver run starts afresh; while the driver holds (no active
    /// controller) the plan is dropped and the references hold where the robot stopped; when a
    /// controller is active again, a new plan starts from the held point.
    ///
    /// A hold overwrites only the references that would move: a robot that had not yet started
    /// its plan when the driver held again (a stall soon after a re-activation) keeps the held
    /// references it has, and only the plan's, from its first tick on, are replaced. So a storm
    /// of short holds costs a few references each instead of a whole window each.
    ///
    /// Returns what is worth a log line.
    fn follow(
        &mut self,
        state: &State,
        robot: &r4_config::RobotConfig,
        scenario: &r4_config::Scenario,
    ) -> anyhow::Result<Option<GenEvent>> {
        if state.driver_epoch != self.driver_epoch {
            *self = Generator::new(state.tick, state.driver_epoch);
        }
        self.next = self.next.max(state.tick);
        if state.active.is_none() {
            return match (&self.plan, self.hold_at) {
                // Already holding: nothing changes.
                (None, Some(_)) => Ok(None),
                (Some(p), Some(_)) if state.tick < p.start_tick() => {
                    let plan_start = p.start_tick();
                    self.plan = None;
                    self.next = self.next.min(plan_start);
                    Ok(Some(GenEvent::HoldsAgain {
                        tick: state.tick,
                        plan_start,
                    }))
                }
                _ => {
                    // Hold where the robot is (the driver's hold keeps it there), from the next
                    // tick on: the references already published ahead belong to the dropped
                    // plan and are overwritten, so a controller activated during the hold never
                    // tracks a plan that moved on without the robot.
                    self.plan = None;
                    self.hold_at = Some(state.x);
                    self.next = state.tick + 1;
                    Ok(Some(GenEvent::Holds {
                        tick: state.tick,
                        at: state.x,
                    }))
                }
            };
        }
        if self.plan.is_none() {
            // From the held point (or, at start, the measured position), at the first tick
            // not yet published: the reference never jumps.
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
            let p = plan_from(robot, scenario, &start, epoch_now())?;
            let planned = GenEvent::Planned {
                tick: self.next,
                from,
                approach_ticks: p.cycles_start_tick() - p.start_tick(),
                end_tick: p.end_tick(),
                peak_accel: p.peak_accel(),
            };
            self.plan = Some(p);
            return Ok(Some(planned));
        }
        Ok(None)
    }

    /// Continues after an earlier generator's newest reference `r`: the next plan starts where
    /// that one's references end (or, if the controller already holds that point, now).
    fn resume_after(&mut self, state: &State, r: Reference) {
        self.driver_epoch = state.driver_epoch;
        self.next = state.tick.max(r.tick + 1);
        self.last = Some(r);
    }

    /// Reference(next) if it is due (next ≤ `until`), then advances.
    fn next_due(&mut self, until: u64, robot: &r4_config::RobotConfig) -> Option<Reference> {
        (self.next <= until).then(|| self.reference(robot))
    }

    /// Reference(next), then advances.
    fn reference(&mut self, robot: &r4_config::RobotConfig) -> Reference {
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

/// A controller that subscribed after the last send gets the references already published (the
/// service's history) only when the publisher updates its connections: without this, a lockstep
/// run whose controller came up late would wait for a Reference(k) sent before it listened.
fn connect_late_subscribers(
    refs: &r4_bus::Publisher<Reference>,
    ready: &r4_bus::Notifier,
) -> anyhow::Result<()> {
    refs.update_connections()?;
    ready.notify()?;
    Ok(())
}

fn run(a: Args) -> anyhow::Result<()> {
    let (robot, scenario) = a.common.load()?;
    let scenario = with_cycles(&scenario, a.cycles);
    let bus = Bus::open(&a.common.namespace, r4_bus::services::role::TRAJGEN)?;
    // One generator per namespace: two would publish two plans.
    let _claim = bus.claim_role()?;
    // No listener on the State event: every listener costs the driver a system call per tick.
    // The generator wakes on its own every WAKE and takes the newest State.
    let mut states = bus.subscriber::<State>(64)?;
    let mut refs = bus.publisher::<Reference>()?;
    let ready = bus.notifier(Event::REFERENCE_READY)?;
    // What an earlier generator published (the service keeps a history): a restarted
    // generator continues after it instead of overwriting references already in use.
    let mut history = Some(bus.subscriber::<Reference>(r4_bus::services::DEEP_BUFFER)?);
    info!(scenario = %scenario.name, cycles = scenario.cycle.cycles, "trajectory generator up, waiting for the driver");
    let (mut events, _event_log) = r4_daemon::events::spawn::<GenEvent>("r4-trajgen")
        .context("cannot start the event logging thread")?;
    r4_daemon::notify::ready();

    let mut generator = Generator::new(0, 0);
    // Counted per wake once the first plan exists (planning allocates; it happens on events).
    let mut audit = r4_rt::alloc_counter::AllocationAudit::new(20, r4_bus::loans_on_this_thread);
    r4_daemon::use_block_pool();
    while !stop_requested() {
        std::thread::sleep(WAKE);
        if generator.plan.is_some() || generator.hold_at.is_some() {
            audit.iteration();
        }
        // Only the newest State matters here.
        let mut newest = None;
        states.drain(|s| newest = Some(*s))?;
        let Some(state) = newest else {
            // The driver is waiting (a lockstep tick whose commands have not all come, often
            // tick 0 while a controller is still starting): a controller that subscribed after
            // the last send must still get the references already published.
            connect_late_subscribers(&refs, &ready)?;
            continue;
        };
        if let Some(h) = history.take()
            && let Some(r) = newest_near(h, state.tick)?
        {
            events.send(GenEvent::Continues {
                last_tick: r.tick,
                at: r.x_d,
            });
            generator.resume_after(&state, r);
        }
        let until = state.tick + a.window;
        let mut sent = false;
        if let Some(e) = generator.follow(&state, &robot, &scenario)? {
            events.send(e);
        }
        while let Some(r) = generator.next_due(until, &robot) {
            refs.send(&r)?;
            sent = true;
        }
        if sent {
            ready.notify()?;
        } else {
            connect_late_subscribers(&refs, &ready)?;
        }
    }
    r4_daemon::report_allocations("generator loop", &audit);
    info!("trajectory generator stopping");
    r4_daemon::notify::stopping();
    Ok(())
}

/// The newest of what an earlier generator published (the service's history), among the
/// references of this driver run, i.e. near its current tick.
fn newest_near(
    mut history: r4_bus::Subscriber<Reference>,
    tick: u64,
) -> anyhow::Result<Option<Reference>> {
    let mut newest: Option<Reference> = None;
    history.drain(|r| {
        let near = r.tick + 4096 >= tick && r.tick <= tick + 4096;
        if near && newest.is_none_or(|n| r.tick > n.tick) {
            newest = Some(*r);
        }
    })?;
    Ok(newest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_bus::Name;
    use r4_config::{ConfigSource, DEFAULT_SCENARIO};

    const WINDOW: u64 = 1000;

    struct Fixture {
        robot: r4_config::RobotConfig,
        scenario: r4_config::Scenario,
        generator: Generator,
        /// The newest reference published for each tick.
        refs: std::collections::BTreeMap<u64, Reference>,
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
            }
        }

        /// One wake of the generator's loop on State(tick): what it publishes.
        fn wake(&mut self, tick: u64, active: bool) -> u64 {
            let x = self
                .refs
                .get(&tick)
                .map_or(self.scenario.initial_position, |r| r.x_d);
            let state = State {
                tick,
                x,
                driver_epoch: 1,
                active: if active {
                    Name::new("adaptive").unwrap()
                } else {
                    Name::NONE
                },
                ..Default::default()
            };
            self.generator
                .follow(&state, &self.robot, &self.scenario)
                .unwrap();
            let mut n = 0;
            while let Some(r) = self.generator.next_due(tick + WINDOW, &self.robot) {
                self.refs.insert(r.tick, r);
                n += 1;
            }
            n
        }

        fn plan_start(&self) -> u64 {
            self.generator.plan.as_ref().expect("a plan").start_tick()
        }

        /// The published reference moves between these ticks.
        fn moves(&self, from: u64, to: u64) -> bool {
            let a = self.refs[&from].x_d;
            self.refs.range(from..=to).any(|(_, r)| r.x_d != a)
        }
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
        // Ten stall-and-recover cycles, each a hold 20 ticks after the re-activation, all
        // before the robot reaches the plan: each rewrites only what the plan had published
        // (and the plan starts a window after the newest hold, as after any hold).
        for _ in 0..10 {
            k += 20;
            // From the plan's first tick to the end of the window (the window also moved on).
            let n = f.wake(k, false);
            assert_eq!(
                n,
                k + WINDOW + 1 - plan_start,
                "a hold rewrites only the plan's references"
            );
            assert!(n < 100, "{n} references for one hold");
            assert!(
                f.refs
                    .range(plan_start..=k + WINDOW)
                    .all(|(_, r)| r.x_d == at && r.segment == r4_bus::segment::HOLD)
            );
            let held_until = k + WINDOW;
            k += 10;
            f.wake(k, true);
            plan_start = f.plan_start();
            assert_eq!(
                plan_start,
                held_until + 1,
                "the next plan starts where the held references end"
            );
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
}
