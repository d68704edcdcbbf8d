//! `r4-logger`: records every topic of a stack (State, Reference, Command, Truth,
//! DriverStatus) to MCAP, publishes its own LoggerStatus about 10 times a second, and finishes
//! its file cleanly on SIGTERM/SIGINT.
//!
//! Off the critical path by construction: it reads State, Truth and the Commands from the
//! driver's tick log (16 ticks per sample, published at the end of a tick; a reader of State or
//! Command itself would make the driver and every controller pay for its detach, see
//! `r4_bus::TickLog`), the References from the generator. It only polls (no listener on the
//! driver's events, so the driver's notify costs nothing more), every queue holds 1.6 s at
//! 10 kHz with iceoryx2's safe overflow, so a stalled logger loses samples — counted from tick
//! gaps — and never blocks or slows a publisher. Draining and writing are two threads joined by
//! a queue: compression and disk stalls never delay draining.
//!
//! Messages are written per tick, in tick order: the drain thread holds each sample until the
//! State of a later tick has arrived (every sample of tick k reaches it before State(k+1)) and
//! a driver status of a later tick (which tells a safety stop found in tick k: `/NS/events`'
//! safety stops and resets are made from the statuses, `r4_log::safety`), then releases
//! State(k), Reference(k), the Commands of k, Truth(k) together. The Commands are
//! those that reached the driver during tick k, valid or not; one that came after its tick ran
//! is written late. So a file read in order is read tick by tick, files rotate at tick
//! boundaries, and log times (tick × Δt, the driver's time, never the receive time) only move
//! forward within a file.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use clap::{Parser, ValueEnum};
use r4_bus::services::{DEEP_BUFFER, Topic};
use r4_bus::{
    Bus, Command, DriverStatus, LoggerStatus, Name, ParamEvent, Reference, State, TickLog,
    TickRecord,
};
use r4_daemon::{CommonArgs, epoch_now, stop_requested};
use r4_log::format::{self, Decoded, Sample};
use r4_log::gaps::GapTracker;
use r4_log::runs::{ReferenceRuns, RunClock};
use r4_log::safety::SafetyWatch;
use r4_log::writer::{Compression, FileNamer, LogWriter, N_TOPICS, TopicId, WriterOptions};
use tracing::{info, warn};

mod remote;
mod reorder;
use r4_remote::Stream;
use remote::{Gaps, RemoteCell};
use reorder::Reorder;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum CompressionArg {
    Zstd,
    Lz4,
    None,
}

impl From<CompressionArg> for Compression {
    fn from(c: CompressionArg) -> Compression {
        match c {
            CompressionArg::Zstd => Compression::Zstd,
            CompressionArg::Lz4 => Compression::Lz4,
            CompressionArg::None => Compression::None,
        }
    }
}

#[derive(Parser)]
#[command(
    name = "r4-logger",
    version,
    about = "r4 logger: every topic of a stack to MCAP (Foxglove-readable)"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The log file (with rotation: FILE-000.mcap, FILE-001.mcap, ...).
    #[arg(long, conflicts_with = "dir")]
    out: Option<PathBuf>,
    /// Folder for a log named r4-NAMESPACE-YYYYMMDDTHHMMSSZ.mcap (default: the current folder).
    #[arg(long)]
    dir: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    compression: CompressionArg,
    /// The compressor's level (zstd 1–22, lz4 0–12; default: the level chosen by measurement,
    /// BENCHMARKS.md "Logger"). With --bench-from, the levels to measure, comma-separated.
    #[arg(long, value_delimiter = ',')]
    compression_level: Vec<u32>,
    /// Target uncompressed chunk size, bytes (default 1 MiB: about 0.1 s of a 10 kHz stack).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1024..))]
    chunk_size: Option<u64>,
    /// Start the next numbered file when the current one reaches N MB.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    rotate_mb: Option<u64>,
    /// Start the next numbered file after N seconds.
    #[arg(long, value_parser = r4_daemon::cli::positive_seconds)]
    rotate_s: Option<f64>,
    /// End the chunk and flush to disk every N seconds, so a crash loses at most that much
    /// (0: only when a chunk is full).
    #[arg(long, default_value_t = 1.0, value_parser = r4_daemon::cli::seconds)]
    flush_s: f64,
    /// Measure instead of logging: rewrite the messages of this log with each compression and
    /// print bytes and write time per message (JSON lines).
    #[arg(long)]
    bench_from: Option<PathBuf>,
    /// With --bench-from: write the input this many times over (longer runs, steadier figures).
    #[arg(long, default_value_t = 1, requires = "bench_from")]
    bench_repeat: u64,
    /// Record a remote cell through its r4-bridge over Zenoh (`--connect ENDPOINT`, or Zenoh's
    /// discovery); the namespace, Δt and scenario are the cell's, and the logger's own status
    /// goes out on this machine's bus in `--namespace`.
    #[command(flatten)]
    remote: r4_remote::RemoteArgs,
}

/// How long the drain thread sleeps between drains. 2 ms is 20 ticks: far below the queues'
/// 16384, and few enough wake-ups (500/s) to stay out of the control processes' way.
const DRAIN_PERIOD: Duration = Duration::from_millis(2);
/// LoggerStatus period (about 10 Hz).
const STATUS_PERIOD: Duration = Duration::from_millis(100);
/// Without a new State for this long (driver stopped or gone), everything held is written.
const IDLE_RELEASE: Duration = Duration::from_millis(500);
/// A tick waits for a driver status after it (a safety stop found in it is told by the next
/// status, 100 ticks later at most) at most this many ticks behind the newest State: beyond,
/// statuses are not coming (a remote cell's were dropped) and what they tell is written late.
const STATUS_LAG_TICKS: u64 = 1000;
/// Batches the writer may lag behind (one per drain: about 16 s at 2 ms); beyond that the
/// drain thread waits for the writer and the subscribers' queues absorb the rest, then
/// overflow — counted as lost, never blocking a publisher.
const WRITER_BACKLOG: usize = 8192;

fn main() -> std::process::ExitCode {
    r4_daemon::run("r4-logger", || {
        let a = Args::parse();
        match &a.bench_from {
            Some(input) => bench(&a, input),
            None => run(a),
        }
    })
}

/// Messages for the writer thread: encoded bytes in one buffer, plus where each message is.
#[derive(Default)]
struct Batch {
    buf: Vec<u8>,
    /// (topic, log time in ns, start in `buf`, length)
    msgs: Vec<(TopicId, u64, usize, usize)>,
    /// The latest loss counters, for the closing metadata of the file.
    meta: Option<BTreeMap<String, String>>,
}

/// What the writer thread tells the drain thread (for LoggerStatus).
#[derive(Default)]
struct WriterShared {
    bytes: AtomicU64,
    written: AtomicU64,
    file_index: AtomicU64,
    file_hash: AtomicU64,
    backlog: AtomicU64,
}

/// Gap counters of every stream.
#[derive(Default)]
struct Losses {
    state: GapTracker,
    truth: GapTracker,
    status: GapTracker,
    /// Per plan: a new plan (or generator) starts its own tick sequence.
    reference: HashMap<u64, GapTracker>,
    /// Per controller.
    command: HashMap<Name, GapTracker>,
    /// Samples that arrived after their tick was already written (written late, not lost).
    late: u64,
}

impl Losses {
    /// Old plans are over: their reference trackers are dropped, their counts kept (under
    /// plan 0), so the map holds the newest plan's tracker and one sum.
    fn fold_old_plans(&mut self, newest: Option<u64>) {
        let old = |(k, _): &(&u64, &GapTracker)| Some(**k) != newest;
        let lost: u64 = self.reference.iter().filter(old).map(|(_, g)| g.lost).sum();
        let skipped: u64 = self
            .reference
            .iter()
            .filter(old)
            .map(|(_, g)| g.skipped)
            .sum();
        self.reference.retain(|k, _| Some(*k) == newest);
        let sum = self.reference.entry(0).or_insert_with(GapTracker::per_tick);
        sum.lost += lost;
        sum.skipped += skipped;
    }

    fn new() -> Losses {
        Losses {
            state: GapTracker::per_tick(),
            truth: GapTracker::per_tick(),
            status: GapTracker::periodic(),
            ..Default::default()
        }
    }

    fn lost_reference(&self) -> u64 {
        self.reference.values().map(|g| g.lost).sum()
    }
    fn lost_command(&self) -> u64 {
        self.command.values().map(|g| g.lost).sum()
    }
    fn lost_total(&self) -> u64 {
        self.state.lost
            + self.truth.lost
            + self.status.lost
            + self.lost_reference()
            + self.lost_command()
    }
    fn skipped(&self) -> u64 {
        self.state.skipped
            + self.truth.skipped
            + self.status.skipped
            + self.reference.values().map(|g| g.skipped).sum::<u64>()
            + self.command.values().map(|g| g.skipped).sum::<u64>()
    }

    fn meta(
        &self,
        started: Option<u64>,
        last: Option<u64>,
        epoch: u64,
    ) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_string(), v);
        };
        put("logger_epoch", epoch.to_string());
        put(
            "started_tick",
            started.map_or("none".into(), |t| t.to_string()),
        );
        put("last_tick", last.map_or("none".into(), |t| t.to_string()));
        put("lost_state", self.state.lost.to_string());
        put("lost_reference", self.lost_reference().to_string());
        put("lost_command", self.lost_command().to_string());
        put("lost_truth", self.truth.lost.to_string());
        put("lost_driver_status", self.status.lost.to_string());
        put("lost_total", self.lost_total().to_string());
        put("skipped", self.skipped().to_string());
        put("late", self.late.to_string());
        let mut names: Vec<_> = self.command.iter().collect();
        names.sort_by(|a, b| a.0.as_str().cmp(b.0.as_str()));
        for (n, g) in names {
            put(&format!("lost_command.{}", n.as_str()), g.lost.to_string());
            put(
                &format!("skipped_command.{}", n.as_str()),
                g.skipped.to_string(),
            );
        }
        m
    }

    fn line(&self) -> String {
        let mut per: Vec<String> = self
            .command
            .iter()
            .map(|(n, g)| format!("{} {}", n.as_str(), g.lost))
            .collect();
        per.sort();
        format!(
            "lost {} (state {}, reference {}, command {} [{}], truth {}, driver_status {}); skipped by publishers {}; late {}",
            self.lost_total(),
            self.state.lost,
            self.lost_reference(),
            self.lost_command(),
            per.join(", "),
            self.truth.lost,
            self.status.lost,
            self.skipped(),
            self.late
        )
    }
}

/// The logger's inputs: the local bus, or a remote cell's bridge (remote.rs).
pub struct Subs {
    /// State, Truth and the Commands that reached the driver, 16 ticks per sample.
    log: Stream<TickLog>,
    reference: Stream<Reference>,
    status: Stream<DriverStatus>,
    /// Live gain changes of every controller.
    events: Stream<ParamEvent>,
}

/// The drain thread's state.
struct Logger {
    subs: Subs,
    /// Samples waiting for their tick to be complete (reorder.rs).
    reorder: Reorder,
    latest_state: Option<State>,
    started_tick: Option<u64>,
    /// The driver runs seen and their log-time offsets.
    clock: RunClock,
    /// Which driver run each Reference is held in.
    reference_runs: ReferenceRuns,
    /// Safety stops and resets, from the statuses; the newest status's (driver epoch, tick).
    safety: SafetyWatch,
    status_tick: Option<(u64, u64)>,
    /// Δt, s.
    dt: f64,
    last_state_at: Instant,
    losses: Losses,
    epoch: u64,
    /// Recording a remote cell: its session and link, and the tick ranges that never came.
    remote: Option<RemoteCell>,
    gaps: Gaps,
}

impl Logger {
    fn hold<T: Sample>(&mut self, topic: TopicId, s: &T) {
        self.hold_in(false, topic, s);
    }

    /// [`hold`](Self::hold), in the driver run not yet begun with `next_run`.
    fn hold_in<T: Sample>(&mut self, next_run: bool, topic: TopicId, s: &T) {
        let mut data = self.reorder.buffer();
        format::encode(s, &mut data);
        if self.reorder.hold_in(next_run, topic, s.tick(), data) && topic != TopicId::LoggerStatus {
            self.losses.late += 1;
        }
    }

    /// Takes everything queued: the driver's tick log first (a tick's State, Truth and the
    /// Commands that reached the driver come together), then the References (published ahead
    /// of their ticks), so every sample of a tick before the newest State is here.
    fn drain(&mut self) -> anyhow::Result<()> {
        // Message by message: one comes from one driver, so its Commands and Truths are held
        // in the run of its States, even when the next message is a restarted driver's. (Only
        // the valid entries are copied, with where each message ends.)
        let (mut records, mut cmds, mut ends) = (Vec::new(), Vec::new(), Vec::new());
        let n = self.subs.log.drain(|b| {
            records.extend_from_slice(b.records());
            cmds.extend_from_slice(b.commands());
            ends.push((records.len(), cmds.len()));
        })?;
        let full = self.subs.log.may_have_overflowed(n);
        let (mut r0, mut c0) = (0, 0);
        for &(r1, c1) in &ends {
            self.tick_log(&records[r0..r1], &cmds[c0..c1], full);
            (r0, c0) = (r1, c1);
        }
        let mut refs = Vec::new();
        let n = self.subs.reference.drain(|r| refs.push(*r))?;
        let refs_full = self.subs.reference.may_have_overflowed(n);
        for r in &refs {
            self.losses
                .reference
                .entry(r.plan_epoch)
                .or_insert_with(GapTracker::per_tick)
                .see(r.tick, refs_full);
            // a restarted generator's, before its driver's first States: in the run to come
            let next_run = self.reference_runs.next_run(r.tick);
            self.hold_in(next_run, TopicId::Reference, r);
        }
        if self.losses.reference.len() > 16 {
            self.losses
                .fold_old_plans(refs.last().map(|r| r.plan_epoch));
        }
        let mut statuses = Vec::new();
        let n = self.subs.status.drain(|s| statuses.push(*s))?;
        // A remote cell's statuses are dropped by its bridge on a congested link, by design:
        // skipped, not lost.
        let full = self.subs.status.may_have_overflowed(n) && self.remote.is_none();
        for s in &statuses {
            self.losses.status.see(s.tick, full);
            self.hold(TopicId::DriverStatus, s);
            if let Some(e) = self.safety.see(s, self.dt) {
                self.hold(TopicId::SafetyEvent, &e);
            }
            self.status_tick = Some((s.driver_epoch, s.tick));
        }
        let mut events = Vec::new();
        self.subs.events.drain(|ev| events.push(*ev))?;
        for ev in &events {
            self.hold(TopicId::Event, ev);
        }
        if let Some(r) = &mut self.remote {
            r.watch_link(self.latest_state.map(|s| s.tick));
        }
        if let Some(s) = self.latest_state {
            // Tick k is complete once State(k+1) is here, and a status after it (which would
            // tell a safety stop found in tick k).
            let told = match self.status_tick {
                Some((epoch, tick)) if epoch == s.driver_epoch => tick,
                _ => 0,
            };
            let lag = s.tick.saturating_sub(STATUS_LAG_TICKS);
            self.reorder.complete_below(s.tick.min(told.max(lag)));
        }
        Ok(())
    }

    /// One message of the driver's tick log: its States, then its Commands and Truths.
    fn tick_log(&mut self, records: &[TickRecord], commands: &[Command], full: bool) {
        for r in records {
            let s = &r.state;
            if self.clock.see(s.driver_epoch, s.tick) {
                // A new driver run starts afresh: its samples sort after the old run's, and
                // its log times follow them (`r4_log::runs`).
                let run = self.clock.runs()[self.clock.current()];
                info!(
                    tick = s.tick,
                    log_time_offset_ns = run.offset_ns,
                    "a new driver run"
                );
                self.reorder.new_run();
                self.reference_runs.new_run();
                self.losses.state = GapTracker::per_tick();
                self.losses.truth = GapTracker::per_tick();
                self.losses.status = GapTracker::periodic();
            } else if let (Some(prev), Some(rc)) = (self.latest_state, &self.remote) {
                self.gaps.see(rc.keys.cell(), prev.tick, s.tick);
            }
            self.losses.state.see(s.tick, full);
            self.started_tick.get_or_insert(s.tick);
            self.latest_state = Some(*s);
            self.last_state_at = Instant::now();
            self.hold(TopicId::State, s);
        }
        // A remote cell's lost tick-log message shows as a State gap; a controller's own gap
        // (a tick it did not answer) is skipped by its publisher, as it is locally.
        let cmds_full = full && self.remote.is_none();
        for c in commands {
            self.losses
                .command
                .entry(c.controller)
                .or_insert_with(GapTracker::per_tick)
                .see(c.tick, cmds_full);
            self.hold(TopicId::Command, c);
        }
        for t in records.iter().filter_map(|r| r.truth()) {
            self.losses.truth.see(t.tick, full);
            self.hold(TopicId::Truth, t);
        }
    }

    /// Moves every sample of a complete tick (with `all`: every sample) into `batch`, in
    /// (run, tick, topic, arrival) order. Without a new State for a while (the driver stopped
    /// or died) everything is complete.
    fn release(&mut self, batch: &mut Batch, all: bool) {
        let all = all || self.last_state_at.elapsed() > IDLE_RELEASE;
        let clock = &self.clock;
        self.reorder.release(all, |topic, run, tick, data| {
            let start = batch.buf.len();
            batch.buf.extend_from_slice(data);
            let time_ns = clock.time_ns(run as usize, tick);
            batch.msgs.push((topic, time_ns, start, data.len()));
        });
    }

    /// Remote messages refused as malformed, over every stream.
    fn rejected(&self) -> u64 {
        let s = &self.subs;
        s.log.rejected() + s.reference.rejected() + s.status.rejected() + s.events.rejected()
    }

    /// For a remote cell: the link's drops and the gaps ("" when local).
    fn link_line(&self) -> String {
        match &self.remote {
            None => String::new(),
            Some(r) => format!(
                "; cell {}: link dropped {} times, {} gaps in the tick log, {} malformed messages",
                r.keys.cell(),
                r.link.drops,
                self.gaps.ranges.len(),
                self.rejected()
            ),
        }
    }

    fn status(&self, shared: &WriterShared) -> LoggerStatus {
        let tick = self.latest_state.map_or(0, |s| s.tick);
        LoggerStatus {
            tick,
            t: self.latest_state.map_or(0.0, |s| s.t),
            started_tick: self.started_tick.unwrap_or(0),
            samples_written: shared.written.load(Ordering::Relaxed),
            lost_state: self.losses.state.lost,
            lost_reference: self.losses.lost_reference(),
            lost_command: self.losses.lost_command(),
            lost_truth: self.losses.truth.lost,
            lost_driver_status: self.losses.status.lost,
            lost_total: self.losses.lost_total(),
            skipped: self.losses.skipped(),
            bytes_written: shared.bytes.load(Ordering::Relaxed),
            file_index: shared.file_index.load(Ordering::Relaxed),
            file_name_hash: shared.file_hash.load(Ordering::Relaxed),
            writer_backlog: shared.backlog.load(Ordering::Relaxed),
            logger_epoch: self.epoch,
        }
    }
}

/// FNV-1a, 64 bits: a stable short identity for a file name.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// `YYYYMMDDTHHMMSSZ` of now, UTC (civil-from-days, H. Hinnant's algorithm).
fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn log_path(a: &Args, name: &str) -> PathBuf {
    match (&a.out, &a.dir) {
        (Some(f), _) => f.clone(),
        (None, dir) => dir
            .clone()
            .unwrap_or_else(|| PathBuf::from("."))
            .join(format!("r4-{name}-{}.mcap", utc_stamp())),
    }
}

fn writer_options(
    a: &Args,
    namespace: &str,
    scenario: &str,
    dt_ns: u64,
    compression: Compression,
    epoch: u64,
) -> WriterOptions {
    let mut meta = BTreeMap::new();
    // The scenario as the configuration names it (also when given as a path).
    meta.insert("scenario".to_string(), scenario.to_string());
    meta.insert("logger_epoch".to_string(), epoch.to_string());
    meta.insert("started_unix_ns".to_string(), epoch_now().to_string());
    meta.insert(
        "r4_version".to_string(),
        env!("CARGO_PKG_VERSION").to_string(),
    );
    WriterOptions {
        compression,
        compression_level: a.compression_level.first().copied(),
        chunk_size: a.chunk_size,
        rotate_bytes: a.rotate_mb.map(|m| m * 1_000_000),
        rotate_after: a.rotate_s.map(Duration::from_secs_f64),
        flush_every: (a.flush_s > 0.0).then(|| Duration::from_secs_f64(a.flush_s)),
        dt_ns,
        namespace: namespace.to_string(),
        meta,
    }
}

/// Δt in integer nanoseconds (100 000 for 10 kHz: log times are exact tick multiples) and the
/// scenario's name, from the configuration the stack uses.
fn config(a: &Args) -> anyhow::Result<(u64, String)> {
    let (robot, scenario) = a.common.load()?;
    Ok(((robot.dt() * 1e9).round() as u64, scenario.name))
}

/// Where the samples come from, and what is recorded with them.
struct Source {
    subs: Subs,
    /// The logger's status, out on this machine's bus (`r4 run --log`, `r4 status`).
    status_pub: r4_bus::Publisher<LoggerStatus>,
    remote: Option<RemoteCell>,
    _bus: Bus,
    namespace: String,
    dt_ns: u64,
    scenario: String,
    /// The file's default name: `r4-NAME-….mcap`.
    file_name: String,
}

fn source(a: &Args) -> anyhow::Result<Source> {
    if let Some(cell) = &a.remote.remote {
        let r = RemoteCell::open(cell, &a.remote.zenoh)?;
        // The desk's own bus (`--namespace`): the status of a remote recording is read where
        // it is made, as a local one's is (`r4 status`, a test waiting for the last State).
        let bus = Bus::open(&a.common.namespace, r4_bus::services::role::LOGGER)?;
        return Ok(Source {
            subs: r.subscribe()?,
            status_pub: bus.publisher::<LoggerStatus>()?,
            namespace: r.namespace.clone(),
            dt_ns: r.dt_ns,
            scenario: r.scenario.clone(),
            file_name: cell.to_string(),
            remote: Some(r),
            _bus: bus,
        });
    }
    let (dt_ns, scenario) = config(a)?;
    // Subscribed first (the queues hold what arrives meanwhile), so a bus failure leaves no file.
    let bus = Bus::open(&a.common.namespace, r4_bus::services::role::LOGGER)?;
    Ok(Source {
        subs: subscribe(&bus)?,
        status_pub: bus.publisher::<LoggerStatus>()?,
        remote: None,
        _bus: bus,
        namespace: a.common.namespace.clone(),
        dt_ns,
        scenario,
        file_name: a.common.namespace.clone(),
    })
}

fn run(a: Args) -> anyhow::Result<()> {
    let epoch = epoch_now();
    let Source {
        subs,
        mut status_pub,
        remote,
        _bus,
        namespace,
        dt_ns,
        scenario,
        file_name,
    } = source(&a)?;
    let path = log_path(&a, &file_name);
    let numbered = a.rotate_mb.is_some() || a.rotate_s.is_some();
    let writer = LogWriter::create(
        writer_options(
            &a,
            &namespace,
            &scenario,
            dt_ns,
            a.compression.into(),
            epoch,
        ),
        FileNamer::new(path, numbered),
    )?;
    let first = writer.path().map(Path::to_path_buf).unwrap_or_default();

    let shared = Arc::new(WriterShared::default());
    let (tx, rx) = mpsc::sync_channel::<Batch>(WRITER_BACKLOG);
    let writer_thread = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || write_loop(writer, rx, &shared))
            .context("cannot start the writer thread")?
    };
    let mut lg = Logger {
        subs,
        reorder: Reorder::default(),
        clock: RunClock::new(dt_ns),
        reference_runs: ReferenceRuns::default(),
        safety: SafetyWatch::default(),
        status_tick: None,
        dt: dt_ns as f64 * 1e-9,
        latest_state: None,
        started_tick: None,
        last_state_at: Instant::now(),
        losses: Losses::new(),
        epoch,
        remote,
        gaps: Gaps::default(),
    };
    let cell = lg.remote.as_ref().map(|r| r.keys.cell().to_string());
    info!(namespace = %namespace, cell = ?cell, file = %first.display(), compression = ?a.compression, "logger up, recording");
    // The first status says "subscribed": `r4 run --log` starts the driver after it.
    status_pub.send(&lg.status(&shared))?;
    // Subscribed and writing: systemd may start the driver (the unit orders it before).
    r4_daemon::notify::ready();
    let result = drain_loop(&mut lg, &shared, &mut status_pub, tx);
    r4_daemon::notify::stopping();
    let final_status = lg.status(&shared);
    let files = joined(writer_thread, &result)?;
    // The status after the file is complete (the last one r4 run or a monitor sees).
    let _ = status_pub.send(&lg.status(&shared));
    let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
    info!(
        messages = shared.written.load(Ordering::Relaxed),
        bytes = shared.bytes.load(Ordering::Relaxed),
        first_tick = final_status.started_tick,
        last_tick = final_status.tick,
        "logger stopping: wrote {}; {}{}",
        names.join(", "),
        lg.losses.line(),
        lg.link_line()
    );
    result
}

/// The writer thread's files, once it has finished; its error (with the drain's, if any).
fn joined(
    writer_thread: std::thread::JoinHandle<anyhow::Result<Vec<PathBuf>>>,
    result: &anyhow::Result<()>,
) -> anyhow::Result<Vec<PathBuf>> {
    let written = match writer_thread.join() {
        Ok(r) => r,
        Err(_) => Err(anyhow!("the writer thread panicked")),
    };
    written.map_err(|err| {
        let sentence = |e: &anyhow::Error| r4_daemon::report::sentence(e.as_ref());
        match result {
            Err(r) => anyhow!("{}; also: {}", sentence(r), sentence(&err)),
            Ok(()) => err,
        }
    })
}

/// The logger's subscriptions: the driver's tick log, the References, the driver's status.
fn subscribe(bus: &Bus) -> anyhow::Result<Subs> {
    Ok(Subs {
        log: bus
            .subscriber::<TickLog>(TickLog::QOS.subscriber_max_buffer_size)?
            .into(),
        reference: bus.subscriber::<Reference>(DEEP_BUFFER)?.into(),
        status: bus
            .subscriber::<DriverStatus>(DriverStatus::QOS.subscriber_max_buffer_size)?
            .into(),
        events: bus
            .subscriber::<ParamEvent>(ParamEvent::QOS.subscriber_max_buffer_size)?
            .into(),
    })
}

/// Drains the bus every DRAIN_PERIOD and hands complete ticks to the writer thread, with a
/// status every STATUS_PERIOD, until a stop (the last drain takes everything queued) or an
/// error. Dropping `tx` at the end tells the writer to finish.
fn drain_loop(
    lg: &mut Logger,
    shared: &WriterShared,
    status_pub: &mut r4_bus::Publisher<LoggerStatus>,
    tx: mpsc::SyncSender<Batch>,
) -> anyhow::Result<()> {
    let mut last_status = Instant::now();
    let mut statuses_sent = 0u64;
    let mut result = Ok(());
    loop {
        // On a stop, samples published before it are in the queues: this last drain takes
        // them all and everything held is written.
        let stopping = stop_requested();
        if let Err(err) = lg.drain() {
            result = Err(err);
        }
        let last = stopping || result.is_err();
        let mut batch = Batch::default();
        if last_status.elapsed() >= STATUS_PERIOD || last {
            batch.meta = Some(report_status(lg, shared, status_pub, statuses_sent));
            last_status = Instant::now();
            statuses_sent += 1;
        }
        lg.release(&mut batch, last);
        if !batch.msgs.is_empty() || batch.meta.is_some() {
            shared.backlog.fetch_add(1, Ordering::Relaxed);
            if tx.send(batch).is_err() {
                // The writer thread ended: its error says why.
                break;
            }
        }
        if last {
            break;
        }
        std::thread::sleep(DRAIN_PERIOD);
    }
    result
}

/// Publishes the logger's status, logs it too (as a LoggerStatus sample of its tick), tells
/// systemd once a second; returns the loss counters for the file's closing metadata.
fn report_status(
    lg: &mut Logger,
    shared: &WriterShared,
    status_pub: &mut r4_bus::Publisher<LoggerStatus>,
    statuses_sent: u64,
) -> BTreeMap<String, String> {
    let st = lg.status(shared);
    let tick = st.tick;
    lg.hold(TopicId::LoggerStatus, &LoggerStatus { tick, ..st });
    if let Err(err) = status_pub.send(&st) {
        warn!("cannot publish the logger status: {err}");
    }
    if statuses_sent.is_multiple_of(10) && r4_daemon::notify::enabled() {
        // `systemctl status r4-logger`: what it writes and what it lost, once a second.
        let written = shared.written.load(Ordering::Relaxed);
        r4_daemon::notify::status(&format!(
            "tick {tick}: {written} messages written; {}{}",
            lg.losses.line(),
            lg.link_line()
        ));
    }
    let mut m = lg
        .losses
        .meta(lg.started_tick, lg.latest_state.map(|s| s.tick), lg.epoch);
    let runs = lg.clock.runs();
    m.insert("driver_runs".into(), runs.len().to_string());
    for (i, r) in runs.iter().enumerate().skip(1) {
        m.insert(
            format!("driver_run.{i}"),
            format!(
                "driver_epoch={} first_tick={} last_tick={} log_time_offset_ns={}",
                r.driver_epoch, r.first_tick, r.last_tick, r.offset_ns
            ),
        );
    }
    if let Some(r) = &lg.remote {
        m.insert("remote_cell".into(), r.keys.cell().to_string());
        m.insert("link_drops".into(), r.link.drops.to_string());
        m.insert("gaps".into(), lg.gaps.meta());
        m.insert("rejected_messages".into(), lg.rejected().to_string());
    }
    m
}

fn write_loop(
    mut w: LogWriter,
    rx: mpsc::Receiver<Batch>,
    shared: &WriterShared,
) -> anyhow::Result<Vec<PathBuf>> {
    let publish = |w: &LogWriter| {
        shared.bytes.store(w.bytes(), Ordering::Relaxed);
        shared
            .written
            .store(w.written.iter().sum(), Ordering::Relaxed);
        shared.file_index.store(w.index(), Ordering::Relaxed);
        let name = w
            .path()
            .and_then(|p| p.file_name())
            .and_then(|n| n.to_str())
            .unwrap_or("");
        shared.file_hash.store(fnv1a(name), Ordering::Relaxed);
    };
    publish(&w);
    let write_all = |w: &mut LogWriter| -> Result<(), r4_log::writer::WriteError> {
        for batch in rx {
            shared.backlog.fetch_sub(1, Ordering::Relaxed);
            if let Some(m) = batch.meta {
                w.closing_meta = m;
            }
            for &(topic, time_ns, start, len) in &batch.msgs {
                w.write_at(topic, time_ns, &batch.buf[start..start + len])?;
            }
            w.maybe_flush()?;
            publish(w);
        }
        Ok(())
    };
    if let Err(e) = write_all(&mut w) {
        // A full disk, say: keep what is complete, readable by every reader.
        bail!("{e}{}", w.salvage());
    }
    let files = w.finish()?;
    let total: u64 = files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    shared.bytes.store(total, Ordering::Relaxed);
    Ok(files)
}

/// `--bench-from LOG`: the cost of writing real messages with each compression.
fn bench(a: &Args, input: &Path) -> anyhow::Result<()> {
    let mut msgs: Vec<(TopicId, u64, Vec<u8>)> = Vec::new();
    let info = r4_log::read::read_log(input, |_, _, m| msgs.push(reencode(m)))?;
    if msgs.is_empty() {
        bail!("{} holds no r4 messages to measure with", input.display());
    }
    let dt_ns = info
        .meta(format::META_LOG)
        .and_then(|m| m.get("dt_ns"))
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let span = msgs.iter().map(|m| m.1).max().unwrap_or(0) + 1;
    let dir = a.dir.clone().unwrap_or_else(std::env::temp_dir);
    let levels = |c: Compression| match (c, a.compression_level.is_empty()) {
        (Compression::None, _) | (_, true) => vec![c.default_level()],
        _ => a.compression_level.clone(),
    };
    let cases = [Compression::Zstd, Compression::Lz4, Compression::None]
        .into_iter()
        .flat_map(|c| levels(c).into_iter().map(move |l| (c, l)));
    for (c, level) in cases {
        let path = dir.join(format!(
            "r4-logger-bench-{}-{}-{level}.mcap",
            std::process::id(),
            c.label()
        ));
        let mut o = writer_options(a, &a.common.namespace, "bench", dt_ns, c, 0);
        o.compression_level = Some(level);
        o.rotate_bytes = None;
        o.rotate_after = None;
        let o_chunk = o.chunk_size;
        let (t0, cpu0) = (Instant::now(), thread_cpu_s());
        let mut w = LogWriter::create(o, FileNamer::new(path.clone(), false))?;
        let mut n = 0u64;
        for rep in 0..a.bench_repeat {
            for (topic, tick, data) in &msgs {
                w.write(*topic, tick + rep * span, data)?;
                w.maybe_flush()?;
                n += 1;
            }
        }
        w.finish()?;
        let (wall, cpu) = (t0.elapsed(), thread_cpu_s() - cpu0);
        let bytes = std::fs::metadata(&path)
            .with_context(|| format!("cannot measure {}", path.display()))?
            .len();
        let _ = std::fs::remove_file(&path);
        let payload: u64 = msgs.iter().map(|m| m.2.len() as u64).sum::<u64>() * a.bench_repeat;
        println!(
            "{}",
            serde_json::json!({
                "compression": c.label(),
                "level": level,
                "chunk_size": o_chunk,
                "messages": n,
                "payload_bytes_per_message": payload as f64 / n as f64,
                "bytes_per_message": bytes as f64 / n as f64,
                "write_ns_per_message": wall.as_nanos() as f64 / n as f64,
                // this thread's CPU time: on a loaded machine, wall time also counts the waits
                "write_cpu_ns_per_message": cpu * 1e9 / n as f64,
                "file_bytes": bytes,
                "wall_s": wall.as_secs_f64(),
            })
        );
    }
    Ok(())
}

/// This thread's CPU time (user + system), s.
fn thread_cpu_s() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct it is given; RUSAGE_THREAD is valid.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) } != 0 {
        return f64::NAN;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// A decoded message as the writer takes it: its topic, its tick and its CDR bytes.
fn reencode(m: &Decoded) -> (TopicId, u64, Vec<u8>) {
    let mut data = Vec::new();
    let (topic, tick) = match m {
        Decoded::State(s) => (TopicId::State, s.tick),
        Decoded::Reference(s) => (TopicId::Reference, s.tick),
        Decoded::Command(s) => (TopicId::Command, s.tick),
        Decoded::Truth(s) => (TopicId::Truth, s.tick),
        Decoded::DriverStatus(s) => (TopicId::DriverStatus, s.tick),
        Decoded::LoggerStatus(s) => (TopicId::LoggerStatus, s.tick),
        Decoded::ParamEvent(s) => (TopicId::Event, s.tick),
        Decoded::SafetyEvent(s) => (TopicId::SafetyEvent, s.tick),
    };
    match m {
        Decoded::State(s) => format::encode(s, &mut data),
        Decoded::Reference(s) => format::encode(s, &mut data),
        Decoded::Command(s) => format::encode(s, &mut data),
        Decoded::Truth(s) => format::encode(s, &mut data),
        Decoded::DriverStatus(s) => format::encode(s, &mut data),
        Decoded::LoggerStatus(s) => format::encode(s, &mut data),
        Decoded::ParamEvent(s) => format::encode(s, &mut data),
        Decoded::SafetyEvent(s) => format::encode(s, &mut data),
    }
    (topic, tick, data)
}

const _: () = assert!(N_TOPICS == 8);
