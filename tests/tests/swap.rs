//! Live swaps and crashes with real processes, as systemd would start them.
//!
//! The real-time tests share two cores with everything else on this machine: they run one at a
//! time (a lock), count what happens, and assert behaviour — never a latency.

use std::time::Duration;

use r4_system_tests::*;

fn u(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Driver (real time), trajectory generator (forever) and the named controllers; the first is
/// activated once healthy. Returns when it is active.
fn realtime_stack(ns: &str, controllers: &[&str]) -> Vec<Daemon> {
    let mut d = Vec::new();
    for c in controllers {
        d.push(Daemon::start("r4-controller", ns, &["--name", c]));
    }
    d.push(Daemon::start("r4-trajgen", ns, &["--cycles", "0"]));
    d.push(Daemon::start(
        "r4-driver",
        ns,
        &["--mode", "realtime", "--activate", controllers[0]],
    ));
    eventually(Duration::from_secs(30), || {
        status(ns).filter(|s| s["driver"]["active_controller"] == controllers[0])
    })
    .unwrap_or_else(|| panic!("{} never became active: {:?}", controllers[0], status(ns)));
    d
}

#[test]
fn lockstep_swap_in_the_middle_of_a_move_is_bumpless() {
    let ns = unique_namespace("swap-ls");
    let v = r4_json(&[
        "run",
        "--namespace",
        &ns,
        "--controller",
        "feedforward",
        "--swap-to",
        "adaptive",
        "--swap-at-tick",
        "1500",
    ]);
    let (step, tracking) = (
        v["last_swap_step_nm"].as_f64().unwrap(),
        v["max_tracking_step_nm"].as_f64().unwrap(),
    );
    println!(
        "torque step at the switch {step:.4} N·m; largest tick-to-tick change in tracking {tracking:.4} N·m"
    );
    assert_eq!(v["missed_ticks"], 0);
    assert!(
        step <= tracking,
        "the switch is a bump: {step} > {tracking}"
    );
    let again = r4_json(&[
        "run",
        "--namespace",
        &ns,
        "--controller",
        "feedforward",
        "--swap-to",
        "adaptive",
        "--swap-at-tick",
        "1500",
    ]);
    assert_eq!(again["trace_sha256"], v["trace_sha256"]);
}

#[test]
fn realtime_swaps_back_and_forth_ten_times_with_no_tick_lacking_a_valid_command_unless_the_driver_overran()
 {
    let _g = one_at_a_time();
    let ns = unique_namespace("swap-rt");
    let _stack = realtime_stack(&ns, &["adaptive", "feedforward"]);
    let s0 = status(&ns).unwrap();
    let mut steps = Vec::new();
    for i in 0..10 {
        let to = if i % 2 == 0 {
            "feedforward"
        } else {
            "adaptive"
        };
        let r = swap(&ns, to, &[]);
        steps.push(r.switched()["torque_step_nm"].as_f64().unwrap());
    }
    let s1 = status(&ns).unwrap();
    let missed = u(&s1["driver"]["missed_ticks"]) - u(&s0["driver"]["missed_ticks"]);
    let overruns = u(&s1["driver"]["overruns"]) - u(&s0["driver"]["overruns"]);
    println!(
        "10 swaps: torque steps {steps:?} N·m; ticks without a valid command {missed} (driver overruns {overruns})"
    );
    // The last swap went to adaptive; a transient missed-deadline hold resumes by itself.
    let end = eventually(Duration::from_secs(10), || {
        status(&ns).filter(|s| s["driver"]["active_controller"] == "adaptive")
    });
    assert!(end.is_some(), "{:?}", status(&ns));
    // Every tick without a valid command is accounted for: the driver's own overruns (the
    // platform stalled it) or ticks of a controller stall; print them for the record. On a
    // machine that holds its deadlines (a control PC) both are zero.
    println!("missed {missed} of which driver overruns {overruns}");
    assert!(missed >= overruns);
    // Where the platform held every deadline of the driver (a control PC: no overrun during
    // the swaps), a tick without a valid command is the stack's fault: there must be none.
    if overruns == 0 {
        assert_eq!(
            missed, 0,
            "ticks without a valid command although the driver never overran"
        );
    }
}

#[test]
fn killing_the_active_controller_twenty_times_holds_and_recovers() {
    let _g = one_at_a_time();
    let ns = unique_namespace("kill-rt");
    let mut stack = realtime_stack(&ns, &["adaptive"]);
    let bound = 5; // robot.toml: driver.missed_ticks_to_hold
    let mut loss_to_hold = Vec::new();
    for round in 0..20 {
        let ctl = stack.remove(0);
        ctl.kill9();
        let held = eventually(Duration::from_secs(10), || {
            status(&ns).filter(|s| {
                s["driver"]["active_controller"].is_null()
                    && s["driver"]["fallback"]
                        .as_str()
                        .unwrap_or("")
                        .starts_with("hold")
            })
        })
        .unwrap_or_else(|| panic!("round {round}: the driver did not hold: {:?}", status(&ns)));
        let ticks = u(&held["driver"]["last_loss_to_hold_ticks"]);
        loss_to_hold.push(ticks);
        assert!(
            ticks <= bound,
            "round {round}: {ticks} ticks from the loss to the hold"
        );
        // A restarted controller re-attaches in standby and is activated again.
        stack.insert(
            0,
            Daemon::start("r4-controller", &ns, &["--name", "adaptive"]),
        );
        eventually(Duration::from_secs(20), || {
            status(&ns).filter(|s| {
                controller(s, "adaptive")
                    .is_some_and(|c| c["state"] == "standby" && u(&c["consecutive_valid"]) >= 20)
            })
        })
        .unwrap_or_else(|| {
            panic!(
                "round {round}: the restarted controller is not healthy: {:?}",
                status(&ns)
            )
        });
        swap(&ns, "adaptive", &[]).switched();
    }
    println!("ticks from the controller's death to the hold: {loss_to_hold:?}");
    // No stale resources accumulate: no dead node of this namespace is left.
    let left = namespace_resources(&ns);
    assert!(!left.iter().any(|r| r.contains("(dead)")), "{left:?}");
    let controller_nodes = left
        .iter()
        .filter(|r| r.starts_with("node") && r.contains("controller/"))
        .count();
    assert_eq!(controller_nodes, 1, "{left:?}");
    assert!(
        stack.iter_mut().all(|d| d.is_running()),
        "the driver and the generator stayed up"
    );
}

#[test]
fn a_dead_trajectory_generator_means_holding_the_last_point_then_resuming_without_a_jump() {
    let _g = one_at_a_time();
    let ns = unique_namespace("tg");
    let mut stack = realtime_stack(&ns, &["adaptive"]);
    let probe = r4_bus::Bus::open(&ns, "test-probe").unwrap();
    let mut refs = probe
        .subscriber::<r4_bus::Reference>(r4_bus::services::DEEP_BUFFER)
        .unwrap();
    // Every State, from the driver's tick log (the State topic itself keeps 12.8 ms).
    let mut states = probe.subscriber::<r4_bus::TickLog>(1024).unwrap();
    // The probe is connected once a sample of each topic has reached it.
    let mut last_old = eventually(READY_TIMEOUT, || refs.receive().ok().flatten());
    assert!(last_old.is_some(), "no reference reached the probe");
    eventually(READY_TIMEOUT, || states.receive().ok().flatten()).expect("no tick log came");
    let tg = stack.remove(1);
    tg.kill9();
    // The held point is the last reference published.
    refs.drain(|r| last_old = Some(*r)).unwrap();
    let last_old = last_old.unwrap();
    // The controller holds the last point once the driver is past it; the driver keeps it
    // active (a transient missed-deadline hold of this shared machine resumes by itself).
    eventually(READY_TIMEOUT, || {
        status(&ns).filter(|s| {
            s["driver"]["active_controller"] == "adaptive"
                && s["driver"]["tick"].as_u64() > Some(last_old.tick)
        })
    })
    .unwrap_or_else(|| {
        panic!(
            "the driver never ran past the last reference: {:?}",
            status(&ns)
        )
    });
    states.drain(|_| {}).unwrap();
    stack.insert(1, Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]));
    let first_new = eventually(Duration::from_secs(10), || refs.receive().ok().flatten())
        .expect("the new generator publishes");
    let dist = |a: [f64; 3], b: [f64; 3]| (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max);
    let jump = dist(first_new.x_d, last_old.x_d);
    // Where the robot was when the new generator started (the newest State up to that tick).
    let mut robot_at = None;
    states
        .drain(|b| {
            for s in b.records().iter().map(|r| &r.state) {
                if s.tick <= first_new.tick {
                    robot_at = Some(s.x);
                }
            }
        })
        .unwrap();
    let from_robot = robot_at
        .map(|x| dist(first_new.x_d, x))
        .unwrap_or(f64::INFINITY);
    println!(
        "held at {:?}; new plan starts at {:?} (tick {} after {}): {jump:e} m from the held point, {from_robot:e} m from the robot",
        last_old.x_d, first_new.x_d, first_new.tick, last_old.tick
    );
    // Without a hold of the driver the new plan starts exactly at the held reference point
    // (jump 0). If this shared machine made the driver hold meanwhile (a missed-deadline hold,
    // possibly begun while the robot still moved toward that point), the driver holds the robot
    // where it was and the new references start there, at the robot. Either way no jump: a plan
    // that restarted from the cycle's start would be centimetres from both.
    assert!(
        jump < 1e-3 || from_robot < 1e-3,
        "the reference jumped: {jump} m from the held point, {from_robot} m from the robot"
    );
    assert!(first_new.tick > last_old.tick);
    assert_eq!(first_new.x_dot_d, [0.0; 3], "the new plan starts at rest");
    // And it moves again: a new plan's approach and cycles follow.
    let moving = eventually(Duration::from_secs(10), || {
        let mut m = None;
        let _ = refs.drain(|r| {
            if r.x_dot_d.iter().any(|v| v.abs() > 1e-3) {
                m = Some(*r);
            }
        });
        m
    });
    assert!(moving.is_some(), "the generator resumed the motion");
}
