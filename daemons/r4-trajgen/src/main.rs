//! `r4-trajgen`: the pick-and-place plan as a process. On the first State it sees (and after a
//! driver restart) it plans from the measured position — an approach to the cycle's start, then
//! the cycles — and publishes Reference(j) for every tick up to `window` ticks ahead of the
//! driver. Off the critical path: it only blocks and works in batches. A restarted generator
//! re-plans from where the robot is, so the reference never jumps.

use std::time::Duration;

use clap::Parser;
use r4_bus::{Bus, Event, Reference, State};
use r4_daemon::{epoch_now, stop_requested, CommonArgs};
use r4_stack::sim::{plan_from, with_cycles};
use tracing::info;

#[derive(Parser)]
#[command(name = "r4-trajgen", version, about = "r4 trajectory generator")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of cycles (default: the scenario's); 0 repeats forever.
    #[arg(long)]
    cycles: Option<u64>,
    /// How far ahead of the driver references are published, ticks.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=2000))]
    window: u64,
}

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-trajgen", || run(Args::parse()))
}

fn run(a: Args) -> Result<(), String> {
    let (robot, scenario) = a.common.load()?;
    let scenario = with_cycles(&scenario, a.cycles);
    let bus = Bus::open(&a.common.namespace, "trajgen").map_err(|e| e.to_string())?;
    let mut states = bus.waiter::<State>(64, Duration::ZERO).map_err(|e| e.to_string())?;
    let mut refs = bus.publisher::<Reference>().map_err(|e| e.to_string())?;
    let ready = bus.notifier(Event::REFERENCE_READY).map_err(|e| e.to_string())?;
    info!(scenario = %scenario.name, cycles = scenario.cycle.cycles, "trajectory generator up, waiting for the driver");

    let mut plan = None;
    let mut driver_epoch = 0;
    let mut next = 0u64;
    while !stop_requested() {
        // Wake on a State, then take every queued one: only the newest matters here.
        let Some(mut state) = r4_daemon::unless_stopping(states.next(Duration::from_millis(50)))? else {
            continue;
        };
        states.subscriber().drain(|s| state = *s).map_err(|e| e.to_string())?;
        if plan.is_none() || state.driver_epoch != driver_epoch {
            let p = plan_from(&robot, &scenario, &state, epoch_now())?;
            info!(
                tick = state.tick,
                from = ?state.x,
                approach_ticks = p.cycles_start_tick() - p.start_tick(),
                end_tick = p.end_tick(),
                peak_accel_mps2 = p.peak_accel(),
                "planned from the measured position"
            );
            next = state.tick;
            driver_epoch = state.driver_epoch;
            plan = Some(p);
        }
        let Some(p) = &plan else { continue };
        let until = state.tick + a.window;
        let mut sent = false;
        while next <= until {
            refs.send(&p.reference(next)).map_err(|e| e.to_string())?;
            next += 1;
            sent = true;
        }
        if sent {
            ready.notify().map_err(|e| e.to_string())?;
        }
    }
    info!("trajectory generator stopping");
    Ok(())
}
