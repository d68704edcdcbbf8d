//! The stack's behaviour with real processes: layouts, real time, bad commands.

use std::process::{Command, Stdio};
use std::time::Duration;

use r4_system_tests::*;

#[test]
fn a_process_with_another_sample_layout_is_refused_and_the_stack_is_undisturbed() {
    let ns = unique_namespace("layout");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--no-rt", "--activate", "adaptive"],
    );
    let before = eventually(Duration::from_secs(20), || {
        status(&ns).filter(|s| s["driver"]["tick"].as_u64() > Some(1000))
    })
    .expect("stack runs");
    let out = Command::new(bin("r4-test-peer"))
        .args(["--namespace", &ns, "wrong-layout"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(3),
        "an old State layout must be refused: {text}"
    );
    assert!(
        text.contains("IncompatibleTypes") || text.contains("Incompatible"),
        "the refusal says why: {text}"
    );
    // The running stack goes on: ticks advance, same driver.
    let after = eventually(Duration::from_secs(10), || {
        status(&ns).filter(|s| {
            s["driver"]["tick"].as_u64() > Some(before["driver"]["tick"].as_u64().unwrap() + 1000)
        })
    })
    .expect("the stack keeps running");
    assert_eq!(after["driver"]["mode"], "realtime");
}

#[test]
fn a_daemon_with_a_bad_configuration_says_which_and_exits_non_zero() {
    let ns = unique_namespace("msg");
    let out = Command::new(bin("r4-driver"))
        .args(["--namespace", &ns, "--scenario", "no-such-scenario"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no scenarios named `no-such-scenario`"),
        "{err}"
    );
}

/// `r4 run --mode realtime` of one cycle in namespace `ns`, with `extra` arguments.
fn one_real_time_cycle(ns: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "run",
        "--mode",
        "realtime",
        "--namespace",
        ns,
        "--cycles",
        "1",
    ];
    args.extend(extra);
    r4_json(&args)
}

#[test]
fn realtime_mode_runs_counts_and_stops() {
    let ns = unique_namespace("rt");
    let v = one_real_time_cycle(&ns, &[]);
    assert_eq!(v["mode"], "realtime");
    // the plan's 4001 ticks, the generator's window (1000) and 0.25 s for the activation
    assert_eq!(v["ticks"], 4001 + 1000 + 2500);
    for k in ["missed_ticks", "rejected_commands", "overruns"] {
        assert!(v[k].is_u64(), "{k}: {v}");
    }
    for k in ["p50", "p99", "p999", "max"] {
        assert!(
            v["jitter_ns"][k].is_u64() && v["latency_ns"][k].is_u64(),
            "{k}: {v}"
        );
    }
    // Behaviour only: latencies are reported, never asserted (this machine is shared).
    assert!(v["jitter_ns"]["max"].as_u64().unwrap() >= v["jitter_ns"]["p50"].as_u64().unwrap());
    let left = eventually(Duration::from_secs(5), || {
        namespace_resources(&ns).is_empty().then_some(())
    });
    assert!(left.is_some(), "{:?}", namespace_resources(&ns));
}

#[test]
fn bad_commands_are_rejected_or_saturated_counted_and_never_applied_raw() {
    // The peer is the active controller of a lockstep driver: each tick it sends one bad
    // command (NaN, ±inf, a stale tick, a future tick, or ±1e6 N·m) and then a valid one.
    // The safety supervisor's limits opened: it would stop the flood of saturated torques
    // (what this test counts) within a few dozen ticks.
    let ns = unique_namespace("bad");
    let config = config_copy("bad-commands");
    without_safety_limits(&config);
    let dir = config.path.display().to_string();
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &[
            "--mode",
            "lockstep",
            "--activate",
            "intruder",
            "--ticks",
            "100000",
            "--config-dir",
            &dir,
        ],
    );
    let out = Command::new(bin("r4-test-peer"))
        .args([
            "--namespace",
            &ns,
            "bad-active",
            "intruder",
            "--ticks",
            "500",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["bad_sent"], 500, "{v}");
    assert_eq!(
        v["nonfinite_applied"], 0,
        "a NaN or inf reached the motors: {v}"
    );
    assert!(
        v["max_abs_applied"].as_f64().unwrap() <= 127.0,
        "beyond the torque limit: {v}"
    );
    // 100 over-limit commands were applied saturated (the last one's effect is after the end).
    assert!(v["saturated_applied"].as_u64().unwrap() >= 99, "{v}");
    assert!(
        v["saturated"].as_u64().unwrap() >= 99,
        "saturations counted: {v}"
    );
    // NaN, inf, stale and future: 400 rejections, plus the valid command that came after each
    // over-limit one for the same tick (a duplicate).
    assert!(
        v["rejected"].as_u64().unwrap() >= 400,
        "rejections counted: {v}"
    );
    assert_eq!(v["missed"], 0, "every tick still had a valid command: {v}");
}

#[test]
fn a_controller_that_starts_after_the_driver_and_the_generator_still_gets_every_reference() {
    // Start order must not matter in lockstep: here the driver publishes State(0) and the
    // generator its whole look-ahead window before the controller exists. Both stay waiting at
    // tick 0, so the late subscriber gets State(0) and the references only from the services'
    // histories — which the publishers hand out only when they update their connections.
    let ns = unique_namespace("late");
    let ticks = 3000;
    let probe = r4_bus::Bus::open(&ns, "test-probe").unwrap();
    let mut statuses = probe.subscriber::<r4_bus::DriverStatus>(32).unwrap();
    // An early subscriber tells when the generator has published its whole window (r4-trajgen's
    // default, 1000 ticks ahead of State(0)).
    let mut early = probe
        .subscriber::<r4_bus::Reference>(r4_bus::services::DEEP_BUFFER)
        .unwrap();
    let _tg = Daemon::start("r4-trajgen", &ns, &[]);
    let mut drv = Daemon::start(
        "r4-driver",
        &ns,
        &[
            "--mode",
            "lockstep",
            "--activate",
            "feedforward",
            "--ticks",
            &ticks.to_string(),
        ],
    );
    // A subscriber of our own that comes after the generator published its window: it sees
    // the references although the driver is stuck at tick 0 (no State since).
    eventually(Duration::from_secs(20), || {
        status(&ns).filter(|s| s["driver"]["tick"] == 0)
    })
    .expect("the driver waits at tick 0");
    let mut published = 0;
    eventually(READY_TIMEOUT, || {
        published += early.drain(|_| {}).unwrap();
        (published >= 1000).then_some(())
    })
    .unwrap_or_else(|| panic!("the generator published {published} references, not its window"));
    let mut refs = probe
        .subscriber::<r4_bus::Reference>(r4_bus::services::DEEP_BUFFER)
        .unwrap();
    let mut got = Vec::new();
    eventually(Duration::from_secs(10), || {
        refs.drain(|r| got.push(r.tick)).unwrap();
        (got.len() > 100).then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "a late subscriber got {} references while the driver waits at tick 0",
            got.len()
        )
    });
    assert_eq!(got[0], 0, "the history starts at Reference(0)");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "feedforward"]);
    // Read the driver's statuses while it runs (its samples go with it when it exits).
    let mut last = None;
    let exit = eventually(Duration::from_secs(120), || {
        statuses.drain(|s| last = Some(*s)).unwrap();
        drv.child.try_wait()
    })
    .expect("the driver finishes its ticks");
    assert!(exit.success(), "{exit}");
    let last = last.expect("the driver published its status");
    assert_eq!(last.tick, ticks);
    assert_eq!(last.missed_ticks, 0);
    let ff = last.controllers[..last.n_controllers as usize]
        .iter()
        .find(|c| c.name.to_string() == "feedforward")
        .expect("feedforward known");
    assert_eq!(
        ff.state,
        r4_bus::controller_state::ACTIVE,
        "the driver never gave up on the late controller"
    );
}

/// (who, system allocations, iterations, pool blocks, iceoryx2 loans) from each daemon's
/// "after warm-up" log line: "… after warm-up: A system allocations in I iterations, P pool
/// blocks, L iceoryx2 loans …".
fn audit_lines(stderr: &str) -> Vec<(String, u64, u64, u64, u64)> {
    stderr
        .lines()
        .filter_map(|l| {
            let at = l.find("after warm-up: ")?;
            let words: Vec<&str> = l[at + "after warm-up: ".len()..]
                .split_whitespace()
                .collect();
            let n = |i: usize| {
                words[i]
                    .trim_end_matches(',')
                    .parse::<u64>()
                    .unwrap_or_else(|_| panic!("not a count: {l}"))
            };
            let what = if l.contains("generator loop") {
                "r4-trajgen"
            } else {
                "control loop"
            };
            Some((what.to_string(), n(0), n(4), n(6), n(9)))
        })
        .collect()
}

#[test]
fn the_daemons_loops_allocate_nothing_of_their_own() {
    // Every daemon on the 10 kHz path runs under a counting allocator, serves its loop's small
    // allocations from a block pool set aside at start-up, and logs its loop's heap use after a
    // warm-up. iceoryx2 0.10 allocates one small block per loaned sample (see r4-bus's
    // no_allocation test): those must all come from the pool, and nothing may reach the system
    // allocator. A connection change (a peer stopping at the end of the run) may cost iceoryx2
    // one more allocation: allowed once.
    let ns = unique_namespace("alloc");
    let out = Command::new(bin("r4"))
        .args([
            "run",
            "--namespace",
            &ns,
            "--json",
            "--controller",
            "adaptive",
            "--cycles",
            "20",
        ])
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let audits = audit_lines(&err);
    println!("(who, system allocations, iterations, pool blocks, iceoryx2 loans): {audits:?}");
    // The driver, the controller and the generator each report.
    assert_eq!(audits.len(), 3, "{err}");
    for (what, system, iterations, pool, loans) in &audits {
        assert!(
            *iterations > 100,
            "{what}: only {iterations} iterations audited"
        );
        assert!(*loans > 0, "{what}: sent nothing while audited?");
        assert!(
            *system <= 1,
            "{what}: {system} system allocations in {iterations} iterations"
        );
        assert!(
            *pool >= *loans,
            "{what}: {pool} pool blocks for {loans} loans: the loans' blocks did not come from the pool"
        );
        assert!(
            *pool <= loans + 1,
            "{what}: {pool} pool blocks for {loans} loans: something else allocates per iteration"
        );
    }
    let control: Vec<_> = audits.iter().filter(|a| a.0 == "control loop").collect();
    assert!(
        control.iter().all(|a| a.2 > 5000),
        "the driver and the controller audited most of the run: {control:?}"
    );
}

/// A real-time run ends after its plan: the generator starts the plan only once the controller
/// is active, after the references it had published ahead, and `r4 run` gives the driver that
/// much more time. At 1 kHz the generator's window alone (1000 ticks) is a second, most of a
/// one-cycle plan: before, only the first move's start was tracked. A hold restarts the plan
/// a window later, which a fixed-length run cannot absorb (CI's loaded machine missed 108 to
/// 165 ticks a run, five in a row being a hold): this test is about the run's length, so its
/// driver holds only after 250 missed ticks in a row (a quarter of a second), and the run is
/// tried up to three times for one whose every move ran.
#[test]
fn a_real_time_run_tracks_every_move_of_its_plan() {
    let cfg = config_copy("rtplan");
    at_one_khz(&cfg);
    edit_config(
        &cfg,
        "robot.toml",
        "missed_ticks_to_hold = 5\n",
        "missed_ticks_to_hold = 250\n",
    );
    let c = cfg.path.display().to_string();
    let all = serde_json::json!([[0, 1], [0, 2], [0, 3], [0, 4]]);
    let mut runs = Vec::new();
    for _ in 0..3 {
        let v = one_real_time_cycle(&unique_namespace("rtplan"), &["--config-dir", &c]);
        let moves: Vec<serde_json::Value> = v["moves"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| serde_json::json!([m["cycle"], m["move_index"]]))
            .collect();
        if serde_json::Value::from(moves.clone()) == all {
            return;
        }
        runs.push(format!("moves {moves:?}, missed {}", v["missed_ticks"]));
    }
    panic!("no run tracked its plan's four moves: {runs:?}");
}

/// Issue 27: a real-time run has a fixed length and each hold pushes its plan back, so its
/// RMSE may cover part of the plan only ("ticks 11501 (2453 tracked)"), looking better than
/// lockstep. The run reports `plan_ticks` beside `tracked_ticks`, and `--strict` fails it.
#[test]
fn a_real_time_run_cut_short_by_a_hold_says_so_and_fails_with_strict() {
    let _g = one_at_a_time();
    let cfg = config_copy("rtcut");
    at_one_khz(&cfg);
    let c = cfg.path.display().to_string();
    let ns = unique_namespace("rtcut");
    let run = std::process::Command::new(bin("r4"))
        .args([
            "run",
            "--mode",
            "realtime",
            "--namespace",
            &ns,
            "--cycles",
            "10",
        ])
        .args(["--config-dir", &c, "--strict", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start r4 run");
    let moving = eventually(Duration::from_secs(60), || {
        let s = status(&ns)?;
        (s["driver"]["active_controller"] == "adaptive" && s["driver"]["tick"].as_u64()? > 1500)
            .then_some(())
    });
    assert!(
        moving.is_some(),
        "adaptive never active and moving: {:?}",
        status(&ns)
    );
    let pid = run_controller_pid(&ns);
    // Stopped until the driver holds, then for longer than the run's slack (the generator's
    // window and 0.25 s): the resumed plan cannot end within the run.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let held = eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| s["driver"]["active_controller"].is_null())
    });
    wait_ticks(&ns, 1500);
    unsafe { libc::kill(pid, libc::SIGCONT) };
    assert!(held.is_some(), "the driver never held: {:?}", status(&ns));
    let out = run.wait_with_output().expect("r4 run");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no JSON ({e}): {}", String::from_utf8_lossy(&out.stderr)));
    println!("{}", v["error"]);
    assert!(!out.status.success(), "--strict: {v}");
    assert_eq!(
        v["plan_ticks"], 4000,
        "ten cycles of four 0.1 s moves at 1 kHz: {v}"
    );
    assert_eq!(v["plan_cut_short"], true, "{v}");
    assert!(v["tracked_ticks"].as_u64() < Some(4000), "{v}");
    let error = v["error"].as_str().unwrap_or_default();
    assert!(
        error.contains("the plan was cut short") && error.contains("--strict"),
        "{v}"
    );
}
