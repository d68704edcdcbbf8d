//! `r4 replay`: a lockstep log replayed through the controller that ran it gives that
//! controller's commands bit for bit; through another controller, the differences from the
//! applied torques, and a copy of the log with the replayed commands that `r4 report` and the
//! Python MCAP readers open.

use std::time::Duration;

use r4_system_tests::*;
use serde_json::Value;

// One test at a time (`one_at_a_time`): the real-time one is judged on a machine the others
// do not load.

fn replay(log: &std::path::Path, controller: &str, extra: &[&str]) -> Value {
    let f = log.display().to_string();
    let mut args = vec!["replay", &f, "--controller", controller];
    args.extend(extra);
    r4_json(&args)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// Every joint's RMS and largest difference over `d` is exactly 0.0, over at least `ticks`.
fn assert_exactly_zero(d: &Value, ticks: u64, what: &str) {
    let n = d["ticks"].as_u64().unwrap();
    assert!(
        n >= ticks,
        "{what}: {n} ticks compared, expected at least {ticks}: {d}"
    );
    for k in ["rms_nm", "max_abs_nm"] {
        assert_eq!(floats(&d[k]), vec![0.0; 4], "{what}: {k}: {d}");
    }
}

/// A lockstep run with the default (adaptive) controller: its replay through adaptive gives
/// its commands exactly; the estimates are the law's over time.
#[test]
fn a_lockstep_log_replayed_through_its_controller_gives_its_commands_bit_for_bit() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("replay");
    let dir = TempDir::new("replay");
    let log = dir.join("run.mcap");
    let f = log.display().to_string();
    let run = r4_json(&["run", "--namespace", &ns, "--cycles", "1", "--log", &f]);
    let ticks = run["ticks"].as_u64().unwrap();
    let v = replay(&log, "adaptive", &[]);
    println!("r4 replay: {v}");
    assert_eq!(v["ticks"].as_u64(), Some(ticks), "{v}");
    let active = v["active_in_log"]["adaptive"].as_u64().unwrap();
    assert!(
        active > ticks * 9 / 10,
        "adaptive active {active} of {ticks} ticks"
    );
    // the applied torque is adaptive's command wherever it alone was applied, unsaturated
    let comparable = v["applied"]["active"]["ticks"].as_u64().unwrap();
    assert!(comparable > ticks * 9 / 10, "{v}");
    assert_exactly_zero(
        &v["applied"]["active"],
        comparable,
        "applied, adaptive active",
    );
    assert_exactly_zero(&v["logged_command"], ticks, "adaptive's logged commands");
    assert_eq!(v["held_reference_ticks"], 0, "{v}");
    assert_eq!(v["estimate_names"][0], "m_tot_kg", "{v}");
    let est = v["estimates"].as_array().unwrap();
    let last = ticks - 1;
    let expected = last / 1000 + 1 + u64::from(!last.is_multiple_of(1000));
    assert_eq!(est.len() as u64, expected, "every 1000 ticks and the last");
    assert_eq!(est.last().unwrap()["tick"].as_u64(), Some(ticks - 1));
    let m: Vec<f64> = est.iter().map(|e| floats(&e["values"])[0]).collect();
    assert!(m.iter().all(|x| x.is_finite() && *x > 0.0), "{m:?}");
    assert!(m.first() != m.last(), "M̂_tot adapts over the run: {m:?}");
    // M̂_tot of the replay's last tick is the run's final estimate
    assert_eq!(m.last().copied(), run["m_hat_final_kg"].as_f64(), "{v}");
}

/// The same kind of log through another law: real, finite differences, no estimates for the
/// feedforward, and `--out` a log that `r4 report` reads with the original's numbers and the
/// Python readers decode, the replayed commands included.
#[test]
fn another_controller_gives_the_differences_and_an_mcap_that_report_and_python_open() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("replayff");
    let dir = TempDir::new("replayff");
    let log = dir.join("run.mcap");
    let out = dir.join("replayed.mcap");
    let f = log.display().to_string();
    let o = out.display().to_string();
    let run = r4_json(&["run", "--namespace", &ns, "--cycles", "1", "--log", &f]);
    let ticks = run["ticks"].as_u64().unwrap();
    let v = replay(&log, "feedforward", &["--out", &o]);
    println!("r4 replay: {v}");
    assert_eq!(v["ticks"].as_u64(), Some(ticks), "{v}");
    assert_eq!(
        v["applied"]["active"]["ticks"], 0,
        "feedforward never ran: {v}"
    );
    assert_eq!(v["logged_command"], Value::Null, "{v}");
    let all = &v["applied"]["all"];
    assert_eq!(all["ticks"].as_u64(), Some(ticks), "{v}");
    let (rms, max) = (floats(&all["rms_nm"]), floats(&all["max_abs_nm"]));
    for j in 0..4 {
        assert!(
            rms[j].is_finite() && rms[j] > 1e-6,
            "joint {j} RMS {}: {v}",
            rms[j]
        );
        assert!(
            max[j] >= rms[j] && max[j] < 100.0,
            "joint {j} max {}: {v}",
            max[j]
        );
    }
    assert_eq!(v["estimate_names"], serde_json::json!([]), "{v}");
    assert_eq!(v["estimates"], serde_json::json!([]), "{v}");
    assert_eq!(v["out"].as_str(), Some(o.as_str()), "{v}");
    // r4 report: the copy is the original's run, the replayed commands left aside
    let (a, b) = (report_json(&[&log]), report_json(&[&out]));
    for k in [
        "trace_sha256",
        "ticks",
        "rmse_m",
        "m_hat_final_kg",
        "controller",
    ] {
        assert_eq!(a[k], b[k], "{k}: original {a}, copy {b}");
    }
    let (p, ok) = check_mcap(&out, &ns);
    println!("check_mcap.py: {p}");
    assert!(ok, "the Python readers found problems: {}", p["failures"]);
    let topic = format!("/{ns}/replay/command");
    assert_eq!(p["messages"][&topic].as_u64(), Some(ticks), "{p}");
    assert_eq!(p["fields"][&topic]["controller"], "feedforward", "{p}");
    assert_eq!(
        p["messages"][format!("/{ns}/state")].as_u64(),
        Some(ticks + 1)
    );
}

/// A swap from feedforward to adaptive: each law's replay gives its own logged commands, the
/// standby ones included, and the applied torque wherever it alone was applied; adaptive is
/// activated at the switch as in the stack (its activation hook sees the same torque).
#[test]
fn after_a_swap_each_controller_replays_its_own_commands_bit_for_bit() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("replayswap");
    let dir = TempDir::new("replayswap");
    let log = dir.join("swap.mcap");
    let f = log.display().to_string();
    let args = [
        "run",
        "--namespace",
        &ns,
        "--cycles",
        "1",
        "--log",
        &f,
        "--controller",
        "feedforward",
        "--swap-to",
        "adaptive",
        "--swap-at-tick",
        "1500",
    ];
    let run = r4_json(&args);
    let ticks = run["ticks"].as_u64().unwrap();
    for name in ["feedforward", "adaptive"] {
        let v = replay(&log, name, &[]);
        println!("r4 replay through {name}: {v}");
        let active = v["active_in_log"][name].as_u64().unwrap();
        assert!(active > 1000, "{name} active {active} ticks: {v}");
        assert_exactly_zero(
            &v["logged_command"],
            ticks,
            &format!("{name}'s logged commands"),
        );
        // the blend's ticks are the driver's mix of both, not one law's command
        let comparable = v["applied"]["active"]["ticks"].as_u64().unwrap();
        assert!(
            comparable + 60 >= active,
            "{name}: {comparable} of {active}: {v}"
        );
        assert_exactly_zero(
            &v["applied"]["active"],
            comparable,
            &format!("{name} applied"),
        );
        let all = floats(&v["applied"]["all"]["max_abs_nm"]);
        assert!(
            all.iter().any(|d| *d > 0.0),
            "{name}: the other law's ticks differ: {v}"
        );
    }
}

/// An external controller is a program of its own: refused, before the log is even read.
#[test]
fn an_external_controller_is_refused_with_the_reason() {
    let _serial = one_at_a_time();
    let out = std::process::Command::new(bin("r4"))
        .args(["replay", "/nonexistent.mcap", "--controller", "python-pd"])
        .output()
        .expect("run r4");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("external") && err.contains("python-pd"),
        "{err}"
    );
}

/// A live gain change in the logged run (a scenario's, here) is in the log's events; the replay
/// makes it at its tick, so the commands after it match too. Replayed with the built-in
/// configuration, whose scenario has no such change: only the log's event can make them match.
#[test]
fn a_logged_gain_change_is_replayed_at_its_tick() {
    let _serial = one_at_a_time();
    let cfg = config_copy("replaygain");
    let scenario = cfg.join("scenarios/paper-20g-200g.toml");
    let mut text = std::fs::read_to_string(&scenario).unwrap();
    text.push_str(
        "\n[[events]]\ntick = 2000\ncontroller = \"adaptive\"\nkey = \"kp\"\nvalue = 9000.0\n\
         ramp_ticks = 100\n",
    );
    std::fs::write(&scenario, text).unwrap();
    let ns = unique_namespace("replaygain");
    let log = cfg.join("run.mcap");
    let (c, f) = (cfg.path.display().to_string(), log.display().to_string());
    let run = r4_json(&[
        "run",
        "--config-dir",
        &c,
        "--namespace",
        &ns,
        "--cycles",
        "1",
        "--log",
        &f,
    ]);
    let ticks = run["ticks"].as_u64().unwrap();
    let v = replay(&log, "adaptive", &[]);
    println!("r4 replay: {v}");
    assert_eq!(v["gain_changes_applied"], 1, "{v}");
    assert_eq!(v["gain_changes_refused"], serde_json::json!([]), "{v}");
    assert_exactly_zero(&v["logged_command"], ticks, "adaptive's logged commands");
    assert_exactly_zero(&v["applied"]["active"], ticks, "applied, adaptive active");
}

/// A real-time log at 1 kHz whose controller is stopped for a few milliseconds five times while
/// active: the driver repeats the last torque on each missed tick and says so in the next
/// State (`DRIVER_TORQUE_PREV`). The replay through the controller leaves those ticks out of
/// the comparison with the applied torque (counted instead), holds a reference where the
/// logged command says the controller held it, and gives the logged commands bit for bit: a
/// repeated torque is the driver's, not a difference of the law's.
#[test]
fn a_real_time_log_with_missed_deadlines_replays_bit_for_bit_beside_the_repeats() {
    let _serial = one_at_a_time();
    let cfg = config_copy("replayrt");
    at_one_khz(&cfg);
    let ns = unique_namespace("replayrt");
    let log = cfg.join("rt.mcap");
    let (c, f) = (cfg.path.display().to_string(), log.display().to_string());
    let args = [
        "run",
        "--config-dir",
        &c,
        "--namespace",
        &ns,
        "--mode",
        "realtime",
        "--cycles",
        "12",
        "--log",
        &f,
        "--json",
    ];
    let run = std::process::Command::new(bin("r4"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start r4 run");
    // the controller, once active and the plan moving
    let moving = eventually(Duration::from_secs(60), || {
        let s = status(&ns)?;
        let tick = s["driver"]["tick"].as_u64()?;
        (s["driver"]["active_controller"] == "adaptive" && tick > 1500).then_some(())
    });
    assert!(moving.is_some(), "adaptive never became active and moving");
    let pid = run_controller_pid(&ns);
    // Time is the point here (fault injection): 3 ms stopped at 1 kHz is about three missed
    // ticks, fewer than the five that make a hold; 150 ms between them lets it recover.
    for _ in 0..5 {
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(3));
        unsafe { libc::kill(pid, libc::SIGCONT) };
        std::thread::sleep(Duration::from_millis(150));
    }
    let out = run.wait_with_output().expect("r4 run");
    assert!(out.status.success(), "r4 run failed");
    let run: Value = serde_json::from_slice(&out.stdout).expect("r4 run's JSON");
    let ticks = run["ticks"].as_u64().unwrap();
    let v = replay(&log, "adaptive", &["--config-dir", &c]);
    println!("r4 replay of a real-time log: {v}");
    let repeated = v["driver_torque_active_ticks"].as_u64().unwrap();
    assert!(
        repeated >= 5,
        "the stops made {repeated} repeated ticks while adaptive was active: {v}"
    );
    let comparable = v["applied"]["active"]["ticks"].as_u64().unwrap();
    assert!(comparable > ticks / 2, "{comparable} of {ticks}: {v}");
    assert_exactly_zero(
        &v["applied"]["active"],
        comparable,
        "applied, adaptive's own",
    );
    let sent = v["logged_command"]["ticks"].as_u64().unwrap();
    assert!(sent > ticks / 2, "{sent} of {ticks}: {v}");
    assert_exactly_zero(&v["logged_command"], sent, "adaptive's logged commands");
}
