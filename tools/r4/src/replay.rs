//! `r4 replay LOG.mcap --controller NAME`: what would NAME have commanded on these recorded
//! states? Every logged tick's State and Reference go, in tick order, through a
//! [`ControllerHost`] of NAME in this process (open loop: the replayed torques move nothing),
//! and the replayed Command(k) is compared with the torque the driver applied over tick k.
//!
//! The host is the stack's own and sees the stack's inputs bit for bit, so replaying a lockstep
//! log through the controller that ran it reproduces that controller's commands exactly: it
//! activates where State says NAME was active, resets where a new driver run began, and takes
//! NAME's logged gain changes (`/NS/events`) at their ticks. `--out` writes a copy of the log
//! with the replayed commands as `/NS/replay/command`, for Foxglove to plot beside the logged.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use r4_bus::{Command, N_JOINTS, Name, ParamEvent, State, driver_flags};
use r4_log::format::{self, Decoded, Sample};
use r4_log::read::{header_metadata, read_log};
use r4_log::writer::{Compression, ExtraTopic, FileNamer, LogWriter, TopicId, WriterOptions};
use r4_stack::{ControllerHost, ReferenceWindow};

use crate::ConfigArgs;
use crate::recorder::{AppliedBy, Tick, TickAssembler};
use crate::report::{self, HOLD, LogSet};

#[derive(Args)]
pub struct ReplayArgs {
    /// A log written by r4-logger (or `r4 run --log`); rotated parts of one run are joined.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// The controller instance to replay (controllers/NAME.toml, or a path): a built-in law.
    #[arg(long)]
    pub controller: String,
    /// Also write a copy of the log with the replayed commands as `/NS/replay/command`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of the tables.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// The replayed estimates are kept every this many ticks (and at the last tick).
const ESTIMATE_EVERY: u64 = 1000;

/// The replayed torque against a logged one over a set of ticks, per joint.
#[derive(Clone, Debug, Default)]
struct Diff {
    ticks: u64,
    sum_sq: [f64; N_JOINTS],
    max_abs: [f64; N_JOINTS],
    /// The first tick of each joint's largest difference.
    max_at: [u64; N_JOINTS],
}

impl Diff {
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn add(&mut self, tick: u64, replayed: &[f64; N_JOINTS], logged: &[f64; N_JOINTS]) {
        self.ticks += 1;
        for j in 0..N_JOINTS {
            let d = replayed[j] - logged[j];
            self.sum_sq[j] += d * d;
            // `!(a <= b)` also takes a NaN, which must show rather than hide
            if !(d.abs() <= self.max_abs[j]) {
                self.max_abs[j] = d.abs();
                self.max_at[j] = tick;
            }
        }
    }

    fn rms(&self, j: usize) -> f64 {
        if self.ticks == 0 {
            0.0
        } else {
            (self.sum_sq[j] / self.ticks as f64).sqrt()
        }
    }

    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "ticks": self.ticks,
            "rms_nm": (0..N_JOINTS).map(|j| self.rms(j)).collect::<Vec<_>>(),
            "max_abs_nm": self.max_abs,
            "max_at_tick": self.max_at,
        })
    }
}

/// What a replay found out.
#[derive(Debug, Default)]
struct Figures {
    /// Replayed Command(k) − the torque applied over tick k, on every tick replayed whose
    /// applied torque the log tells (State(k+1) is there).
    applied_all: Diff,
    /// ... on the ticks whose applied torque is NAME's own command as it computed it: NAME
    /// active, the driver neither holding nor blending nor repeating a torque after a missed
    /// deadline, the command within the torque limit.
    applied_active: Diff,
    /// Ticks whose applied torque was the driver's (a repeat after a miss, or its hold), and
    /// how many of them while NAME was active (its command missed its deadline).
    driver_torque: u64,
    driver_torque_active: u64,
    /// Ticks whose applied torque the log does not tell (State(k+1) missing).
    applied_unknown: u64,
    /// Ticks replayed with the reference held because NAME's logged command says it held it
    /// (its Reference(k) had not come in time in the logged run).
    held_as_logged: u64,
    /// Replayed Command(k) − the Command(k) NAME sent in the logged run (active or standby).
    logged_command: Diff,
    /// Ticks whose replayed torque exceeds the limit on some joint, and per joint.
    saturated_ticks: u64,
    saturated: [u64; N_JOINTS],
    /// Ticks for which the law had no answer (a singular pose): nothing to compare.
    no_command: u64,
    /// Ticks replayed without their logged Reference (the host held the last point).
    held_references: u64,
    driver_restarts: u64,
    /// Ticks of each controller the log says was active (`hold` for none).
    active_in_log: BTreeMap<String, u64>,
    gain_changes_applied: u64,
    /// NAME's logged gain changes this configuration refuses: (change, why).
    gain_changes_refused: Vec<(String, &'static str)>,
    /// (tick, t, estimates) every [`ESTIMATE_EVERY`] ticks, then the last tick's.
    estimates: Vec<(u64, f64, Vec<f64>)>,
    ticks: u64,
}

/// The replay's state between ticks.
struct Replay {
    name: Name,
    host: ControllerHost,
    torque_limit: f64,
    /// The references seen, as the assembler keeps them: tells a missing Reference(k).
    window: ReferenceWindow,
    /// NAME's logged commands by tick, until their tick is replayed.
    logged: HashMap<u64, Command>,
    /// NAME's logged gain changes in log order, and the next one to make.
    gain_changes: Vec<ParamEvent>,
    next_change: usize,
    epoch: Option<u64>,
    /// The last replayed command with estimates, when not kept yet.
    last_estimate: Option<Command>,
    fig: Figures,
}

impl Replay {
    /// Tick k, complete: replays it and compares. Returns the replayed command.
    fn tick(&mut self, t: &Tick<'_>) -> Option<Command> {
        let s = t.state;
        if self.epoch.is_some_and(|e| e != s.driver_epoch) {
            // a new driver run: the stack's controller resets too (r4-controller, `new_run`)
            self.host.reset();
            self.fig.driver_restarts += 1;
        }
        self.epoch = Some(s.driver_epoch);
        *self.fig.active_in_log.entry(active_label(s)).or_insert(0) += 1;
        self.request_gain_changes(s.tick);
        let logged = self.logged.remove(&s.tick);
        self.logged.retain(|&k, _| k > s.tick);
        let mut reference = self.window.get(s.tick).copied();
        // NAME saw the inputs the log says it saw: a reference it held in the logged run (too
        // late for it in real time) is held here too
        if reference.is_some()
            && logged.is_some_and(|c| c.flags & r4_bus::command_flags::REFERENCE_HELD != 0)
        {
            reference = None;
            self.fig.held_as_logged += 1;
        }
        self.fig.held_references += reference.is_none() as u64;
        let cmd = self.host.step(s, reference.as_ref());
        self.host
            .tuning_mut()
            .take_changes(|_| self.fig.gain_changes_applied += 1);
        self.fig.ticks += 1;
        let Some(cmd) = cmd else {
            self.fig.no_command += 1;
            return None;
        };
        self.compare(s, &cmd, (t.applied, t.applied_by), logged.as_ref());
        self.keep_estimates(&cmd);
        Some(cmd)
    }

    fn compare(
        &mut self,
        s: &State,
        cmd: &Command,
        (applied, by): (&[f64; N_JOINTS], AppliedBy),
        logged: Option<&Command>,
    ) {
        let f = &mut self.fig;
        let over: [bool; N_JOINTS] =
            std::array::from_fn(|j| cmd.torque[j].abs() > self.torque_limit);
        for (j, o) in over.iter().enumerate() {
            f.saturated[j] += *o as u64;
        }
        let saturated = over.contains(&true);
        f.saturated_ticks += saturated as u64;
        match by {
            AppliedBy::Unknown => f.applied_unknown += 1,
            AppliedBy::Driver => {
                f.driver_torque += 1;
                f.driver_torque_active += (s.active == self.name) as u64;
            }
            AppliedBy::Controllers => {}
        }
        if by != AppliedBy::Unknown {
            f.applied_all.add(s.tick, &cmd.torque, applied);
        }
        let driver_own = driver_flags::HOLD | driver_flags::BLENDING;
        if s.active == self.name
            && s.driver_flags & driver_own == 0
            && by == AppliedBy::Controllers
            && !saturated
        {
            f.applied_active.add(s.tick, &cmd.torque, applied);
        }
        if let Some(l) = logged {
            f.logged_command.add(s.tick, &cmd.torque, &l.torque);
        }
    }

    fn keep_estimates(&mut self, cmd: &Command) {
        if cmd.n_estimates == 0 {
            return;
        }
        if cmd.tick.is_multiple_of(ESTIMATE_EVERY) {
            self.fig.estimates.push(estimates_of(cmd));
            self.last_estimate = None;
        } else {
            // copied, not collected: the last tick's are kept only at the end
            self.last_estimate = Some(*cmd);
        }
    }

    /// NAME's logged gain changes up to tick k, as requests: the host starts them at this
    /// tick's State, before the law computes, as the stack's controller did.
    fn request_gain_changes(&mut self, tick: u64) {
        while let Some(e) = self.gain_changes.get(self.next_change).copied() {
            if e.tick > tick {
                break;
            }
            self.next_change += 1;
            let tuning = self.host.tuning_mut();
            if let Err(r) = tuning.request(e.key.as_str(), e.new, e.ramp_ticks, e.origin, e.seq) {
                let change = format!("tick {}: {}.{} to {}", e.tick, e.controller, e.key, e.new);
                self.fig.gain_changes_refused.push((change, r.why));
            }
        }
    }

    fn finish(mut self) -> Figures {
        self.fig
            .estimates
            .extend(self.last_estimate.take().as_ref().map(estimates_of));
        self.fig
    }
}

/// (tick, t, the estimates) of a command.
fn estimates_of(c: &Command) -> (u64, f64, Vec<f64>) {
    let n = (c.n_estimates as usize).min(c.estimates.len());
    (c.tick, c.t, c.estimates[..n].to_vec())
}

fn active_label(s: &State) -> String {
    if s.active.is_none() {
        HOLD.to_string()
    } else {
        s.active.as_str().to_string()
    }
}

/// The copy of the log that `--out` writes: every message of the log as it was, and the
/// replayed commands as one more topic.
struct Out {
    w: LogWriter,
    /// Where the copy is written until it is complete (then renamed to `dest`).
    tmp: TempFile,
    dest: PathBuf,
    buf: Vec<u8>,
    /// The first write that failed; nothing more is written after it.
    failed: Option<r4_log::writer::WriteError>,
    dt_ns: u64,
    /// (tick, log time) of the last two States copied, newest last: a replayed command of
    /// tick k (replayed once State(k+1) is read) takes State(k)'s log time, which is tick × Δt
    /// shifted by its driver run's offset (`r4_log::runs`).
    states: [(u64, u64); 2],
}

/// The replayed commands' topic, after the namespace: `/NS/replay/command`.
const REPLAY_SUFFIX: &str = "replay/command";

impl Out {
    fn create(
        path: &std::path::Path,
        set: &LogSet,
        scan: &report::Scan,
        name: &str,
    ) -> anyhow::Result<Out> {
        let head = header_metadata(&set.parts[0])?.unwrap_or_default();
        let dt_ns = head
            .get("dt_ns")
            .and_then(|v| v.parse().ok())
            .unwrap_or((scan.dt * 1e9).round() as u64);
        let compression = match head.get("compression").map(String::as_str) {
            Some("none") => Compression::None,
            Some("lz4") => Compression::Lz4,
            _ => Compression::Zstd,
        };
        let mut meta = head;
        // The writer sets these itself; and without the logger's epoch `r4 report` takes the
        // copy for a log of its own, not for another part of the original.
        for k in ["namespace", "dt_ns", "part", "compression", "logger_epoch"] {
            meta.remove(k);
        }
        let files: Vec<String> = set.parts.iter().map(|p| p.display().to_string()).collect();
        meta.insert("replay_of".into(), files.join(", "));
        meta.insert("replay_controller".into(), name.to_string());
        let o = WriterOptions {
            compression,
            chunk_size: None,
            rotate_bytes: None,
            rotate_after: None,
            flush_every: None,
            dt_ns,
            namespace: scan.namespace.clone(),
            meta,
        };
        let extra = ExtraTopic {
            topic: format!("/{}/{REPLAY_SUFFIX}", scan.namespace),
            schema: format!("{}/msg/ReplayedCommand", format::PACKAGE),
            def: format::command(),
        };
        let tmp = TempFile::beside(path)?;
        let namer = FileNamer::new(tmp.path.clone(), false);
        let mut w = LogWriter::create_with(o, namer, vec![extra])?;
        // the logger's closing counts (lost samples) stay true of the copy
        if let Some(m) = scan
            .infos
            .last()
            .and_then(|i| i.last_meta(format::META_LOGGER))
        {
            w.closing_meta = m.clone();
        }
        Ok(Out {
            w,
            tmp,
            dest: path.to_path_buf(),
            buf: Vec::new(),
            failed: None,
            dt_ns,
            states: [(u64::MAX, 0); 2],
        })
    }

    /// Copies message `m`, logged at `time_ns`, with its log time.
    fn copy(&mut self, time_ns: u64, m: &Decoded) {
        match m {
            Decoded::State(s) => {
                self.states = [self.states[1], (s.tick, time_ns)];
                self.write(TopicId::State, time_ns, s)
            }
            Decoded::Reference(r) => self.write(TopicId::Reference, time_ns, r),
            Decoded::Command(c) => self.write(TopicId::Command, time_ns, c),
            Decoded::Truth(t) => self.write(TopicId::Truth, time_ns, t),
            Decoded::DriverStatus(s) => self.write(TopicId::DriverStatus, time_ns, s),
            Decoded::LoggerStatus(s) => self.write(TopicId::LoggerStatus, time_ns, s),
            Decoded::ParamEvent(e) => self.write(TopicId::Event, time_ns, e),
        }
    }

    fn write<T: Sample>(&mut self, topic: TopicId, time_ns: u64, sample: &T) {
        if self.failed.is_none() {
            self.buf.clear();
            format::encode(sample, &mut self.buf);
            self.failed = self.w.write_at(topic, time_ns, &self.buf).err();
        }
    }

    /// A replayed command, at its State's log time.
    fn replayed(&mut self, cmd: &Command) {
        if self.failed.is_none() {
            self.buf.clear();
            format::encode(cmd, &mut self.buf);
            let tick_time = cmd.tick.saturating_mul(self.dt_ns);
            let t = match self.states.iter().find(|(k, _)| *k == cmd.tick) {
                Some(&(_, t)) => t,
                // not among the last two States: in the newest State's run
                None => {
                    let (k, t) = self.states[1];
                    t.saturating_sub(k.saturating_mul(self.dt_ns)) + tick_time
                }
            };
            self.failed = self.w.write_extra_at(0, t, &self.buf).err();
        }
    }

    fn finish(self) -> anyhow::Result<PathBuf> {
        if let Some(e) = self.failed {
            bail!("{e}{}", self.w.salvage());
        }
        self.w.finish()?;
        self.tmp.rename_to(&self.dest)?;
        Ok(self.dest)
    }
}

/// A file being written beside its destination, removed unless renamed into place: a failed
/// or interrupted replay never leaves half a file under the name asked for.
struct TempFile {
    path: PathBuf,
    kept: bool,
}

impl TempFile {
    fn beside(dest: &std::path::Path) -> anyhow::Result<TempFile> {
        let name = dest
            .file_name()
            .with_context(|| format!("--out {}: names no file", dest.display()))?;
        let tmp = format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id());
        Ok(TempFile {
            path: dest.with_file_name(tmp),
            kept: false,
        })
    }

    fn rename_to(mut self, dest: &std::path::Path) -> anyhow::Result<()> {
        std::fs::rename(&self.path, dest).with_context(|| {
            format!(
                "moving {} to {} failed",
                self.path.display(),
                dest.display()
            )
        })?;
        self.kept = true;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.kept {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Refuses an `--out` that is one of the inputs (by path, symlink or hard link), before
/// anything is opened for writing: the copy would overwrite the log it reads.
fn refuse_out_among_inputs(out: &std::path::Path, files: &[PathBuf]) -> anyhow::Result<()> {
    if let Ok(m) = std::fs::metadata(out)
        && !m.is_file()
    {
        bail!(
            "--out {} is not a regular file (a folder, a device or a FIFO): the copy is a file",
            out.display()
        );
    }
    let out_id = report::FileId::of(out)?;
    for f in files {
        if report::FileId::of(f)?.same(&out_id) {
            bail!(
                "--out {} is the log it would read ({}): the replay would overwrite its input;                  write the copy to another file",
                out.display(),
                f.display()
            );
        }
    }
    Ok(())
}

/// The files given, as one log (parts of one logger run).
fn one_log(files: &[PathBuf]) -> anyhow::Result<LogSet> {
    let mut sets = report::group(files)?;
    if sets.len() != 1 {
        bail!(
            "{} files of {} logger runs given: r4 replay takes one log (its rotated parts \
             are joined)",
            files.len(),
            sets.len()
        );
    }
    Ok(sets.remove(0))
}

/// NAME's host, built from the configuration as `r4-controller --name NAME` builds it.
struct Law {
    host: ControllerHost,
    kind: &'static str,
    robot: r4_config::RobotConfig,
}

fn load_law(a: &ReplayArgs) -> anyhow::Result<Law> {
    let src = r4_config::ConfigSource::open(a.config.config_dir.clone())?;
    let robot = src.robot()?;
    let (name, cfg) = src.controller(&a.controller)?;
    let Some(law) = cfg.build(robot.robot(), robot.dt()) else {
        bail!(
            "controller {name} is law = \"external\", a program of its own: r4 replay runs a \
             built-in law in this process and cannot run it (replay a built-in instance)"
        );
    };
    let id = Name::new(&name).with_context(|| format!("{name} is not a valid instance name"))?;
    Ok(Law {
        host: ControllerHost::new(id, law, robot.robot(), robot.dt()),
        kind: cfg.law(),
        robot,
    })
}

/// The replay of `law` on the log `scan` describes.
fn replay_of(law: Law, scan: &report::Scan) -> anyhow::Result<Replay> {
    let dt = law.robot.dt();
    if ((scan.dt - dt) / dt).abs() > 1e-6 {
        bail!(
            "the log's period is {} s, the configuration's {dt} s: replay with the \
             configuration the log was made with (--config-dir)",
            scan.dt
        );
    }
    let id = law.host.name();
    let gain_changes = scan
        .gain_changes
        .iter()
        .filter(|e| e.controller == id)
        .copied()
        .collect();
    Ok(Replay {
        name: id,
        host: law.host,
        torque_limit: law.robot.limits.torque_nm,
        window: ReferenceWindow::new(r4_bus::services::DEEP_BUFFER),
        logged: HashMap::new(),
        gain_changes,
        next_change: 0,
        epoch: None,
        last_estimate: None,
        fig: Figures::default(),
    })
}

/// Reads the log once, in file order: each complete tick is replayed, and with `out` every
/// message is copied and each replayed command written beside.
fn run(
    set: &LogSet,
    mut replay: Replay,
    mut out: Option<&mut Out>,
) -> anyhow::Result<(Figures, TickAssembler)> {
    let mut asm = TickAssembler::new();
    for p in &set.parts {
        read_log(p, |time_ns, _, m| {
            if let Some(o) = out.as_deref_mut() {
                o.copy(time_ns, m);
            }
            match m {
                Decoded::State(s) => asm.state(s, |t| {
                    let cmd = replay.tick(t);
                    if let (Some(c), Some(o)) = (cmd, out.as_deref_mut()) {
                        o.replayed(&c);
                    }
                }),
                Decoded::Reference(r) => {
                    asm.reference(r);
                    replay.window.insert(r);
                }
                Decoded::Command(c) => {
                    asm.command(c);
                    if c.controller == replay.name {
                        replay.logged.insert(c.tick, *c);
                    }
                }
                Decoded::Truth(t) => asm.truth(t),
                Decoded::DriverStatus(_) | Decoded::LoggerStatus(_) | Decoded::ParamEvent(_) => {}
            }
        })?;
    }
    Ok((replay.finish(), asm))
}

pub fn main(a: ReplayArgs) -> anyhow::Result<()> {
    report::refuse_duplicates(&a.files)?;
    if let Some(out) = &a.out {
        refuse_out_among_inputs(out, &a.files)?;
    }
    // the controller first: a law that cannot be replayed is refused before the log is read
    let law = load_law(&a)?;
    let kind = law.kind;
    let set = one_log(&a.files)?;
    let scan = report::scan(&set)?;
    let replay = replay_of(law, &scan)?;
    let name = replay.name.as_str().to_string();
    let estimate_names = replay.host.law().estimate_names();
    let mut out = match &a.out {
        Some(p) => Some(Out::create(p, &set, &scan, &name)?),
        None => None,
    };
    let (fig, asm) = run(&set, replay, out.as_mut())?;
    if fig.ticks == 0 {
        bail!(
            "{} holds no complete tick (a State and the next one): nothing to replay",
            set.label()
        );
    }
    let written = out.map(Out::finish).transpose()?;
    let head = Head {
        set: &set,
        scan: &scan,
        name: &name,
        law: kind,
        estimate_names,
        state_gaps: asm.gaps,
        out: written,
    };
    if a.json {
        println!("{}", serde_json::to_string(&json(&head, &fig))?);
    } else {
        print_text(&head, &fig);
    }
    Ok(())
}

/// What the printed report says besides the figures.
struct Head<'a> {
    set: &'a LogSet,
    scan: &'a report::Scan,
    name: &'a str,
    law: &'static str,
    estimate_names: &'static [&'static str],
    state_gaps: u64,
    out: Option<PathBuf>,
}

fn json(h: &Head<'_>, f: &Figures) -> serde_json::Value {
    let estimates: Vec<_> = f
        .estimates
        .iter()
        .map(|(tick, t, v)| serde_json::json!({"tick": tick, "t_s": t, "values": v}))
        .collect();
    let refused: Vec<_> = f
        .gain_changes_refused
        .iter()
        .map(|(c, why)| serde_json::json!({"change": c, "why": why}))
        .collect();
    serde_json::json!({
        "files": h.set.parts.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "scenario": h.scan.scenario,
        "namespace": h.scan.namespace,
        "controller": h.name,
        "law": h.law,
        "ticks": f.ticks,
        "active_in_log": f.active_in_log,
        "applied": {"all": f.applied_all.json(), "active": f.applied_active.json()},
        "logged_command": (f.logged_command.ticks > 0).then(|| f.logged_command.json()),
        "saturated_ticks": f.saturated_ticks,
        "saturated_per_joint": f.saturated,
        "no_command_ticks": f.no_command,
        "held_reference_ticks": f.held_references,
        "held_as_logged_ticks": f.held_as_logged,
        "driver_torque_ticks": f.driver_torque,
        "driver_torque_active_ticks": f.driver_torque_active,
        "applied_unknown_ticks": f.applied_unknown,
        "driver_restarts": f.driver_restarts,
        "state_gaps": h.state_gaps,
        "cut_off": h.scan.cut_off(),
        "gain_changes_applied": f.gain_changes_applied,
        "gain_changes_refused": refused,
        "estimate_names": h.estimate_names,
        "estimates": estimates,
        "out": h.out.as_ref().map(|p| p.display().to_string()),
    })
}

fn print_text(h: &Head<'_>, f: &Figures) {
    let active: Vec<String> = f
        .active_in_log
        .iter()
        .map(|(n, t)| format!("{n} {t}"))
        .collect();
    println!(
        "{} replayed through {} (law {}): {} ticks of scenario {}",
        h.set.label(),
        h.name,
        h.law,
        f.ticks,
        h.scan.scenario
    );
    println!("  active in the log (ticks): {}", active.join(", "));
    println!();
    println!("Replayed torque − logged applied torque [N·m]");
    println!(
        "  on every tick ({}), and where {} was active, not blending, not saturated, not \
         repeated or held by the driver ({})",
        f.applied_all.ticks, h.name, f.applied_active.ticks
    );
    println!("  joint   RMS all   max all   RMS active  max active  saturated");
    let (all, act) = (&f.applied_all, &f.applied_active);
    // no comparable tick: no figure, rather than a zero that reads as agreement
    let cell = |d: &Diff, v: f64| {
        if d.ticks == 0 {
            "-".to_string()
        } else {
            format!("{v:.4}")
        }
    };
    for j in 0..N_JOINTS {
        println!(
            "  {:>5}  {:>8}  {:>8}  {:>10}  {:>10}  {:>9}",
            j + 1,
            cell(all, all.rms(j)),
            cell(all, all.max_abs[j]),
            cell(act, act.rms(j)),
            cell(act, act.max_abs[j]),
            f.saturated[j]
        );
    }
    let own = &f.logged_command;
    if own.ticks > 0 {
        let max = own.max_abs.iter().fold(0.0_f64, |m, v| m.max(*v));
        let largest = if max == 0.0 {
            "0 N·m (bit for bit)".to_string()
        } else {
            format!("{max:.3e} N·m")
        };
        println!(
            "  against {}'s own logged commands: {} ticks, largest |Δ| {largest}",
            h.name, own.ticks
        );
    }
    print_estimates(h, f);
    for line in notes(h, f) {
        println!("  note: {line}");
    }
    if let Some(p) = &h.out {
        println!(
            "\nwrote {} (replayed commands on /{}/{REPLAY_SUFFIX})",
            p.display(),
            h.scan.namespace
        );
    }
}

/// About ten rows of the estimates over time, and the last.
fn print_estimates(h: &Head<'_>, f: &Figures) {
    if h.estimate_names.is_empty() || f.estimates.is_empty() {
        return;
    }
    println!("\nEstimates of {} over time", h.name);
    let widths: Vec<usize> = h.estimate_names.iter().map(|n| n.len().max(8)).collect();
    let names: Vec<String> = h
        .estimate_names
        .iter()
        .zip(&widths)
        .map(|(n, w)| format!("{n:>w$}"))
        .collect();
    println!("  {:>8}  {}", "t [s]", names.join("  "));
    let step = f.estimates.len().div_ceil(10).max(1);
    let last = f.estimates.len() - 1;
    for (i, (_, t, v)) in f.estimates.iter().enumerate() {
        if i % step == 0 || i == last {
            let cells: Vec<String> = v
                .iter()
                .zip(&widths)
                .map(|(x, w)| format!("{x:>w$.4}"))
                .collect();
            println!("  {t:>8.4}  {}", cells.join("  "));
        }
    }
}

/// What the reader of the figures should know.
fn notes(h: &Head<'_>, f: &Figures) -> Vec<String> {
    let mut notes = Vec::new();
    if f.applied_active.ticks == 0 {
        notes.push(format!(
            "{} was never active in the log: its commands are what it would have computed in \
             standby, beside the active controller",
            h.name
        ));
    }
    if f.no_command > 0 {
        notes.push(format!(
            "no command on {} ticks (singular pose)",
            f.no_command
        ));
    }
    if f.held_references > 0 {
        notes.push(format!(
            "{} ticks replayed with the reference held ({} because {} held it in the logged \
             run)",
            f.held_references, f.held_as_logged, h.name
        ));
    }
    if f.driver_torque > 0 {
        notes.push(format!(
            "{} ticks applied the driver's torque (a repeat after a missed deadline, or its \
             hold), not a controller's; {} of them while {} was active",
            f.driver_torque, f.driver_torque_active, h.name
        ));
    }
    if f.applied_unknown > 0 {
        notes.push(format!(
            "{} ticks without the next State: their applied torque is not known, they are \
             left out of the comparison",
            f.applied_unknown
        ));
    }
    if f.driver_restarts > 0 {
        notes.push(format!(
            "{} driver restarts (the law was reset)",
            f.driver_restarts
        ));
    }
    if h.state_gaps > 0 {
        notes.push(format!("{} State ticks missing from the log", h.state_gaps));
    }
    if f.gain_changes_applied > 0 {
        notes.push(format!(
            "{} logged gain changes of {} applied",
            f.gain_changes_applied, h.name
        ));
    }
    for (c, why) in &f.gain_changes_refused {
        notes.push(format!("gain change refused, {c}: {why}"));
    }
    // the log's own end, found by the reader as for `r4 report`
    notes.extend(h.scan.cut_off());
    notes
}
