//! The metrics of `r4 sim` recomputed from a log, for the whole log and per controller segment.
//!
//! A log's ticks are reassembled by the same [`TickAssembler`](crate::ticks::TickAssembler)
//! that `r4 run` uses on the bus and fed to the same `RunRecorder`, so a complete lockstep log
//! gives the run's numbers bit for bit, `trace_sha256` included. A segment ends where
//! State.active changes (a swap, a hold).

use std::path::PathBuf;

use r4_bus::{SafetyEvent, safety_event};
use r4_metrics::Report;
use r4_stack::sim::{RunRecorder, with_cycles};

use crate::logs::{LogSet, Scan, for_each_tick, scan};
use crate::{Error, HOLD, active_label};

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

/// Where each tick goes: the pure part of the segmentation.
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

/// The scenario a `RunRecorder` is built from. It takes only the number of cycles from it (for
/// the last-cycle mean of M̂), and that number comes from the log; the rest is the shipped
/// scenario of the log's name, or the default one for a scenario the shipped config lacks.
fn recorder_scenario(scan: &Scan) -> Result<r4_config::Scenario, Error> {
    let src = r4_config::ConfigSource::builtin();
    let robot = src.robot()?;
    let base = src
        .scenario(&scan.scenario, &robot)
        .or_else(|_| src.scenario(r4_config::DEFAULT_SCENARIO, &robot))?;
    Ok(with_cycles(&base, Some(scan.cycles)))
}

/// The log's metrics, whole and per segment.
pub fn analyse(set: &LogSet) -> Result<Analysis, Error> {
    let scan = scan(set)?;
    let base = recorder_scenario(&scan)?;
    let new_rec = || RunRecorder::new(&base, scan.dt);
    let mut whole = new_rec();
    let mut first_active: Option<String> = None;
    let mut segmenter = Segmenter::default();
    let mut recorders: Vec<RunRecorder> = Vec::new();
    let asm = for_each_tick(set, |t| {
        let name = active_label(&t.state.active);
        first_active.get_or_insert_with(|| name.clone());
        whole.record(t.state, t.reference, t.applied, t.active, t.truth);
        if segmenter.tick(&name, t.state.tick) {
            recorders.push(new_rec());
        }
        if let Some(r) = recorders.last_mut() {
            r.record(t.state, t.reference, t.applied, t.active, t.truth);
        }
    })?;
    if asm.ticks() == 0 {
        return Err(Error::Refused(format!(
            "{} holds no complete tick (a State and the next one): nothing to report.",
            set.label()
        )));
    }
    let controller = first_active.unwrap_or_else(|| HOLD.to_string());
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

/// A segment's JSON: its report without the swap fields, its ticks and holds; no tracking
/// figures (null, rather than zeros) for a segment without a tracked move.
fn segment_json(s: &Segment) -> serde_json::Value {
    let mut v = report_value(&s.report, None);
    if let Some(o) = v.as_object_mut() {
        o.remove("swap_to");
        o.remove("swap_at_tick");
        o.insert("first_tick".into(), s.first_tick.into());
        o.insert("last_tick".into(), s.last_tick.into());
        o.insert("holds".into(), s.holds.into());
        o.insert("held_ticks".into(), s.held_ticks.into());
        if s.report.tracked_ticks == 0 {
            for k in ["rmse_m", "p2p_m", "peak_torque_nm"] {
                o.insert(k.into(), serde_json::Value::Null);
            }
        }
    }
    v
}

/// `r4 report --json` of one log: the fields of `r4 sim --json`, what the log lost, its gain
/// changes, its safety stops (as `r4 run --json`'s `safety_stops`) and resets, and its
/// segments.
pub fn analysis_json(a: &Analysis) -> serde_json::Value {
    let mut v = report_value(&a.whole, a.swap());
    if let Some(o) = v.as_object_mut() {
        let files: Vec<String> = a.files.iter().map(|f| f.display().to_string()).collect();
        o.insert("files".into(), files.into());
        o.insert("namespace".into(), a.scan.namespace.clone().into());
        o.insert("logger_lost_samples".into(), a.scan.logger_lost().into());
        o.insert("state_gaps".into(), a.state_gaps.into());
        o.insert("missing_references".into(), a.missing_references.into());
        o.insert("cut_off".into(), a.scan.cut_off().into());
        let changes: Vec<_> = a.scan.gain_changes.iter().map(gain_change_json).collect();
        o.insert("gain_changes".into(), changes.into());
        let (stops, resets) = safety_json(&a.scan.safety_events);
        o.insert("safety_stops".into(), stops.into());
        o.insert("safety_resets".into(), resets.into());
        let segs: Vec<_> = a.segments.iter().map(segment_json).collect();
        o.insert("segments".into(), segs.into());
    }
    v
}

fn gain_change_json(e: &r4_bus::ParamEvent) -> serde_json::Value {
    serde_json::json!({
        "tick": e.tick, "t_s": e.t, "controller": e.controller.as_str(),
        "key": e.key.as_str(), "old": e.old, "new": e.new, "ramp_ticks": e.ramp_ticks,
        "origin": e.origin.as_str(),
    })
}

/// The stops (the fields of `r4 run --json`'s `safety_stops`: `joint` 1-based or null, no
/// figure a kind lacks) and the resets (`tick`) among a log's safety events.
fn safety_json(events: &[SafetyEvent]) -> (Vec<serde_json::Value>, Vec<serde_json::Value>) {
    let finite = |v: f64| v.is_finite().then_some(v);
    let (stops, resets): (Vec<&SafetyEvent>, Vec<&SafetyEvent>) =
        events.iter().partition(|e| e.event == safety_event::STOP);
    let stops = stops
        .iter()
        .map(|e| {
            serde_json::json!({
                "tick": e.tick, "kind": e.kind_name.as_str(), "joint": (e.joint > 0).then_some(e.joint),
                "value": finite(e.value), "limit": finite(e.limit), "category": e.category,
                "text": e.text(),
            })
        })
        .collect();
    let resets = resets
        .iter()
        .filter(|e| e.event == safety_event::RESET)
        .map(|e| serde_json::json!({ "tick": e.tick }))
        .collect();
    (stops, resets)
}

/// `tick 4321 (0.4321 s): safety stop (category 2): joint 1 at 14.50 rad/s, beyond …`, or
/// `tick 9100 (0.9100 s): safety stop reset`.
pub fn safety_event_line(e: &SafetyEvent) -> String {
    match e.event {
        safety_event::STOP => format!(
            "tick {} ({:.4} s): safety stop (category {}): {}",
            e.tick,
            e.t,
            e.category,
            e.text()
        ),
        _ => format!("tick {} ({:.4} s): safety stop reset", e.tick, e.t),
    }
}

/// `tick 12000 (1.2000 s): adaptive.kp 8000 → 9000 over 100 ticks, from r4 param`.
pub fn gain_change_line(e: &r4_bus::ParamEvent) -> String {
    let over = r4_bus::param::ramp_text(e.ramp_ticks);
    format!(
        "tick {} ({:.4} s): {}.{} {} → {}{over}, from {}",
        e.tick, e.t, e.controller, e.key, e.old, e.new, e.origin
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testlog::{self, Sample};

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

    /// A synthetic stream of 10 ticks: "a" active over ticks 0–5, "b" from 6, the plate 1 mm
    /// off the reference in x on every tick, 2 N·m applied on joint 1 from tick 3. The report
    /// has two segments at the swap, the error and torque figures of the stream, and counts
    /// the State lost at tick 8.
    #[test]
    fn a_report_of_a_synthetic_stream_has_its_segments_errors_and_gaps() {
        let mut samples = Vec::new();
        for k in 0..10u64 {
            if k == 8 {
                continue;
            }
            let active = if k < 6 { "a" } else { "b" };
            let mut s = testlog::state(k, active);
            s.x = [0.001, 0.0, 0.3];
            s.torque_prev[0] = if k > 3 { 2.0 } else { 0.0 };
            let mut r = testlog::reference(k);
            r.x_d = [0.0, 0.0, 0.3];
            samples.extend([Sample::Reference(r), Sample::State(s)]);
        }
        let log = testlog::write("report", "paper-20g-200g", &samples);
        let a = analyse(&log.set()).expect("analyse");
        let segs: Vec<(&str, u64, u64)> = a
            .segments
            .iter()
            .map(|s| (s.controller.as_str(), s.first_tick, s.last_tick))
            .collect();
        // tick 7's next State is missing: it is still a tick, its applied torque unknown;
        // tick 9 has no State after it
        assert_eq!(segs, vec![("a", 0, 5), ("b", 6, 7)]);
        assert_eq!(a.swap(), Some(("b".to_string(), 6)));
        assert_eq!(
            (a.whole.ticks, a.state_gaps, a.missing_references),
            (8, 1, 0)
        );
        assert!(
            (a.whole.rmse_m.x - 0.001).abs() < 1e-12,
            "{:?}",
            a.whole.rmse_m
        );
        assert_eq!(a.whole.rmse_m.y, 0.0);
        assert_eq!(a.whole.peak_torque_nm, 2.0);
        let v = analysis_json(&a);
        assert_eq!(v["segments"].as_array().map(Vec::len), Some(2));
        assert_eq!(v["swap_to"], "b");
        assert_eq!(v["state_gaps"], 1);
    }

    /// A stop and its reset on `/r4/events`: listed with the fields and words of
    /// `r4 run --json`'s `safety_stops`.
    #[test]
    fn a_logs_safety_stops_and_resets_are_reported_in_the_words_of_r4_status() {
        use r4_bus::{DriverStatus, safety_kind, safety_state};
        let st = DriverStatus {
            tick: 300,
            safety_state: safety_state::STOPPED,
            safety_kind: safety_kind::JOINT_POSITION,
            safety_joint: 2,
            safety_value: 1.2512,
            safety_limit: 1.25,
            safety_tick: 4,
            safety_category: 1,
            safety_stops: 1,
            ..Default::default()
        };
        let stop = SafetyEvent::of(safety_event::STOP, 4, 1e-4, &st);
        let reset = SafetyEvent::of(safety_event::RESET, 7, 1e-4, &st);
        let mut samples = Vec::new();
        for k in 0..10u64 {
            samples.push(Sample::State(testlog::state(k, "a")));
            if k == 4 {
                samples.push(Sample::Safety(stop));
            }
            if k == 7 {
                samples.push(Sample::Safety(reset));
            }
        }
        let log = testlog::write("report-safety", "paper-20g-200g", &samples);
        let a = analyse(&log.set()).expect("analyse");
        let v = analysis_json(&a);
        let text = "joint 3 would reach 1.251 rad while braking, beyond its limit 1.250 rad";
        assert_eq!(
            v["safety_stops"],
            serde_json::json!([{"tick": 4, "kind": "joint_position", "joint": 3, "value": 1.2512,
                "limit": 1.25, "category": 1, "text": text}])
        );
        assert_eq!(v["safety_resets"], serde_json::json!([{"tick": 7}]));
        let lines: Vec<String> = a.scan.safety_events.iter().map(safety_event_line).collect();
        assert_eq!(
            lines,
            [
                format!("tick 4 (0.0004 s): safety stop (category 1): {text}"),
                "tick 7 (0.0007 s): safety stop reset".to_string()
            ]
        );
    }

    /// A complete lockstep log of a run gives the in-process simulation's numbers bit for bit,
    /// trace hash included.
    #[test]
    fn the_report_of_a_recorded_run_has_the_simulations_trace_hash() {
        let run = testlog::record_run("report-run", "adaptive");
        let a = analyse(&run.log.set()).expect("analyse");
        assert_eq!(a.whole.trace_sha256, run.report.trace_sha256);
        assert_eq!(a.whole.ticks, run.report.ticks);
        assert_eq!(a.whole.rmse_m.x, run.report.rmse_m.x);
        assert_eq!((a.state_gaps, a.missing_references), (0, 0));
        assert_eq!(a.segments.len(), 1);
    }
}
