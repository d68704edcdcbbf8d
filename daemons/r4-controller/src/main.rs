//! `r4-controller --name NAME`: one controller instance. It loads `controllers/NAME.toml`
//! (which names the law), then for every State(k) computes Command(k) through the core's
//! `Controller` trait, active or in standby. It learns from the State whether it is active,
//! about to become active, or blending out; only then is it on the critical path and polls
//! before blocking. A standby instance only blocks and may answer late. The tick protocol is
//! `r4_client`'s, the library users write their own controllers with; an instance whose file
//! says `law = "external"` is such a program, and this process executes it.

use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;
use r4_bus::Name;
use r4_client::{Client, Options, Tick};
use r4_config::laws::ExternalParams;
use r4_daemon::CommonArgs;
use r4_daemon::events::EventSender;
use r4_stack::ControllerHost;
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

fn run(a: Args) -> anyhow::Result<()> {
    let (robot, scenario) = a.common.load()?;
    let src = a.common.source()?;
    let (name, cfg) = src.controller(&a.name)?;
    let origin = src.origin("controllers", &a.name);
    info!("config: controller `{name}` from {origin}");
    let mut opts = Options::new(&a.common.namespace, &name, &robot);
    if let Some(us) = a.poll_us {
        opts.poll = Duration::from_micros(us);
    }
    apply_rt(&a);
    let law = match (
        cfg.build(robot.robot(), robot.dt()),
        cfg.params::<ExternalParams>(),
    ) {
        (Some(law), _) => law,
        (None, Some(x)) => return exec_external(opts, x, &origin),
        (None, None) => bail!("{origin}: law `{}` is built in no process", cfg.law()),
    };
    let mut client = Client::open(&opts)?;
    let (mut events, _event_log) = r4_daemon::events::spawn::<CtlEvent>("r4-controller")
        .context("cannot start the event logging thread")?;
    info!(law = cfg.law(), namespace = %a.common.namespace, "controller {name} up, standby until the driver activates it");
    r4_daemon::notify::ready();
    let mut host = ControllerHost::new(client.name(), law, robot.robot(), robot.dt());
    // The scenario's gain changes of this instance, at their ticks (lockstep: every run alike).
    host.tuning_mut().schedule_scenario(&scenario)?;
    let (mut params, _param_thread) = r4_client::params::spawn(&a.common.namespace, &name)?;
    let mut audit = r4_rt::alloc_counter::AllocationAudit::new(1000, r4_bus::loans_on_this_thread);
    r4_daemon::use_block_pool();
    while let Some(tick) = client.next_tick()? {
        step(&mut client, &mut host, &mut events, &tick)?;
        // live gain changes: the ones this step made go out, new requests wait for the next
        let (tuning, gains) = host.tuning_and_gains();
        params.between_ticks(tuning, gains, tick.state.tick);
        audit.iteration();
    }
    r4_daemon::report_allocations("control loop", &audit);
    info!("controller {name} stopping");
    r4_daemon::notify::stopping();
    Ok(())
}

/// One State: the law's Command(k) (sent if it is for the newest State), and the role events.
fn step(
    client: &mut Client,
    host: &mut ControllerHost,
    events: &mut EventSender<CtlEvent>,
    tick: &Tick,
) -> anyhow::Result<()> {
    let k = tick.state.tick;
    if tick.new_run {
        events.send(CtlEvent::DriverRestarted { tick: k });
        host.reset();
    }
    // The host holds a missing reference itself, exactly as the client did (same inputs).
    let received = (!tick.held).then_some(&tick.reference);
    let t0 = r4_rt::clock::now_ns();
    if let Some(mut cmd) = host.step(&tick.state, received) {
        cmd.compute_ns = r4_rt::clock::now_ns().saturating_sub(t0);
        // The driver judges the built-in laws' commands as it judges everyone's.
        client.send_command(tick, &cmd)?;
    }
    if tick.activated || tick.deactivated {
        events.send(CtlEvent::Role {
            tick: k,
            name: client.name(),
            active: tick.active,
        });
    }
    Ok(())
}

/// `law = "external"`: this process becomes the instance's program (same pid, so systemd,
/// `r4 run` and a `kill` reach it), with the contract of `r4_client::env` in its environment.
/// Scheduling and CPU set by `--rt-priority`/`--cpu` carry over; the program claims the
/// instance name itself.
fn exec_external(mut opts: Options, x: &ExternalParams, origin: &str) -> anyhow::Result<()> {
    use std::os::unix::process::CommandExt;
    opts.params = x.params.clone();
    opts.tunable = x.tunable;
    info!(
        "controller {}: law external, executing {:?}",
        opts.name, x.command
    );
    let err = std::process::Command::new(&x.command[0])
        .args(&x.command[1..])
        .envs(opts.to_env())
        .exec();
    Err(err).with_context(|| {
        format!(
            "controller `{}` ({origin}): cannot execute `{}`",
            opts.name, x.command[0]
        )
    })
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
