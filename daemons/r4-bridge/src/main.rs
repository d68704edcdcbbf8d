//! `r4-bridge`: one cell (one stack) published over Zenoh, so a desk can watch, record and
//! (when allowed) operate it from another machine.
//!
//! It attaches the way the logger does: it reads the driver's tick log (16 ticks per sample),
//! the generator's references, the driver's and the logger's statuses and the live gain
//! events, never the 10 kHz State and Command topics, only polls, and its iceoryx2 queues
//! overflow safely: a stalled bridge or network loses samples and never slows the stack.
//!
//! Under `r4/<cell>/` it publishes, in the bus's own layouts (`r4_remote::wire`):
//! `ticklog` (every sample, packed), `reference` (each drain's as one batch),
//! `driver_status`, `logger_status`, `events`; `bridge` (its own status, JSON, once a
//! second); a liveliness token `alive`; and answers `schema` (`r4 schema --json` with the
//! keys). A congested link drops messages (after Zenoh's `wait_before_drop`, 50 ms with r4's
//! defaults) rather than stall the bridge; the remote side counts what never came.
//!
//! Remote operation (`control/driver`, `control/params/NAME`) is refused unless the bridge is
//! given an allow-list (`--allow`), which becomes Zenoh's access control (acl.rs), or a Zenoh
//! configuration with access control of its own.

use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use clap::Parser;
use r4_bus::services::{DEEP_BUFFER, role};
use r4_bus::{Bus, DriverStatus, LoggerStatus, ParamEvent, Reference, Subscriber, TickLog, Topic};
use r4_daemon::stop_requested;
use r4_log::gaps::GapTracker;
use r4_remote::stream::{Remote, encoding_of};
use r4_remote::wire::{self, Wire};
use r4_remote::{Cell, Keys, ZenohArgs};
use serde_json::json;
use tracing::{info, warn};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

mod acl;
mod relay;
use relay::{Operation, Relay};

#[derive(Parser)]
#[command(
    name = "r4-bridge",
    version,
    about = "r4 bridge: a running stack published over Zenoh under r4/<cell>/…"
)]
struct Args {
    /// The stack to publish (its namespace, scenario and configuration, as its daemons have
    /// them: a remote logger names its file's topics and log times by them).
    #[command(flatten)]
    common: r4_daemon::CommonArgs,
    /// The cell's name on the network (`r4/<cell>/…`); under systemd from /etc/r4/r4.env.
    #[arg(long, env = "R4_CELL")]
    cell: Option<Cell>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Allow remote operation (swaps, parameter changes) for this Zenoh subject:
    /// interface:NAME, user:NAME, cert:COMMON_NAME or zid:ZENOH_ID; repeatable. Without one,
    /// remote operation is off (unless the Zenoh configuration brings its own access control).
    #[arg(
        long = "allow",
        value_name = "SUBJECT",
        env = "R4_BRIDGE_ALLOW",
        value_delimiter = ','
    )]
    allow: Vec<acl::Subject>,
}

/// Between two drains: 2 ms is 20 ticks, far below every queue's depth.
const DRAIN_PERIOD: Duration = Duration::from_millis(2);
/// The bridge's own status period.
const STATUS_PERIOD: Duration = Duration::from_secs(1);

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-bridge", || run(Args::parse()))
}

struct Subs {
    log: Subscriber<TickLog>,
    reference: Subscriber<Reference>,
    driver: Subscriber<DriverStatus>,
    logger: Subscriber<LoggerStatus>,
    events: Subscriber<ParamEvent>,
}

/// One key's publisher and what went through it.
struct Out {
    publisher: zenoh::pubsub::Publisher<'static>,
    messages: u64,
    bytes: u64,
    failed: u64,
}

impl Out {
    fn declare<T: Remote>(
        session: &zenoh::Session,
        keys: &Keys,
        cc: CongestionControl,
    ) -> anyhow::Result<Out> {
        let key = T::key(keys);
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(encoding_of(&T::schema()))
            .congestion_control(cc)
            .wait()
            .map_err(|e| anyhow!("declaring the publisher {key}: {e}"))?;
        Ok(Out {
            publisher,
            messages: 0,
            bytes: 0,
            failed: 0,
        })
    }

    fn put(&mut self, bytes: Vec<u8>) {
        let n = bytes.len() as u64;
        match self.publisher.put(bytes).wait() {
            Ok(()) => {
                self.messages += 1;
                self.bytes += n;
            }
            Err(e) => {
                self.failed += 1;
                if self.failed == 1 {
                    warn!("cannot publish on {}: {e}", self.publisher.key_expr());
                }
            }
        }
    }

    fn json(&self) -> serde_json::Value {
        json!({"messages": self.messages, "bytes": self.bytes, "failed": self.failed})
    }
}

struct Outs {
    log: Out,
    reference: Out,
    driver: Out,
    logger: Out,
    events: Out,
    bridge: zenoh::pubsub::Publisher<'static>,
}

fn operation(a: &Args) -> anyhow::Result<Operation> {
    let file_acl = a.zenoh.file_has_access_control()?;
    Ok(match (a.allow.is_empty(), file_acl) {
        (true, false) => Operation::Off,
        (true, true) => Operation::ConfigAcl,
        (false, false) => Operation::AllowList(a.allow.iter().map(ToString::to_string).collect()),
        (false, true) => bail!(
            "--allow and a Zenoh configuration with its own access control: give one of the two"
        ),
    })
}

fn run(a: Args) -> anyhow::Result<()> {
    let cell = a.cell.clone().ok_or_else(|| {
        anyhow!("no cell name: give --cell NAME, or R4_CELL (in /etc/r4/r4.env for the service)")
    })?;
    let keys = Keys::new(&cell);
    let op = operation(&a)?;
    let mut config = a.zenoh.config()?;
    if !a.allow.is_empty() {
        let acl = acl::access_control(&keys, &a.allow).to_string();
        config
            .insert_json5("access_control", &acl)
            .map_err(|e| anyhow!("the access control made from --allow: {e}"))?;
    }
    let bus = Bus::open(&a.common.namespace, role::BRIDGE)?;
    let _claim = bus.claim_role()?;
    let mut subs = Subs {
        log: bus.subscriber::<TickLog>(TickLog::QOS.subscriber_max_buffer_size)?,
        reference: bus.subscriber::<Reference>(DEEP_BUFFER)?,
        driver: bus.subscriber::<DriverStatus>(DriverStatus::QOS.subscriber_max_buffer_size)?,
        logger: bus.subscriber::<LoggerStatus>(LoggerStatus::QOS.subscriber_max_buffer_size)?,
        events: bus.subscriber::<ParamEvent>(ParamEvent::QOS.subscriber_max_buffer_size)?,
    };
    let session = r4_remote::session::open(config).context("r4-bridge's Zenoh session")?;
    let mut outs = declare(&session, &keys)?;
    let schema_q = session
        .declare_queryable(keys.schema())
        .wait()
        .map_err(|e| anyhow!("declaring {}: {e}", keys.schema()))?;
    let (robot, scenario) = a.common.load()?;
    let cell_info = json!({
        "cell": cell.as_str(),
        "namespace": a.common.namespace,
        "dt_ns": (robot.dt() * 1e9).round() as u64,
        "scenario": scenario.name,
    });
    let schema = schema_json(&bus, &keys, cell_info);
    let mut relay = Relay::new(&session, &keys, op.clone())?;
    // Last: a client that sees the token finds every key and queryable already there.
    let _alive = session
        .liveliness()
        .declare_token(keys.alive())
        .wait()
        .map_err(|e| anyhow!("declaring {}: {e}", keys.alive()))?;
    info!(cell = %cell, namespace = %a.common.namespace, listen = ?a.zenoh.listen, connect = ?a.zenoh.connect,
        zid = %session.zid(), "bridge up: remote operation {}", op.label());
    r4_daemon::notify::ready();
    let started = Instant::now();
    let mut last_status = Instant::now() - STATUS_PERIOD;
    let mut input = GapTracker::per_tick();
    while !stop_requested() {
        let tick = forward(&mut subs, &mut outs, &mut input)?;
        while let Ok(Some(q)) = schema_q.try_recv() {
            if let Err(e) = q.reply(keys.schema(), schema.clone()).wait() {
                warn!("cannot answer a schema query: {e}");
            }
        }
        relay.answer(&bus);
        if last_status.elapsed() >= STATUS_PERIOD {
            let st = bridge_status(&bus, &a, &op, &outs, &relay, &input, tick, started);
            if let Err(e) = outs.bridge.put(st.to_string()).wait() {
                warn!("cannot publish the bridge's status: {e}");
            }
            r4_daemon::notify::status(&format!(
                "cell {cell}: {} tick-log messages, {:.1} MB sent",
                outs.log.messages,
                outs.log.bytes as f64 / 1e6
            ));
            last_status = Instant::now();
        }
        std::thread::sleep(DRAIN_PERIOD);
    }
    r4_daemon::notify::stopping();
    info!(cell = %cell, "bridge stopping: {} tick-log messages, {:.1} MB sent", outs.log.messages, outs.log.bytes as f64 / 1e6);
    Ok(())
}

fn declare(session: &zenoh::Session, keys: &Keys) -> anyhow::Result<Outs> {
    // The network never holds the bridge up: a message that finds no room within Zenoh's
    // `wait_before_drop` (50 ms with r4's defaults) is dropped, and the remote side counts it
    // lost. Blocking instead (Zenoh's Block) stalled the bridge for the 5 s of Zenoh's
    // `wait_before_close` when a link went down, and its routes did not recover after.
    let cc = CongestionControl::Drop;
    let bridge = session
        .declare_publisher(keys.bridge())
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .congestion_control(cc)
        .wait()
        .map_err(|e| anyhow!("declaring {}: {e}", keys.bridge()))?;
    Ok(Outs {
        log: Out::declare::<TickLog>(session, keys, cc)?,
        reference: Out::declare::<Reference>(session, keys, cc)?,
        driver: Out::declare::<DriverStatus>(session, keys, cc)?,
        logger: Out::declare::<LoggerStatus>(session, keys, cc)?,
        events: Out::declare::<ParamEvent>(session, keys, cc)?,
        bridge,
    })
}

/// Drains every subscription and publishes what it found; the newest tick seen.
fn forward(
    subs: &mut Subs,
    outs: &mut Outs,
    input: &mut GapTracker,
) -> anyhow::Result<Option<u64>> {
    let mut newest = None;
    let mut logs = Vec::new();
    let n = subs.log.drain(|l| logs.push(*l))?;
    let full = n >= subs.log.buffer_size();
    for l in &logs {
        for r in l.records() {
            input.see(r.state.tick, full);
            newest = Some(r.state.tick);
        }
        let mut b = Vec::with_capacity(16 + l.records().len() * 384 + l.commands().len() * 208);
        wire::pack_tick_log(l, &mut b);
        outs.log.put(b);
    }
    batch(&mut subs.reference, &mut outs.reference)?;
    batch(&mut subs.driver, &mut outs.driver)?;
    batch(&mut subs.logger, &mut outs.logger)?;
    batch(&mut subs.events, &mut outs.events)?;
    Ok(newest)
}

/// Everything one subscription holds, as one message.
fn batch<T: Topic + Wire>(sub: &mut Subscriber<T>, out: &mut Out) -> anyhow::Result<()> {
    let mut b = Vec::new();
    sub.drain(|v| wire::encode_batch(std::slice::from_ref(v), &mut b))?;
    if !b.is_empty() {
        out.put(b);
    }
    Ok(())
}

fn schema_json(bus: &Bus, keys: &Keys, cell: serde_json::Value) -> String {
    let mut v = r4_bus::schema::schema(bus.namespace());
    v["remote"] = cell;
    v["remote"]["keys"] = json!({
            keys.tick_log(): wire::tick_log_schema(),
            keys.reference(): Reference::schema(),
            keys.driver_status(): DriverStatus::schema(),
            keys.logger_status(): LoggerStatus::schema(),
            keys.events(): ParamEvent::schema(),
            keys.bridge(): "application/json",
            keys.control(): ["r4.ControlRequest", "r4.ControlResponse"],
            keys.params("{name}"): ["r4.ParamRequest", "r4.ParamResponse"],
    });
    v["remote"]["packed_tick_log"] =
        json!("n (u64), n_commands (u64), n TickRecord, n_commands Command");
    v.to_string()
}

/// The bridge's own CPU time (user + system), s.
fn cpu_s() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct it is given; RUSAGE_SELF is valid.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

#[allow(clippy::too_many_arguments)]
fn bridge_status(
    bus: &Bus,
    a: &Args,
    op: &Operation,
    outs: &Outs,
    relay: &Relay,
    input: &GapTracker,
    tick: Option<u64>,
    started: Instant,
) -> serde_json::Value {
    let alive = |r: &str| bus.is_alive(r).unwrap_or(false);
    json!({
        "cell": a.cell.as_ref().map(Cell::as_str),
        "namespace": a.common.namespace,
        "uptime_s": started.elapsed().as_secs_f64(),
        "cpu_s": cpu_s(),
        "tick": tick,
        "driver": alive(role::DRIVER),
        "trajgen": alive(role::TRAJGEN),
        "logger": alive(role::LOGGER),
        "remote_operation": op.label(),
        "requests": {"answered": relay.answered, "refused": relay.refused},
        "input_lost_ticks": input.lost,
        "ticklog": outs.log.json(),
        "reference": outs.reference.json(),
        "driver_status": outs.driver.json(),
        "logger_status": outs.logger.json(),
        "events": outs.events.json(),
    })
}
