//! The driver never trusts a command, and holds when its controller goes away.

mod common;
use common::*;
use r4_bus::{Command, Name, fallback};
use r4_plant::SimPlant;
use r4_stack::driver::{DriverCore, Offer};
use r4_stack::sim::driver_options;

fn driver() -> DriverCore<SimPlant> {
    driver_with_safety(|_| {})
}

/// A driver whose safety limits are changed by `f` (tests of what lies behind the safety
/// supervisor open them: the simulator's own fault, the swap guard).
fn driver_with_safety(f: fn(&mut r4_stack::supervisor::Limits)) -> DriverCore<SimPlant> {
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = SimPlant::new(sc.plant_params(&robot)).unwrap();
    let mut o = driver_options(&robot, &sc, r4_bus::driver_mode::REALTIME, 7);
    f(&mut o.safety);
    DriverCore::new(plant, o, vec![])
}

fn cmd(name: &str, tick: u64, torque: [f64; 4]) -> Command {
    Command {
        tick,
        torque,
        controller: Name::new(name).unwrap(),
        ..Default::default()
    }
}

#[test]
fn bad_commands_are_rejected_or_saturated_and_counted() {
    let mut d = driver();
    assert!(d.activate_at_start(Name::new("ctl").unwrap()));
    let s = d.begin_tick();
    assert_eq!(s.active.as_str(), "ctl");
    assert_eq!(
        d.offer(&cmd("ctl", 0, [500.0, -500.0, 1.0, 2.0])),
        Offer::Saturated
    );
    assert_eq!(d.offer(&cmd("ctl", 0, [1.0; 4])), Offer::Duplicate);
    let applied = d.finish_tick().unwrap();
    assert_eq!(applied, [127.0, -127.0, 1.0, 2.0], "saturated, never raw");
    d.begin_tick();
    assert_eq!(d.offer(&cmd("ctl", 5, [0.0; 4])), Offer::Future);
    assert_eq!(
        d.offer(&Command {
            controller: Name::NONE,
            ..cmd("x", 1, [0.0; 4])
        }),
        Offer::UnknownController
    );
    assert_eq!(
        d.offer(&cmd("ctl", 1, [f64::NAN, 0.0, 0.0, 0.0])),
        Offer::NotFinite
    );
    assert_eq!(
        d.offer(&cmd("ctl", 1, [0.0, f64::INFINITY, 0.0, 0.0])),
        Offer::NotFinite
    );
    // the first command for a tick is the answer, rejected or not: a valid one after it is
    // a duplicate
    assert_eq!(d.offer(&cmd("ctl", 1, [1.0; 4])), Offer::Duplicate);
    let repeated = d.finish_tick().unwrap();
    assert_eq!(repeated, applied, "a rejected tick repeats the last torque");
    let st = d.status();
    assert_eq!(st.rejected_commands, 6);
    assert_eq!(st.saturated_commands, 1);
    assert_eq!(st.missed_ticks, 0, "a rejection is not a missed deadline");
    // A stale command of the active controller is rejected too.
    d.begin_tick();
    assert_eq!(d.offer(&cmd("ctl", 1, [0.0; 4])), Offer::Stale);
    assert_eq!(d.status().rejected_commands, 7);
}

#[test]
fn missed_deadlines_lead_to_the_hold_within_the_configured_bound() {
    let mut d = driver();
    let n = d.options().settings.missed_ticks_to_hold;
    d.activate_at_start(Name::new("ctl").unwrap());
    for k in 0..10 {
        d.begin_tick();
        d.offer(&cmd("ctl", k, [0.5; 4]));
        d.finish_tick().unwrap();
    }
    let mut ticks = 0;
    while !d.is_holding() {
        d.begin_tick();
        let applied = d.finish_tick().unwrap();
        ticks += 1;
        if !d.is_holding() {
            // Until the hold, the last valid torque is repeated (actuator zero-order hold).
            assert_eq!(applied, [0.5; 4]);
        }
        assert!(ticks <= n);
    }
    assert_eq!(ticks, n);
    let st = d.status();
    assert_eq!(st.fallback, fallback::MISSED_DEADLINES);
    assert_eq!(st.missed_ticks, n);
    assert!(st.active.is_none());
    assert_eq!(st.last_loss_to_hold_ticks, n - 1);
}

#[test]
#[allow(clippy::explicit_counter_loop)] // the tick counter is the driver's, read back each round
fn a_dead_controller_means_hold_and_a_restarted_one_can_be_activated_again() {
    let mut d = driver();
    let ctl = Name::new("ctl").unwrap();
    d.activate_at_start(ctl);
    for k in 0..30 {
        d.begin_tick();
        d.offer(&cmd("ctl", k, [0.1; 4]));
        d.finish_tick().unwrap();
    }
    d.controller_died(&ctl);
    assert!(d.is_holding());
    assert_eq!(d.status().fallback, fallback::CONTROLLER_DIED);
    assert_eq!(
        d.status().controllers[0].state,
        r4_bus::controller_state::LOST
    );
    // The hold keeps the plate still: a damped hold of the current position.
    let x0 = d.state().x;
    for _ in 0..2000 {
        d.begin_tick();
        d.finish_tick().unwrap();
    }
    let x1 = d.state().x;
    let drift = (0..3).map(|i| (x1[i] - x0[i]).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-3, "hold drifted {drift} m");
    // Restarted: it re-attaches in standby, becomes healthy, and a swap activates it.
    assert!(
        d.request_swap(&ctl, None, false).is_err(),
        "a lost controller cannot be activated"
    );
    let mut k = d.tick();
    let mut switched = None;
    for _ in 0..200 {
        let s = d.begin_tick();
        if s.active == ctl {
            switched.get_or_insert(k);
        }
        d.offer(&cmd("ctl", k, [0.0; 4]));
        if k == d.tick() && switched.is_none() && d.status().controllers[0].consecutive_valid >= 25
        {
            d.request_swap(&ctl, Some(0), false).unwrap();
        }
        d.finish_tick().unwrap();
        k += 1;
    }
    assert!(switched.is_some(), "never re-activated");
    assert!(!d.is_holding());
}

#[test]
fn swaps_are_refused_with_reasons() {
    let mut d = driver();
    d.activate_at_start(Name::new("a").unwrap());
    d.begin_tick();
    d.offer(&cmd("a", 0, [0.0; 4]));
    d.offer(&cmd("b", 0, [0.0; 4]));
    d.finish_tick().unwrap();
    let unknown = d
        .request_swap(&Name::new("zzz").unwrap(), None, false)
        .unwrap_err();
    assert!(unknown.to_string().contains("unknown"));
    let active = d
        .request_swap(&Name::new("a").unwrap(), None, false)
        .unwrap_err();
    assert!(active.to_string().contains("already active"));
    let weak = d
        .request_swap(&Name::new("b").unwrap(), None, false)
        .unwrap_err();
    assert!(weak.to_string().contains("not healthy"), "{weak}");
    // issue 27: a known controller taken as lost is said to be lost, not unknown
    d.controller_died(&Name::new("b").unwrap());
    let lost = d
        .request_swap(&Name::new("b").unwrap(), None, false)
        .unwrap_err();
    assert_eq!(lost, r4_stack::SwapRefusal::Lost);
    assert!(lost.to_string().starts_with("lost"), "{lost}");
}

/// Issue 27: "- → feedforward" meant "from the hold"; sentences say so.
#[test]
fn a_switch_out_of_the_hold_is_said_to_come_from_the_hold() {
    let r = r4_bus::SwapRecord {
        tick: 100,
        to: Name::new("feedforward").unwrap(),
        outcome: r4_bus::swap_outcome::SWITCHED,
        ..Default::default()
    };
    assert!(
        r.sentence()
            .starts_with("last swap: hold → feedforward at tick 100"),
        "{}",
        r.sentence()
    );
}

#[test]
fn a_hold_for_missed_deadlines_ends_when_the_controller_is_healthy_again() {
    let mut d = driver();
    let ctl = Name::new("ctl").unwrap();
    d.activate_at_start(ctl);
    let mut k = 0;
    let mut step = |d: &mut DriverCore<SimPlant>, send: bool| {
        d.begin_tick();
        if send {
            d.offer(&cmd("ctl", k, [0.0; 4]));
        }
        d.finish_tick().unwrap();
        k += 1;
    };
    for _ in 0..10 {
        step(&mut d, true);
    }
    for _ in 0..10 {
        step(&mut d, false); // a stall of the controller's process, not its death
    }
    assert_eq!(d.status().fallback, fallback::MISSED_DEADLINES);
    let mut resumed = None;
    for i in 0..200 {
        step(&mut d, true);
        if resumed.is_none() && d.active_name() == ctl {
            resumed = Some(i);
        }
    }
    let after = resumed.expect("the controller was not resumed");
    // healthy after min_healthy_ticks, then announced swap_lead_ticks ahead
    let s = d.options().settings;
    assert!(after as u64 >= s.min_healthy_ticks, "{after}");
    assert!(
        after as u64 <= s.min_healthy_ticks + s.swap_lead_ticks + 2,
        "{after}"
    );
    assert_eq!(d.status().fallback, fallback::NONE);
}

#[test]
fn a_late_incoming_command_during_the_blend_applies_the_outgoing_one_and_is_no_miss() {
    let mut d = driver();
    let (a, b) = (Name::new("a").unwrap(), Name::new("b").unwrap());
    d.activate_at_start(a);
    let (ta, tb) = ([0.2; 4], [0.6; 4]);
    let tick = |d: &mut DriverCore<SimPlant>, send_a: bool, send_b: bool| {
        let k = d.begin_tick().tick;
        if send_a {
            d.offer(&cmd("a", k, ta));
        }
        if send_b {
            d.offer(&cmd("b", k, tb));
        }
        d.finish_tick().unwrap()
    };
    for _ in 0..40 {
        tick(&mut d, true, true);
    }
    let at = d.request_swap(&b, Some(10), false).unwrap();
    while d.tick() < at {
        tick(&mut d, true, true);
    }
    // The switch tick: b (now active) is late, a (outgoing) came.
    assert_eq!(
        tick(&mut d, true, false),
        ta,
        "the outgoing command, not a repeat nor the hold"
    );
    assert_eq!(d.status().active.as_str(), "b");
    assert_eq!(d.status().missed_ticks, 0);
    assert_eq!(d.blend_fallbacks(), 1);
    // The blend goes on with both commands...
    let mid = tick(&mut d, true, true);
    assert!(mid[0] > ta[0] && mid[0] < tb[0], "blending: {mid:?}");
    // ...and a tick where both are late is a miss like any other.
    tick(&mut d, false, false);
    assert_eq!(d.status().missed_ticks, 1);
    // After the blend the outgoing command no longer stands in.
    for _ in 0..12 {
        tick(&mut d, true, true);
    }
    tick(&mut d, true, false);
    assert_eq!(d.status().missed_ticks, 2);
    assert_eq!(d.blend_fallbacks(), 1);
}

/// Issue 12, defect 3: a robot that faulted says so in the status (not "hold (no
/// controller)"), so `r4 run` can fail where `r4 sim` fails, and no swap moves it again.
#[test]
fn a_robot_driven_out_of_its_workspace_faults_and_the_status_says_so() {
    // With the safety supervisor's limits open (it stops such a robot long before: safety.rs).
    let mut d = driver_with_safety(no_safety_limits);
    assert!(d.activate_at_start(Name::new("ctl").unwrap()));
    let mut faulted_at = None;
    for k in 0..50_000 {
        let s = d.begin_tick();
        d.offer(&cmd("ctl", s.tick, [127.0; 4]));
        if d.finish_tick().is_err() {
            faulted_at = Some(k);
            break;
        }
    }
    assert!(
        faulted_at.is_some(),
        "full torque never drove the plate out"
    );
    let st = d.status();
    assert_eq!(st.fallback, fallback::FAULT);
    assert!(st.active.is_none());
    assert!(d.fault().is_some());
    assert!(
        d.request_swap(&Name::new("ctl").unwrap(), None, false)
            .is_err()
    );
    assert_eq!(fallback::label(st.fallback), "hold (robot fault)");
}

/// A standby controller taken as lost (silent past the window, or its process reported gone)
/// comes back in standby with its next command, also one that comes after the driver moved on
/// (a standby controller only blocks: in real time most of its commands are late). Commands it
/// sent before it was lost (still queued when a dead process was noticed) do not bring it back.
#[test]
fn a_lost_standby_controller_re_attaches_with_its_next_command_even_a_late_one() {
    let mut d = driver();
    let (a, b) = (Name::new("a").unwrap(), Name::new("b").unwrap());
    d.activate_at_start(a);
    let state_of_b = |d: &DriverCore<SimPlant>| {
        let st = d.status();
        st.controllers[..st.n_controllers as usize]
            .iter()
            .find(|c| c.name == b)
            .map(|c| c.state)
    };
    // b answers each State one tick late, after the driver moved on
    let run = |d: &mut DriverCore<SimPlant>, ticks: u64, b_sends: bool| {
        for _ in 0..ticks {
            let k = d.begin_tick().tick;
            d.offer(&cmd("a", k, [0.1; 4]));
            if b_sends && k > 0 {
                assert_eq!(d.offer(&cmd("b", k - 1, [0.1; 4])), Offer::Late);
            }
            d.finish_tick().unwrap();
        }
    };
    run(&mut d, 50, true);
    assert_eq!(state_of_b(&d), Some(r4_bus::controller_state::STANDBY));
    // silent for 100 ticks: lost
    run(&mut d, 100, false);
    d.expire_silent(50.0 * d.options().dt);
    assert_eq!(state_of_b(&d), Some(r4_bus::controller_state::LOST));
    // heard from again, late: standby, and once healthy it can take over
    run(&mut d, 50, true);
    assert_eq!(state_of_b(&d), Some(r4_bus::controller_state::STANDBY));
    assert!(d.request_swap(&b, None, false).is_ok());

    // Reported gone: a command of its older than that does not bring it back.
    let mut d = driver();
    d.activate_at_start(a);
    run(&mut d, 50, true);
    d.controller_died(&b);
    let k = d.begin_tick().tick;
    d.offer(&cmd("a", k, [0.1; 4]));
    d.offer(&cmd("b", k - 2, [0.1; 4]));
    d.finish_tick().unwrap();
    assert_eq!(state_of_b(&d), Some(r4_bus::controller_state::LOST));
}

/// Issue 27, defect 3 (in part): a tick whose only Command(k) was rejected (NaN) takes the
/// fallback (repeat, then the hold, with its own reason), counted as rejected, not as a missed
/// deadline. A lockstep driver still waits on after the rejection (a valid command for the
/// tick may follow, and when it comes must not decide the trace): the stall of defect 3 stays.
#[test]
fn a_rejected_command_is_an_answer_counted_as_such_and_leads_to_the_hold_for_its_reason() {
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = SimPlant::new(sc.plant_params(&robot)).unwrap();
    let o = driver_options(&robot, &sc, r4_bus::driver_mode::LOCKSTEP, 7);
    let n = o.settings.missed_ticks_to_hold;
    let mut d = DriverCore::new(plant, o, vec![]);
    let ctl = Name::new("ctl").unwrap();
    assert!(d.register(ctl));
    assert!(d.activate_at_start(ctl));
    for k in 0..10 {
        d.begin_tick();
        d.offer(&cmd("ctl", k, [0.5; 4]));
        assert!(d.has_needed());
        d.finish_tick().unwrap();
    }
    let mut ticks = 0;
    while !d.is_holding() {
        let k = d.begin_tick().tick;
        assert!(!d.has_needed(), "nothing came yet: wait");
        assert_eq!(d.offer(&cmd("ctl", k, [f64::NAN; 4])), Offer::NotFinite);
        // Issue 27, defect 3: a lockstep driver waited its whole timeout for a command it had
        // already received and rejected. The first command for a tick is the controller's
        // answer, valid or not; one after it for the same tick is a duplicate, not applied.
        assert!(d.has_needed(), "a rejected command is an answer");
        assert_eq!(d.offer(&cmd("ctl", k, [0.5; 4])), Offer::Duplicate);
        d.finish_tick().unwrap();
        ticks += 1;
        assert!(ticks <= n);
    }
    let st = d.status();
    assert_eq!(st.fallback, fallback::REJECTED_COMMANDS);
    assert_eq!(st.missed_ticks, 0, "a rejection is not a missed deadline");
    assert_eq!(
        st.rejected_commands,
        2 * n,
        "each NaN and the duplicate after it"
    );
    assert_eq!(
        st.controllers[0].last_reject,
        r4_bus::reject_reason::DUPLICATE
    );
    assert_eq!(
        st.controllers[0].rejected,
        2 * n,
        "the NaN rejections are counted"
    );
    // a stale rejected command is no answer for this tick
    let k = d.begin_tick().tick;
    d.offer(&cmd("ctl", k - 1, [f64::NAN; 4]));
    assert!(!d.has_needed());
}

/// Issue 27, defect 2: a swap forced out of the hold is watched by the guard like any other
/// (`r4 swap --help` promises it): a controller that sends the torque limit on one joint is
/// rolled back to the hold, at once for its torque step, and the record and the status say so.
#[test]
fn a_swap_forced_out_of_the_hold_is_guarded_and_rolled_back_to_the_hold() {
    let mut d = driver();
    d.activate_at_start(Name::new("good").unwrap());
    let (mut k, mut bad_ticks) = (0, 0);
    let mut step = |d: &mut DriverCore<SimPlant>, good: bool| {
        d.begin_tick();
        if good {
            d.offer(&cmd("good", k, [0.0; 4]));
        }
        d.offer(&cmd("huge", k, [1e12, 0.0, 0.0, 0.0]));
        d.finish_tick().unwrap();
        k += 1;
    };
    for _ in 0..30 {
        step(&mut d, true);
    }
    for _ in 0..10 {
        step(&mut d, false); // the active controller stalls: the hold
    }
    assert_eq!(d.status().fallback, fallback::MISSED_DEADLINES);
    let at = d
        .request_swap(&Name::new("huge").unwrap(), Some(0), true)
        .expect("a forced swap out of the hold is taken");
    while d.tick() <= at + 5 {
        step(&mut d, false);
        if d.active_name() == Name::new("huge").unwrap() {
            bad_ticks += 1;
        }
    }
    let s = d.status();
    assert!(d.active_name().is_none(), "huge is still active");
    assert_eq!(
        s.fallback,
        fallback::ROLLED_BACK,
        "{}",
        fallback::label(s.fallback)
    );
    assert!(bad_ticks <= 1, "huge drove the robot {bad_ticks} ticks");
    let r = d.last_swap_record().expect("the swap is recorded");
    assert_eq!(r.outcome, r4_bus::swap_outcome::ROLLED_BACK);
    assert_eq!(r.reason, r4_bus::swap_reason::TORQUE_RATE);
    assert!(r.from.is_none() && r.rollback_tick == at + 1, "{r:?}");
}

/// The same with the default blend, a torque within the limit (so the blend spreads it) and
/// the robot's reference: the plate drives away from it and the guard's tracking error rolls
/// the forced switch back to the hold, long before the plate leaves its workspace (no fault).
#[test]
fn a_swap_forced_out_of_the_hold_is_rolled_back_on_its_tracking_error() {
    // The guard's own bound, 20 mm, before the safety supervisor's (its limits opened here).
    let mut d = driver_with_safety(no_safety_limits);
    d.activate_at_start(Name::new("good").unwrap());
    let (mut k, mut x0) = (0, None);
    let mut step = |d: &mut DriverCore<SimPlant>, good: bool| {
        let s = d.begin_tick();
        // the reference, tick by tick: where the robot started
        let x0 = *x0.get_or_insert(s.x);
        d.offer_reference(&r4_bus::Reference {
            tick: k,
            x_d: x0,
            ..Default::default()
        });
        if good {
            d.offer(&cmd("good", k, [0.0; 4]));
        }
        d.offer(&cmd("open-loop", k, [100.0, 0.0, 0.0, 0.0]));
        d.finish_tick().unwrap();
        k += 1;
    };
    for _ in 0..30 {
        step(&mut d, true);
    }
    for _ in 0..10 {
        step(&mut d, false);
    }
    let at = d
        .request_swap(&Name::new("open-loop").unwrap(), None, true)
        .expect("a forced swap out of the hold is taken");
    while d.tick() <= at + 2000 && d.last_swap_record().is_none_or(|r| r.rollback_tick == 0) {
        step(&mut d, false);
    }
    let r = d.last_swap_record().unwrap();
    assert_eq!(r.outcome, r4_bus::swap_outcome::ROLLED_BACK, "{r:?}");
    assert_eq!(r.reason, r4_bus::swap_reason::TRACKING_ERROR, "{r:?}");
    for _ in 0..200 {
        step(&mut d, false);
    }
    let s = d.status();
    assert_eq!(s.fallback, fallback::ROLLED_BACK);
    assert!(d.active_name().is_none());
    // and no tick faulted (`finish_tick` would have failed): the plate stayed in its workspace
}

/// CI, real time on a loaded machine: a standby adaptive law whose generator lagged computed
/// its commands on held references (REFERENCE_HELD), far from the moving robot, and the gate
/// refused it as "saturated in standby". Such a command followed no reference the driver can
/// compare with: the gate judges neither its torque nor its saturation, as the supervisor does
/// not judge its tracking; the same torques on real references are refused.
#[test]
fn the_shadow_gate_does_not_judge_standby_commands_computed_on_held_references() {
    let run = |flags: u64| {
        let mut d = driver();
        d.activate_at_start(Name::new("a").unwrap());
        for k in 0..1500 {
            d.begin_tick();
            d.offer(&cmd("a", k, [0.0; 4]));
            let b = if k >= 1400 {
                Command {
                    flags,
                    ..cmd("b", k, [200.0, -200.0, 0.0, 0.0])
                }
            } else {
                cmd("b", k, [0.0; 4])
            };
            d.offer(&b);
            d.finish_tick().unwrap();
        }
        d.request_swap(&Name::new("b").unwrap(), None, false)
    };
    let held = run(r4_bus::command_flags::REFERENCE_HELD);
    assert!(held.is_ok(), "{held:?}");
    let real = run(0).unwrap_err();
    assert!(real.to_string().contains("saturated in standby"), "{real}");
}
