//! `r4 report FILE.mcap...`: the metrics of `r4 sim` recomputed from logs.
//!
//! Each log's ticks are reassembled by the same [`TickAssembler`] that `r4 run` uses on the bus
//! and fed to the same `RunRecorder`, so a complete lockstep log gives the run's numbers bit for
//! bit, `trace_sha256` included. Per controller segment too: a segment ends where State.active
//! changes (a swap, a hold). Rotated files of one logger run (same `logger_epoch`) are joined
//! in part order. Several logs print side by side in the form of the paper's tables IV and V.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use r4_bus::Name;
use r4_log::format::{self, Decoded};
use r4_log::read::{LogInfo, header_metadata, read_log};
use r4_metrics::Report;
use r4_stack::sim::{RunRecorder, with_cycles};

use crate::recorder::{Tick, TickAssembler};

#[derive(Args)]
pub struct ReportArgs {
    /// Logs written by r4-logger (or `r4 run --log`); rotated parts of one run are joined.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Print JSON: one object for one log (the fields of `r4 sim --json`, plus `segments`),
    /// an array for several.
    #[arg(long)]
    pub json: bool,
}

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
    pub fn of(path: &Path) -> anyhow::Result<FileId> {
        use std::os::unix::fs::MetadataExt;
        if let Ok(m) = std::fs::metadata(path) {
            let canonical = std::fs::canonicalize(path)
                .with_context(|| format!("{}: the path cannot be resolved", path.display()))?;
            return Ok(FileId {
                canonical,
                dev_ino: Some((m.dev(), m.ino())),
            });
        }
        let name = path
            .file_name()
            .with_context(|| format!("{}: names no file", path.display()))?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let dir = std::fs::canonicalize(dir)
            .with_context(|| format!("{}: its folder cannot be opened", path.display()))?;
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
pub fn refuse_duplicates(files: &[PathBuf]) -> anyhow::Result<Vec<FileId>> {
    let mut ids: Vec<FileId> = Vec::new();
    for f in files {
        let id = FileId::of(f)?;
        if let Some(j) = ids.iter().position(|o| o.same(&id)) {
            bail!(
                "{} and {} are the same file ({}), given twice: its ticks would count twice",
                files[j].display(),
                f.display(),
                id.canonical.display()
            );
        }
        ids.push(id);
    }
    Ok(ids)
}

/// Groups files into logs: files of the same logger run (same `logger_epoch` in their `r4_log`
/// record) become one log, ordered by `part`; order of first appearance otherwise. A file
/// given twice is refused ([`refuse_duplicates`]).
pub fn group(files: &[PathBuf]) -> anyhow::Result<Vec<LogSet>> {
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

pub fn scan(set: &LogSet) -> anyhow::Result<Scan> {
    let mut cycles = 0u64;
    let mut peak: f64 = 0.0;
    let mut infos = Vec::new();
    // Everything decoded from a log is untrusted: a cycle index no plan can have is damage.
    let mut damaged: Option<(u64, u64)> = None;
    let mut gain_changes = Vec::new();
    for p in &set.parts {
        infos.push(read_log(p, |_, _, m| {
            if let Decoded::ParamEvent(e) = m {
                gain_changes.push(*e);
            }
            if let Decoded::Reference(r) = m
                && (1..=4).contains(&r.segment)
            {
                if r.cycle >= r4_config::MAX_CYCLES {
                    damaged.get_or_insert((r.tick, r.cycle));
                    return;
                }
                cycles = cycles.max(r.cycle + 1);
                if r.cycle == 0 {
                    let a = r.x_ddot_d;
                    peak = peak.max((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt());
                }
            }
        })?);
    }
    if let Some((tick, cycle)) = damaged {
        bail!(
            "{}: the reference of tick {tick} has cycle index {cycle}, beyond the {} cycles a \
             plan can have: the log is damaged",
            set.label(),
            r4_config::MAX_CYCLES
        );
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
        cycles: cycles.max(1),
        peak_accel: peak,
        infos,
        gain_changes,
    })
}

/// Feeds every message of a log, part after part, through a [`TickAssembler`]; `on_tick` sees
/// each complete tick in order. Returns the assembler (its gap counts).
pub fn for_each_tick(
    set: &LogSet,
    mut on_tick: impl FnMut(&Tick<'_>),
) -> anyhow::Result<TickAssembler> {
    let mut asm = TickAssembler::new();
    for p in &set.parts {
        read_log(p, |_, _, m| match m {
            Decoded::State(s) => asm.state(s, &mut on_tick),
            Decoded::Reference(r) => asm.reference(r),
            Decoded::Command(c) => asm.command(c),
            Decoded::Truth(t) => asm.truth(t),
            Decoded::DriverStatus(_) | Decoded::LoggerStatus(_) | Decoded::ParamEvent(_) => {}
        })?;
    }
    Ok(asm)
}

/// A stretch of ticks of one controller: from its first active tick to the tick before
/// another controller takes over, the holds it went through included (a real-time stack that
/// holds and resumes a hundred times is one segment with a hundred holds, not two hundred
/// segments). Ticks before any controller was active make a segment of their own, [`HOLD`].
#[derive(Clone, Debug)]
pub struct Segment {
    pub controller: String,
    pub first_tick: u64,
    pub last_tick: u64,
    /// Holds entered during the segment, and the ticks spent in them.
    pub holds: u64,
    pub held_ticks: u64,
    pub report: Report,
}

/// Where each tick goes: the pure part of the segmentation (unit-tested).
#[derive(Default)]
struct Segmenter {
    /// (controller, first tick, last tick, holds, held ticks)
    segs: Vec<(String, u64, u64, u64, u64)>,
    holding: bool,
}

impl Segmenter {
    /// Tick `tick`, in which `name` was active (or [`HOLD`]); returns whether it opened a new
    /// segment.
    fn tick(&mut self, name: &str, tick: u64) -> bool {
        let hold = name == HOLD;
        let new = match self.segs.last() {
            None => true,
            // a hold continues whatever segment is open
            Some(_) if hold => false,
            Some(s) => s.0 != name,
        };
        if new {
            self.segs.push((name.to_string(), tick, tick, 0, 0));
            self.holding = hold;
        }
        if let Some(s) = self.segs.last_mut() {
            s.2 = tick;
            if hold && s.0 != HOLD {
                if !self.holding {
                    s.3 += 1;
                }
                s.4 += 1;
            }
        }
        self.holding = hold;
        new
    }
}

/// Everything `r4 report` says about one log.
#[derive(Clone, Debug)]
pub struct Analysis {
    pub label: String,
    pub files: Vec<PathBuf>,
    pub scan: Scan,
    pub whole: Report,
    pub segments: Vec<Segment>,
    pub state_gaps: u64,
    pub missing_references: u64,
}

impl Analysis {
    /// The first switch between two controllers: (incoming, tick).
    pub fn swap(&self) -> Option<(String, u64)> {
        self.segments
            .windows(2)
            .find(|w| w[0].controller != HOLD && w[1].controller != HOLD)
            .map(|w| (w[1].controller.clone(), w[1].first_tick))
    }
}

/// The name of a segment in which no controller was active.
pub const HOLD: &str = "hold";

fn controller_label(n: &Name) -> String {
    if n.is_none() {
        HOLD.to_string()
    } else {
        n.as_str().to_string()
    }
}

/// The scenario a `RunRecorder` is built from. It takes only the number of cycles from it (for
/// the last-cycle mean of M̂), and that number comes from the log; the rest is the shipped
/// scenario of the log's name, or the default one for a scenario the shipped config lacks.
fn recorder_scenario(scan: &Scan) -> anyhow::Result<r4_config::Scenario> {
    let src = r4_config::ConfigSource::builtin();
    let robot = src.robot()?;
    let base = src
        .scenario(&scan.scenario, &robot)
        .or_else(|_| src.scenario(r4_config::DEFAULT_SCENARIO, &robot))?;
    Ok(with_cycles(&base, Some(scan.cycles)))
}

pub fn analyse(set: &LogSet) -> anyhow::Result<Analysis> {
    let scan = scan(set)?;
    let base = recorder_scenario(&scan)?;
    let new_rec = || RunRecorder::new(&base, scan.dt);
    let mut whole = new_rec();
    let mut first_active: Option<String> = None;
    let mut segmenter = Segmenter::default();
    let mut recorders: Vec<RunRecorder> = Vec::new();
    let asm = for_each_tick(set, |t| {
        let name = controller_label(&t.state.active);
        first_active.get_or_insert_with(|| name.clone());
        whole.record(t.state, t.reference, t.applied, t.active, t.truth);
        if segmenter.tick(&name, t.state.tick) {
            recorders.push(new_rec());
        }
        if let Some(r) = recorders.last_mut() {
            r.record(t.state, t.reference, t.applied, t.active, t.truth);
        }
    })?;
    let controller = first_active.unwrap_or_else(|| HOLD.to_string());
    if asm.ticks() == 0 {
        bail!(
            "{} holds no complete tick (a State and the next one): nothing to report.",
            set.label()
        );
    }
    let segments = segmenter
        .segs
        .into_iter()
        .zip(recorders)
        .map(|((c, a, b, holds, held_ticks), r)| Segment {
            report: r.finish(&scan.scenario, &c, scan.peak_accel),
            controller: c,
            first_tick: a,
            last_tick: b,
            holds,
            held_ticks,
        })
        .collect();
    Ok(Analysis {
        label: set.label(),
        files: set.parts.clone(),
        whole: whole.finish(&scan.scenario, &controller, scan.peak_accel),
        scan,
        segments,
        state_gaps: asm.gaps,
        missing_references: asm.missing_references,
    })
}

/// The JSON of a report: the fields of `r4 sim --json` (the report, `swap_to`, `swap_at_tick`).
fn report_value(r: &Report, swap: Option<(String, u64)>) -> serde_json::Value {
    let mut v = serde_json::to_value(r).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("swap_to".into(), swap.as_ref().map(|s| s.0.clone()).into());
        o.insert("swap_at_tick".into(), swap.map(|s| s.1).into());
    }
    v
}

pub fn analysis_json(a: &Analysis) -> serde_json::Value {
    let mut v = report_value(&a.whole, a.swap());
    if let Some(o) = v.as_object_mut() {
        o.insert(
            "files".into(),
            a.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .into(),
        );
        o.insert("namespace".into(), a.scan.namespace.clone().into());
        o.insert("logger_lost_samples".into(), a.scan.logger_lost().into());
        o.insert("state_gaps".into(), a.state_gaps.into());
        o.insert("missing_references".into(), a.missing_references.into());
        o.insert("cut_off".into(), a.scan.cut_off().into());
        let changes: Vec<_> = a.scan.gain_changes.iter().map(gain_change_json).collect();
        o.insert("gain_changes".into(), changes.into());
        let segs: Vec<_> = a
            .segments
            .iter()
            .map(|s| {
                let mut v = report_value(&s.report, None);
                if let Some(o) = v.as_object_mut() {
                    o.remove("swap_to");
                    o.remove("swap_at_tick");
                    o.insert("first_tick".into(), s.first_tick.into());
                    o.insert("last_tick".into(), s.last_tick.into());
                    o.insert("holds".into(), s.holds.into());
                    o.insert("held_ticks".into(), s.held_ticks.into());
                    if s.report.tracked_ticks == 0 {
                        // no tracked move: no tracking figures, rather than zeros
                        for k in ["rmse_m", "p2p_m", "peak_torque_nm"] {
                            o.insert(k.into(), serde_json::Value::Null);
                        }
                    }
                }
                v
            })
            .collect();
        o.insert("segments".into(), segs.into());
    }
    v
}

/// Columns a string takes in a terminal: combining marks (the hat of M̂) take none.
fn width(s: &str) -> usize {
    s.chars()
        .filter(|c| !('\u{300}'..='\u{36f}').contains(c))
        .count()
}

fn mm(v: f64) -> String {
    format!("{:.3}", v * 1e3)
}

/// A table's rows: (label, one cell per column).
type Rows = Vec<(String, Vec<String>)>;

/// Prints columns side by side: a header row per entry of `head`, then one row per metric.
fn table(title: &str, head: &[(&str, Vec<String>)], cols: &[&Report]) {
    let mut rows: Rows = head
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    rows.extend(metric_rows(cols));
    print_rows(title, &rows, cols.len());
}

/// One row per metric of the reports (tracking error, torque, M̂_tot, ticks, trace).
fn metric_rows(cols: &[&Report]) -> Rows {
    let mut rows = Rows::new();
    // A column without a tracked move has no tracking figures: it says so, not 0.000.
    let add = |rows: &mut Rows, name: &str, f: &dyn Fn(&Report) -> String| {
        rows.push((name.to_string(), cols.iter().map(|r| f(r)).collect()));
    };
    let tracked = |f: fn(&Report) -> String, none: &'static str| {
        move |r: &Report| {
            if r.tracked_ticks == 0 {
                none.to_string()
            } else {
                f(r)
            }
        }
    };
    add(
        &mut rows,
        "RMSE x [mm]",
        &tracked(|r| mm(r.rmse_m.x), "no tracked moves"),
    );
    add(&mut rows, "RMSE y [mm]", &tracked(|r| mm(r.rmse_m.y), "-"));
    add(&mut rows, "RMSE z [mm]", &tracked(|r| mm(r.rmse_m.z), "-"));
    add(
        &mut rows,
        "RMSE total, eq. 10 [mm]",
        &tracked(|r| r.rmse_m.total.map_or("-".into(), mm), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak x [mm]",
        &tracked(|r| mm(r.p2p_m.x), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak y [mm]",
        &tracked(|r| mm(r.p2p_m.y), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak z [mm]",
        &tracked(|r| mm(r.p2p_m.z), "-"),
    );
    add(
        &mut rows,
        "peak torque [N·m]",
        &tracked(|r| format!("{:.2}", r.peak_torque_nm), "-"),
    );
    add(&mut rows, "M̂_tot last-cycle mean [kg]", &|r| {
        r.m_hat_last_cycle_mean_kg
            .map_or("-".into(), |m| format!("{m:.4}"))
    });
    add(&mut rows, "ticks (tracked)", &|r| {
        format!("{} ({})", r.ticks, r.tracked_ticks)
    });
    add(&mut rows, "trace sha256", &|r| {
        r.trace_sha256.chars().take(16).collect()
    });
    rows
}

/// Prints the title, then the rows with labels left-aligned and `n_cols` right-aligned cells.
fn print_rows(title: &str, rows: &Rows, n_cols: usize) {
    let mut widths = vec![0; n_cols];
    for (_, vals) in rows {
        for (i, v) in vals.iter().enumerate() {
            widths[i] = widths[i].max(width(v));
        }
    }
    let label_w = rows.iter().map(|(k, _)| width(k)).max().unwrap_or(0);
    println!("{title}");
    for (k, vals) in rows {
        let cells: Vec<String> = vals
            .iter()
            .zip(&widths)
            .map(|(v, w)| format!("{}{v}", " ".repeat(w - width(v))))
            .collect();
        println!(
            "  {k}{}  {}",
            " ".repeat(label_w - width(k)),
            cells.join("  ")
        );
    }
}

pub fn main(a: ReportArgs) -> anyhow::Result<()> {
    let sets = group(&a.files)?;
    let mut all = Vec::new();
    for s in &sets {
        all.push(analyse(s)?);
    }
    if a.json {
        return print_json(&all);
    }
    let cols: Vec<&Report> = all.iter().map(|a| &a.whole).collect();
    table(
        "Tracking error x_d − x over the moves of the cycles (paper tables IV and V)",
        &overview_head(&all),
        &cols,
    );
    for a in &all {
        let notes = notes(a);
        if !notes.is_empty() {
            println!("  note on {}: {}", a.label, notes.join("; "));
        }
    }
    for a in all.iter().filter(|a| a.segments.len() > 1) {
        println!();
        segment_table(a);
    }
    for a in all.iter().filter(|a| !a.scan.gain_changes.is_empty()) {
        println!("\nGain changes in {}:", a.label);
        for e in &a.scan.gain_changes {
            println!("  {}", gain_change_line(e));
        }
    }
    Ok(())
}

fn gain_change_json(e: &r4_bus::ParamEvent) -> serde_json::Value {
    serde_json::json!({
        "tick": e.tick, "t_s": e.t, "controller": e.controller.as_str(),
        "key": e.key.as_str(), "old": e.old, "new": e.new, "ramp_ticks": e.ramp_ticks,
        "origin": e.origin.as_str(),
    })
}

/// `tick 12000 (1.2000 s): adaptive.kp 8000 → 9000 over 100 ticks, from r4 param`.
pub fn gain_change_line(e: &r4_bus::ParamEvent) -> String {
    let over = r4_bus::param::ramp_text(e.ramp_ticks);
    format!(
        "tick {} ({:.4} s): {}.{} {} → {}{over}, from {}",
        e.tick, e.t, e.controller, e.key, e.old, e.new, e.origin
    )
}

/// Prints the analyses as JSON on one line: an object for one log, an array for several.
fn print_json(all: &[Analysis]) -> anyhow::Result<()> {
    let vals: Vec<_> = all.iter().map(analysis_json).collect();
    let out = if vals.len() == 1 {
        vals.into_iter().next().unwrap_or_default()
    } else {
        serde_json::Value::Array(vals)
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// The header rows of the overview table: log, scenario and controller (with its swap).
fn overview_head(all: &[Analysis]) -> Vec<(&'static str, Vec<String>)> {
    vec![
        ("log", all.iter().map(|a| a.label.clone()).collect()),
        (
            "scenario",
            all.iter().map(|a| a.whole.scenario.clone()).collect(),
        ),
        (
            "controller",
            all.iter()
                .map(|a| match a.swap() {
                    Some((to, at)) => format!("{} → {to} at {at}", a.whole.controller),
                    None => a.whole.controller.clone(),
                })
                .collect(),
        ),
    ]
}

/// What the reader of a log's figures should know: lost samples, gaps, a cut-off end.
fn notes(a: &Analysis) -> Vec<String> {
    let mut notes = Vec::new();
    if let Some(l) = a.scan.logger_lost().filter(|&l| l > 0) {
        notes.push(format!("the logger lost {l} samples"));
    }
    if a.state_gaps > 0 {
        notes.push(format!("{} State ticks missing", a.state_gaps));
    }
    if a.missing_references > 0 {
        notes.push(format!(
            "{} ticks without a Reference",
            a.missing_references
        ));
    }
    notes.extend(a.scan.cut_off());
    notes
}

/// Prints a log's table with one column per controller segment.
fn segment_table(a: &Analysis) {
    let cols: Vec<&Report> = a.segments.iter().map(|s| &s.report).collect();
    let head = vec![
        (
            "controller",
            a.segments.iter().map(|s| s.controller.clone()).collect(),
        ),
        (
            "ticks",
            a.segments
                .iter()
                .map(|s| format!("{}..={}", s.first_tick, s.last_tick))
                .collect(),
        ),
        (
            "holds (held ticks)",
            a.segments
                .iter()
                .map(|s| format!("{} ({})", s.holds, s.held_ticks))
                .collect(),
        ),
    ];
    table(
        &format!("{}: per controller segment", a.label),
        &head,
        &cols,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 12, defect 11: every hold and resume of a real-time run became a segment.
    #[test]
    fn holds_fold_into_the_segment_of_their_controller() {
        let mut seg = Segmenter::default();
        let run = [
            (HOLD, 3),
            ("adaptive", 5),
            (HOLD, 2),
            ("adaptive", 3),
            (HOLD, 1),
            ("adaptive", 2),
            ("feedforward", 4),
            (HOLD, 2),
        ];
        let mut tick = 0;
        let mut opened = 0;
        for (name, n) in run {
            for _ in 0..n {
                opened += seg.tick(name, tick) as usize;
                tick += 1;
            }
        }
        assert_eq!(opened, 3);
        assert_eq!(
            seg.segs,
            vec![
                (HOLD.to_string(), 0, 2, 0, 0),
                ("adaptive".to_string(), 3, 15, 2, 3),
                ("feedforward".to_string(), 16, 21, 1, 2),
            ]
        );
    }
}
