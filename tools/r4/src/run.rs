//! `r4 run`: the one-command demo. Starts the daemons as child processes (from the directory of
//! this binary), records the run from the bus, prints the metrics of `r4 sim` (the same trace
//! hash in lockstep) plus the stack's own counters, stops the children with SIGTERM.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::sim::{ScenarioArgs, load_spec, print_table, report_json};
use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use r4_bus::Bus;
use r4_child::ChildGroup;
use r4_ops::emulator::{EmulatedSegment, SegmentArgs};
use r4_ops::launch::{StackPlan, Usage, bin_dir, sample_usage, start_stack, stop_children};
use r4_ops::logger::LoggerLink;
use r4_ops::recorder::Recorder;
use r4_ops::swap::swap_records;
use r4_stack::sim::RunRecorder;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    Lockstep,
    Realtime,
}

/// The robot `r4 run` drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The driver's built-in simulated robot.
    Sim,
    /// Real EtherCAT drives on robot.toml's `[ethercat] interface`.
    Ethercat,
    /// The EtherCAT backend against an emulated segment (r4-ecat-sim) at the far end of a veth
    /// pair in a network namespace made for the run (needs root).
    EthercatEmulated,
}

impl Backend {
    /// The driver's `--backend`: the emulated segment is the EtherCAT backend on its wire.
    fn driver_backend(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Ethercat | Backend::EthercatEmulated => "ethercat",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Ethercat => "ethercat",
            Backend::EthercatEmulated => "ethercat-emulated",
        }
    }
}

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub s: ScenarioArgs,
    #[arg(long, value_enum, default_value_t = Mode::Lockstep)]
    pub mode: Mode,
    /// Prefix of every service name of this stack.
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    /// Give up when the run has not finished after this long, s.
    #[arg(long, default_value_t = 600.0, value_parser = r4_rt::cli::positive_seconds)]
    pub timeout_s: f64,
    /// Record every topic to this MCAP file: starts r4-logger with the stack, before the driver.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Write the driver's whole tick-jitter and state→command latency histograms to this file
    /// when it ends (r4-driver --histograms-out).
    #[arg(long)]
    pub histograms_out: Option<PathBuf>,
    /// The robot: robot.toml's `[driver] backend` when absent (the simulator as shipped).
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// ethercat-emulated: capture every frame on the wire to this pcap file.
    #[arg(long)]
    pub pcap: Option<PathBuf>,
    /// ethercat-emulated: an argument for r4-ecat-sim, e.g. `--emulator-arg=--slaves=3` or
    /// `--emulator-arg=--control=PATH` (fault injection); repeatable.
    #[arg(long, allow_hyphen_values = true)]
    pub emulator_arg: Vec<String>,
    /// EtherCAT: reset drives found in fault at start (passed to the driver; an operator's
    /// decision, after checking the drives).
    #[arg(long)]
    pub reset_drive_faults: bool,
    /// Fail when the metrics do not cover the whole plan (real time: each hold pushes the plan
    /// back, and the run has a fixed length); without it such a run warns.
    #[arg(long)]
    pub strict: bool,
}

impl RunArgs {
    /// The backend this run uses.
    fn backend(&self, spec: &r4_stack::sim::SimSpec) -> Backend {
        self.backend.unwrap_or(match spec.robot.driver.backend {
            r4_config::Backend::Sim => Backend::Sim,
            r4_config::Backend::Ethercat => Backend::Ethercat,
        })
    }
}

pub fn main(a: RunArgs) -> anyhow::Result<()> {
    let spec = load_spec(&a.s)?;
    if a.backend(&spec) == Backend::EthercatEmulated {
        r4_ops::emulator::require_root()?;
    } else if a.pcap.is_some() || !a.emulator_arg.is_empty() {
        bail!("--pcap and --emulator-arg are for --backend ethercat-emulated");
    }
    if a.reset_drive_faults && a.backend(&spec) == Backend::Sim {
        bail!("--reset-drive-faults is for the EtherCAT backends: the simulator has no drives");
    }
    // The plan's length and peak acceleration, exactly as the driver and generator will plan.
    let plan = r4_stack::sim::plan_summary(&spec)?;
    let ticks = run_ticks(plan.ticks, a.mode, spec.robot.dt());
    r4_rt::signals::install()?;

    let bus = Bus::open(&a.namespace, "r4-run")?;
    let mut rec = Recorder::new(
        &bus,
        RunRecorder::new(
            &r4_stack::sim::with_cycles(&spec.scenario, spec.cycles),
            spec.robot.dt(),
        ),
    )?;
    // Declared before the children: dropped (the namespace and veth removed) after them.
    let mut segment: Option<EmulatedSegment> = None;
    // Five seconds each to finish on SIGTERM (the logger closes its file), then SIGKILL.
    let mut daemons = ChildGroup::new(Duration::from_secs(5));
    let mut link = a.log.as_ref().map(|_| LoggerLink::new(&bus)).transpose()?;
    let started = start_segment(&a, &spec, &mut daemons).and_then(|s| {
        segment = s;
        let master = segment.as_ref().map(|s| s.master_interface().to_string());
        let plan = stack_plan(&a, &spec, ticks, master);
        Ok(start_stack(
            &plan,
            &bin_dir()?,
            &bus,
            &mut daemons,
            link.as_mut(),
        )?)
    });
    if let Err(e) = started {
        daemons.stop_all();
        return Err(e);
    }
    let mut watched = watch(&a, ticks, &mut rec, &mut daemons)?;
    // The logger has every sample once it has the final State; SIGTERM then finishes its file.
    let logged = match link.as_mut().filter(|_| watched.failure.is_none()) {
        Some(l) => l.wait_for(Duration::from_secs(30), |s| s.tick >= ticks)?,
        None => None,
    };
    if link.is_some() && watched.failure.is_none() && logged.is_none() {
        watched.failure = Some("the logger did not receive the final State within 30 s".into());
    }
    stop_children(&mut daemons, segment.is_some(), watched.failure.take())?;
    if rec.gaps > 0 {
        bail!(
            "the recorder lost {} State samples: the metrics would be wrong",
            rec.gaps
        );
    }
    let names: Vec<String> = spec.controllers.iter().map(|(n, _)| n.clone()).collect();
    let report = rec
        .finish(&spec.scenario.name, &names[0], plan.peak_accel)
        .context("nothing recorded")?;
    let st = rec.last_status.unwrap_or_default();
    let verdict =
        check_run(&st, &spec, a.mode).and_then(|()| check_coverage(&report, &plan, a.strict));
    // A stop is the run's result (exit 3, its figures printed); any other failure voids them.
    let stopped = crate::sim::safety_verdict(&st);
    let done = Done {
        report,
        st,
        ticks,
        plan,
        watched,
        logged,
        lost_samples: rec.gaps,
        missing_references: rec.missing_references,
    };
    report_run(&a, &spec, &done, verdict, stopped)
}

/// Prints the run (its JSON with `error` when it failed or stopped) and returns its verdict:
/// a failure, a safety stop (exit 3), or success.
fn report_run(
    a: &RunArgs,
    spec: &r4_stack::sim::SimSpec,
    done: &Done,
    verdict: anyhow::Result<()>,
    stopped: Result<(), crate::sim::SafetyStopped>,
) -> anyhow::Result<()> {
    let error = match (&verdict, &stopped) {
        (Err(e), _) => Some(crate::sentence(e)),
        (Ok(()), Err(s)) => Some(s.0.clone()),
        (Ok(()), Ok(())) => None,
    };
    if a.s.json {
        print_json(a, spec, done, error.as_deref())?;
    } else {
        print_text(a, spec, done);
    }
    match (verdict, stopped) {
        (Err(e), _) if a.s.json => Err(crate::JsonReported(crate::sentence(&e)).into()),
        (Err(e), _) => Err(e),
        (Ok(()), stopped) => stopped.map_err(|s| s.printed(a.s.json).into()),
    }
}

/// Whether the metrics cover the whole plan: a real-time run has a fixed length and each hold
/// pushes the plan back, so its RMSE may be over part of the plan only (issue 27: 2453 of 8000
/// ticks on a quiet machine, looking better than lockstep). Said on standard error, and an
/// error with `--strict`.
fn check_coverage(
    report: &r4_metrics::Report,
    plan: &r4_stack::sim::PlanSummary,
    strict: bool,
) -> anyhow::Result<()> {
    if report.tracked_ticks >= plan.tracked_ticks {
        return Ok(());
    }
    let what = format!(
        "the plan was cut short: the metrics cover {} of its {} ticks (holds pushed it back \
         past the run's end)",
        report.tracked_ticks, plan.tracked_ticks
    );
    if strict {
        bail!("{what}; --strict refuses such a run");
    }
    eprintln!("r4: warning: {what}");
    Ok(())
}

/// For `--backend ethercat-emulated`: the wire and the emulator, before the stack.
fn start_segment(
    a: &RunArgs,
    spec: &r4_stack::sim::SimSpec,
    daemons: &mut ChildGroup,
) -> anyhow::Result<Option<EmulatedSegment>> {
    if a.backend(spec) != Backend::EthercatEmulated {
        return Ok(None);
    }
    let args = SegmentArgs {
        scenario: &a.s.scenario,
        config_dir: a.s.config.config_dir.as_deref(),
        pcap: a.pcap.as_deref(),
        extra: &a.emulator_arg,
        realtime_beside_cpu: (a.mode == Mode::Realtime).then_some(spec.robot.driver.realtime.cpu),
    };
    Ok(EmulatedSegment::start(&bin_dir()?, &args, daemons).map(Some)?)
}

/// The stack `r4 run` starts: the logger (if asked), the controllers, the generator, and the
/// driver with this run's length, swaps and backend (in real time once the others are up).
fn stack_plan(
    a: &RunArgs,
    spec: &r4_stack::sim::SimSpec,
    ticks: u64,
    ethercat_interface: Option<String>,
) -> StackPlan {
    let names: Vec<String> = spec.controllers.iter().map(|(n, _)| n.clone()).collect();
    let controllers = names
        .iter()
        .map(|n| (n.clone(), vec!["--name".into(), controller_arg(&a.s, n)]))
        .collect();
    let mut trajgen = Vec::new();
    if let Some(c) = spec.cycles {
        trajgen.extend(["--cycles".into(), c.to_string()]);
    }
    trajgen.extend(["--window".into(), TRAJGEN_WINDOW.to_string()]);
    let mut driver = driver_args(a, spec, ticks, &names);
    driver.extend(["--backend".into(), a.backend(spec).driver_backend().into()]);
    if let Some(i) = ethercat_interface {
        driver.extend(["--ethercat-interface".into(), i]);
    }
    if a.reset_drive_faults {
        driver.push("--reset-drive-faults".into());
    }
    let config_dir = a.s.config.config_dir.as_deref();
    StackPlan {
        common: StackPlan::common_args(&a.namespace, &a.s.scenario, config_dir),
        logger: a.log.as_deref().map(LoggerLink::logger_args),
        controllers,
        trajgen,
        driver,
        wait_for_nodes: a.mode == Mode::Realtime,
    }
}

/// The driver's own arguments: mode, length, the controller to activate, the swaps.
/// How far ahead of the driver the generator publishes, ticks (`r4-trajgen --window`).
const TRAJGEN_WINDOW: u64 = 1000;

/// The driver's ticks for a plan of `plan` ticks. In lockstep the controller is active from
/// tick 0 and the plan starts there. In real time the driver activates the controller only once
/// it is healthy, and the generator's plan starts after the references it had already
/// published (its window, holding the robot where it is): the driver runs that much longer,
/// plus a quarter of a second for the activation, so that the plan ends within the run (at
/// 1 kHz the window alone is a second, most of a one-cycle plan).
fn run_ticks(plan: u64, mode: Mode, dt: f64) -> u64 {
    match mode {
        Mode::Lockstep => plan,
        Mode::Realtime => plan + TRAJGEN_WINDOW + (0.25 / dt).round() as u64,
    }
}

fn driver_args(
    a: &RunArgs,
    spec: &r4_stack::sim::SimSpec,
    ticks: u64,
    names: &[String],
) -> Vec<String> {
    let mode = match a.mode {
        Mode::Lockstep => "lockstep",
        Mode::Realtime => "realtime",
    };
    let mut args: Vec<String> = vec![
        "--mode".into(),
        mode.into(),
        "--ticks".into(),
        ticks.to_string(),
        "--activate".into(),
        names[0].clone(),
    ];
    if a.mode == Mode::Lockstep {
        args.extend(["--expect".into(), names.join(",")]);
    }
    if let Some(h) = &a.histograms_out {
        args.extend(["--histograms-out".into(), h.display().to_string()]);
    }
    for (tick, to, blend) in &spec.swaps {
        args.extend([
            "--swap-to".into(),
            to.clone(),
            "--swap-at-tick".into(),
            tick.to_string(),
        ]);
        if let Some(b) = blend {
            args.extend(["--blend-ticks".into(), b.to_string()]);
        }
    }
    if spec.force_swaps && !spec.swaps.is_empty() {
        args.push("--force-swap".into());
    }
    args
}

/// What watching the run found.
struct Watched {
    failure: Option<String>,
    wall: f64,
    usage: Vec<serde_json::Value>,
    /// The stack's steady rate: from the first recorded tick to the last, start-up excluded.
    first_tick_at: Option<(Instant, u64)>,
    last_tick_at: Option<(Instant, u64)>,
}

/// Records the run until its last tick, a child's early exit, an interruption or the
/// timeout; samples the children's resource use on the way.
fn watch(
    a: &RunArgs,
    ticks: u64,
    rec: &mut Recorder,
    daemons: &mut ChildGroup,
) -> anyhow::Result<Watched> {
    let t0 = Instant::now();
    let progress = std::io::stderr().is_terminal();
    let mut last_print = Instant::now();
    let mut failure = None;
    let mut usage: Vec<Usage> = Vec::new();
    let mut last_usage = Instant::now();
    let (mut first_tick_at, mut last_tick_at) = (None, None);
    while rec.ticks() < ticks {
        if rec.ticks() > 0 {
            let now = (Instant::now(), rec.ticks());
            first_tick_at.get_or_insert(now);
            last_tick_at = Some(now);
        }
        if last_usage.elapsed() > Duration::from_millis(100) {
            // The driver exits right after its last tick: keep its newest reading.
            sample_usage(daemons, &mut usage);
            last_usage = Instant::now();
        }
        if let Some(f) = check_progress(a, ticks, t0, rec, daemons)? {
            failure = f;
            break;
        }
        if progress
            && t0.elapsed() > Duration::from_secs(1)
            && last_print.elapsed() > Duration::from_millis(200)
        {
            last_print = Instant::now();
            eprint!(
                "\r  tick {}/{ticks} ({:.0} %)  ",
                rec.ticks(),
                100.0 * rec.ticks() as f64 / ticks as f64
            );
            let _ = std::io::stderr().flush();
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    if progress && wall > 1.0 {
        eprint!("\r{:40}\r", "");
    }
    // The driver's final status comes with its last State.
    rec.pump_until(Duration::from_millis(100), |r| {
        r.last_status.is_some_and(|s| s.tick >= ticks)
    })?;
    sample_usage(daemons, &mut usage);
    Ok(Watched {
        failure,
        wall,
        usage: usage.iter().map(|u| u.json(wall)).collect(),
        first_tick_at,
        last_tick_at,
    })
}

/// One round of watching: `Some(failure)` ends the watch (`Some(None)`: the run completed).
fn check_progress(
    a: &RunArgs,
    ticks: u64,
    t0: Instant,
    rec: &mut Recorder,
    daemons: &mut ChildGroup,
) -> anyhow::Result<Option<Option<String>>> {
    if r4_rt::signals::stop_requested() {
        return Ok(Some(Some("interrupted".to_string())));
    }
    rec.pump()?;
    if let Some((label, st)) = daemons.first_ended() {
        // said here, as the run's failure: not again when the others are stopped
        daemons.told(&label);
        let d = format!("{label} exited with {st} before the run ended");
        // The driver exits on its own after the last tick; let the recorder catch up first.
        if !(d.starts_with("r4-driver") && d.contains("exit status: 0")) {
            return Ok(Some(Some(d)));
        }
        if !rec.pump_until(Duration::from_millis(500), |r| r.ticks() >= ticks)? {
            return Ok(Some(Some(format!(
                "the driver ended at tick {} of {ticks}",
                rec.ticks()
            ))));
        }
        return Ok(Some(None));
    }
    if t0.elapsed() > Duration::from_secs_f64(a.timeout_s) {
        return Ok(Some(Some(format!(
            "the run did not finish within {} s (tick {} of {ticks})",
            a.timeout_s,
            rec.ticks()
        ))));
    }
    Ok(None)
}

/// A finished run, for printing.
struct Done {
    report: r4_metrics::Report,
    st: r4_bus::DriverStatus,
    ticks: u64,
    plan: r4_stack::sim::PlanSummary,
    watched: Watched,
    logged: Option<r4_bus::LoggerStatus>,
    lost_samples: u64,
    missing_references: u64,
}

/// The run's JSON object; `error` says why a run failed or stopped (null when it did not).
fn print_json(
    a: &RunArgs,
    spec: &r4_stack::sim::SimSpec,
    d: &Done,
    error: Option<&str>,
) -> anyhow::Result<()> {
    let (st, w) = (&d.st, &d.watched);
    let mut v = report_json(&d.report, spec);
    if let Some(o) = v.as_object_mut() {
        o.insert("mode".into(), format!("{:?}", a.mode).to_lowercase().into());
        o.insert("missed_ticks".into(), st.missed_ticks.into());
        o.insert("plan_ticks".into(), d.plan.tracked_ticks.into());
        o.insert(
            "plan_cut_short".into(),
            (d.report.tracked_ticks < d.plan.tracked_ticks).into(),
        );
        o.insert("rejected_commands".into(), st.rejected_commands.into());
        o.insert("saturated_commands".into(), st.saturated_commands.into());
        o.insert("wall_s".into(), w.wall.into());
        o.insert("ticks_per_s".into(), (d.ticks as f64 / w.wall).into());
        let steady = match (w.first_tick_at, w.last_tick_at) {
            (Some((t0, k0)), Some((t1, k1))) if k1 > k0 => {
                Some((k1 - k0) as f64 / t1.duration_since(t0).as_secs_f64())
            }
            _ => None,
        };
        o.insert("steady_ticks_per_s".into(), steady.into());
        o.insert("processes".into(), w.usage.clone().into());
        o.insert("lost_samples".into(), d.lost_samples.into());
        o.insert("missing_references".into(), d.missing_references.into());
        o.insert("last_swap_step_nm".into(), st.last_swap_step_nm.into());
        o.insert(
            "max_tracking_step_nm".into(),
            st.max_tracking_step_nm.into(),
        );
        o.insert("jitter_ns".into(), serde_json::json!({"p50": st.jitter_p50_ns, "p99": st.jitter_p99_ns, "p999": st.jitter_p999_ns, "max": st.jitter_max_ns}));
        o.insert("latency_ns".into(), serde_json::json!({"p50": st.latency_p50_ns, "p99": st.latency_p99_ns, "p999": st.latency_p999_ns, "max": st.latency_max_ns}));
        o.insert("overruns".into(), st.overruns.into());
        crate::sim::insert_swaps(o, st);
        crate::sim::insert_safety(o, st);
        if let Some(e) = error {
            o.insert("error".into(), e.into());
        }
        o.insert("backend".into(), a.backend(spec).label().into());
        o.insert("ethercat".into(), r4_ops::status::ethercat_json(st));
        if let (Some(f), Some(l)) = (&a.log, &d.logged) {
            o.insert(
                "log".into(),
                serde_json::json!({
                    "file": f.display().to_string(),
                    "lost_total": l.lost_total,
                    "skipped_by_publishers": l.skipped,
                }),
            );
        }
    }
    println!("{}", serde_json::to_string(&v)?);
    Ok(())
}

fn print_text(a: &RunArgs, spec: &r4_stack::sim::SimSpec, d: &Done) {
    let (st, wall, ticks) = (&d.st, d.watched.wall, d.ticks);
    print_table(&d.report, spec);
    if let (Some(f), Some(l)) = (&a.log, &d.logged) {
        println!(
            "log                  {} ({} lost)",
            f.display(),
            l.lost_total
        );
    }
    println!();
    println!(
        "stack ({:?}): {} ticks in {wall:.2} s = {:.0} ticks/s; missed {}, rejected {}, saturated {}",
        a.mode,
        ticks,
        ticks as f64 / wall,
        st.missed_ticks,
        st.rejected_commands,
        st.saturated_commands
    );
    if st.backend == r4_bus::backend::ETHERCAT {
        println!(
            "  robot: EtherCAT ({}), {} slaves, {} process-data cycles, {} working-counter errors, {} faults",
            a.backend(spec).label(),
            st.bus_slaves,
            st.bus_cycles,
            st.bus_wkc_errors,
            st.bus_faults
        );
    }
    for r in swap_records(st) {
        println!("  {}", r.sentence());
    }
    if a.mode == Mode::Realtime {
        let us = |ns: u64| ns as f64 / 1e3;
        println!(
            "  tick jitter µs p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; state→command µs p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; overruns {}",
            us(st.jitter_p50_ns),
            us(st.jitter_p99_ns),
            us(st.jitter_p999_ns),
            us(st.jitter_max_ns),
            us(st.latency_p50_ns),
            us(st.latency_p99_ns),
            us(st.latency_p999_ns),
            us(st.latency_max_ns),
            st.overruns
        );
    }
}

/// Refuses results that are not the experiment asked for: a run in which the robot faulted
/// (`r4 sim` fails there too), a lockstep run in which the driver gave up waiting for a
/// controller (it then held, and the numbers depend on timing), or a scheduled swap the
/// driver made no decision on (a swap refused by the shadow gate or rolled back by the guard is
/// a result, in the swap records).
fn check_run(
    st: &r4_bus::DriverStatus,
    spec: &r4_stack::sim::SimSpec,
    mode: Mode,
) -> anyhow::Result<()> {
    if st.fallback == r4_bus::fallback::FAULT {
        bail!(
            "the robot faulted during the run and the driver held it there (its warning above \
             says at which tick and why): the results are void"
        );
    }
    let lost: Vec<String> = st.controllers[..st.n_controllers as usize]
        .iter()
        .filter(|c| c.state == r4_bus::controller_state::LOST)
        .map(|c| c.name.to_string())
        .collect();
    if mode == Mode::Lockstep && !lost.is_empty() {
        bail!(
            "the driver stopped waiting for {} (no command within robot.toml driver.lockstep_timeout_ms, or its process died): a lockstep run without every controller is not deterministic; see the warnings above",
            lost.join(", ")
        );
    }
    let decided = |tick: u64, to: &str| {
        swap_records(st)
            .iter()
            .any(|r| r.to.as_str() == to && r.tick == tick)
    };
    if let Some((tick, to, _)) = spec.swaps.last()
        && !decided(*tick, to)
    {
        let what = if st.last_swap_to.is_none() {
            "no swap took place".to_string()
        } else {
            format!(
                "the last swap was to {} at tick {}",
                st.last_swap_to, st.last_swap_tick
            )
        };
        bail!(
            "the swap to {to} at tick {tick} did not happen ({what}); the driver's warnings above say why"
        );
    }
    Ok(())
}

/// What to pass as `--name`: the instance name, or the path the user gave for the first one.
fn controller_arg(a: &ScenarioArgs, name: &str) -> String {
    let looks_like_path = a.controller.contains('/') || a.controller.ends_with(".toml");
    if looks_like_path
        && Path::new(&a.controller)
            .file_stem()
            .and_then(|s| s.to_str())
            == Some(name)
    {
        a.controller.clone()
    } else {
        name.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        s: ScenarioArgs,
    }

    /// Issue 12, defect 3: `r4 sim` fails when the robot faults; `r4 run` printed its table
    /// and exited 0.
    #[test]
    fn a_run_in_which_the_robot_faulted_is_a_failure() {
        let spec = load_spec(&Cli::parse_from(["r4"]).s).unwrap();
        let mut st = r4_bus::DriverStatus {
            fallback: r4_bus::fallback::FAULT,
            ..Default::default()
        };
        let err = check_run(&st, &spec, Mode::Lockstep)
            .unwrap_err()
            .to_string();
        assert!(err.contains("faulted"), "{err}");
        assert!(check_run(&st, &spec, Mode::Realtime).is_err());
        st.fallback = r4_bus::fallback::NONE;
        assert!(check_run(&st, &spec, Mode::Lockstep).is_ok());
    }
}
