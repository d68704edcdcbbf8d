//! `r4-driver`: the only process whose death stops motion. It owns the clock (tick k at
//! t_k = t₀ + k·Δt), the robot (the simulated R4 behind the `Hardware` trait), and safety.
//!
//! Per tick: publish State(k); collect Command(k) (poll, then block); apply the active
//! controller's (checked, blended, saturated) or the built-in hold; then, off the tick's
//! critical stretch, answer control requests and publish DriverStatus every `status_every`
//! ticks. Two modes, one protocol: `lockstep` waits for the commands it needs (deterministic),
//! `realtime` wakes at absolute deadlines and counts every miss.

mod control;
mod events;
mod ticklog;
mod watch;

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, ValueEnum};
use r4_bus::{Bus, Command, DriverStatus, Event, Flow, Name, State, TickLog, driver_mode};
use r4_daemon::{CommonArgs, epoch_now, stop_requested};
use r4_plant::{Hardware, SimPlant};
use r4_rt::{LatencyHistogram, Pacer};
use r4_stack::driver::DriverCore;
use r4_stack::sim::{driver_options, schedule};
use tracing::{info, warn};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Mode {
    /// Advance only when the needed commands have arrived: results independent of timing.
    Lockstep,
    /// Wake at absolute deadlines on CLOCK_MONOTONIC; a late command is a counted miss.
    Realtime,
}

/// The robot behind the driver, chosen at start: the simulator or EtherCAT drives.
type Robot = Box<dyn Hardware>;

#[derive(Parser)]
#[command(name = "r4-driver", version, about = "r4 driver: clock, robot, safety")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    mode: Mode,
    /// Stop after this many ticks (publishing State(N) last); default: run until SIGTERM.
    #[arg(long)]
    ticks: Option<u64>,
    /// Controller active from tick 0 (lockstep runs); it is also expected.
    #[arg(long)]
    activate: Option<String>,
    /// Controllers a lockstep driver waits for every tick (comma separated).
    #[arg(long, value_delimiter = ',')]
    expect: Vec<String>,
    /// Activate this controller as soon as it is healthy while none is active (systemd start).
    #[arg(long, env = "R4_DEFAULT_CONTROLLER")]
    auto_activate: Option<String>,
    /// Swap to this controller at --swap-at-tick.
    #[arg(long, requires = "swap_at_tick")]
    swap_to: Option<String>,
    #[arg(long, requires = "swap_to")]
    swap_at_tick: Option<u64>,
    /// The --swap-to swap skips the shadow gate (the guard still watches it).
    #[arg(long, requires = "swap_to")]
    force_swap: bool,
    /// Blend over this many ticks for --swap-to (default: robot.toml's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=r4_bus::Request::MAX_BLEND_TICKS))]
    blend_ticks: Option<u64>,
    /// Poll for commands this long before blocking, µs (default: robot.toml's).
    #[arg(long)]
    poll_us: Option<u64>,
    /// Publish DriverStatus and answer control requests every N ticks.
    #[arg(long, default_value_t = 100)]
    status_every: u64,
    /// Lockstep: how long to wait for the first commands and references of a run, s.
    #[arg(long, default_value_t = 30.0, value_parser = r4_rt::cli::positive_seconds)]
    startup_timeout_s: f64,
    /// Skip the real-time settings of robot.toml (SCHED_FIFO, affinity, mlockall, DMA latency).
    #[arg(long)]
    no_rt: bool,
    /// On exit, write the whole tick-jitter and state→command latency histograms to this file
    /// (tab-separated `series  upper_ns  count`, one line per non-empty bucket; `r4 bench`
    /// plots them).
    #[arg(long)]
    histograms_out: Option<std::path::PathBuf>,
    /// The robot to move, instead of robot.toml's `[driver] backend`: sim or ethercat.
    #[arg(long)]
    backend: Option<r4_config::Backend>,
    /// The EtherCAT network interface, instead of robot.toml's `[ethercat] interface`.
    #[arg(long)]
    ethercat_interface: Option<String>,
    /// Reset drives found in fault at start (an operator's decision, after checking them).
    #[arg(long)]
    reset_drive_faults: bool,
}

// One thread-local increment per allocation, then the system allocator: the control loop's
// heap use is audited on every run (logged at exit).
#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

/// Ticks before the allocation audit of the control loop starts (connections, first swaps).
const AUDIT_WARMUP_TICKS: u64 = 1000;

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-driver", || run(Args::parse()))
}

fn name(s: &str) -> anyhow::Result<Name> {
    Name::new(s).with_context(|| format!("`{s}` is not a valid controller name (1 to 32 bytes)"))
}

/// Everything the loop touches, built before the first tick.
struct Driver {
    core: DriverCore<Robot>,
    states: r4_bus::Publisher<State>,
    statuses: r4_bus::Publisher<DriverStatus>,
    /// Every tick, batched, for the logger, recorders and monitors.
    log: ticklog::TickLogOut,
    state_ready: r4_bus::Notifier,
    commands: r4_bus::Waiter<Command>,
    /// The generator's references: the swap guard's tracking error (drained every tick).
    references: r4_bus::Subscriber<r4_bus::Reference>,
    /// Control requests, received on the control thread (control.rs), answered here.
    control: control::Relay,
    dead: std::sync::mpsc::Receiver<Name>,
    jitter: LatencyHistogram,
    latency: LatencyHistogram,
    /// When State(k) was published, for the last PUBLISHED_AT_LEN ticks (a late command's
    /// latency is measured from its own State).
    published_at: [u64; PUBLISHED_AT_LEN as usize],
    audit: r4_rt::alloc_counter::AllocationAudit,
    overruns: u64,
    auto_activate: Option<Name>,
    status_every: u64,
    heartbeat: &'static r4_rt::Heartbeat,
    /// Holds, resumes, deaths: to the logging thread, never logged from the loop.
    events: r4_daemon::events::EventSender<events::DriverEvent>,
    /// The fallback code and active controller after the previous tick, and whether the
    /// fault was reported: transitions become events.
    last_fallback: u64,
    last_active: Name,
    fault_reported: bool,
    /// Swap decisions and rollbacks already told as events.
    told_swaps: u64,
    told_rollbacks: u64,
    /// Safety stops reported so far, and whether the newest is still latched.
    told_stops: u64,
    told_stopped: bool,
}

/// Ticks of State publication times kept for late commands.
const PUBLISHED_AT_LEN: u64 = 256;

pub static HEARTBEAT: r4_rt::Heartbeat = r4_rt::Heartbeat::new();

fn run(a: Args) -> anyhow::Result<()> {
    let (robot, scenario) = a.common.load()?;
    let core = build_core(&a, &robot, &scenario)?;
    let bus = Bus::open(&a.common.namespace, r4_bus::services::role::DRIVER)?;
    let _claim = bus.claim_role()?;
    if bus.stale_nodes_removed() > 0 {
        info!(
            "removed the resources of {} dead process(es)",
            bus.stale_nodes_removed()
        );
    }
    let (control_relay, _control_thread) = control::spawn(a.common.namespace.clone())?;
    let (events, _event_log) =
        r4_daemon::events::spawn("r4-driver").context("cannot start the event logging thread")?;
    let mut d = open_driver(&a, &robot, &bus, core, control_relay, events)?;
    // Under systemd: READY after the first tick, and the watchdog fed while the loop advances.
    r4_daemon::notify::spawn_watchdog(&HEARTBEAT)?;
    info!(
        mode = ?a.mode,
        scenario = %scenario.name,
        namespace = %a.common.namespace,
        active = %d.core.active_name(),
        "driver up"
    );
    let result = match a.mode {
        Mode::Lockstep => lockstep(
            &mut d,
            a.ticks,
            &robot,
            Duration::from_secs_f64(a.startup_timeout_s),
        ),
        Mode::Realtime => realtime(&mut d, a.ticks, &robot, a.no_rt),
    };
    finish(&mut d, &a, result.is_ok())?;
    result
}

/// The driver's core: the simulated robot, the schedule (scenario events, `--swap-to`), the
/// controllers it expects and the one it activates.
fn build_core(
    a: &Args,
    robot: &r4_config::RobotConfig,
    scenario: &r4_config::Scenario,
) -> anyhow::Result<DriverCore<Robot>> {
    let mut swaps = Vec::new();
    if let (Some(to), Some(t)) = (&a.swap_to, a.swap_at_tick) {
        swaps.push((t, to.clone(), a.blend_ticks));
    }
    let sched = schedule(scenario, &swaps, a.force_swap)?;
    let plant = open_robot(a, robot, scenario)?;
    let mode = match a.mode {
        Mode::Lockstep => driver_mode::LOCKSTEP,
        Mode::Realtime => driver_mode::REALTIME,
    };
    let mut core = DriverCore::new(
        plant,
        driver_options(robot, scenario, mode, epoch_now()),
        sched,
    );
    for e in &a.expect {
        core.register(name(e)?);
    }
    match (a.mode, &a.activate) {
        (Mode::Lockstep, Some(n)) => {
            core.activate_at_start(name(n)?);
        }
        (Mode::Realtime, Some(n)) => {
            // In real time the controller takes over once it is healthy, announced ahead
            // so that it is polling (on the critical path) when its first command counts.
            core.register(name(n)?);
        }
        _ => {}
    }
    Ok(core)
}

/// The simulated robot, or the EtherCAT drives brought up and enabled.
fn open_robot(
    a: &Args,
    robot: &r4_config::RobotConfig,
    scenario: &r4_config::Scenario,
) -> anyhow::Result<Robot> {
    let backend = a.backend.unwrap_or(robot.driver.backend);
    match backend {
        r4_config::Backend::Sim => {
            let plant = SimPlant::new(scenario.plant_params(robot))?;
            Ok(Box::new(plant))
        }
        r4_config::Backend::Ethercat => {
            let e = robot.ethercat.context(
                "backend ethercat: robot.toml has no [ethercat] table (interface and drives)",
            )?;
            let interface = match &a.ethercat_interface {
                Some(i) => r4_config::IfName::new(i)?.to_string(),
                None => e.interface.to_string(),
            };
            let opts = r4_ethercat::Options {
                interface: interface.clone(),
                joints: e.joints(),
                state_timeout: Duration::from_millis(e.state_timeout_ms),
                // Lockstep waits for its controller as long as it must: no watchdog there.
                watchdog: (a.mode == Mode::Realtime && e.watchdog_ms > 0)
                    .then(|| Duration::from_millis(e.watchdog_ms)),
                cycle_timeout: match a.mode {
                    Mode::Lockstep => LOCKSTEP_PDU_TIMEOUT,
                    Mode::Realtime => REALTIME_PDU_TIMEOUT,
                },
                reset_faults: a.reset_drive_faults,
                estop: e.estop_input,
            };
            let drives = r4_ethercat::Drives::open(opts)?;
            // the interface in use: --ethercat-interface's when given
            info!(
                interface = %interface,
                "EtherCAT: 4 drives in OP, enabled in cyclic synchronous torque mode"
            );
            Ok(Box::new(drives))
        }
    }
}

/// A process-data frame not back within this is lost (chosen: lockstep must not depend on
/// timing, so it waits long; real time cannot wait past a few ticks).
const LOCKSTEP_PDU_TIMEOUT: Duration = Duration::from_millis(100);
const REALTIME_PDU_TIMEOUT: Duration = Duration::from_millis(1);

/// The driver's ports and loop state around `core`.
fn open_driver(
    a: &Args,
    robot: &r4_config::RobotConfig,
    bus: &Bus,
    core: DriverCore<Robot>,
    control: control::Relay,
    events: r4_daemon::events::EventSender<events::DriverEvent>,
) -> anyhow::Result<Driver> {
    let poll = Duration::from_micros(a.poll_us.unwrap_or(robot.driver.poll_us));
    let command_buffer = <Command as r4_bus::Topic>::QOS.subscriber_max_buffer_size;
    Ok(Driver {
        core,
        states: bus.publisher::<State>()?,
        statuses: bus.publisher::<DriverStatus>()?,
        log: ticklog::TickLogOut::new(bus.publisher::<TickLog>()?),
        state_ready: bus.notifier(Event::STATE_READY)?,
        commands: bus.waiter::<Command>(command_buffer, poll)?,
        references: bus.subscriber::<r4_bus::Reference>(r4_bus::services::DEEP_BUFFER)?,
        control,
        dead: watch::spawn(a.common.namespace.clone())?,
        jitter: LatencyHistogram::new(),
        latency: LatencyHistogram::new(),
        published_at: [0; PUBLISHED_AT_LEN as usize],
        audit: r4_rt::alloc_counter::AllocationAudit::new(
            AUDIT_WARMUP_TICKS,
            r4_bus::loans_on_this_thread,
        ),
        overruns: 0,
        auto_activate: auto_activate(a)?,
        status_every: a.status_every.max(1),
        heartbeat: &HEARTBEAT,
        events,
        last_fallback: r4_bus::fallback::IDLE_HOLD,
        last_active: Name::NONE,
        fault_reported: false,
        told_swaps: 0,
        told_rollbacks: 0,
        told_stops: 0,
        told_stopped: false,
    })
}

/// The controller to activate once healthy: `--activate` in real time, or `--auto-activate`
/// unless systemd restarted the driver (a restart after a crash or a watchdog kill comes back
/// holding, as after any failure: only an operator's swap moves the robot again).
fn auto_activate(a: &Args) -> anyhow::Result<Option<Name>> {
    match (a.mode, &a.activate) {
        (Mode::Realtime, Some(n)) => Ok(Some(name(n)?)),
        _ => match a.auto_activate.as_deref() {
            Some(n) if r4_daemon::notify::service_restarted() => {
                warn!("restarted by systemd: not auto-activating {n}; holding until `r4 swap {n}`");
                Ok(None)
            }
            n => n.map(name).transpose(),
        },
    }
}

/// After the loop: STOPPING, the allocation audit, the final State and status (so a
/// recorder sees the last applied torque), the histograms, the counters.
fn finish(d: &mut Driver, a: &Args, loop_ok: bool) -> anyhow::Result<()> {
    r4_daemon::notify::stopping();
    r4_daemon::report_allocations("control loop", &d.audit);
    if loop_ok && a.ticks.is_some() {
        let s = d.core.begin_tick();
        publish_tick(d, &s)?;
        end_tick_log(d)?;
    }
    d.log.flush()?;
    publish_status(d)?;
    if let Some(path) = &a.histograms_out {
        write_histograms(path, d)
            .with_context(|| format!("cannot write the histograms to {}", path.display()))?;
    }
    // Drives to switch on disabled, then the bus out of OP (nothing for the simulator).
    if let Err(e) = d.core.shutdown_hardware() {
        warn!("robot shutdown: {e}");
    }
    let st = d.core.status();
    info!(
        tick = st.tick,
        missed = st.missed_ticks,
        rejected = st.rejected_commands,
        saturated = st.saturated_commands,
        overruns = d.overruns,
        blend_fallbacks = d.core.blend_fallbacks(),
        "driver stopping"
    );
    Ok(())
}

/// The driver's histograms as `series\tupper_ns\tcount` lines (series: jitter, latency).
fn write_histograms(path: &std::path::Path, d: &Driver) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        out,
        "# r4-driver histograms: tick jitter (wake-up lateness) and state→command latency, ns"
    )?;
    for (series, h) in [("jitter", &d.jitter), ("latency", &d.latency)] {
        for (ns, count) in h.buckets() {
            writeln!(out, "{series}\t{ns}\t{count}")?;
        }
    }
    out.flush()
}

fn publish_tick(d: &mut Driver, s: &State) -> anyhow::Result<()> {
    d.states.send(s)?;
    d.state_ready.notify()?;
    // The simulation's truth travels in the tick log only: no controller may read it.
    d.log.begin(s, d.core.truth().as_ref());
    Ok(())
}

/// Ends tick k for the tick log (after `finish_tick`, off the critical stretch).
fn end_tick_log(d: &mut Driver) -> anyhow::Result<()> {
    Ok(d.log.end()?)
}

fn status(d: &Driver) -> DriverStatus {
    let mut s = d.core.status();
    s.jitter_p50_ns = d.jitter.percentile(50.0);
    s.jitter_p99_ns = d.jitter.percentile(99.0);
    s.jitter_p999_ns = d.jitter.percentile(99.9);
    s.jitter_max_ns = d.jitter.max();
    s.latency_p50_ns = d.latency.percentile(50.0);
    s.latency_p99_ns = d.latency.percentile(99.0);
    s.latency_p999_ns = d.latency.percentile(99.9);
    s.latency_max_ns = d.latency.max();
    s.overruns = d.overruns;
    s
}

fn publish_status(d: &mut Driver) -> anyhow::Result<()> {
    let s = status(d);
    d.statuses.send(&s)?;
    Ok(())
}

/// The references received since the last tick, for the swap guard. In lockstep Reference(k)
/// is among them: the controllers waited for it before sending Command(k).
fn take_references(d: &mut Driver) -> anyhow::Result<()> {
    let core = &mut d.core;
    d.references.drain(|r| core.offer_reference(r))?;
    Ok(())
}

/// Turns what changed in the core during the last tick into events: entering or leaving the
/// hold (with the reason), a fault, a swap decided or rolled back. Reads a few fields;
/// allocates nothing.
fn note_transitions(d: &mut Driver) {
    note_swaps(d);
    note_safety(d);
    use events::DriverEvent as E;
    use r4_bus::fallback;
    let fb = d.core.fallback();
    let tick = d.core.tick();
    if fb != d.last_fallback {
        if fb == fallback::NONE {
            d.events.send(E::Resume {
                tick,
                to: d.core.active_name(),
            });
        } else if d.last_fallback == fallback::NONE {
            d.events.send(E::Hold {
                tick,
                reason: fb,
                from: d.last_active,
            });
        }
        d.last_fallback = fb;
    }
    if fb == fallback::NONE {
        d.last_active = d.core.active_name();
    }
    if !d.fault_reported
        && let Some(f) = d.core.fault()
    {
        d.fault_reported = true;
        let (kind, slave, code) = f.status_codes();
        d.events.send(E::Fault {
            tick,
            kind,
            slave,
            code,
        });
    }
}

/// A safety stop latched, or cleared, since the last tick, as an event.
fn note_safety(d: &mut Driver) {
    use r4_stack::supervisor::SafetyState;
    let sup = d.core.supervisor();
    let stopped = sup.state() != SafetyState::Ok;
    if sup.stops() != d.told_stops
        && let Some(c) = sup.last_cause()
    {
        d.events.send(events::DriverEvent::SafetyStop {
            tick: c.tick,
            kind: c.kind.code(),
            joint: c.joint.map_or(u64::MAX, |j| j as u64),
            value: c.value,
            limit: c.limit,
            category: sup.category().code(),
        });
    } else if d.told_stopped && !stopped {
        d.events.send(events::DriverEvent::SafetyReset {
            tick: d.core.tick(),
        });
    }
    d.told_stops = sup.stops();
    d.told_stopped = stopped;
}

/// A swap the driver decided (switched, refused by the shadow gate) or rolled back since the
/// last tick, as an event.
fn note_swaps(d: &mut Driver) {
    let st = d.core.status_counts();
    if st.0 == d.told_swaps && st.1 == d.told_rollbacks {
        return;
    }
    if let Some(r) = d.core.last_swap_record() {
        d.events.send(events::DriverEvent::Swap(r));
    }
    (d.told_swaps, d.told_rollbacks) = st;
}

/// Between ticks, every `status_every`: control requests, dead controllers, auto-activation,
/// status. Nothing here blocks.
fn housekeeping(d: &mut Driver, realtime: bool) -> anyhow::Result<()> {
    while let Ok(n) = d.dead.try_recv() {
        d.events.send(events::DriverEvent::Died {
            tick: d.core.tick(),
            name: n,
            active: d.core.active_name() == n,
        });
        d.core.controller_died(&n);
    }
    if realtime {
        // A controller silent for 0.5 s is lost (its process may hang without dying).
        d.core.expire_silent(0.5);
    }
    // Only at start-up: after a controller died the driver holds until an operator swaps,
    // never re-activating on its own.
    if let Some(n) = d.auto_activate {
        let never_active = d.core.status().last_swap_to.is_none()
            && d.core.status().fallback == r4_bus::fallback::IDLE_HOLD;
        if never_active
            && d.core.active_name().is_none()
            && let Ok(at) = d.core.request_swap(&n, None, false)
        {
            d.events
                .send(events::DriverEvent::AutoActivate { at, name: n });
            d.auto_activate = None;
        }
    }
    let st = status(d);
    let core = &mut d.core;
    d.control
        .serve(|req, deadline| core.answer(req, deadline, r4_rt::clock::now_ns(), &st));
    publish_status(d)
}

fn lockstep(
    d: &mut Driver,
    ticks: Option<u64>,
    robot: &r4_config::RobotConfig,
    startup: Duration,
) -> anyhow::Result<()> {
    r4_daemon::use_block_pool();
    d.core.start_hardware().context("starting the robot")?;
    let timeout = Duration::from_millis(robot.driver.lockstep_timeout_ms);
    let mut announced = false;
    while !stop_requested() && ticks.is_none_or(|n| d.core.tick() < n) {
        let s = d.core.begin_tick();
        publish_tick(d, &s)?;
        let k = s.tick;
        let wait = if k == 0 { startup } else { timeout };
        let needs_any = !d.core.has_needed() || d.core.active_name() != Name::NONE;
        let deadline = Instant::now()
            + if needs_any {
                wait
            } else {
                Duration::from_millis(1)
            };
        // Wait in slices: between them, a controller whose process died (the watch thread
        // saw it) ends the wait at once; only a live but silent one costs the whole timeout.
        let waited = loop {
            let core = &mut d.core;
            let log = &mut d.log;
            let slice_end = (Instant::now() + Duration::from_millis(10)).min(deadline);
            let w = d.commands.wait_until(slice_end, |c| {
                log.command(c);
                core.offer(c);
                if core.has_needed() && needs_any {
                    Flow::Done
                } else {
                    Flow::Continue
                }
            });
            let w = r4_daemon::tolerate_stop(w, r4_bus::Waited::Done)?;
            if w == r4_bus::Waited::Done || Instant::now() >= deadline || stop_requested() {
                break w;
            }
            // A process that subscribed after State(k) was sent gets it (the service keeps a
            // history of one) only when the publisher updates its connections.
            let _ = d.states.update_connections();
            // Readers of the tick log get the ticks before this one while it waits.
            d.log.flush()?;
            // Dead controllers, control requests (`r4 status` answers while a lockstep driver
            // waits), status.
            housekeeping(d, false)?;
            if needs_any && d.core.has_needed() {
                break r4_bus::Waited::Done;
            }
        };
        if waited == r4_bus::Waited::TimedOut && !d.core.has_needed() {
            // Whoever did not answer in time is taken as gone (its process may hang).
            let (names, n) = missing(&d.core);
            for name in &names[..n] {
                d.events.send(events::DriverEvent::Lost {
                    tick: k,
                    name: *name,
                    waited_ms: wait.as_millis() as u64,
                });
                d.core.controller_died(name);
            }
        }
        take_references(d)?;
        // A fault is reported once, as an event (the robot stays in its hold).
        let _ = d.core.finish_tick();
        note_transitions(d);
        end_tick_log(d)?;
        if !announced {
            // The first tick ran: tell systemd (from the notify thread, not from here).
            r4_daemon::notify::ready_from_loop();
            announced = true;
        }
        d.heartbeat.beat();
        d.audit.iteration();
        if k.is_multiple_of(d.status_every) {
            housekeeping(d, false)?;
        }
    }
    Ok(())
}

/// Controllers the core still waits for (in a fixed array: no allocation in the loop).
fn missing(core: &DriverCore<Robot>) -> ([Name; r4_bus::MAX_CONTROLLERS], usize) {
    let st = core.status();
    let mut out = [Name::NONE; r4_bus::MAX_CONTROLLERS];
    let mut n = 0;
    for c in &st.controllers[..st.n_controllers as usize] {
        if !core.has_command_from(&c.name) && core.is_needed(&c.name) {
            out[n] = c.name;
            n += 1;
        }
    }
    (out, n)
}

/// robot.toml's real-time settings, taken by the calling (control) thread; refusals warn.
fn realtime_setup(rt: &r4_config::RealtimeSettings) -> r4_rt::RtSetup {
    let setup = r4_rt::RtSetup::apply(&r4_rt::RtConfig {
        sched_fifo_priority: rt.sched_fifo_priority,
        cpu: rt
            .cpu
            .filter(|&c| c < std::thread::available_parallelism().map_or(1, |n| n.get())),
        lock_memory: rt.lock_memory,
        dma_latency_zero: rt.dma_latency_zero,
        prefault_stack_kb: 256,
    });
    for (what, why) in setup.report().refusals() {
        warn!("real-time setting refused ({what}): {why}; going on without it");
    }
    info!("real time: {}", setup.report());
    setup
}

fn realtime(
    d: &mut Driver,
    ticks: Option<u64>,
    robot: &r4_config::RobotConfig,
    no_rt: bool,
) -> anyhow::Result<()> {
    let rt = &robot.driver.realtime;
    let _rt = (!no_rt).then(|| realtime_setup(rt));
    r4_daemon::use_block_pool();
    // The drives' watchdog starts now, not during the set-up above.
    d.core.start_hardware().context("starting the robot")?;
    let period_ns = (robot.dt() * 1e9).round() as u64;
    let budget_ns = robot.driver.command_budget_us * 1000;
    let mut pacer = Pacer::new(period_ns, rt.spin_us * 1000);
    let mut announced = false;
    while !stop_requested() && ticks.is_none_or(|n| d.core.tick() < n) {
        let wake = pacer.wait_next();
        d.jitter.record(wake.late_ns);
        if wake.skipped > 0 {
            d.overruns += wake.skipped;
            d.core.add_missed(wake.skipped);
        }
        let s = d.core.begin_tick();
        let t_pub = r4_rt::clock::now_ns();
        publish_tick(d, &s)?;
        let deadline = Instant::now()
            + Duration::from_nanos(
                (wake.deadline_ns + budget_ns).saturating_sub(r4_rt::clock::now_ns()),
            );
        d.published_at[(s.tick % PUBLISHED_AT_LEN) as usize] = t_pub;
        take_commands(d, &s, t_pub, deadline)?;
        take_references(d)?;
        let _ = d.core.finish_tick();
        note_transitions(d);
        end_tick_log(d)?;
        if !announced {
            // The first tick ran: tell systemd (from the notify thread, not from here).
            r4_daemon::notify::ready_from_loop();
            announced = true;
        }
        d.heartbeat.beat();
        d.audit.iteration();
        if s.tick.is_multiple_of(d.status_every) {
            housekeeping(d, true)?;
        }
    }
    Ok(())
}

/// Real time, tick k: offers the commands that come until the needed ones are in (or the
/// deadline), then every other one already queued. iceoryx2 hands samples out publisher by
/// publisher, always from the first that has one: a wait that ends at its first sample (in the
/// idle hold nothing is needed) would take one command a tick, always the same controller's,
/// while the others' queues overflowed unread until they were taken as silent.
fn take_commands(d: &mut Driver, s: &State, t_pub: u64, deadline: Instant) -> anyhow::Result<()> {
    let core = &mut d.core;
    let latency = &mut d.latency;
    let published_at = &d.published_at;
    let log = &mut d.log;
    let mut offer = |c: &Command| {
        log.command(c);
        let verdict = core.offer(c);
        if c.controller == s.active {
            if verdict.accepted() {
                latency.record(r4_rt::clock::now_ns().saturating_sub(t_pub));
            } else if verdict == r4_stack::Offer::Stale && c.tick + PUBLISHED_AT_LEN > s.tick {
                // Too late to apply (a miss, counted), but its latency belongs in the
                // distribution: leaving it out would hide the tail.
                let sent = published_at[(c.tick % PUBLISHED_AT_LEN) as usize];
                latency.record(r4_rt::clock::now_ns().saturating_sub(sent));
            }
        }
        core.has_needed()
    };
    let waited =
        d.commands.wait_until(
            deadline,
            |c| {
                if offer(c) { Flow::Done } else { Flow::Continue }
            },
        );
    r4_daemon::tolerate_stop(waited, r4_bus::Waited::Done)?;
    let drained = d.commands.subscriber().drain(|c| {
        offer(c);
    });
    r4_daemon::tolerate_stop(drained, 0)?;
    Ok(())
}
