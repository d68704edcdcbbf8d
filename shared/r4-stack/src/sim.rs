//! The whole experiment in one process: the reference against which the multi-process stack is
//! compared bit for bit. Each tick runs exactly what the processes run, in the same order:
//! the driver's `begin_tick` → State(k); the plan's Reference(k); every controller host's
//! Command(k) (active and standby alike); the driver's `finish_tick`.

use r4_bus::{Command, DriverStatus, Name, Reference, State, Truth};
use r4_config::{ControllerConfig, RobotConfig, Scenario};
use r4_metrics::{Metrics, Report, TickSample};
use r4_plant::{PlantError, SimPlant};
use r4_trajectory::{Plan, PlanError};

use crate::driver::{DriverCore, DriverOptions, Scheduled};
use crate::host::ControllerHost;

/// What to run.
#[derive(Clone, Debug)]
pub struct SimSpec {
    pub robot: RobotConfig,
    pub scenario: Scenario,
    /// Controller instances (name, configuration); the first is active from tick 0, the others
    /// run in standby.
    pub controllers: Vec<(String, ControllerConfig)>,
    /// Swaps at ticks besides the scenario's events: (tick, instance name, blend ticks).
    pub swaps: Vec<(u64, String, Option<u64>)>,
    /// Those swaps skip the shadow gate (`--force-swap`).
    pub force_swaps: bool,
    /// Overrides the scenario's number of cycles.
    pub cycles: Option<u64>,
}

#[derive(Debug)]
pub struct SimOutcome {
    pub report: Report,
    pub status: DriverStatus,
}

/// Why a run is refused before anything moves (its controllers, its swaps, its plan), or
/// why the in-process experiment stopped ([`SimError::Tick`]).
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("`{0}` is not a valid controller name (1 to 32 bytes)")]
    SwapTargetName(String),
    #[error(
        "{whose}: the swap to {to} at tick {tick} is past the end of this run (ticks 0 to \
         {last}, scenario {scenario})"
    )]
    SwapPastEnd {
        /// "scenario event" or "--swap-at-tick".
        whose: &'static str,
        to: String,
        tick: u64,
        /// The run's last tick.
        last: u64,
        scenario: String,
    },
    #[error(
        "{whose}: the swap to {to} at tick {tick} comes before {to} can have sent robot.toml \
         driver.min_healthy_ticks = {min_healthy_ticks} commands; allowed ticks \
         {min_healthy_ticks} to {last}"
    )]
    SwapTooEarly {
        whose: &'static str,
        to: String,
        tick: u64,
        min_healthy_ticks: u64,
        last: u64,
    },
    #[error("`{0}` is not a valid controller name")]
    ControllerName(String),
    #[error(
        "controller `{0}` is an external program (law = \"external\"): it runs as a process of \
         its own, on the stack (r4 run), not in one process"
    )]
    ExternalLaw(String),
    #[error("no controller to run")]
    NoController,
    /// A scenario's gain change that cannot happen in this run.
    #[error("{0}")]
    Gain(String),
    #[error(transparent)]
    Schedule(#[from] crate::tuning::ScheduleError),
    #[error(transparent)]
    GainConfig(#[from] r4_config::ConfigError),
    #[error(transparent)]
    Plant(PlantError),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error("tick {tick}: {source}")]
    Tick { tick: u64, source: PlantError },
}

/// Builds the driver's schedule from a scenario's events and extra swaps (`force`: those skip
/// the shadow gate; a scenario's swaps go through it).
pub fn schedule(
    scenario: &Scenario,
    swaps: &[(u64, String, Option<u64>)],
    force: bool,
) -> Result<Vec<Scheduled>, SimError> {
    let mut out = Vec::new();
    let name = |s: &str| Name::new(s).ok_or_else(|| SimError::SwapTargetName(s.to_string()));
    for e in &scenario.events {
        if let Some(to) = &e.swap_to {
            out.push(Scheduled::Swap {
                tick: e.tick,
                to: name(to)?,
                blend_ticks: e.blend_ticks,
                force: false,
            });
        }
        if let Some(kg) = e.payload_kg {
            out.push(Scheduled::Payload { tick: e.tick, kg });
        }
    }
    for (tick, to, blend) in swaps {
        out.push(Scheduled::Swap {
            tick: *tick,
            to: name(to)?,
            blend_ticks: *blend,
            force,
        });
    }
    Ok(out)
}

/// Refuses, before anything moves, swaps that cannot happen in a run of `ticks` ticks: past its
/// end, or before the candidate can have proven itself healthy (`min_healthy_ticks` commands).
pub fn check_swap_ticks(
    scenario: &Scenario,
    swaps: &[(u64, String, Option<u64>)],
    ticks: u64,
    min_healthy_ticks: u64,
) -> Result<(), SimError> {
    let from_events = scenario
        .events
        .iter()
        .filter_map(|e| e.swap_to.as_ref().map(|to| (e.tick, to, "scenario event")));
    for (tick, to, whose) in
        from_events.chain(swaps.iter().map(|(t, to, _)| (*t, to, "--swap-at-tick")))
    {
        if tick >= ticks {
            return Err(SimError::SwapPastEnd {
                whose,
                to: to.clone(),
                tick,
                last: ticks - 1,
                scenario: scenario.name.clone(),
            });
        }
        if tick < min_healthy_ticks {
            return Err(SimError::SwapTooEarly {
                whose,
                to: to.clone(),
                tick,
                min_healthy_ticks,
                last: ticks - 1,
            });
        }
    }
    Ok(())
}

/// The driver options of a scenario on a robot.
pub fn driver_options(
    robot: &RobotConfig,
    scenario: &Scenario,
    mode: u64,
    epoch: u64,
) -> DriverOptions {
    DriverOptions {
        robot: robot.robot(),
        dt: robot.dt(),
        torque_limit_nm: robot.limits.torque_nm,
        settings: robot.driver,
        safety: crate::supervisor::Limits::from_settings(&robot.safety),
        gripper: scenario.uses_gripper(),
        mode,
        epoch,
    }
}

/// The scenario with the cycle override applied.
pub fn with_cycles(scenario: &Scenario, cycles: Option<u64>) -> Scenario {
    let mut s = scenario.clone();
    if let Some(c) = cycles {
        s.cycle.cycles = c;
    }
    s
}

/// The plan a trajectory generator makes when it first sees State(k).
pub fn plan_from(
    robot: &RobotConfig,
    scenario: &Scenario,
    state: &State,
    epoch: u64,
) -> Result<Plan, PlanError> {
    Plan::new(
        robot.robot(),
        robot.dt(),
        scenario.cycle,
        scenario.approach,
        r4_model::Vector3::from(state.x),
        state.tick,
        epoch,
        robot.limits.reach_margin,
    )
}

/// Number of ticks a run of this plan lasts: through the plan's final point, plus settling.
pub fn run_ticks(plan: &Plan, scenario: &Scenario) -> u64 {
    plan.end_tick() + 1 + scenario.settle_ticks
}

/// Turns ticks into metrics the same way wherever they come from.
pub struct RunRecorder {
    metrics: Metrics,
}

impl RunRecorder {
    pub fn new(scenario: &Scenario, dt: f64) -> RunRecorder {
        RunRecorder {
            metrics: Metrics::new(scenario.cycle.cycles, dt),
        }
    }

    /// One tick: its State, Reference, the torque applied over it, the active controller's
    /// command (for its M̂_tot, estimate 0 by convention) and the simulation truth.
    #[inline]
    pub fn record(
        &mut self,
        state: &State,
        reference: &Reference,
        applied: &[f64; 4],
        active: Option<&Command>,
        truth: Option<&Truth>,
    ) {
        let m_hat = active.filter(|c| c.n_estimates > 0).map(|c| c.estimates[0]);
        self.metrics.record(&TickSample {
            state,
            reference,
            applied,
            m_hat,
            m_true: truth.map(|t| t.m_tot),
            payload_kg: truth.map(|t| t.payload),
        });
    }

    pub fn finish(self, scenario: &str, controller: &str, peak_accel: f64) -> Report {
        self.metrics.finish(scenario, controller, peak_accel)
    }
}

/// A running in-process experiment. Built once (all allocation happens here), then stepped.
pub struct Simulation {
    driver: DriverCore<SimPlant>,
    hosts: Vec<ControllerHost>,
    commands: Vec<Option<Command>>,
    plan: Plan,
    rec: RunRecorder,
    state: State,
    k: u64,
    ticks: u64,
    scenario: Scenario,
    controller: String,
}

/// The driver at State(0) with `names` registered (the first active), and the plan made from
/// it, exactly as the driver and the generator of the stack make them.
struct Start {
    driver: DriverCore<SimPlant>,
    scenario: Scenario,
    state: State,
    plan: Plan,
    ticks: u64,
}

fn start(spec: &SimSpec, names: &[Name]) -> Result<Start, SimError> {
    let robot = &spec.robot;
    let scenario = with_cycles(&spec.scenario, spec.cycles);
    let plant = SimPlant::new(scenario.plant_params(robot)).map_err(SimError::Plant)?;
    let sched = schedule(&scenario, &spec.swaps, spec.force_swaps)?;
    let mut driver = DriverCore::new(
        plant,
        driver_options(robot, &scenario, r4_bus::driver_mode::LOCKSTEP, 1),
        sched,
    );
    for n in names {
        driver.register(*n);
    }
    if let Some(first) = names.first() {
        driver.activate_at_start(*first);
    }
    let state = driver.begin_tick();
    let plan = plan_from(robot, &scenario, &state, 1)?;
    let ticks = run_ticks(&plan, &scenario);
    check_swap_ticks(
        &scenario,
        &spec.swaps,
        ticks,
        robot.driver.min_healthy_ticks,
    )?;
    check_gain_events(&scenario, &spec.controllers, ticks)?;
    Ok(Start {
        driver,
        scenario,
        state,
        plan,
        ticks,
    })
}

/// Refuses, before anything moves, a scenario's gain change aimed at a controller this run does
/// not have, past the run's end, or that the controller's law and bounds refuse.
fn check_gain_events(
    scenario: &Scenario,
    controllers: &[(String, ControllerConfig)],
    ticks: u64,
) -> Result<(), SimError> {
    for e in scenario.gain_events() {
        let what = format!(
            "scenario {}: the change of {}.{} at tick {}",
            scenario.name, e.controller, e.key, e.tick
        );
        if !controllers.iter().any(|(n, _)| *n == e.controller) {
            let names: Vec<&str> = controllers.iter().map(|(n, _)| n.as_str()).collect();
            return Err(SimError::Gain(format!(
                "{what}: {} is not a controller of this run ({})",
                e.controller,
                names.join(", ")
            )));
        }
        if e.tick >= ticks {
            return Err(SimError::Gain(format!(
                "{what} is past the end of this run (ticks 0 to {})",
                ticks - 1
            )));
        }
    }
    for (name, cfg) in controllers {
        scenario.check_gain_events(name, cfg)?;
    }
    Ok(())
}

/// The run's length in ticks and its peak reference acceleration (m/s²), and the swaps
/// checked against it, without building any law: a controller may be an external program.
pub fn plan_summary(spec: &SimSpec) -> Result<PlanSummary, SimError> {
    let s = start(spec, &[])?;
    let tracked_ticks = (0..s.ticks)
        .filter(|&k| r4_metrics::is_tracked(&s.plan.reference(k)))
        .count() as u64;
    Ok(PlanSummary {
        ticks: s.ticks,
        tracked_ticks,
        peak_accel: s.plan.peak_accel(),
    })
}

/// A run's plan as the in-process simulation makes it, before any tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanSummary {
    /// Ticks of the lockstep run: the plan and its settling time.
    pub ticks: u64,
    /// Of those, the ticks the tracking metrics count (the paper's moves): what a run that
    /// played the whole plan reports as `tracked_ticks`.
    pub tracked_ticks: u64,
    /// The plan's peak reference acceleration, m/s².
    pub peak_accel: f64,
}

impl Simulation {
    pub fn new(spec: &SimSpec) -> Result<Simulation, SimError> {
        let robot = &spec.robot;
        let dt = robot.dt();
        let mut hosts = Vec::with_capacity(spec.controllers.len());
        for (name, cfg) in &spec.controllers {
            let n = Name::new(name).ok_or_else(|| SimError::ControllerName(name.clone()))?;
            let law = cfg
                .build(robot.robot(), dt)
                .ok_or_else(|| SimError::ExternalLaw(name.clone()))?;
            hosts.push(ControllerHost::new(n, law, robot.robot(), dt));
        }
        if hosts.is_empty() {
            return Err(SimError::NoController);
        }
        let names: Vec<Name> = hosts.iter().map(|h| h.name()).collect();
        let s = start(spec, &names)?;
        for h in &mut hosts {
            // checked by `start`, with the run's controllers and length
            h.tuning_mut().schedule_scenario(&spec.scenario)?;
        }
        Ok(Simulation {
            commands: vec![None; hosts.len()],
            rec: RunRecorder::new(&s.scenario, dt),
            driver: s.driver,
            hosts,
            plan: s.plan,
            state: s.state,
            k: 0,
            ticks: s.ticks,
            scenario: s.scenario,
            controller: spec.controllers[0].0.clone(),
        })
    }

    /// Peak reference acceleration of the plan, m/s².
    pub fn peak_accel(&self) -> f64 {
        self.plan.peak_accel()
    }

    /// Ticks the run lasts.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    pub fn done(&self) -> bool {
        self.k >= self.ticks
    }

    pub fn driver(&self) -> &DriverCore<SimPlant> {
        &self.driver
    }

    pub fn hosts(&self) -> &[ControllerHost] {
        &self.hosts
    }

    /// Runs one tick; returns the applied torque.
    pub fn step(&mut self) -> Result<[f64; 4], SimError> {
        let k = self.k;
        if k > 0 {
            self.state = self.driver.begin_tick();
        }
        let reference = self.plan.reference(k);
        // the guard's tracking error, as the driver process sees the generator's stream
        self.driver.offer_reference(&reference);
        for (h, slot) in self.hosts.iter_mut().zip(self.commands.iter_mut()) {
            *slot = h.step(&self.state, Some(&reference));
            if let Some(c) = slot {
                self.driver.offer(c);
            }
        }
        let truth = self.driver.truth();
        let applied = self
            .driver
            .finish_tick()
            .map_err(|source| SimError::Tick { tick: k, source })?;
        let active = self
            .commands
            .iter()
            .flatten()
            .find(|c| c.controller == self.state.active);
        self.rec
            .record(&self.state, &reference, &applied, active, truth.as_ref());
        self.k += 1;
        Ok(applied)
    }

    pub fn finish(self) -> SimOutcome {
        let report = self.rec.finish(
            &self.scenario.name,
            &self.controller,
            self.plan.peak_accel(),
        );
        SimOutcome {
            report,
            status: self.driver.status(),
        }
    }
}

/// Runs the whole experiment in this process.
pub fn run(spec: &SimSpec) -> Result<SimOutcome, SimError> {
    let mut sim = Simulation::new(spec)?;
    while !sim.done() {
        sim.step()?;
    }
    Ok(sim.finish())
}
