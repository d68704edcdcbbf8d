//! Logs for the unit tests: synthetic sample streams, and a short lockstep run recorded the way
//! the stack logs it, written with the logger's own writer into the temporary folder.

use std::collections::BTreeMap;
use std::path::PathBuf;

use r4_bus::{Command, Name, Reference, SafetyEvent, State, Truth};
use r4_config::ConfigSource;
use r4_log::format;
use r4_log::writer::{Compression, FileNamer, LogWriter, TopicId, WriterOptions};
use r4_stack::sim::{SimSpec, driver_options, plan_from, run_ticks, schedule, with_cycles};
use r4_stack::{ControllerHost, DriverCore};

use crate::logs::LogSet;

pub const DT_NS: u64 = 100_000;

/// One logged sample.
pub enum Sample {
    State(State),
    Reference(Reference),
    Command(Command),
    Truth(Truth),
    Safety(SafetyEvent),
}

/// A log file, removed when dropped.
pub struct TestLog {
    pub path: PathBuf,
}

impl TestLog {
    pub fn set(&self) -> LogSet {
        LogSet {
            parts: vec![self.path.clone()],
        }
    }
}

impl Drop for TestLog {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

pub fn state(tick: u64, active: &str) -> State {
    State {
        tick,
        t: tick as f64 * DT_NS as f64 * 1e-9,
        active: Name::new(active).unwrap_or(Name::NONE),
        driver_epoch: 1,
        ..Default::default()
    }
}

/// The reference of a move (segment 1 of cycle 0).
pub fn reference(tick: u64) -> Reference {
    Reference {
        tick,
        segment: 1,
        ..Default::default()
    }
}

/// A log of `samples` in their order, each at its tick's time, of scenario `scenario`.
pub fn write(tag: &str, scenario: &str, samples: &[Sample]) -> TestLog {
    let path = std::env::temp_dir().join(format!("r4-analysis-{tag}-{}.mcap", std::process::id()));
    let log = TestLog { path };
    let meta = BTreeMap::from([("scenario".to_string(), scenario.to_string())]);
    let o = WriterOptions {
        compression: Compression::None,
        compression_level: None,
        chunk_size: None,
        rotate_bytes: None,
        rotate_after: None,
        flush_every: None,
        dt_ns: DT_NS,
        namespace: "t".into(),
        meta,
    };
    let mut w = LogWriter::create(o, FileNamer::new(log.path.clone(), false)).expect("create");
    let mut buf = Vec::new();
    for s in samples {
        buf.clear();
        let (topic, tick) = match s {
            Sample::State(s) => (TopicId::State, encode(s, &mut buf)),
            Sample::Reference(r) => (TopicId::Reference, encode(r, &mut buf)),
            Sample::Command(c) => (TopicId::Command, encode(c, &mut buf)),
            Sample::Truth(t) => (TopicId::Truth, encode(t, &mut buf)),
            Sample::Safety(e) => (TopicId::SafetyEvent, encode(e, &mut buf)),
        };
        w.write(topic, tick, &buf).expect("write");
    }
    w.finish().expect("finish");
    log
}

fn encode<T: format::Sample>(s: &T, buf: &mut Vec<u8>) -> u64 {
    format::encode(s, buf);
    s.tick()
}

/// A short run recorded: the in-process simulation's report, and the same run's samples
/// logged as the stack logs them.
pub struct RecordedRun {
    pub report: r4_metrics::Report,
    pub log: TestLog,
}

/// One cycle of the default scenario with `controller` active, in lockstep: its report from
/// `r4_stack::sim::run`, and its log made by stepping the same driver core and controller host
/// tick by tick, each tick's samples before the next State, and the final State.
pub fn record_run(tag: &str, controller: &str) -> RecordedRun {
    let src = ConfigSource::builtin();
    let robot = src.robot().expect("robot");
    let scenario = src
        .scenario(r4_config::DEFAULT_SCENARIO, &robot)
        .expect("scenario");
    let spec = SimSpec {
        controllers: vec![src.controller(controller).expect("controller")],
        robot,
        scenario,
        swaps: Vec::new(),
        force_swaps: false,
        cycles: Some(1),
    };
    let report = r4_stack::sim::run(&spec).expect("sim").report;
    let samples = step_run(&spec);
    RecordedRun {
        report,
        log: write(tag, &spec.scenario.name, &samples),
    }
}

/// The samples of `spec`'s run, as `r4_stack::sim::Simulation` steps it.
fn step_run(spec: &SimSpec) -> Vec<Sample> {
    let (robot, dt) = (&spec.robot, spec.robot.dt());
    let scenario = with_cycles(&spec.scenario, spec.cycles);
    let plant = r4_plant::SimPlant::new(scenario.plant_params(robot)).expect("plant");
    let options = driver_options(robot, &scenario, r4_bus::driver_mode::LOCKSTEP, 1);
    let mut driver = DriverCore::new(
        plant,
        options,
        schedule(&scenario, &[], false).expect("schedule"),
    );
    let (name, cfg) = &spec.controllers[0];
    let id = Name::new(name).expect("name");
    let law = cfg.build(robot.robot(), dt).expect("a built-in law");
    let mut host = ControllerHost::new(id, law, robot.robot(), dt);
    host.tuning_mut()
        .schedule_scenario(&spec.scenario)
        .expect("gain events");
    driver.register(id);
    driver.activate_at_start(id);
    let mut state = driver.begin_tick();
    let plan = plan_from(robot, &scenario, &state, 1).expect("plan");
    let mut samples = Vec::new();
    for k in 0..run_ticks(&plan, &scenario) {
        if k > 0 {
            state = driver.begin_tick();
        }
        let reference = plan.reference(k);
        samples.extend([Sample::State(state), Sample::Reference(reference)]);
        driver.offer_reference(&reference);
        if let Some(c) = host.step(&state, Some(&reference)) {
            driver.offer(&c);
            samples.push(Sample::Command(c));
        }
        samples.extend(driver.truth().map(Sample::Truth));
        driver.finish_tick().expect("tick");
    }
    samples.push(Sample::State(driver.begin_tick()));
    samples
}
