//! Swaps that check themselves, in the stack: the shadow gate and the guard of a lockstep run
//! decide what the in-process simulation decides (same swap records, same trace), twice alike;
//! in real time `r4 swap` is refused by the gate with its figures, a good candidate passes it
//! and is kept, the bad one forced in is rolled back by the guard, and `r4 status` says so.

use std::process::Command;
use std::time::Duration;

use r4_system_tests::*;
use serde_json::Value;

/// The shipped config plus `ff-x20`: the feedforward law with every gain ×20 (K_p, K_i, K_d and
/// both feedforward masses), a deliberately bad instance.
fn config_with_bad_instance() -> TempDir {
    let dir = config_copy("swapcheck");
    let ff = std::fs::read_to_string(dir.join("controllers/feedforward.toml")).unwrap();
    let mut bad = ff.clone();
    for (from, to) in [
        ("kp = 8000.0 ", "kp = 160000.0 "),
        ("ki = 600.0 ", "ki = 12000.0 "),
        ("kd = 40.0 ", "kd = 800.0 "),
        ("k_ffc = 0.825 ", "k_ffc = 16.5 "),
        ("k_ffj = 0.012 ", "k_ffj = 0.24 "),
    ] {
        assert!(
            bad.contains(from),
            "feedforward.toml changed ({from}): update this test"
        );
        bad = bad.replace(from, to);
    }
    std::fs::write(dir.join("controllers/ff-x20.toml"), bad).unwrap();
    dir
}

/// [`config_with_bad_instance`] at 1 kHz with a 900 µs command budget: three controllers that
/// compute every tick, the generator and the driver share two cores here with whatever else
/// runs, and at 10 kHz the driver would spend the test in its missed-deadline hold (out of
/// which no swap is compared). The gate and the guard count ticks; what is tested does not
/// depend on the period.
fn one_khz_config_with_bad_instance() -> TempDir {
    let dir = config_with_bad_instance();
    at_one_khz(&dir);
    dir
}

fn lockstep_and_sim(dir: &TempDir, to: &str, force: bool) -> (Value, Value) {
    let cfg = dir.path.display().to_string();
    let mut args = vec![
        "--config-dir",
        &cfg,
        "--scenario",
        "paper-20g-200g",
        "--controller",
        "adaptive",
        "--swap-to",
        to,
        "--swap-at-tick",
        "3000",
    ];
    if force {
        args.push("--force-swap");
    }
    let sim = r4_json(&[&["sim"][..], &args].concat());
    let ns = unique_namespace("swapcheck");
    let stack = r4_json(
        &[
            &["run", "--mode", "lockstep", "--namespace", &ns][..],
            &args,
        ]
        .concat(),
    );
    (stack, sim)
}

#[test]
fn in_lockstep_the_gate_and_the_guard_decide_as_in_one_process_and_alike_every_run() {
    let dir = config_with_bad_instance();
    for (to, force, outcome) in [
        ("feedforward", false, "switched"),
        ("ff-x20", false, "refused"),
        ("ff-x20", true, "rolled_back"),
    ] {
        let (stack, sim) = lockstep_and_sim(&dir, to, force);
        let swaps = &stack["swaps"];
        assert_eq!(
            swaps, &sim["swaps"],
            "{to} (force {force}): stack vs one process"
        );
        assert_eq!(
            stack["trace_sha256"], sim["trace_sha256"],
            "{to} (force {force})"
        );
        assert_eq!(swaps[0]["outcome"], outcome, "{swaps}");
        assert_eq!(stack["missed_ticks"], 0, "{stack}");
        match outcome {
            "switched" => {
                let d = swaps[0]["shadow_max_diff_nm"].as_f64().unwrap();
                assert!(d > 0.0 && d < 30.0, "{swaps}");
                assert_eq!(swaps[0]["shadow_ticks"], 1000, "{swaps}");
            }
            "refused" => {
                let why = swaps[0]["reason"].as_str().unwrap();
                assert!(why.contains("ff-x20 saturated in standby"), "{why}");
                assert!(swaps[0]["shadow_max_diff_nm"].as_f64().unwrap() > 30.0);
                assert_eq!(stack["swaps_refused"], 1);
            }
            _ => {
                let back = swaps[0]["rollback_tick"].as_u64().unwrap();
                assert!(back > 3000 && back <= 5000, "{swaps}");
                assert_eq!(stack["rollbacks"], 1);
                assert!(stack["max_error_m"].as_f64().unwrap() < 0.030, "{stack}");
                // and again: the same tick
                let (again, _) = lockstep_and_sim(&dir, to, force);
                assert_eq!(again["swaps"], stack["swaps"]);
                assert_eq!(again["trace_sha256"], stack["trace_sha256"]);
            }
        }
    }
}

// One real-time stack at a time in this test binary (`one_at_a_time`): two would share CPU 1
// at the driver's priority and CPU 0 at the controllers'.

/// The shipped robot.toml's gate and guard windows, ticks.
const GATE_WINDOW: u64 = 1000;
const GUARD_WINDOW: u64 = 2000;
/// The generator publishes this far ahead (r4-trajgen's default): after a hold its new plan
/// starts this many ticks later.
const PLAN_AHEAD: u64 = 1000;

/// A real-time stack at 1 kHz: the three controllers at SCHED_FIFO 70 on CPU 0 (the driver
/// takes 80 on CPU 1), as a deployment runs the critical path, the generator repeating its
/// cycles. This machine has two cores and is shared with builds: at normal priority the active
/// controller is stalled past its deadline many times a second, each hold makes the generator
/// start its plan a window later, and the robot would hardly move (at rest, even ff-x20 does
/// no harm: the gate could not tell it from the others).
struct RtStack {
    ns: String,
    driver: Daemon,
    _others: Vec<Daemon>,
    _dir: TempDir,
}

impl RtStack {
    fn start(tag: &str, driver_args: &[&str]) -> RtStack {
        let dir = one_khz_config_with_bad_instance();
        let robot = std::fs::read_to_string(dir.join("robot.toml")).unwrap();
        for w in [GATE_WINDOW, GUARD_WINDOW] {
            let line = format!("window_ticks = {w} ");
            assert!(
                robot.contains(&line),
                "robot.toml changed ({line}): update this test"
            );
        }
        let cfg = dir.path.display().to_string();
        let common = ["--config-dir", cfg.as_str()];
        let ns = unique_namespace(tag);
        let mut others: Vec<Daemon> = ["adaptive", "feedforward", "ff-x20"]
            .iter()
            .map(|name| {
                let args = ["--name", name, "--rt-priority", "70", "--cpu", "0"];
                Daemon::start("r4-controller", &ns, &[&args[..], &common].concat())
            })
            .collect();
        let tg_args = [&["--cycles", "0"][..], &common].concat();
        others.push(Daemon::start("r4-trajgen", &ns, &tg_args));
        let args = [&["--mode", "realtime"][..], driver_args, &common].concat();
        let driver = Daemon::start("r4-driver", &ns, &args);
        RtStack {
            ns,
            driver,
            _others: others,
            _dir: dir,
        }
    }
}

fn tick_of(s: &Value) -> u64 {
    s["driver"]["tick"].as_u64().unwrap_or(0)
}

/// Waits until `name` has been the active controller, not held, for `ticks` ticks since the
/// last switch (a hold ends with one: the resume), and returns that status. Counted in the
/// driver's ticks, not in time: a slow machine only makes it wait longer.
fn active_for(ns: &str, name: &str, ticks: u64) -> Value {
    eventually(Duration::from_secs(120), || {
        status(ns).filter(|s| {
            let d = &s["driver"];
            d["active_controller"] == name
                && d["fallback"] == "none"
                && tick_of(s) >= d["last_swap"]["tick"].as_u64().unwrap_or(0) + ticks
        })
    })
    .unwrap_or_else(|| panic!("{name} never active for {ticks} ticks: {:?}", status(ns)))
}

/// `name` active and the robot moving on the generator's plan over a whole gate window (the
/// plan starts PLAN_AHEAD ticks after a hold): what a candidate is compared with.
fn moving_with(ns: &str, name: &str) -> Value {
    active_for(ns, name, PLAN_AHEAD + GATE_WINDOW + 200)
}

/// The driver's record of the swap to `to` decided at tick `at` or later.
fn record(s: &Value, to: &str, at: u64) -> Option<Value> {
    let swaps = s["driver"]["swaps"].as_array()?;
    let r = swaps.iter().rev().find(|r| r["to"] == to)?;
    (r["tick"].as_u64()? >= at).then(|| r.clone())
}

/// Swaps to `to` through `r4 swap --json` (forced or not), expecting a switch; returns the
/// driver's record of it once the guard's window has passed (or the guard rolled it back).
fn switch_and_watch(ns: &str, to: &str, force: bool) -> Value {
    let extra: &[&str] = if force { &["--force"] } else { &[] };
    // A switch the guard rolled back before `r4 swap` read the status is a switch too: it
    // exits 1 and its one JSON object says "switched" with the rollback as its error.
    let a = swap(ns, to, extra);
    let v = a
        .json
        .clone()
        .filter(|v| v["switched"] == true)
        .unwrap_or_else(|| panic!("swap to {to}: {}\n{:?}", a.text, status(ns)));
    let at = v["swap"]["tick"]
        .as_u64()
        .unwrap_or_else(|| panic!("no swap record: {v}"));
    eventually(Duration::from_secs(120), || {
        // one status for both: the record as it stood at that status's tick
        let s = status(ns)?;
        let r = record(&s, to, at)?;
        let watched = tick_of(&s) > at + GUARD_WINDOW + 10;
        (r["outcome"] == "rolled_back" || watched).then_some(r)
    })
    .unwrap_or_else(|| panic!("no record of the swap to {to}: {:?}", status(ns)))
}

/// Whether a guard's decision came from the machine's timing (the new controller's deadlines)
/// rather than from what the controller did: such an attempt says nothing and is made again.
fn timing_decided(r: &Value) -> bool {
    r["reason"]
        .as_str()
        .is_some_and(|w| w.contains("missed deadlines"))
}

/// Whether the swap came out of a hold: the machine's timing (missed deadlines) made the
/// driver hold between the test's check that the robot moved and the swap, so no controller's
/// torque was there to compare with (a swap out of the hold passes no gate). Such an attempt
/// is made again, from the controller it should have started from.
fn out_of_a_hold(ns: &str, r: &Value, back_to: &str) -> bool {
    let held = r["from"] == "-";
    if held {
        swap(ns, back_to, &["--force"]);
    }
    held
}

/// Real time, where the issue asks for it: `r4 swap` to the deliberately bad instance is
/// refused by the shadow gate with its figures, a good candidate passes the gate (with its
/// figures) and the guard keeps it, and the bad one forced past the gate is rolled back by the
/// guard, `r4 status` saying "rolled back at tick k: …". Every wait counts the driver's ticks;
/// an attempt that the machine's timing decided (missed deadlines, or a hold before the swap)
/// is made again, a few times at most, and any other outcome is a failure.
#[test]
fn in_real_time_the_gate_refuses_the_bad_candidate_and_the_guard_rolls_it_back_when_forced() {
    let _g = one_at_a_time();
    let stack = RtStack::start("swapcheck-rt", &["--activate", "adaptive"]);
    let ns = stack.ns.as_str();

    // The bad candidate, while the robot moves: refused with its figures; nothing changes.
    moving_with(ns, "adaptive");
    wait_standby(ns, "ff-x20", 100);
    let refused = swap(ns, "ff-x20", &[]);
    let text = refused.text;
    assert!(!refused.ok, "ff-x20 passed the gate: {text}");
    assert!(
        text.contains("ff-x20") && text.contains("--force skips the gate"),
        "{text}"
    );
    let r = status(ns)
        .and_then(|s| record(&s, "ff-x20", 0))
        .expect("the refusal is recorded");
    assert_eq!(r["outcome"], "refused", "{r}");
    assert!(r["shadow_ticks"].as_u64() > Some(0), "{r}");
    assert!(r["shadow_max_diff_nm"].as_f64() > Some(30.0), "{r}");
    let st = status(ns).unwrap();
    assert_eq!(st["driver"]["active_controller"], "adaptive", "{st}");
    assert!(st["driver"]["swaps_refused"].as_u64() >= Some(1), "{st}");

    // The good one: through the gate with its figures, and kept by the guard.
    let mut kept = None;
    for _ in 0..3 {
        moving_with(ns, "adaptive");
        wait_standby(ns, "feedforward", 100);
        let r = switch_and_watch(ns, "feedforward", false);
        if out_of_a_hold(ns, &r, "adaptive") {
            continue;
        }
        assert_eq!(r["from"], "adaptive", "{r}");
        let diff = r["shadow_max_diff_nm"].as_f64().unwrap_or(f64::NAN);
        assert!(r["shadow_ticks"].as_u64() > Some(0) && diff < 30.0, "{r}");
        if r["outcome"] == "switched" {
            kept = Some(r);
            break;
        }
        assert!(
            timing_decided(&r),
            "the guard rolled the good one back: {r}"
        );
    }
    kept.expect("the good swap was decided by missed deadlines every time");

    // The bad one forced past the gate: rolled back by the guard to the one it replaced.
    let mut rolled = None;
    for _ in 0..3 {
        moving_with(ns, "feedforward");
        wait_standby(ns, "ff-x20", 100);
        let r = switch_and_watch(ns, "ff-x20", true);
        if out_of_a_hold(ns, &r, "feedforward") {
            continue;
        }
        assert_eq!(r["from"], "feedforward", "{r}");
        if r["outcome"] == "rolled_back" && !timing_decided(&r) {
            rolled = Some(r);
            break;
        }
        if r["outcome"] != "rolled_back" {
            // kept only if a hold (ff-x20 itself stalled) ended the guard's watch: again
            let s = status(ns).unwrap();
            let held_since = s["driver"]["last_swap"]["tick"].as_u64() > r["tick"].as_u64()
                || s["driver"]["fallback"] != "none";
            assert!(held_since, "the guard kept ff-x20: {r}\n{s}");
            swap(ns, "feedforward", &["--force"]);
        }
    }
    let r = rolled.expect("ff-x20 was rolled back only for missed deadlines");
    let (at, back) = (
        r["tick"].as_u64().unwrap(),
        r["rollback_tick"].as_u64().unwrap(),
    );
    assert!(back > at && back <= at + GUARD_WINDOW, "{r}");
    let reason = r["reason"].as_str().unwrap();
    assert!(
        reason.contains("torque rate") || reason.contains("tracking error"),
        "{r}"
    );
    active_for(ns, "feedforward", 10);
    let out = Command::new(bin("r4"))
        .args(["status", "--namespace", ns])
        .output()
        .unwrap();
    let human = String::from_utf8_lossy(&out.stdout);
    assert!(
        human.contains(&format!("rolled back at tick {back}: {reason}")),
        "{human}"
    );
    assert!(stack.driver.stop(), "the driver stopped cleanly");
}

/// A driver in its idle hold needs no command, so its wait for Command(k) ended at the first
/// sample; iceoryx2 hands samples out publisher by publisher, always from the first with one,
/// so the driver read one command a tick, always the same controller's, while the others'
/// queues overflowed unread until the driver took them as silent (and, their late commands
/// not re-attaching them, as lost for good: `--activate` then never happened). Every
/// controller must be heard every tick.
#[test]
fn in_real_time_an_idle_driver_hears_every_standby_controller() {
    let _g = one_at_a_time();
    let stack = RtStack::start("swapcheck-idle", &[]);
    let ns = stack.ns.as_str();
    // Past the driver's silence window (0.5 s) twice over, counted in its ticks.
    let s = eventually(Duration::from_secs(60), || {
        status(ns).filter(|s| tick_of(s) > 1500)
    })
    .unwrap_or_else(|| panic!("the driver never reached tick 1500: {:?}", status(ns)));
    // All three standby, each heard from within the silence window (500 ticks at 1 kHz).
    let controllers = s["controllers"].as_array().unwrap();
    assert_eq!(controllers.len(), 3, "{s}");
    for c in controllers {
        let behind = tick_of(&s).saturating_sub(c["last_tick"].as_u64().unwrap_or(0));
        assert!(
            c["state"] == "standby" && behind < 500,
            "{c} at tick {}",
            tick_of(&s)
        );
    }
    assert!(stack.driver.stop(), "the driver stopped cleanly");
}
