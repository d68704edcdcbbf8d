//! Logs as the analyses read them: the files of one logger run joined in part order
//! ([`group`]), a first pass for what the metrics need before the first tick ([`scan`]), and
//! every complete tick in order ([`for_each_tick`]).

use std::path::{Path, PathBuf};

use r4_log::format::{self, Decoded};
use r4_log::read::{LogInfo, header_metadata, read_log};

use crate::Error;
use crate::ticks::{Tick, TickAssembler};

/// The files of one logger run, in part order.
#[derive(Clone, Debug)]
pub struct LogSet {
    pub parts: Vec<PathBuf>,
}

impl LogSet {
    /// A short label: the first part's file name without `.mcap`.
    pub fn label(&self) -> String {
        self.parts
            .first()
            .and_then(|p| p.file_stem())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }
}

/// Which file a path names, whatever way it is spelled: its canonical path (symlinks
/// followed) and its device and inode (a hard link is the same file under another name).
#[derive(Clone, Debug)]
pub struct FileId {
    canonical: PathBuf,
    dev_ino: Option<(u64, u64)>,
}

impl FileId {
    /// The file `path` names. A path that does not exist yet (an output) is its folder's
    /// canonical path joined with its name, and has no inode.
    pub fn of(path: &Path) -> Result<FileId, Error> {
        use std::os::unix::fs::MetadataExt;
        let file = |what: &str| {
            let what = format!("{}: {what}", path.display());
            move |source| Error::File { what, source }
        };
        if let Ok(m) = std::fs::metadata(path) {
            let canonical =
                std::fs::canonicalize(path).map_err(file("the path cannot be resolved"))?;
            return Ok(FileId {
                canonical,
                dev_ino: Some((m.dev(), m.ino())),
            });
        }
        let name = path
            .file_name()
            .ok_or_else(|| Error::Refused(format!("{}: names no file", path.display())))?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let dir = std::fs::canonicalize(dir).map_err(file("its folder cannot be opened"))?;
        Ok(FileId {
            canonical: dir.join(name),
            dev_ino: None,
        })
    }

    /// The same file: the same canonical path, or the same device and inode.
    pub fn same(&self, other: &FileId) -> bool {
        self.canonical == other.canonical
            || (self.dev_ino.is_some() && self.dev_ino == other.dev_ino)
    }
}

/// Refuses a file given twice (by another spelling, a symlink or a hard link too): its ticks
/// would count twice.
pub fn refuse_duplicates(files: &[PathBuf]) -> Result<Vec<FileId>, Error> {
    let mut ids: Vec<FileId> = Vec::new();
    for f in files {
        let id = FileId::of(f)?;
        if let Some(j) = ids.iter().position(|o| o.same(&id)) {
            return Err(Error::Refused(format!(
                "{} and {} are the same file ({}), given twice: its ticks would count twice",
                files[j].display(),
                f.display(),
                id.canonical.display()
            )));
        }
        ids.push(id);
    }
    Ok(ids)
}

/// Groups files into logs: files of the same logger run (same `logger_epoch` in their `r4_log`
/// record) become one log, ordered by `part`; order of first appearance otherwise. A file
/// given twice is refused ([`refuse_duplicates`]).
pub fn group(files: &[PathBuf]) -> Result<Vec<LogSet>, Error> {
    /// A logger run's epoch (if the file says) and its (part, file)s.
    type Run = (Option<String>, Vec<(u64, PathBuf)>);
    refuse_duplicates(files)?;
    let mut sets: Vec<Run> = Vec::new();
    for f in files {
        let meta = header_metadata(f)?;
        let epoch = meta.as_ref().and_then(|m| m.get("logger_epoch").cloned());
        let part = meta
            .as_ref()
            .and_then(|m| m.get("part"))
            .and_then(|p| p.parse().ok())
            .unwrap_or(0);
        match sets.iter_mut().find(|(e, _)| e.is_some() && *e == epoch) {
            Some((_, parts)) => parts.push((part, f.clone())),
            None => sets.push((epoch, vec![(part, f.clone())])),
        }
    }
    Ok(sets
        .into_iter()
        .map(|(_, mut parts)| {
            parts.sort_by_key(|(p, _)| *p);
            LogSet {
                parts: parts.into_iter().map(|(_, f)| f).collect(),
            }
        })
        .collect())
}

/// The files given, as one log (parts of one logger run); `tool` names the command that takes
/// one log, for the refusal.
pub fn one_log(files: &[PathBuf], tool: &str) -> Result<LogSet, Error> {
    let mut sets = group(files)?;
    if sets.len() != 1 {
        return Err(Error::Refused(format!(
            "{} files of {} logger runs given: {tool} takes one log (its rotated parts are \
             joined)",
            files.len(),
            sets.len()
        )));
    }
    Ok(sets.remove(0))
}

/// What a first pass over a log finds out: what the metrics need before the first tick.
#[derive(Clone, Debug)]
pub struct Scan {
    pub scenario: String,
    pub namespace: String,
    /// Control period, s.
    pub dt: f64,
    /// Cycles of the plan (the highest cycle index of a move, plus one).
    pub cycles: u64,
    /// Largest ‖ẍ_d‖ over the first cycle's moves, m/s² (as the plan computes it).
    pub peak_accel: f64,
    pub infos: Vec<LogInfo>,
    /// Live gain changes (`/r4/events`), in log order.
    pub gain_changes: Vec<r4_bus::ParamEvent>,
    /// Safety stops and resets (`/r4/events`), in log order.
    pub safety_events: Vec<r4_bus::SafetyEvent>,
}

impl Scan {
    /// Samples the logger lost (its closing counts of the last part), if it said.
    pub fn logger_lost(&self) -> Option<u64> {
        self.infos
            .last()?
            .last_meta(format::META_LOGGER)?
            .get("lost_total")?
            .parse()
            .ok()
    }

    pub fn cut_off(&self) -> Vec<String> {
        self.infos
            .iter()
            .filter_map(|i| i.cut_off.clone())
            .collect()
    }
}

/// The plan's extent as a log's references show it: cycles, the first cycle's peak
/// acceleration, and the first reference whose cycle index no plan can have.
#[derive(Default)]
struct Extent {
    cycles: u64,
    peak: f64,
    /// (tick, cycle) of the first impossible cycle index.
    damaged: Option<(u64, u64)>,
}

impl Extent {
    fn reference(&mut self, r: &r4_bus::Reference) {
        if !(1..=4).contains(&r.segment) {
            return;
        }
        // Everything decoded from a log is untrusted: a cycle index no plan can have is damage.
        if r.cycle >= r4_config::MAX_CYCLES {
            self.damaged.get_or_insert((r.tick, r.cycle));
            return;
        }
        self.cycles = self.cycles.max(r.cycle + 1);
        if r.cycle == 0 {
            let a = r.x_ddot_d;
            self.peak = self
                .peak
                .max((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt());
        }
    }
}

pub fn scan(set: &LogSet) -> Result<Scan, Error> {
    let mut extent = Extent::default();
    let mut infos = Vec::new();
    let mut gain_changes = Vec::new();
    let mut safety_events = Vec::new();
    for p in &set.parts {
        infos.push(read_log(p, |_, _, m| match m {
            Decoded::ParamEvent(e) => gain_changes.push(*e),
            Decoded::SafetyEvent(e) => safety_events.push(*e),
            Decoded::Reference(r) => extent.reference(r),
            _ => {}
        })?);
    }
    if let Some((tick, cycle)) = extent.damaged {
        return Err(Error::Refused(format!(
            "{}: the reference of tick {tick} has cycle index {cycle}, beyond the {} cycles a \
             plan can have: the log is damaged",
            set.label(),
            r4_config::MAX_CYCLES
        )));
    }
    let head = infos
        .first()
        .and_then(|i| i.meta(format::META_LOG))
        .cloned()
        .unwrap_or_default();
    let dt_ns: u64 = head
        .get("dt_ns")
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    Ok(Scan {
        scenario: head
            .get("scenario")
            .cloned()
            .unwrap_or_else(|| "unknown".into()),
        namespace: head.get("namespace").cloned().unwrap_or_default(),
        dt: dt_ns as f64 * 1e-9,
        cycles: extent.cycles.max(1),
        peak_accel: extent.peak,
        infos,
        gain_changes,
        safety_events,
    })
}

/// Feeds a decoded message to an assembler: the States in order complete ticks for `on_tick`.
pub fn feed(asm: &mut TickAssembler, m: &Decoded, on_tick: impl FnMut(&Tick<'_>)) {
    match m {
        Decoded::State(s) => asm.state(s, on_tick),
        Decoded::Reference(r) => asm.reference(r),
        Decoded::Command(c) => asm.command(c),
        Decoded::Truth(t) => asm.truth(t),
        Decoded::DriverStatus(_)
        | Decoded::LoggerStatus(_)
        | Decoded::ParamEvent(_)
        | Decoded::SafetyEvent(_) => {}
    }
}

/// Feeds every message of a log, part after part, through a [`TickAssembler`]; `on_tick` sees
/// each complete tick in order. Returns the assembler (its gap counts).
pub fn for_each_tick(
    set: &LogSet,
    mut on_tick: impl FnMut(&Tick<'_>),
) -> Result<TickAssembler, Error> {
    let mut asm = TickAssembler::new();
    for p in &set.parts {
        read_log(p, |_, _, m| feed(&mut asm, m, &mut on_tick))?;
    }
    Ok(asm)
}
