//! What would another controller have commanded on a log's recorded states? Every logged
//! tick's State and Reference go, in tick order, through a [`ControllerHost`] of NAME in this
//! process (open loop: the replayed torques move nothing), and the replayed Command(k) is
//! compared with the torque the driver applied over tick k.
//!
//! The host is the stack's own and sees the stack's inputs bit for bit, so replaying a lockstep
//! log through the controller that ran it reproduces that controller's commands exactly: it
//! activates where State says NAME was active, resets where a new driver run began, and takes
//! NAME's logged gain changes (`/NS/events`) at their ticks. With an output path, a copy of the
//! log is written with the replayed commands as `/NS/replay/command`, for Foxglove to plot
//! beside the logged.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use r4_bus::{Command, N_JOINTS, Name, ParamEvent, State, driver_flags};
use r4_log::format::{self, Decoded, Sample};
use r4_log::read::{header_metadata, read_log};
use r4_log::writer::{Compression, ExtraTopic, FileNamer, LogWriter, TopicId, WriterOptions};
use r4_stack::{ControllerHost, ReferenceWindow};

use crate::logs::{self, FileId, LogSet, Scan};
use crate::ticks::{AppliedBy, Tick, TickAssembler};
use crate::{Error, active_label};

/// The replayed estimates are kept every this many ticks (and at the last tick).
const ESTIMATE_EVERY: u64 = 1000;

/// The replayed torque against a logged one over a set of ticks, per joint.
#[derive(Clone, Debug, Default)]
pub struct Diff {
    pub ticks: u64,
    pub sum_sq: [f64; N_JOINTS],
    pub max_abs: [f64; N_JOINTS],
    /// The first tick of each joint's largest difference.
    pub max_at: [u64; N_JOINTS],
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

    /// The root mean square of joint `j`'s differences (0 over no tick).
    pub fn rms(&self, j: usize) -> f64 {
        if self.ticks == 0 {
            0.0
        } else {
            (self.sum_sq[j] / self.ticks as f64).sqrt()
        }
    }

    pub fn json(&self) -> serde_json::Value {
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
pub struct Figures {
    /// Replayed Command(k) − the torque applied over tick k, on every tick replayed whose
    /// applied torque the log tells (State(k+1) is there).
    pub applied_all: Diff,
    /// ... on the ticks whose applied torque is NAME's own command as it computed it: NAME
    /// active, the driver neither holding nor blending nor repeating a torque after a missed
    /// deadline, the command within the torque limit.
    pub applied_active: Diff,
    /// Ticks whose applied torque was the driver's (a repeat after a miss, or its hold), and
    /// how many of them while NAME was active (its command missed its deadline).
    pub driver_torque: u64,
    pub driver_torque_active: u64,
    /// Ticks whose applied torque the log does not tell (State(k+1) missing).
    pub applied_unknown: u64,
    /// Ticks replayed with the reference held because NAME's logged command says it held it
    /// (its Reference(k) had not come in time in the logged run).
    pub held_as_logged: u64,
    /// Replayed Command(k) − the Command(k) NAME sent in the logged run (active or standby).
    pub logged_command: Diff,
    /// Ticks whose replayed torque exceeds the limit on some joint, and per joint.
    pub saturated_ticks: u64,
    pub saturated: [u64; N_JOINTS],
    /// Ticks for which the law had no answer (a singular pose): nothing to compare.
    pub no_command: u64,
    /// Ticks replayed without their logged Reference (the host held the last point).
    pub held_references: u64,
    pub driver_restarts: u64,
    /// Ticks of each controller the log says was active (`hold` for none).
    pub active_in_log: BTreeMap<String, u64>,
    pub gain_changes_applied: u64,
    /// NAME's logged gain changes this configuration refuses: (change, why).
    pub gain_changes_refused: Vec<(String, &'static str)>,
    /// (tick, t, estimates) every [`ESTIMATE_EVERY`] ticks, then the last tick's.
    pub estimates: Vec<(u64, f64, Vec<f64>)>,
    pub ticks: u64,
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
        *self
            .fig
            .active_in_log
            .entry(active_label(&s.active))
            .or_insert(0) += 1;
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
pub const REPLAY_SUFFIX: &str = "replay/command";

/// The writer's options for the copy of `set`: the log's period, compression and metadata,
/// less what the writer sets itself, plus what the copy is.
fn copy_options(set: &LogSet, scan: &Scan, name: &str) -> Result<WriterOptions, Error> {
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
    Ok(WriterOptions {
        compression,
        compression_level: None,
        chunk_size: None,
        rotate_bytes: None,
        rotate_after: None,
        flush_every: None,
        dt_ns,
        namespace: scan.namespace.clone(),
        meta,
    })
}

impl Out {
    fn create(path: &Path, set: &LogSet, scan: &Scan, name: &str) -> Result<Out, Error> {
        let o = copy_options(set, scan, name)?;
        let dt_ns = o.dt_ns;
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
            Decoded::SafetyEvent(e) => self.write(TopicId::SafetyEvent, time_ns, e),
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

    fn finish(self) -> Result<PathBuf, Error> {
        if let Some(e) = self.failed {
            return Err(Error::Refused(format!("{e}{}", self.w.salvage())));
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
    fn beside(dest: &Path) -> Result<TempFile, Error> {
        let name = dest
            .file_name()
            .ok_or_else(|| Error::Refused(format!("--out {}: names no file", dest.display())))?;
        let tmp = format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id());
        Ok(TempFile {
            path: dest.with_file_name(tmp),
            kept: false,
        })
    }

    fn rename_to(mut self, dest: &Path) -> Result<(), Error> {
        std::fs::rename(&self.path, dest).map_err(|source| Error::File {
            what: format!(
                "moving {} to {} failed",
                self.path.display(),
                dest.display()
            ),
            source,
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

/// Refuses inputs that cannot be replayed as given, before anything is opened for writing: a
/// file given twice, and an `--out` that is one of the inputs (by path, symlink or hard link),
/// which the copy would overwrite.
pub fn check_inputs(files: &[PathBuf], out: Option<&Path>) -> Result<(), Error> {
    logs::refuse_duplicates(files)?;
    let Some(out) = out else {
        return Ok(());
    };
    if let Ok(m) = std::fs::metadata(out)
        && !m.is_file()
    {
        return Err(Error::Refused(format!(
            "--out {} is not a regular file (a folder, a device or a FIFO): the copy is a file",
            out.display()
        )));
    }
    let out_id = FileId::of(out)?;
    for f in files {
        if FileId::of(f)?.same(&out_id) {
            return Err(Error::Refused(format!(
                "--out {} is the log it would read ({}): the replay would overwrite its input; \
                 write the copy to another file",
                out.display(),
                f.display()
            )));
        }
    }
    Ok(())
}

/// NAME's host, built from the configuration as `r4-controller --name NAME` builds it.
pub struct Law {
    host: ControllerHost,
    kind: &'static str,
    robot: r4_config::RobotConfig,
}

impl Law {
    /// Controller `controller` (an instance name or a path) of the configuration `src`: a
    /// built-in law; an external program is refused.
    pub fn load(src: &r4_config::ConfigSource, controller: &str) -> Result<Law, Error> {
        let robot = src.robot()?;
        let (name, cfg) = src.controller(controller)?;
        let Some(law) = cfg.build(robot.robot(), robot.dt()) else {
            return Err(Error::Refused(format!(
                "controller {name} is law = \"external\", a program of its own: r4 replay runs \
                 a built-in law in this process and cannot run it (replay a built-in instance)"
            )));
        };
        let id = Name::new(&name)
            .ok_or_else(|| Error::Refused(format!("{name} is not a valid instance name")))?;
        Ok(Law {
            host: ControllerHost::new(id, law, robot.robot(), robot.dt()),
            kind: cfg.law(),
            robot,
        })
    }
}

/// The replay of `law` on the log `scan` describes.
fn replay_of(law: Law, scan: &Scan) -> Result<Replay, Error> {
    let dt = law.robot.dt();
    if ((scan.dt - dt) / dt).abs() > 1e-6 {
        return Err(Error::Refused(format!(
            "the log's period is {} s, the configuration's {dt} s: replay with the \
             configuration the log was made with (--config-dir)",
            scan.dt
        )));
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
        window: ReferenceWindow::new(crate::ticks::WINDOW),
        logged: HashMap::new(),
        gain_changes,
        next_change: 0,
        epoch: None,
        last_estimate: None,
        fig: Figures::default(),
    })
}

impl Replay {
    /// A message of the log, in file order: references and NAME's logged commands are kept,
    /// and each State completes a tick, which is replayed (its command written to `out`).
    fn message(&mut self, asm: &mut TickAssembler, m: &Decoded, mut out: Option<&mut Out>) {
        match m {
            Decoded::State(s) => asm.state(s, |t| {
                if let (Some(c), Some(o)) = (self.tick(t), out.as_deref_mut()) {
                    o.replayed(&c);
                }
            }),
            Decoded::Reference(r) => {
                asm.reference(r);
                self.window.insert(r);
            }
            Decoded::Command(c) => {
                asm.command(c);
                if c.controller == self.name {
                    self.logged.insert(c.tick, *c);
                }
            }
            Decoded::Truth(t) => asm.truth(t),
            Decoded::DriverStatus(_)
            | Decoded::LoggerStatus(_)
            | Decoded::ParamEvent(_)
            | Decoded::SafetyEvent(_) => {}
        }
    }
}

/// Reads the log once, in file order: each complete tick is replayed, and with `out` every
/// message is copied and each replayed command written beside.
fn run(
    set: &LogSet,
    mut replay: Replay,
    mut out: Option<&mut Out>,
) -> Result<(Figures, TickAssembler), Error> {
    let mut asm = TickAssembler::new();
    for p in &set.parts {
        read_log(p, |time_ns, _, m| {
            if let Some(o) = out.as_deref_mut() {
                o.copy(time_ns, m);
            }
            replay.message(&mut asm, m, out.as_deref_mut());
        })?;
    }
    Ok((replay.finish(), asm))
}

/// A replay done: what it compared, and of what.
#[derive(Debug)]
pub struct Replayed {
    pub set: LogSet,
    pub scan: Scan,
    /// The replayed instance, and its law.
    pub name: String,
    pub law: &'static str,
    pub estimate_names: &'static [&'static str],
    pub state_gaps: u64,
    /// The copy written, with the replayed commands.
    pub out: Option<PathBuf>,
    pub figures: Figures,
}

/// Replays the log of `files` (one logger run) through `law`; with `out`, writes the copy
/// there. Check the inputs first ([`check_inputs`]).
pub fn replay(files: &[PathBuf], law: Law, out: Option<&Path>) -> Result<Replayed, Error> {
    let kind = law.kind;
    let set = logs::one_log(files, "r4 replay")?;
    let scan = logs::scan(&set)?;
    let replay = replay_of(law, &scan)?;
    let name = replay.name.as_str().to_string();
    let estimate_names = replay.host.law().estimate_names();
    let mut copy = match out {
        Some(p) => Some(Out::create(p, &set, &scan, &name)?),
        None => None,
    };
    let (figures, asm) = run(&set, replay, copy.as_mut())?;
    if figures.ticks == 0 {
        return Err(Error::Refused(format!(
            "{} holds no complete tick (a State and the next one): nothing to replay",
            set.label()
        )));
    }
    let out = copy.map(Out::finish).transpose()?;
    Ok(Replayed {
        set,
        scan,
        name,
        law: kind,
        estimate_names,
        state_gaps: asm.gaps,
        out,
        figures,
    })
}

impl Replayed {
    /// `r4 replay --json`: one object.
    pub fn json(&self) -> serde_json::Value {
        let f = &self.figures;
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
        let files: Vec<String> = self
            .set
            .parts
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        serde_json::json!({
            "files": files,
            "scenario": self.scan.scenario,
            "namespace": self.scan.namespace,
            "controller": self.name,
            "law": self.law,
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
            "state_gaps": self.state_gaps,
            "cut_off": self.scan.cut_off(),
            "gain_changes_applied": f.gain_changes_applied,
            "gain_changes_refused": refused,
            "estimate_names": self.estimate_names,
            "estimates": estimates,
            "out": self.out.as_ref().map(|p| p.display().to_string()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testlog;

    fn law(name: &str) -> Law {
        Law::load(&r4_config::ConfigSource::builtin(), name).expect("law")
    }

    /// A lockstep run replayed through the controller that ran it: every replayed command is
    /// its logged command bit for bit, and the torque the driver applied wherever it applied
    /// the controller's own; a copy with the replayed commands is written, and replays the
    /// same.
    #[test]
    fn a_recorded_run_replayed_through_its_own_controller_is_the_same_bit_for_bit() {
        let run = testlog::record_run("replay-own", "adaptive");
        let files = run.log.set().parts;
        let out = run.log.path.with_extension("replayed.mcap");
        check_inputs(&files, Some(&out)).expect("inputs");
        let r = replay(&files, law("adaptive"), Some(&out)).expect("replay");
        let f = &r.figures;
        assert_eq!(f.ticks, run.report.ticks);
        assert_eq!(f.logged_command.ticks, f.ticks);
        assert_eq!(f.logged_command.max_abs, [0.0; N_JOINTS]);
        assert!(f.applied_active.ticks > 0);
        assert_eq!(f.applied_active.max_abs, [0.0; N_JOINTS]);
        assert_eq!(
            (f.no_command, f.held_references, f.driver_restarts),
            (0, 0, 0)
        );
        assert_eq!(r.law, "adaptive");
        assert!(!f.estimates.is_empty(), "the adaptive law estimates M̂");
        assert_eq!(r.json()["logged_command"]["ticks"], f.ticks);
        let copy = r.out.clone().expect("the copy");
        let again = replay(std::slice::from_ref(&copy), law("adaptive"), None).expect("again");
        let _ = std::fs::remove_file(&copy);
        assert_eq!(again.figures.logged_command.max_abs, [0.0; N_JOINTS]);
        assert_eq!(again.figures.ticks, f.ticks);
    }

    /// Another law on the same states commands other torques: the replay says how far.
    #[test]
    fn another_law_replayed_on_the_run_differs_and_was_never_active() {
        let run = testlog::record_run("replay-other", "adaptive");
        let r = replay(&run.log.set().parts, law("feedforward"), None).expect("replay");
        let f = &r.figures;
        assert_eq!(f.ticks, run.report.ticks);
        assert_eq!(f.applied_active.ticks, 0, "feedforward was never active");
        assert_eq!(f.logged_command.ticks, 0, "it sent nothing in the run");
        assert!(
            f.applied_all.max_abs.iter().any(|d| *d > 0.0),
            "{:?}",
            f.applied_all
        );
        assert_eq!(f.active_in_log.get("adaptive"), Some(&f.ticks));
    }

    /// `--out` naming the log it reads is refused before anything is written.
    #[test]
    fn the_copy_cannot_overwrite_its_input() {
        let log = testlog::write("replay-out", "paper-20g-200g", &[]);
        let err = check_inputs(std::slice::from_ref(&log.path), Some(&log.path)).unwrap_err();
        assert!(
            err.to_string().contains("would overwrite its input"),
            "{err}"
        );
    }
}
