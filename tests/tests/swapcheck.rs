//! Swaps that check themselves, in the stack: the shadow gate and the guard of a lockstep run
//! decide what the in-process simulation decides (same swap records, same trace), twice alike;
//! in real time `r4 swap` is refused by the gate with its figures and a good candidate passes
//! it, and `r4 status` says so.

use std::process::{Command, Stdio};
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
/// compute every tick, the generator and the driver share two cores here, and at 10 kHz the
/// driver would spend the test in its missed-deadline hold (out of which no swap is compared).
/// The gate and the guard count ticks; what is tested does not depend on the period.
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

fn swap(ns: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(bin("r4"))
        .arg("swap")
        .args(args)
        .args(["--namespace", ns])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Waits until `name` is the active controller and the driver does not hold.
fn tracking_with(ns: &str, name: &str) -> Value {
    eventually(Duration::from_secs(30), || {
        status(ns).filter(|s| {
            s["driver"]["active_controller"] == name && s["driver"]["fallback"] == "none"
        })
    })
    .unwrap_or_else(|| panic!("{name} never active: {:?}", status(ns)))
}

/// Makes `name` the active, tracking controller (swapping it in if the machine had stalled it
/// out); false if that did not happen within a few seconds.
fn make_active(ns: &str, name: &str) -> bool {
    let tracking =
        |s: &Value| s["driver"]["active_controller"] == name && s["driver"]["fallback"] == "none";
    if status(ns).is_some_and(|s| tracking(&s)) {
        return true;
    }
    healthy(ns, name);
    let _ = swap(ns, &[name, "--force"]);
    eventually(Duration::from_secs(5), || status(ns).filter(tracking)).is_some()
}

/// Waits until standby controller `name` has enough valid commands in a row for a swap.
fn healthy(ns: &str, name: &str) {
    eventually(Duration::from_secs(30), || {
        status(ns).filter(|s| {
            s["controllers"].as_array().is_some_and(|c| {
                c.iter().any(|c| {
                    c["name"] == name
                        && c["state"] == "standby"
                        && c["consecutive_valid"].as_u64() >= Some(100)
                })
            })
        })
    })
    .unwrap_or_else(|| panic!("{name} never healthy: {:?}", status(ns)));
}

/// The newest swap record, once it is about `to`.
fn last_record(ns: &str, to: &str) -> Option<Value> {
    let s = status(ns)?;
    let r = s["driver"]["swaps"].as_array()?.last()?.clone();
    (r["to"] == to).then_some(r)
}

/// Real time on this shared 2-core machine: a controller is now and then stalled into the
/// driver's missed-deadline hold, and a swap out of the hold has no controller's torque to be
/// compared with (only saturation and rejections count then). So each check is tried until
/// the swap was decided from a tracking controller, a few times at most.
#[test]
#[ignore = "flaky on this 2-core machine: once in four runs a controller of the three fell \
            silent at start-up and was taken as lost; run with --ignored (issue 17's note)"]
fn in_real_time_r4_swap_refuses_the_bad_candidate_with_its_figures_and_passes_a_good_one() {
    let dir = one_khz_config_with_bad_instance();
    let cfg = dir.path.display().to_string();
    let common = ["--config-dir", cfg.as_str()];
    let ns = unique_namespace("swapcheck-rt");
    let ctl = |name: &str| {
        Daemon::start(
            "r4-controller",
            &ns,
            &[&["--name", name][..], &common].concat(),
        )
    };
    let _c = [ctl("adaptive"), ctl("feedforward"), ctl("ff-x20")];
    let _tg = Daemon::start(
        "r4-trajgen",
        &ns,
        &[&["--cycles", "0"][..], &common].concat(),
    );
    let driver = Daemon::start(
        "r4-driver",
        &ns,
        &[
            &["--mode", "realtime", "--activate", "adaptive"][..],
            &common,
        ]
        .concat(),
    );
    tracking_with(&ns, "adaptive");
    std::thread::sleep(Duration::from_millis(1500)); // a full gate window of tracking

    // The bad candidate: refused, with its figures; nothing changes.
    let mut refused = None;
    for _ in 0..5 {
        if !make_active(&ns, "adaptive") {
            continue;
        }
        healthy(&ns, "ff-x20");
        let (ok, text) = swap(&ns, &["ff-x20"]);
        if !ok {
            refused = Some(text);
            break;
        }
        // switched out of a hold the machine caused: try again (adaptive is put back first)
    }
    let text = refused.expect("ff-x20 was never refused by the gate");
    assert!(
        text.contains("ff-x20") && text.contains("--force skips the gate"),
        "{text}"
    );
    let st = status(&ns).unwrap();
    assert_ne!(st["driver"]["active_controller"], "ff-x20", "{st}");
    assert!(st["driver"]["swaps_refused"].as_u64() >= Some(1), "{st}");

    // The good one passes the gate (whether the guard then keeps it depends, at 1 kHz on a
    // shared machine, on tracking this test does not judge: lockstep does, above).
    assert!(make_active(&ns, "adaptive"), "{:?}", status(&ns));
    healthy(&ns, "feedforward");
    let _ = swap(&ns, &["feedforward"]);
    let r = eventually(Duration::from_secs(5), || last_record(&ns, "feedforward"))
        .unwrap_or_else(|| panic!("no decision on feedforward: {:?}", status(&ns)));
    assert_ne!(r["outcome"], "refused", "{r}");
    let out = Command::new(bin("r4"))
        .args(["status", "--namespace", &ns])
        .output()
        .unwrap();
    let human = String::from_utf8_lossy(&out.stdout);
    assert!(human.contains("last swap: "), "{human}");
    assert!(driver.stop(), "the driver stopped cleanly");
}
