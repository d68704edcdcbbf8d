//! Logs: what `r4 run --log` writes is read by independent readers and by `r4 report` with the
//! run's own numbers; the logger and the monitor attach to and detach from a running stack.

use std::process::{Command, Stdio};
use std::time::Duration;

use r4_system_tests::*;

fn rel_eq(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(f64::MIN_POSITIVE)
}

#[test]
fn a_logged_run_is_read_by_the_python_mcap_readers_with_the_runs_ticks_and_rmse() {
    let ns = unique_namespace("pylog");
    let dir = TempDir::new("pylog");
    let file = dir.join("run.mcap");
    let f = file.display().to_string();
    let run = r4_json(&["run", "--namespace", &ns, "--cycles", "1", "--log", &f]);
    assert_eq!(run["log"]["lost_total"], 0, "{run}");
    // one controller, active all along: every publisher sent every tick (and every status)
    assert_eq!(run["log"]["skipped_by_publishers"], 0, "{run}");
    let (v, ok) = check_mcap(&file, &ns);
    println!("check_mcap.py: {v}");
    assert!(ok, "the Python readers found problems: {}", v["failures"]);
    let ticks = run["ticks"].as_u64().unwrap();
    // States 0..=N: N ticks complete, the last State closes tick N-1.
    assert_eq!(v["state_messages"].as_u64(), Some(ticks + 1), "{v}");
    assert_eq!(v["first_tick"], 0);
    assert_eq!(v["last_tick"].as_u64(), Some(ticks));
    assert_eq!(v["tracked_ticks"], run["tracked_ticks"]);
    for axis in ["x", "y", "z", "total"] {
        let (a, b) = (
            v["rmse_m"][axis].as_f64().unwrap(),
            run["rmse_m"][axis].as_f64().unwrap(),
        );
        assert!(
            rel_eq(a, b, 1e-12),
            "RMSE {axis}: Python {a} against the run's {b}"
        );
    }
    assert_eq!(
        v["fields"][format!("/{ns}/command")]["controller"],
        "adaptive",
        "{v}"
    );
    assert_eq!(
        v["fields"][format!("/{ns}/driver_status")]["controllers0_name"],
        "adaptive",
        "{v}"
    );
}

#[test]
fn r4_report_on_a_log_gives_the_runs_metrics_and_two_segments_after_a_swap() {
    let dir = TempDir::new("report");
    for swap in [false, true] {
        let ns = unique_namespace("report");
        let file = dir.join(&format!("run-{swap}.mcap"));
        let f = file.display().to_string();
        let mut args = vec!["run", "--namespace", &ns, "--log", &f];
        if swap {
            args.extend([
                "--controller",
                "feedforward",
                "--swap-to",
                "adaptive",
                "--swap-at-tick",
                "1500",
            ]);
        } else {
            args.extend(["--cycles", "1"]);
        }
        let run = r4_json(&args);
        let rep = report_json(&[&file]);
        for k in [
            "trace_sha256",
            "rmse_m",
            "p2p_m",
            "m_hat_final_kg",
            "m_hat_last_cycle_mean_kg",
            "ticks",
            "tracked_ticks",
            "peak_torque_nm",
            "controller",
            "scenario",
            "swap_to",
            "swap_at_tick",
        ] {
            assert_eq!(
                rep[k], run[k],
                "{k} differs between the log's report and the run"
            );
        }
        let segs = rep["segments"].as_array().unwrap();
        if swap {
            assert_eq!(segs.len(), 2, "{rep}");
            assert_eq!(segs[0]["controller"], "feedforward");
            assert_eq!(segs[1]["controller"], "adaptive");
            assert_eq!(segs[1]["first_tick"], 1500);
            assert_eq!(
                segs[0]["ticks"].as_u64().unwrap() + segs[1]["ticks"].as_u64().unwrap(),
                run["ticks"].as_u64().unwrap()
            );
        } else {
            assert_eq!(segs.len(), 1, "{rep}");
            assert_eq!(segs[0]["trace_sha256"], run["trace_sha256"]);
        }
        assert_eq!(rep["logger_lost_samples"], 0);
    }
}

/// Missed ticks, from `r4 status`.
fn missed(ns: &str) -> u64 {
    status(ns)
        .and_then(|s| s["driver"]["missed_ticks"].as_u64())
        .unwrap_or(0)
}

fn tick(ns: &str) -> Option<u64> {
    status(ns).and_then(|s| s["driver"]["tick"].as_u64())
}

#[test]
fn the_logger_and_the_monitor_attach_and_detach_repeatedly_while_the_stack_runs() {
    let ns = unique_namespace("attach");
    let dir = TempDir::new("attach");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let mut drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--no-rt", "--activate", "adaptive"],
    );
    eventually(Duration::from_secs(20), || tick(&ns).filter(|&t| t > 1000))
        .expect("the stack runs");
    // A baseline with nothing attached, in the same run, to compare the attach phase with.
    let (tick0, missed0) = (tick(&ns).expect("the driver answers"), missed(&ns));
    // Time is the point: a baseline of five seconds with nothing attached, the rate of missed
    // deadlines the attach phase is compared with.
    std::thread::sleep(Duration::from_secs(5));
    let (tick1, missed_before) = (tick(&ns).expect("the driver answers"), missed(&ns));
    let mut files = Vec::new();
    for i in 0..5 {
        let file = dir.join(&format!("attach-{i}.mcap"));
        let f = file.display().to_string();
        let logger = Daemon::start("r4-logger", &ns, &["--out", &f]);
        let seen = eventually(Duration::from_secs(10), || {
            status(&ns).filter(|s| !s["logger"].is_null())
        });
        assert!(seen.is_some(), "r4 status never showed the logger");
        // It records a few thousand ticks before it is stopped.
        let from = logger_status_where(&ns, READY_TIMEOUT, |_| true).expect("a logger status");
        wait_logger_past(&ns, from.tick + 5000);
        assert!(
            logger.stop(),
            "the logger did not finish cleanly on SIGTERM"
        );
        files.push(file);

        let out = Command::new(bin("r4"))
            .args([
                "monitor",
                "--plain",
                "--namespace",
                &ns,
                "--duration-s",
                "1.5",
            ])
            .stdin(Stdio::null())
            .output()
            .expect("run r4 monitor");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "r4 monitor --plain failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            text.lines()
                .any(|l| l.contains("tick=") && l.contains("mode=realtime")),
            "r4 monitor --plain printed: {text}"
        );
        assert!(
            drv.is_running(),
            "the driver stopped after attach/detach round {i}"
        );
    }
    let (tick2, missed_after) = (tick(&ns).expect("the driver still answers"), missed(&ns));
    let after = eventually(Duration::from_secs(10), || {
        tick(&ns).filter(|&n| n > tick2 + 1000)
    });
    assert!(after.is_some(), "the driver's ticks stopped advancing");
    // Reported, never asserted: this machine is shared and its timing is noise. Attributable to
    // the logger and the monitor is what the attach phase misses beyond the baseline's rate. They
    // read the driver's tick log only, so a detach costs the driver one 15–46 µs send at the end
    // of a tick (BENCHMARKS.md, "attach and detach"): on a machine that holds the period it
    // should miss none.
    let (base, base_ticks) = (
        missed_before.saturating_sub(missed0),
        tick1.saturating_sub(tick0),
    );
    let (rounds, rounds_ticks) = (
        missed_after.saturating_sub(missed_before),
        tick2.saturating_sub(tick1),
    );
    let per_10k = |missed: u64, ticks: u64| missed as f64 * 1e4 / ticks.max(1) as f64;
    println!(
        "missed ticks: baseline {base} in {base_ticks} ticks ({:.2} per 10 000); 5 attach/detach rounds {rounds} in {rounds_ticks} ticks ({:.2} per 10 000)",
        per_10k(base, base_ticks),
        per_10k(rounds, rounds_ticks)
    );
    for f in &files {
        let (v, ok) = check_mcap(f, &ns);
        assert!(ok, "{} is not a valid log: {}", f.display(), v["failures"]);
        let rep = report_json(&[f]);
        println!(
            "{}: {} State ticks from {}, logger lost {}",
            f.display(),
            v["state_messages"],
            v["first_tick"],
            rep["logger_lost_samples"]
        );
    }
    assert!(drv.is_running());
}

/// A driver that dies and is started again under a logger that keeps recording (what systemd
/// does after a crash): the log holds both runs, the second one after the first in log time
/// (Foxglove would otherwise draw them over each other), each run's States consecutive and its
/// References in it, as the Python MCAP reader sees them; the logger's metadata lists the runs.
#[test]
fn a_driver_restarted_under_the_logger_continues_the_log_after_its_last_run() {
    const DT_NS: u64 = 100_000;
    let ns = unique_namespace("rerun");
    let dir = TempDir::new("rerun");
    let file = dir.join("rerun.mcap");
    let f = file.display().to_string();
    let ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let logger = Daemon::start("r4-logger", &ns, &["--out", &f]);
    wait_logger_attached(&ns);
    let args = ["--mode", "realtime", "--no-rt", "--activate", "adaptive"];
    let drv = Daemon::start("r4-driver", &ns, &args);
    eventually(Duration::from_secs(20), || tick(&ns).filter(|&t| t > 5000))
        .expect("the first driver runs");
    drv.kill9();
    eventually(READY_TIMEOUT, || status(&ns).is_none().then_some(()))
        .expect("the killed driver still answers");
    let drv = Daemon::start("r4-driver", &ns, &args);
    let second = eventually(Duration::from_secs(20), || {
        status(&ns)
            .filter(|s| s["driver"]["tick"].as_u64() > Some(5000))
            .filter(|s| s["driver"]["active_controller"] == "adaptive")
    });
    assert!(second.is_some(), "the second driver never ran adaptive");
    assert!(
        drv.stop() && logger.stop(),
        "driver and logger stop cleanly"
    );
    assert!(tg.stop() && ctl.stop());

    let (v, ok) = check_mcap(&file, &ns);
    println!("check_mcap.py: {}", v["runs"]);
    assert!(ok, "the Python readers found problems: {}", v["failures"]);
    let runs = v["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2, "{v}");
    let n = |r: &serde_json::Value, k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k}: {r}"));
    let (first, second) = (&runs[0], &runs[1]);
    assert_eq!(n(first, "offset_ns"), 0, "the first run keeps tick × Δt");
    assert!(
        n(first, "last_tick") > 5000 && n(second, "last_tick") > 5000,
        "{v}"
    );
    // after the first run's last State, and no sooner than the second driver really started
    assert!(
        n(second, "offset_ns") + n(second, "first_tick") * DT_NS > n(first, "last_tick") * DT_NS,
        "{v}"
    );
    assert!(
        n(second, "offset_ns") >= n(second, "driver_epoch") - n(first, "driver_epoch"),
        "{v}"
    );
    // The restarted generator's References (published ahead, often before the logger sees the
    // new driver's first States) are in the second run: only ticks before the generator's first
    // reference of a run lack one.
    for r in runs {
        assert!(n(r, "ticks_without_reference") < 100, "{r}");
    }
    let meta = &v["metadata"]["r4_logger"];
    assert_eq!(meta["driver_runs"], "2", "{meta}");
    let run1 = meta["driver_run.1"].as_str().expect("driver_run.1");
    assert!(
        run1.contains(&format!("log_time_offset_ns={}", n(second, "offset_ns"))),
        "{run1}"
    );
    let rep = report_json(&[&file]);
    assert!(rep["ticks"].as_u64() > Some(10_000), "{rep}");
    // A replay's copy keeps each run's log times, and its replayed commands take their run's.
    let copy = dir.join("replayed.mcap");
    let out = r4(&[
        "replay",
        &f,
        "--controller",
        "feedforward",
        "--out",
        &copy.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (c, ok) = check_mcap(&copy, &ns);
    assert!(ok, "the replay's copy: {}", c["failures"]);
    assert_eq!(c["runs"], v["runs"], "{c}");
    assert!(
        c["messages"][format!("/{ns}/replay/command")].as_u64() > Some(10_000),
        "{c}"
    );
}
