//! `r4-controller --name NAME`: one controller instance. It loads `controllers/NAME.toml`
//! (which names the law), then for every State(k) computes Command(k) through the core's
//! `Controller` trait, active or in standby. It learns from the State whether it is active,
//! about to become active, or blending out; only then is it on the critical path and polls
//! before blocking. A standby instance only blocks and may answer late.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use clap::Parser;
use r4_bus::services::role;
use r4_bus::{
    Bus, Command, Event, Flow, Name, Notifier, Publisher, Reference, RoleClaim, State, Waiter,
    driver_flags,
};
use r4_daemon::events::{EventLog, EventSender};
use r4_daemon::{CommonArgs, stop_requested};
use r4_stack::{ControllerHost, ReferenceWindow};
use tracing::{info, warn};

#[derive(Parser)]
#[command(name = "r4-controller", version, about = "One r4 controller instance")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Controller instance: controllers/NAME.toml (or a path to a controller file).
    #[arg(long)]
    name: String,
    /// Poll this long before blocking while on the critical path, µs (default: robot.toml's).
    #[arg(long)]
    poll_us: Option<u64>,
    /// Take SCHED_FIFO at this priority on the control thread (refusals warn and go on).
    #[arg(long)]
    rt_priority: Option<u8>,
    /// Pin the control thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
}

/// Room for the generator's look-ahead window (it publishes ≤ 2000 ticks ahead).
const REFERENCE_WINDOW: usize = 8192;
/// Lockstep: how long to wait for the first reference of a run (the generator may start late).
const STARTUP_WAIT: Duration = Duration::from_secs(30);
/// States a standby instance may have queued when it wakes (all the State topic allows: 12.8 ms;
/// one that slept longer computes from the newest).
const STATE_BUFFER: usize = r4_bus::services::SHALLOW_BUFFER;

// One thread-local increment per allocation, then the system allocator: the control loop's
// heap use is audited on every run (logged at exit).
#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-controller", || run(Args::parse()))
}

/// What the control loop reports: handed to the logging thread (r4_daemon::events), never
/// logged on the loop, and folded to at most one line per kind per second.
#[derive(Clone, Copy, Debug)]
enum CtlEvent {
    /// The controller became active or went back to standby.
    Role { tick: u64, name: Name, active: bool },
    /// A new driver run: the controller's state was reset.
    DriverRestarted { tick: u64 },
}

impl r4_daemon::events::LoopEvent for CtlEvent {
    fn kind(&self) -> &'static str {
        match self {
            CtlEvent::Role { .. } => "role",
            CtlEvent::DriverRestarted { .. } => "driver restarted",
        }
    }

    fn level(&self) -> r4_daemon::events::Level {
        r4_daemon::events::Level::Info
    }

    fn describe(&self) -> String {
        match *self {
            CtlEvent::Role { tick, name, active } => format!(
                "tick {tick}: controller {name} is now {}",
                if active { "active" } else { "standby" }
            ),
            CtlEvent::DriverRestarted { tick } => {
                format!("tick {tick}: the driver restarted: controller state reset")
            }
        }
    }
}

fn run(a: Args) -> Result<(), String> {
    let (mut c, _claim, _event_log) = Ctl::open(&a)?;
    apply_rt(&a);
    info!(law = c.law, namespace = %a.common.namespace, "controller {} up, standby until the driver activates it", c.name);
    r4_daemon::notify::ready();
    let mut audit = r4_rt::alloc_counter::AllocationAudit::new(1000, r4_bus::loans_on_this_thread);
    r4_daemon::use_block_pool();
    while !stop_requested() {
        if c.take_batch()? {
            let newest = c.compute_batch()?;
            c.publish(newest)?;
        }
        audit.iteration();
    }
    r4_daemon::report_allocations("control loop", &audit);
    info!("controller {} stopping", c.name);
    r4_daemon::notify::stopping();
    Ok(())
}

/// Real-time scheduling of this process, when asked for; refusals are warnings.
fn apply_rt(a: &Args) {
    if a.rt_priority.is_none() && a.cpu.is_none() {
        return;
    }
    let rt = r4_rt::RtSetup::apply(&r4_rt::RtConfig {
        sched_fifo_priority: a.rt_priority,
        cpu: a.cpu,
        lock_memory: true,
        dma_latency_zero: false,
        prefault_stack_kb: 256,
    });
    for (what, why) in rt.report().refusals() {
        warn!("real-time setting refused ({what}): {why}");
    }
    // The settings last as long as the process.
    std::mem::forget(rt);
}

/// The controller process: its ports, its law and what it remembers between wake-ups.
struct Ctl {
    name: Name,
    law: &'static str,
    dt: f64,
    poll: Duration,
    lockstep_timeout: Duration,
    bus: Bus,
    states: Waiter<State>,
    refs: Waiter<Reference>,
    commands: Publisher<Command>,
    ready: Notifier,
    host: ControllerHost,
    window: ReferenceWindow,
    events: EventSender<CtlEvent>,
    /// The driver run seen last, and the one whose period was checked against ours.
    epoch: u64,
    dt_checked: u64,
    was_active: bool,
    /// States that queued up while this process was blocked (allocated once, here).
    batch: VecDeque<State>,
}

impl Ctl {
    /// Loads the configuration, opens the bus, claims the role and makes every port.
    fn open(a: &Args) -> Result<(Ctl, RoleClaim, EventLog), String> {
        let (robot, _scenario) = a.common.load()?;
        let src = a.common.source()?;
        let (name, cfg) = src.controller(&a.name).map_err(|e| e.to_string())?;
        info!(
            "config: controller `{name}` from {}",
            src.origin("controllers", &a.name)
        );
        let bus_name = Name::new(&name)
            .ok_or_else(|| format!("controller name `{name}` must be 1 to 32 bytes"))?;
        let dt = robot.dt();
        let e = |e: r4_bus::BusError| e.to_string();
        let bus = Bus::open(&a.common.namespace, &role::controller(&name)).map_err(e)?;
        // One process per instance name: a second one would act as the same controller.
        let claim = bus.claim_role().map_err(e)?;
        let states = bus
            .waiter::<State>(STATE_BUFFER, Duration::ZERO)
            .map_err(e)?;
        let refs = bus
            .waiter::<Reference>(r4_bus::services::DEEP_BUFFER, Duration::ZERO)
            .map_err(e)?;
        let commands = bus.publisher::<Command>().map_err(e)?;
        let ready = bus.notifier(Event::COMMAND_READY).map_err(e)?;
        let (events, event_log) = r4_daemon::events::spawn::<CtlEvent>("r4-controller")
            .map_err(|e| format!("cannot start the event logging thread: {e}"))?;
        let c = Ctl {
            name: bus_name,
            law: cfg.law(),
            dt,
            poll: Duration::from_micros(a.poll_us.unwrap_or(robot.driver.controller_poll_us)),
            lockstep_timeout: Duration::from_millis(robot.driver.lockstep_timeout_ms),
            host: ControllerHost::new(bus_name, cfg.build(robot.robot(), dt), robot.robot(), dt),
            window: ReferenceWindow::new(REFERENCE_WINDOW),
            bus,
            states,
            refs,
            commands,
            ready,
            events,
            epoch: 0,
            dt_checked: 0,
            was_active: false,
            batch: VecDeque::with_capacity(STATE_BUFFER + 1),
        };
        Ok((c, claim, event_log))
    }

    /// Waits up to 50 ms for a State, then takes every queued one (the newest STATE_BUFFER:
    /// an older backlog is dropped, never grown). False when none came.
    fn take_batch(&mut self) -> Result<bool, String> {
        let Some(first) = r4_daemon::unless_stopping(self.states.next(Duration::from_millis(50)))?
        else {
            return Ok(false);
        };
        let batch = &mut self.batch;
        batch.clear();
        batch.push_back(first);
        self.states
            .subscriber()
            .drain(|s| {
                if batch.len() > STATE_BUFFER {
                    batch.pop_front();
                }
                batch.push_back(*s);
            })
            .map_err(|e| e.to_string())?;
        Ok(true)
    }

    /// Every queued State is computed, so integrators and estimates see every tick; only the
    /// newest command is worth sending (older ticks are over for the driver).
    fn compute_batch(&mut self) -> Result<Option<Command>, String> {
        let mut newest = None;
        for i in 0..self.batch.len() {
            let state = self.batch[i];
            self.follow_driver(&state)?;
            let k = state.tick;
            let window = &mut self.window;
            self.refs
                .subscriber()
                .drain(|r| window.insert(r))
                .map_err(|e| e.to_string())?;
            if state.driver_flags & driver_flags::LOCKSTEP != 0 && self.window.get(k).is_none() {
                self.wait_for_reference(k)?;
            }
            let t0 = r4_rt::clock::now_ns();
            if let Some(mut cmd) = self.host.step(&state, self.window.get(k)) {
                cmd.compute_ns = r4_rt::clock::now_ns().saturating_sub(t0);
                newest = Some(cmd);
            }
        }
        Ok(newest)
    }

    /// A new driver run resets the law; its period must be ours.
    fn follow_driver(&mut self, state: &State) -> Result<(), String> {
        if state.driver_epoch != self.epoch {
            if self.epoch != 0 {
                self.events
                    .send(CtlEvent::DriverRestarted { tick: state.tick });
                self.host.reset();
            }
            self.epoch = state.driver_epoch;
            // iceoryx2 connects a notifier to a new listener at its first notify, and that
            // allocates: a standby controller would otherwise pay it on the control loop at
            // its first activation. One early wake of this driver run's listener (it drains
            // the commands it finds) connects it now.
            self.ready.notify().map_err(|e| e.to_string())?;
        }
        if self.dt_checked != self.epoch && state.tick > 0 {
            // State carries t_k = k·Δt of the driver: another Δt (another robot.toml) would
            // make every integral and derivative of this controller wrong.
            let (driver_dt, dt) = (state.t / state.tick as f64, self.dt);
            if ((driver_dt - dt) / dt).abs() > 1e-6 {
                return Err(format!(
                    "the driver runs at Δt = {driver_dt} s, this controller at {dt} s: \
                     start both with the same robot.toml (--config-dir)"
                ));
            }
            self.dt_checked = self.epoch;
        }
        Ok(())
    }

    /// Lockstep: results must not depend on timing, so wait for Reference(k); a generator
    /// gone for longer than the timeout means holding the last point. Slices of 10 ms: a
    /// generator that died (no live node) ends the wait early.
    fn wait_for_reference(&mut self, k: u64) -> Result<(), String> {
        let started = Instant::now();
        let deadline = started + self.lockstep_timeout.max(STARTUP_WAIT);
        while self.window.get(k).is_none() && Instant::now() < deadline && !stop_requested() {
            let slice_end = (Instant::now() + Duration::from_millis(10)).min(deadline);
            let window = &mut self.window;
            let waited = self.refs.wait_until(slice_end, |r| {
                window.insert(r);
                if r.tick >= k {
                    Flow::Done
                } else {
                    Flow::Continue
                }
            });
            r4_daemon::tolerate_stop(waited, r4_bus::Waited::TimedOut)?;
            let gone = started.elapsed() > Duration::from_millis(200)
                && !self.bus.is_alive(role::TRAJGEN).unwrap_or(true);
            let late =
                self.window.last_tick().is_some() && started.elapsed() > self.lockstep_timeout;
            if gone || late {
                break;
            }
        }
        Ok(())
    }

    /// Sends the newest command if it is for the newest State, wakes the driver when on the
    /// critical path, and follows this controller's role.
    fn publish(&mut self, newest: Option<Command>) -> Result<(), String> {
        let Some(state) = self.batch.back().copied() else {
            return Ok(());
        };
        let active = state.active == self.name;
        // On the critical path: active, about to be, or still blended from.
        let critical = active
            || state.next_active == self.name
            || (self.host.was_active_recently()
                && state.driver_flags & driver_flags::BLENDING != 0);
        if let Some(cmd) = newest.filter(|c| c.tick == state.tick) {
            self.commands.send(&cmd).map_err(|e| e.to_string())?;
            // Only the critical path wakes the driver; it drains standby commands every tick.
            if critical || state.driver_flags & driver_flags::LOCKSTEP != 0 {
                self.ready.notify().map_err(|e| e.to_string())?;
            }
        }
        if active != self.was_active {
            self.events.send(CtlEvent::Role {
                tick: state.tick,
                name: self.name,
                active,
            });
            self.was_active = active;
        }
        self.states
            .set_poll(if critical { self.poll } else { Duration::ZERO });
        Ok(())
    }
}
