//! Swaps that check themselves, in one process (the multi-process stack is compared with this in
//! tests/tests/swapcheck.rs): the shadow gate refuses a candidate whose standby commands are far
//! from the applied torque and lets a good one through with its figures; a bad candidate forced
//! past the gate is rolled back by the guard at the same tick every run.

mod common;
use common::*;
use r4_bus::{swap_outcome, swap_reason};
use r4_config::ControllerConfig;
use r4_stack::sim::{SimSpec, run};

/// The feedforward law with every gain ×20 (K_p, K_i, K_d and both feedforward masses).
fn feedforward_x20() -> (String, ControllerConfig) {
    let (_, mut c) = controller("feedforward");
    let p = c.params_mut::<r4_control::FeedforwardParams>().unwrap();
    p.kp *= 20.0;
    p.ki *= 20.0;
    p.kd *= 20.0;
    p.k_ffc *= 20.0;
    p.k_ffj *= 20.0;
    ("ff-x20".into(), c)
}

fn swap_spec(to: (String, ControllerConfig), force: bool) -> SimSpec {
    let mut s = spec(robot(), "paper-20g-200g", &["adaptive"]);
    s.swaps = vec![(3000, to.0.clone(), None)];
    s.controllers.push(to);
    s.force_swaps = force;
    s
}

fn records(st: &r4_bus::DriverStatus) -> Vec<r4_bus::SwapRecord> {
    st.swaps[..st.n_swaps as usize].to_vec()
}

#[test]
fn the_gate_passes_a_good_candidate_with_its_figures_and_refuses_a_bad_one() {
    let good = run(&swap_spec(controller("feedforward"), false)).unwrap();
    let r = records(&good.status);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!((r[0].outcome, r[0].tick), (swap_outcome::SWITCHED, 3000));
    // the whole window compared, the figures well inside the 30 N·m bound
    assert_eq!(r[0].shadow_ticks, 1000, "{:?}", r[0]);
    assert!(
        r[0].shadow_max_diff_nm > 0.1 && r[0].shadow_max_diff_nm < 30.0,
        "{:?}",
        r[0]
    );
    assert!((1..=4).contains(&r[0].shadow_joint));
    assert_eq!(good.status.active.as_str(), "feedforward");

    let bad = run(&swap_spec(feedforward_x20(), false)).unwrap();
    let r = records(&bad.status);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!((r[0].outcome, r[0].tick), (swap_outcome::REFUSED, 3000));
    // ×20 feedforward masses ask for more than the motors have, in standby already
    assert_eq!(r[0].reason, swap_reason::SHADOW_SATURATED, "{:?}", r[0]);
    assert!(r[0].shadow_max_diff_nm > 30.0, "{:?}", r[0]);
    let text = r[0].sentence();
    assert!(
        text.contains("ff-x20 saturated in standby") && text.contains("refused at tick 3000"),
        "{text}"
    );
    assert_eq!(bad.status.active.as_str(), "adaptive", "nothing changed");
    assert_eq!(bad.status.swaps_refused, 1);
    // refused, the run is the run without the candidate
    let alone = run(&spec(robot(), "paper-20g-200g", &["adaptive"])).unwrap();
    assert_eq!(bad.report.trace_sha256, alone.report.trace_sha256);
}

#[test]
fn a_bad_candidate_forced_in_is_rolled_back_within_the_guard_window_at_the_same_tick_every_run() {
    let spec = swap_spec(feedforward_x20(), true);
    let a = run(&spec).unwrap();
    let b = run(&spec).unwrap();
    assert_eq!(a.report.trace_sha256, b.report.trace_sha256);
    let (ra, rb) = (records(&a.status), records(&b.status));
    assert_eq!(ra, rb, "the same decision every run");
    let r = ra[0];
    assert_eq!(r.outcome, swap_outcome::ROLLED_BACK, "{r:?}");
    let guard = robot().driver.swap_guard.window_ticks;
    assert!(
        r.rollback_tick > 3000 && r.rollback_tick <= 3000 + guard,
        "rolled back at {} (guard window {guard} ticks from 3000)",
        r.rollback_tick
    );
    assert!(r.figure > r.bound, "{r:?}");
    assert_eq!(r.shadow_ticks, 0, "forced: not gated");
    assert_eq!(
        a.status.active.as_str(),
        "adaptive",
        "back to the previous one"
    );
    assert_eq!(a.status.rollbacks, 1);
    assert_eq!(a.status.last_swap_to.as_str(), "adaptive");
    assert_eq!(a.status.last_swap_tick, r.rollback_tick);
    // The tracking error stays under 30 mm (the guard's bound is 20 mm; the blend back takes
    // 50 ticks); left in, this controller tracks far worse: see the next assertion.
    assert!(a.report.max_error_m < 0.030, "{}", a.report.max_error_m);
    let mut unguarded = spec.clone();
    unguarded.robot.driver.swap_guard.window_ticks = 0;
    let left_in = run(&unguarded).unwrap();
    assert_eq!(records(&left_in.status)[0].outcome, swap_outcome::SWITCHED);
    assert!(
        left_in.report.max_error_m > a.report.max_error_m,
        "left in: {} m, rolled back: {} m",
        left_in.report.max_error_m,
        a.report.max_error_m
    );
}

#[test]
fn a_good_candidate_forced_in_stays_and_is_recorded_as_forced() {
    let out = run(&swap_spec(controller("feedforward"), true)).unwrap();
    let r = records(&out.status);
    assert_eq!(
        (r[0].outcome, r[0].reason),
        (swap_outcome::SWITCHED, swap_reason::FORCED)
    );
    assert_eq!(out.status.active.as_str(), "feedforward");
    assert_eq!(out.status.rollbacks, 0);
}

/// A real-time driver on the simulated robot, fed by hand, with a gate bound of `gate_nm`.
fn realtime_driver(gate_nm: f64) -> r4_stack::driver::DriverCore<r4_plant::SimPlant> {
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = r4_plant::SimPlant::new(sc.plant_params(&robot)).unwrap();
    let mut o = r4_stack::sim::driver_options(&robot, &sc, r4_bus::driver_mode::REALTIME, 7);
    o.settings.swap_gate.max_torque_diff_nm = gate_nm;
    r4_stack::driver::DriverCore::new(plant, o, vec![])
}

/// One tick: the named controllers send `torque` for it.
fn tick_with(
    d: &mut r4_stack::driver::DriverCore<r4_plant::SimPlant>,
    senders: &[&str],
    torque: [f64; 4],
) {
    let sends: Vec<(&str, [f64; 4])> = senders.iter().map(|n| (*n, torque)).collect();
    tick_each(d, &sends);
}

/// One tick: each named controller sends its torque for it. Returns the tick's State.
fn tick_each(
    d: &mut r4_stack::driver::DriverCore<r4_plant::SimPlant>,
    sends: &[(&str, [f64; 4])],
) -> r4_bus::State {
    let s = d.begin_tick();
    for (name, torque) in sends {
        d.offer(&r4_bus::Command {
            tick: s.tick,
            torque: *torque,
            controller: r4_bus::Name::new(name).unwrap(),
            ..Default::default()
        });
    }
    d.finish_tick().unwrap();
    s
}

/// The gate compares a candidate with what a controller applied: the ticks of a hold (and
/// of the blend out of it) applied the driver's own torque, which no candidate is meant to
/// match. Here the candidate sends exactly what the active controller sends, before, during
/// and after a missed-deadline hold of the active one: it is let through with a difference
/// of zero, over the ticks the active controller's command was applied.
#[test]
fn the_gate_does_not_compare_a_candidate_with_the_torque_of_the_drivers_hold() {
    let mut d = realtime_driver(0.01);
    let (a, b) = (
        r4_bus::Name::new("a").unwrap(),
        r4_bus::Name::new("b").unwrap(),
    );
    let t = [0.3, -0.3, 0.3, -0.3]; // under the Coulomb friction: the robot stays put
    d.activate_at_start(a);
    for _ in 0..300 {
        tick_with(&mut d, &["a", "b"], t);
    }
    // a stalls: the hold after 5 ticks; b goes on
    for _ in 0..10 {
        tick_with(&mut d, &["b"], t);
    }
    assert_eq!(d.status().fallback, r4_bus::fallback::MISSED_DEADLINES);
    // a is back: resumed once healthy, then blended in from the hold
    while d.active_name() != a {
        tick_with(&mut d, &["a", "b"], t);
    }
    for _ in 0..200 {
        tick_with(&mut d, &["a", "b"], t);
    }
    let window = d.options().settings.swap_gate.window_ticks;
    assert!(
        d.tick() < 300 + window,
        "the hold is within the gate's window"
    );
    d.request_swap(&b, Some(0), false)
        .expect("b sends what a sends: the gate lets it through");
    while d.active_name() != b {
        tick_with(&mut d, &["a", "b"], t);
    }
    let r = d.last_swap_record().unwrap();
    assert_eq!(r.outcome, swap_outcome::SWITCHED, "{r:?}");
    assert_eq!(r.shadow_max_diff_nm, 0.0, "{r:?}");
    assert!(r.shadow_ticks > 100 && r.shadow_ticks < window, "{r:?}");
}

/// The guard counts the new controller's missed deadlines, not the driver's own overruns (ticks
/// the driver woke too late for, `add_missed`): those are no controller's doing. Missing its
/// own deadlines, scattered over the window, still rolls the new controller back.
#[test]
fn the_guard_counts_the_new_controllers_missed_deadlines_not_the_drivers_overruns() {
    let t = [0.3, -0.3, 0.3, -0.3];
    let switched = |d: &mut r4_stack::driver::DriverCore<r4_plant::SimPlant>| {
        let (a, b) = (
            r4_bus::Name::new("a").unwrap(),
            r4_bus::Name::new("b").unwrap(),
        );
        d.activate_at_start(a);
        for _ in 0..1200 {
            tick_with(d, &["a", "b"], t);
        }
        d.request_swap(&b, Some(0), false).unwrap();
        while d.active_name() != b {
            tick_with(d, &["a", "b"], t);
        }
    };
    let bound = robot().driver.swap_guard.max_missed_ticks;
    let mut d = realtime_driver(30.0);
    switched(&mut d);
    d.add_missed(bound + 5); // the driver overran: a stall of its own
    for _ in 0..100 {
        tick_with(&mut d, &["a", "b"], t);
    }
    let st = d.status();
    assert_eq!(st.rollbacks, 0, "{:?}", d.last_swap_record());
    assert_eq!(st.active.as_str(), "b");

    // b itself misses one tick in three: past the bound, back to a
    let mut d = realtime_driver(30.0);
    switched(&mut d);
    for i in 0..3 * (bound + 2) {
        let senders: &[&str] = if i % 3 == 0 { &["a"] } else { &["a", "b"] };
        tick_with(&mut d, senders, t);
    }
    let r = d.last_swap_record().unwrap();
    assert_eq!(r.outcome, swap_outcome::ROLLED_BACK, "{r:?}");
    assert_eq!(r.reason, swap_reason::DEADLINE_MISSES, "{r:?}");
}

/// The guard's torque rate after missed ticks: the driver repeated the last torque meanwhile,
/// so the new controller's next command changes the torque over all those ticks, not one. A
/// ramp at 0.8 of the bound with two ticks missed in it stays (its next step, 2.4 bounds' worth
/// in one tick, spans three); the same ramp coming back 3.6 bounds' worth higher after the
/// misses is rolled back for its torque rate.
#[test]
fn the_guard_spreads_a_torque_change_over_the_ticks_the_driver_repeated() {
    let t = [0.3, -0.3, 0.3, -0.3];
    let g = robot().driver.swap_guard;
    assert!(g.max_missed_ticks >= 2, "two misses stay under the bound");
    let ramp = |after_misses: f64| {
        let mut d = realtime_driver(30.0);
        let (a, b) = (
            r4_bus::Name::new("a").unwrap(),
            r4_bus::Name::new("b").unwrap(),
        );
        d.activate_at_start(a);
        for _ in 0..1200 {
            tick_with(&mut d, &["a", "b"], t);
        }
        d.request_swap(&b, Some(0), false).unwrap();
        while d.active_name() != b {
            tick_with(&mut d, &["a", "b"], t);
        }
        let unit = g.max_torque_rate_nm_s * d.options().dt; // the bound's change in one tick
        // ticks 1, 2: 0.8 each; 3, 4: missed (repeated); 5: `after_misses`; 6: 0.8 more
        let levels = [0.8, 1.6, 0.0, 0.0, 1.6 + after_misses, 2.4 + after_misses];
        let mut missed_before = false;
        for (i, level) in levels.iter().enumerate() {
            let missed = i == 2 || i == 3;
            let b = t.map(|x| x + level * unit);
            let sends = if missed {
                &[("a", t)][..]
            } else {
                &[("a", t), ("b", b)][..]
            };
            let s = tick_each(&mut d, sends);
            // State(k) tells whose torque tick k − 1 applied
            let by_driver = s.driver_flags & r4_bus::driver_flags::DRIVER_TORQUE_PREV != 0;
            assert_eq!(by_driver, missed_before, "tick {}", s.tick);
            missed_before = missed;
        }
        d.last_swap_record().unwrap()
    };
    let r = ramp(2.4);
    assert_eq!(r.outcome, swap_outcome::SWITCHED, "{r:?}");
    let r = ramp(3.6);
    assert_eq!(r.outcome, swap_outcome::ROLLED_BACK, "{r:?}");
    assert_eq!(r.reason, swap_reason::TORQUE_RATE, "{r:?}");
}
