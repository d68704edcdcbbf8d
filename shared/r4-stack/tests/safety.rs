//! The safety supervisor in the driver, against hostile controllers, in lockstep: the same
//! stop lands on the same tick twice, and from the measured states every joint stays within
//! its position limit and within its speed limit + 5 %, with no fault of the simulator (the
//! supervisor stops the robot first).

mod common;
use common::*;
use r4_bus::{Command, Name, Reference, State, fallback, safety_kind, safety_state};
use r4_control::{ControlInput, Controller, Hold};
use r4_plant::SimPlant;
use r4_stack::driver::{DriverCore, SwapRefusal};
use r4_stack::sim::driver_options;
use r4_stack::supervisor::{Kind, Limits, SafetyState, StopCategory};

/// What a hostile controller sends at a tick (None: the well-behaved hold of the start pose).
type Hostile = fn(&State, u64) -> Option<[f64; 4]>;

/// The reference the driver is fed per tick (None: no generator, no reference).
type RefFn = fn(u64, [f64; 3]) -> [f64; 3];

struct Outcome {
    /// The tick and kind of the stop, and the category it applied.
    stop: Option<(u64, u64, u64)>,
    /// The tick the simulator faulted at (the plate left what it can reach), if it did.
    fault: Option<u64>,
    states: Vec<State>,
    /// The reference of each tick, when the driver was fed one.
    refs: Vec<Option<[f64; 3]>>,
    applied: Vec<[f64; 4]>,
    limits: Limits,
    driver: DriverCore<SimPlant>,
}

fn driver(category: StopCategory) -> DriverCore<SimPlant> {
    driver_with(category, |_| {})
}

fn driver_with(category: StopCategory, change: fn(&mut Limits)) -> DriverCore<SimPlant> {
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = SimPlant::new(sc.plant_params(&robot)).unwrap();
    let mut o = driver_options(&robot, &sc, r4_bus::driver_mode::LOCKSTEP, 1);
    o.safety.stop_category = category;
    change(&mut o.safety);
    DriverCore::new(plant, o, vec![])
}

fn cmd(tick: u64, torque: [f64; 4]) -> Command {
    Command {
        tick,
        torque,
        controller: Name::new("ctl").unwrap(),
        ..Default::default()
    }
}

/// `ticks` lockstep ticks of one active controller: the hold of the start pose, or what
/// `hostile` sends; the driver is fed `reference` (of the tick and the start point).
fn run(hostile: Hostile, reference: Option<RefFn>, category: StopCategory, ticks: u64) -> Outcome {
    run_on(driver(category), hostile, reference, ticks)
}

fn run_on(
    mut d: DriverCore<SimPlant>,
    hostile: Hostile,
    reference: Option<RefFn>,
    ticks: u64,
) -> Outcome {
    let limits = d.options().safety;
    let robot = robot();
    assert!(d.activate_at_start(Name::new("ctl").unwrap()));
    let mut hold = Hold::new(robot.robot(), robot.driver.hold);
    let (mut states, mut applied, mut refs) = (vec![], vec![], vec![]);
    let (mut x0, mut fault) = (None, None);
    for k in 0..ticks {
        let s = d.begin_tick();
        let start = *x0.get_or_insert(s.x);
        let x_d = reference.map_or(start, |f| f(k, start));
        if reference.is_some() {
            d.offer_reference(&Reference {
                tick: k,
                x_d,
                ..Default::default()
            });
        }
        let input = ControlInput {
            state: &s,
            reference: &Reference::default(),
        };
        let good: [f64; 4] = hold.update(&input).unwrap().into();
        let torque = hostile(&s, k).unwrap_or(good);
        d.offer(&cmd(k, torque));
        states.push(s);
        refs.push(reference.is_some().then_some(x_d));
        match d.finish_tick() {
            Ok(gamma) => applied.push(gamma),
            Err(_) => {
                fault = Some(k);
                break;
            }
        }
    }
    let st = d.status();
    let stop =
        (st.safety_stops > 0).then_some((st.safety_tick, st.safety_kind, st.safety_category));
    Outcome {
        stop,
        fault,
        states,
        refs,
        applied,
        limits,
        driver: d,
    }
}

/// Every measured state within the joint limits and the speed limits + 5 %, and no fault of
/// the simulator.
fn assert_within_limits(o: &Outcome) {
    assert_eq!(o.fault, None, "the simulator faulted before a stop");
    let l = &o.limits;
    for s in &o.states {
        for j in 0..4 {
            assert!(
                s.q[j] >= l.joint_min_rad[j] && s.q[j] <= l.joint_max_rad[j],
                "tick {}: joint {} at {:.4} rad, limits [{}, {}]",
                s.tick,
                j + 1,
                s.q[j],
                l.joint_min_rad[j],
                l.joint_max_rad[j]
            );
            let max = 1.05 * l.joint_speed_max_rad_s[j];
            assert!(
                s.q_dot[j].abs() <= max,
                "tick {}: joint {} at {:.3} rad/s, limit + 5 % {max:.3}",
                s.tick,
                j + 1,
                s.q_dot[j]
            );
        }
    }
}

/// Runs a hostile case twice: one stop, on the same tick, of the kind expected, the limits
/// held, and no controller torque after the stop.
fn stopped_twice_alike(
    hostile: Hostile,
    reference: Option<RefFn>,
    expected: &[u64],
    after: u64,
) -> Outcome {
    // Without a supervisor the same controller does cross the limits (or the simulator's
    // reach): what the test guards against is real.
    let open = run_on(
        driver_with(StopCategory::Two, no_safety_limits),
        hostile,
        reference,
        12_000,
    );
    assert!(open.stop.is_none());
    assert!(
        open.fault.is_some() || crosses(&open, &driver(StopCategory::Two).options().safety),
        "the hostile controller stays within the limits even without a supervisor"
    );
    let a = run(hostile, reference, StopCategory::Two, 12_000);
    let b = run(hostile, reference, StopCategory::Two, 12_000);
    let (tick, kind, _) = a.stop.expect("the supervisor stopped the robot");
    assert_eq!(a.stop, b.stop, "the same stop on the same tick");
    assert_eq!(a.states, b.states, "the same run, tick for tick");
    assert!(
        expected.contains(&kind),
        "stopped for {}, expected one of {:?}",
        safety_kind::label(kind),
        expected
            .iter()
            .map(|&k| safety_kind::label(k))
            .collect::<Vec<_>>()
    );
    assert!(
        tick >= after,
        "stopped at tick {tick}, before the hostile part at {after}"
    );
    assert_within_limits(&a);
    // How the stop braked (robot.toml's decelerations are chosen below these).
    let at = &a.states[tick as usize];
    let j = (0..4)
        .max_by(|&i, &k| at.q_dot[i].abs().total_cmp(&at.q_dot[k].abs()))
        .unwrap();
    let rest = a.states[tick as usize..]
        .iter()
        .position(|s| s.q_dot[j].abs() < 0.05 * at.q_dot[j].abs().max(0.1));
    let v = at.x_dot[0].hypot(at.x_dot[1]).hypot(at.x_dot[2]);
    eprintln!(
        "{}: stopped at tick {tick}, joint {} at {:.2} rad/s, plate at {v:.2} m/s; at rest (5 %) {} ticks later: {:.0} rad/s², {:.0} m/s²",
        safety_kind::label(kind),
        j + 1,
        at.q_dot[j],
        rest.map_or(-1, |r| r as i64),
        rest.map_or(f64::NAN, |r| at.q_dot[j].abs() / (r.max(1) as f64 * 1e-4)),
        rest.map_or(f64::NAN, |r| v / (r.max(1) as f64 * 1e-4)),
    );
    let st = a.driver.status();
    assert_eq!(st.safety_state, safety_state::STOPPED, "latched");
    assert_eq!(st.fallback, fallback::SAFETY_STOP);
    assert!(st.active.is_none(), "no controller active after a stop");
    a
}

/// Whether any measured state, reference or tracking error is beyond `l` (a speed by its
/// measured value, not the supervisor's extrapolation).
fn crosses(o: &Outcome, l: &Limits) -> bool {
    let state = o.states.iter().zip(&o.states[1..]).any(|(prev, s)| {
        l.check_state(s, &prev.q_dot).is_some_and(|v| {
            v.kind != Kind::JointSpeed
                || s.q_dot
                    .iter()
                    .zip(&l.joint_speed_max_rad_s)
                    .any(|(v, m)| v.abs() > *m)
        })
    });
    let followed = o.states.iter().zip(&o.refs).any(|(s, r)| {
        r.is_some_and(|x_d| {
            l.check_reference(&x_d, s.tick).is_some() || l.check_tracking(s, &x_d).is_some()
        })
    });
    state || followed
}

const AFTER: u64 = 3000;

#[test]
fn open_loop_torque_on_one_joint_is_stopped_before_its_limits() {
    // The runaway: the hold for 3000 ticks, then +20 N·m open loop on joint 1.
    let hostile: Hostile = |_, k| (k >= AFTER).then_some([20.0, 0.0, 0.0, 0.0]);
    let o = stopped_twice_alike(
        hostile,
        None,
        &[
            safety_kind::JOINT_POSITION,
            safety_kind::JOINT_SPEED,
            safety_kind::WORKSPACE,
        ],
        AFTER,
    );
    // The runaway's torque never reached the robot after the stop.
    let (tick, _, _) = o.stop.unwrap();
    assert!(o.applied[tick as usize..].iter().all(|g| g[0] < 20.0));
}

#[test]
fn positive_feedback_is_stopped_before_its_limits() {
    // τ = +K·q̇ (the sign of a damping term flipped), kicked by 10 ms of 10 N·m.
    let hostile: Hostile = |s, k| {
        (k >= AFTER).then(|| {
            let kick = if k < AFTER + 100 { 10.0 } else { 0.0 };
            std::array::from_fn(|j| 5.0 * s.q_dot[j] + if j == 2 { kick } else { 0.0 })
        })
    };
    stopped_twice_alike(
        hostile,
        None,
        &[
            safety_kind::JOINT_POSITION,
            safety_kind::JOINT_SPEED,
            safety_kind::WORKSPACE,
        ],
        AFTER,
    );
}

#[test]
fn a_law_that_drives_the_plate_out_of_the_workspace_is_stopped_at_its_edge() {
    // All four motors push the same way: the plate drifts off sideways and down.
    let hostile: Hostile = |_, k| (k >= AFTER).then_some([6.0, 6.0, -6.0, -6.0]);
    let o = stopped_twice_alike(
        hostile,
        None,
        &[
            safety_kind::WORKSPACE,
            safety_kind::JOINT_POSITION,
            safety_kind::JOINT_SPEED,
        ],
        AFTER,
    );
    let l = o.limits;
    for s in &o.states {
        let r = s.x[0].hypot(s.x[1]);
        assert!(r <= l.workspace_radius_m, "tick {}: r = {r:.4} m", s.tick);
        assert!(
            (l.workspace_z_min_m..=l.workspace_z_max_m).contains(&s.x[2]),
            "tick {}: z = {:.4} m",
            s.tick,
            s.x[2]
        );
    }
}

#[test]
fn a_reference_beyond_the_limits_is_stopped_at_its_tick_before_it_is_followed() {
    // The reference steps to 25 cm off the axis at tick 3000; the controller (the hold)
    // does not follow it, so the stop is the reference's own, at its tick.
    let reference: RefFn = |k, x0| {
        if k >= AFTER { [0.25, 0.0, x0[2]] } else { x0 }
    };
    let o = stopped_twice_alike(
        |_, _| None,
        Some(reference),
        &[safety_kind::REFERENCE],
        AFTER,
    );
    assert_eq!(o.stop.unwrap().0, AFTER, "at the reference's tick");
}

#[test]
fn a_tracking_error_beyond_its_bound_stops_the_robot_whenever_a_controller_is_active() {
    // The reference creeps away 1 mm per 10 ticks from tick 3000 and the controller holds.
    let reference: RefFn = |k, x0| {
        let d = k.saturating_sub(AFTER) as f64 * 1e-4;
        [x0[0] + d, x0[1], x0[2]]
    };
    let o = stopped_twice_alike(
        |_, _| None,
        Some(reference),
        &[safety_kind::TRACKING],
        AFTER,
    );
    let st = o.driver.status();
    assert!((st.safety_value - st.safety_limit).abs() < 2e-4, "{st:?}");
}

#[test]
fn category_zero_takes_the_torque_off_at_once_and_one_after_its_controlled_phase() {
    let hostile: Hostile = |_, k| (k >= AFTER).then_some([20.0, 0.0, 0.0, 0.0]);
    let zero = run(hostile, None, StopCategory::Zero, 6000);
    let (tick, _, category) = zero.stop.expect("stopped");
    assert_eq!(category, 0);
    assert!(zero.applied[tick as usize..].iter().all(|g| *g == [0.0; 4]));
    let one = run(hostile, None, StopCategory::One, 12_000);
    let (tick, _, category) = one.stop.expect("stopped");
    assert_eq!(category, 1);
    let n = one.limits.controlled_stop_ticks as usize;
    let (hold, off) = one.applied[tick as usize..].split_at(n);
    assert!(hold.iter().any(|g| *g != [0.0; 4]), "the hold brakes first");
    assert!(off.iter().all(|g| *g == [0.0; 4]), "then the torque is off");
    assert_within_limits(&one);
}

#[test]
fn a_stop_is_latched_until_a_reset_and_the_driver_then_holds_until_an_activation() {
    let hostile: Hostile = |_, k| (k >= AFTER).then_some([20.0, 0.0, 0.0, 0.0]);
    let mut o = run(hostile, None, StopCategory::Two, 8000);
    let d = &mut o.driver;
    // The controller, healthy and sending, is refused while stopped.
    for _ in 0..30 {
        let s = d.begin_tick();
        d.offer(&cmd(s.tick, [0.0; 4]));
        d.finish_tick().unwrap();
    }
    let ctl = Name::new("ctl").unwrap();
    assert_eq!(
        d.request_swap(&ctl, None, true),
        Err(SwapRefusal::SafetyStop)
    );
    // The robot is at rest in the hold: the reset is accepted, and the driver holds.
    d.reset_safety().expect("nothing persists");
    assert_eq!(d.safety(), SafetyState::Ok);
    assert!(d.is_holding() && d.active_name().is_none());
    let at = d.request_swap(&ctl, None, false).expect("activated again");
    while d.tick() <= at {
        let s = d.begin_tick();
        d.offer(&cmd(s.tick, [0.0; 4]));
        d.finish_tick().unwrap();
    }
    assert_eq!(d.active_name(), ctl);
    assert_eq!(d.status().safety_stops, 1);
}

#[test]
fn a_reset_is_refused_while_the_cause_persists_and_an_operator_stop_escalates() {
    let mut d = driver(StopCategory::Two);
    d.activate_at_start(Name::new("ctl").unwrap());
    for k in 0..100 {
        d.begin_tick();
        d.offer(&cmd(k, [0.0; 4]));
        d.finish_tick().unwrap();
    }
    d.request_stop(None);
    let s = d.begin_tick();
    d.offer(&cmd(s.tick, [5.0; 4]));
    let g = d.finish_tick().unwrap();
    assert_ne!(g, [5.0; 4], "the hold, not the controller");
    let st = d.status();
    assert_eq!(
        (st.safety_kind, st.safety_category),
        (safety_kind::OPERATOR, 2)
    );
    // A category 0 stop on top turns the torque off; the cause stays the first.
    d.request_stop(Some(StopCategory::Zero));
    d.begin_tick();
    assert_eq!(d.finish_tick().unwrap(), [0.0; 4]);
    let st = d.status();
    assert_eq!(
        (st.safety_kind, st.safety_category),
        (safety_kind::OPERATOR, 0)
    );
    // A reset with a joint beyond its limit (limits narrowed under a robot at rest) is
    // refused with that cause.
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let mut o = driver_options(&robot, &sc, r4_bus::driver_mode::LOCKSTEP, 1);
    let q = d.state().q[0];
    o.safety.joint_max_rad[0] = q - 0.1;
    let mut narrow = DriverCore::new(SimPlant::new(sc.plant_params(&robot)).unwrap(), o, vec![]);
    narrow.begin_tick();
    narrow.finish_tick().unwrap();
    match narrow.safety() {
        SafetyState::Stopped { cause } => {
            assert_eq!(
                (cause.kind, cause.joint, cause.tick),
                (Kind::JointPosition, Some(0), 0)
            );
        }
        s => panic!("{s:?}"),
    }
    let refused = narrow.reset_safety().expect_err("still beyond");
    assert_eq!(refused.kind, Kind::JointPosition);
}

#[test]
fn the_supervisor_s_verdict_is_what_the_status_reports() {
    let hostile: Hostile = |_, k| (k >= AFTER).then_some([20.0, 0.0, 0.0, 0.0]);
    let o = run(hostile, None, StopCategory::Two, 6000);
    let st = o.driver.status();
    let (tick, kind, _) = o.stop.unwrap();
    let s = &o.states[tick as usize];
    assert_eq!(st.safety_tick, tick);
    assert_eq!(st.safety_kind, kind);
    let again = o
        .limits
        .check_state(s, &o.states[tick as usize - 1].q_dot)
        .expect("the same verdict");
    assert_eq!((again.kind.code(), again.value), (kind, st.safety_value));
}

/// No shipped scenario, with any shipped law, comes near a limit: the supervisor stops runaways,
/// not the machine's own work. Prints each figure's peak and its limit (robot.toml's comments).
#[test]
fn every_shipped_scenario_and_law_runs_clear_of_every_limit() {
    use r4_stack::supervisor::stopping_position;
    let robot = robot();
    let l = Limits::from_settings(&robot.safety);
    let names = src().scenario_names();
    let laws = src().controller_names();
    let mut peak = [0.0f64; 4]; // [_, _, |q̇|, the plate's stopping radius]
    let (mut q_min, mut q_max, mut z_lo, mut z_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for sc in &names {
        // the built-in laws (an external one is a program of its own, not run in process)
        let built_in = |n: &&String| {
            let c = src().controller(n).unwrap().1;
            c.build(robot.robot(), robot.dt()).is_some()
        };
        for law in laws.iter().filter(built_in) {
            let s = spec(robot, sc, &[law]);
            let mut sim = r4_stack::sim::Simulation::new(&s).unwrap();
            while !sim.done() {
                sim.step().unwrap();
                let st = sim.driver().state();
                for j in 0..4 {
                    let stop = stopping_position(st.q[j], st.q_dot[j], l.joint_decel_rad_s2[j]);
                    (q_min, q_max) = (q_min.min(stop), q_max.max(stop));
                    peak[2] = peak[2].max(st.q_dot[j].abs());
                }
                let p: [f64; 3] = std::array::from_fn(|i| {
                    stopping_position(st.x[i], st.x_dot[i], l.plate_decel_m_s2)
                });
                peak[3] = peak[3].max(p[0].hypot(p[1]));
                (z_lo, z_hi) = (z_lo.min(p[2]), z_hi.max(p[2]));
            }
            let st = sim.finish().status;
            assert_eq!(
                st.safety_stops,
                0,
                "{sc} with {law}: {}",
                safety_kind::describe(
                    st.safety_kind,
                    st.safety_joint,
                    st.safety_value,
                    st.safety_limit
                )
            );
        }
    }
    eprintln!(
        "peaks over every shipped run: joints (with braking) [{q_min:.3}, {q_max:.3}] rad, \
         |q̇| {:.2} rad/s, plate (with braking) r {:.4} m, z [{z_lo:.4}, {z_hi:.4}] m",
        peak[2], peak[3]
    );
    assert!(q_min > l.joint_min_rad[0] && q_max < l.joint_max_rad[0]);
    assert!(peak[2] < l.joint_speed_max_rad_s[0] && peak[3] < l.workspace_radius_m);
}

/// A controller that found no Reference(k) in time held its last point (REFERENCE_HELD): its
/// tracking error against the plan is not judged then, nor for the settling time after; a
/// reference beyond the workspace still is.
#[test]
fn a_command_on_a_held_reference_is_not_judged_for_tracking_until_it_settles() {
    let run = |held: bool| {
        let mut d = driver(StopCategory::Two);
        d.activate_at_start(Name::new("ctl").unwrap());
        let settle = d.options().safety.tracking_settle_ticks;
        let mut x0 = None;
        for k in 0..(4 * settle) {
            let s = d.begin_tick();
            let start = *x0.get_or_insert(s.x);
            // the plan runs 6 cm ahead from tick `settle` on; the controller stays put
            let ahead = if k >= settle { 0.06 } else { 0.0 };
            d.offer_reference(&Reference {
                tick: k,
                x_d: [start[0] + ahead, start[1], start[2]],
                ..Default::default()
            });
            let mut c = cmd(k, [0.0; 4]);
            if held && k < 2 * settle {
                c.flags |= r4_bus::command_flags::REFERENCE_HELD;
            }
            d.offer(&c);
            d.finish_tick().unwrap();
        }
        (d.status(), settle)
    };
    let (st, settle) = run(false);
    assert_eq!(st.safety_kind, safety_kind::TRACKING, "{st:?}");
    assert_eq!(st.safety_tick, settle, "at once, with fresh references");
    let (st, _) = run(true);
    assert_eq!(st.safety_kind, safety_kind::TRACKING, "{st:?}");
    assert_eq!(
        st.safety_tick,
        3 * settle,
        "a settling time after the last held one"
    );
}
