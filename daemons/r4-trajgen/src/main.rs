//! `r4-trajgen`: the pick-and-place plan as a process. On the first State it sees (and after a
//! driver restart) it plans from the measured position — an approach to the cycle's start, then
//! the cycles — and publishes Reference(j) for every tick up to `window` ticks ahead of the
//! driver. Off the critical path: it only blocks and works in batches. A restarted generator
//! re-plans from where the robot is, so the reference never jumps. The state machine (holds,
//! re-plans, a restarted driver or generator) is `r4_stack::trajgen`'s; this is its loop.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use r4_bus::{Bus, Event, Reference, State};
use r4_daemon::events::{Level, LoopEvent};
use r4_daemon::{CommonArgs, epoch_now, stop_requested};
use r4_stack::sim::with_cycles;
use r4_stack::trajgen::{GenEvent, Generator};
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

/// What the generator's loop reports, handed to the logging thread (r4_daemon::events), so a
/// storm of holds costs a line a second, not two lines per hold.
#[derive(Clone, Copy, Debug)]
struct Logged(GenEvent);

impl LoopEvent for Logged {
    fn kind(&self) -> &'static str {
        self.0.kind()
    }

    fn level(&self) -> Level {
        Level::Info
    }

    fn describe(&self) -> String {
        self.0.to_string()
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

/// Publishes every reference due up to tick `until`, then wakes the controllers.
fn publish(
    generator: &mut Generator,
    until: u64,
    robot: &r4_config::RobotConfig,
    refs: &mut r4_bus::Publisher<Reference>,
    ready: &r4_bus::Notifier,
) -> anyhow::Result<()> {
    let mut sent = false;
    while let Some(r) = generator.next_due(until, robot) {
        refs.send(&r)?;
        sent = true;
    }
    if sent {
        ready.notify()?;
        Ok(())
    } else {
        connect_late_subscribers(refs, ready)
    }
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
    let (mut events, _event_log) = r4_daemon::events::spawn::<Logged>("r4-trajgen")
        .context("cannot start the event logging thread")?;
    r4_daemon::notify::ready();

    let mut generator = Generator::new(0, 0);
    // Counted per wake once the first plan exists (planning allocates; it happens on events).
    let mut audit = r4_rt::alloc_counter::AllocationAudit::new(20, r4_bus::loans_on_this_thread);
    r4_daemon::use_block_pool();
    while !stop_requested() {
        std::thread::sleep(WAKE);
        if generator.publishing() {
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
        if let Some(h) = history.take() {
            continue_after(h, &mut generator, &state, &mut events)?;
        }
        if let Some(e) = generator.follow(&state, &robot, &scenario, epoch_now)? {
            events.send(Logged(e));
        }
        publish(
            &mut generator,
            state.tick + a.window,
            &robot,
            &mut refs,
            &ready,
        )?;
    }
    r4_daemon::report_allocations("generator loop", &audit);
    info!("trajectory generator stopping");
    r4_daemon::notify::stopping();
    Ok(())
}

/// On the first State: continues after what an earlier generator published, if anything.
fn continue_after(
    history: r4_bus::Subscriber<Reference>,
    generator: &mut Generator,
    state: &State,
    events: &mut r4_daemon::events::EventSender<Logged>,
) -> anyhow::Result<()> {
    if let Some(r) = newest_near(history, state.tick)? {
        events.send(Logged(GenEvent::Continues {
            last_tick: r.tick,
            at: r.x_d,
        }));
        generator.resume_after(state, r);
    }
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
