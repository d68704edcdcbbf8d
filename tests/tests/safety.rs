//! The safety supervisor on the multi-process stack (issue 29): the issue's runaway Python
//! controller is stopped by the supervisor, never by the simulator's fault, deterministically in
//! lockstep, with `r4 run --json`'s `safety_stops` and exit status 3; and an operator's
//! `r4 stop` on a real-time stack holds the robot within 1 mm until `r4 reset` and a swap
//! resume it, the driver running throughout.

use std::path::Path;
use std::process::{Command, Stdio};

use r4_bus::State;
use r4_log::format::Decoded;
use r4_system_tests::*;
use serde_json::Value;

const RUNAWAY: &str = "python-runaway";

/// A config folder with instance `python-runaway`: python-pd.toml's law and gains, running
/// tests/python/r4_runaway.py (the PD for `active_ticks` active ticks, then +20 N·m open loop
/// on joint 1).
fn runaway_config(active_ticks: u64) -> TempDir {
    let config = config_copy("safety-runaway");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/r4_runaway.py");
    edit_config(
        &config,
        "controllers/python-pd.toml",
        r#"command = ["python3", "-m", "r4_client.examples.pd"]"#,
        &format!(
            r#"command = ["python3", {:?}, "{active_ticks}"]"#,
            script.display().to_string()
        ),
    );
    std::fs::rename(
        config.join("controllers/python-pd.toml"),
        config.join(&format!("controllers/{RUNAWAY}.toml")),
    )
    .unwrap();
    config
}

/// `r4 ARGS` with the r4_client environment first in PATH: (exit code, stdout's JSON, stderr).
fn r4_run(args: &[&str]) -> (Option<i32>, Value, String) {
    let out = Command::new(bin("r4"))
        .args(args)
        .env("PATH", path_with_r4_client())
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let v = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("r4 {args:?} printed no JSON ({e}): {stdout}\n{stderr}"));
    (out.status.code(), v, stderr)
}

/// `r4 ARGS`, whatever its exit status.
fn r4_unchecked(args: &[&str]) -> std::process::Output {
    Command::new(bin("r4"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run r4")
}

/// Every State of a log, in tick order.
fn states(log: &Path) -> Vec<State> {
    let mut out = vec![];
    r4_log::read::read_log(log, |_, _, m| {
        if let Decoded::State(s) = m {
            out.push(*s);
        }
    })
    .unwrap_or_else(|e| panic!("read {}: {e}", log.display()));
    out
}

/// The shipped `[safety]` limits.
fn limits() -> r4_config::SafetySettings {
    r4_config::ConfigSource::builtin().robot().unwrap().safety
}

/// Every measured state within the joint limits and within the speed limits + 5 %.
fn assert_within_limits(states: &[State]) {
    let l = limits();
    for s in states {
        for j in 0..4 {
            let (q, v) = (s.q[j], s.q_dot[j]);
            assert!(
                (l.joint_min_rad[j]..=l.joint_max_rad[j]).contains(&q),
                "tick {}: joint {} at {q:.4} rad, limits [{}, {}]",
                s.tick,
                j + 1,
                l.joint_min_rad[j],
                l.joint_max_rad[j]
            );
            let max = 1.05 * l.joint_speed_max_rad_s[j];
            assert!(
                v.abs() <= max,
                "tick {}: joint {} at {v:.3} rad/s, beyond {max:.3}",
                s.tick,
                j + 1
            );
        }
    }
}

#[test]
fn the_issues_runaway_is_stopped_by_the_supervisor_alike_twice_and_r4_run_exits_3_with_its_json() {
    let config = runaway_config(3000);
    let dir = config.path.display().to_string();
    let run = |tag: &str| {
        let ns = unique_namespace(tag);
        let log = config.join(&format!("{tag}.mcap"));
        let l = log.display().to_string();
        let args = [
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            &ns,
            "--config-dir",
            &dir,
            "--scenario",
            "paper-20g-200g",
            "--controller",
            RUNAWAY,
            "--cycles",
            "2",
            "--log",
            &l,
            "--json",
        ];
        let (code, v, stderr) = r4_run(&args);
        (code, v, stderr, log, ns)
    };
    let (code_a, a, err_a, log_a, ns_a) = run("safety-a");
    let (code_b, b, _, _, _) = run("safety-b");
    println!("safety_stops: {}", a["safety_stops"]);
    assert_eq!(code_a, Some(3), "a stopped run exits 3: {a}\n{err_a}");
    assert_eq!(code_b, Some(3), "{b}");
    let stop = &a["safety_stops"][0];
    assert!(stop.is_object(), "no safety stop in {a}");
    assert_eq!(
        a["safety_stops"], b["safety_stops"],
        "the same stop on the same tick"
    );
    let kinds = ["joint_position", "joint_speed", "workspace", "tracking"];
    assert!(
        kinds.contains(&stop["kind"].as_str().unwrap_or("")),
        "{stop}"
    );
    assert!(
        a["error"]
            .as_str()
            .is_some_and(|e| e.contains("safety supervisor")),
        "the JSON says why it failed: {a}"
    );
    assert!(
        !err_a.contains("faulted"),
        "the simulator's fault came first:\n{err_a}"
    );
    // The measured states of the log: within every limit, and the stop's tick among them.
    let s = states(&log_a);
    let tick = stop["tick"].as_u64().unwrap();
    assert!(
        s.iter().any(|s| s.tick > tick + 1000),
        "the log ends before the stop settled"
    );
    assert_within_limits(&s);
    // The stop on the log's /NS/events, as Python's MCAP reader decodes it, and in
    // `r4 report`: the fields and words of `safety_stops`.
    let events = safety_events(&log_a, &ns_a, 100_000);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_event_is(&events[0], "stop", stop);
    let rep = report_json(&[&log_a]);
    assert_eq!(rep["safety_stops"], a["safety_stops"], "{rep}");
    assert_eq!(rep["safety_resets"], serde_json::json!([]), "{rep}");
    let text = r4(&["report", &log_a.display().to_string()]);
    let text = String::from_utf8_lossy(&text.stdout).to_string();
    let line = format!(
        "tick {tick} ({:.4} s): safety stop (category {}): {}",
        tick as f64 * 1e-4,
        stop["category"],
        stop["text"].as_str().unwrap()
    );
    assert!(text.contains(&line), "no `{line}` in:\n{text}");
}

/// The safety events of `log` (of namespace `ns`, period `dt_ns`), read by Python's MCAP reader
/// (tests/python/check_mcap.py), which also checks the whole file.
fn safety_events(log: &Path, ns: &str, dt_ns: u64) -> Vec<Value> {
    let (checked, ok) = check_mcap_at(log, ns, dt_ns);
    assert!(ok, "{checked}");
    checked["safety_events"]
        .as_array()
        .expect("safety_events")
        .clone()
}

/// A logged safety event is the `event` ("stop", "reset") of the stop `stop` as `r4 run --json`
/// or `r4 status --json` give it: its tick (for a stop), kind, joint, figures, category, text.
fn assert_event_is(e: &Value, event: &str, stop: &Value) {
    let code = if event == "stop" { 1 } else { 2 };
    assert_eq!(e["event"], code, "{e}");
    if event == "stop" {
        assert_eq!(e["tick"], stop["tick"], "{e} vs {stop}");
    }
    assert_eq!(e["kind"], stop["kind"], "{e} vs {stop}");
    // 0 in the message where the JSON has none
    let joint = stop["joint"].as_u64().unwrap_or(0);
    assert_eq!(e["joint"].as_u64(), Some(joint), "{e} vs {stop}");
    for k in ["value", "limit", "category", "text"] {
        assert_eq!(e[k], stop[k], "{k}: {e} vs {stop}");
    }
}

#[test]
fn r4_stop_on_a_real_time_stack_holds_within_a_millimetre_and_r4_reset_and_a_swap_resume() {
    let _g = one_at_a_time();
    let ns = unique_namespace("safety-rt");
    let config = config_copy("safety-rt");
    at_one_khz(&config);
    let dir = config.path.display().to_string();
    let common = ["--config-dir", dir.as_str()];
    let ctl = Daemon::start(
        "r4-controller",
        &ns,
        &["--name", "adaptive", common[0], common[1]],
    );
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0", common[0], common[1]]);
    let mcap = config.join("stop.mcap");
    let out = mcap.display().to_string();
    let logger = Daemon::start("r4-logger", &ns, &["--out", &out, common[0], common[1]]);
    wait_logger_attached(&ns);
    let args = ["--mode", "realtime", "--activate", "adaptive"];
    let drv = Daemon::start("r4-driver", &ns, &[&args[..], &common[..]].concat());
    wait_active(&ns, "adaptive");
    let moving = wait_ticks(&ns, 1500);

    let r4 = |args: &[&str]| {
        let mut a = args.to_vec();
        a.extend(["--namespace", ns.as_str()]);
        r4_json(&a)
    };
    let stopped = r4(&["stop"]);
    assert_eq!(stopped["ok"], true, "{stopped}");
    assert_eq!(stopped["safety"]["state"], "stopped", "{stopped}");
    assert_eq!(stopped["safety"]["kind"], "operator", "{stopped}");
    let stop_tick = stopped["safety"]["tick"].as_u64().unwrap();
    assert!(stop_tick >= moving);
    // Latched: a swap is refused, naming the stop.
    let refused = r4_unchecked(&["swap", "adaptive", "--namespace", &ns]);
    let why = String::from_utf8_lossy(&refused.stderr).to_string();
    assert!(!refused.status.success() && why.contains("safety"), "{why}");
    // Held for 1.5 s (1500 ticks at 1 kHz), the stop's braking included in the first 300.
    let held_until = wait_ticks(&ns, stop_tick + 1500);
    let s = r4(&["status"]);
    assert_eq!(s["driver"]["safety"]["state"], "stopped", "{s}");
    assert!(s["driver"]["active_controller"].is_null(), "{s}");
    let reset = r4(&["reset"]);
    assert_eq!(reset["ok"], true, "{reset}");
    assert_eq!(reset["safety"]["state"], "ok", "{reset}");
    let swapped = swap(&ns, "adaptive", &[]);
    swapped.switched();
    let resumed = wait_active(&ns, "adaptive");
    assert_eq!(resumed["driver"]["fallback"], "none", "{resumed}");
    let after = wait_ticks(&ns, held_until + 500);
    wait_logger_past(&ns, after);
    assert!(drv.stop(), "the driver ran throughout and stopped cleanly");
    assert!(ctl.stop() && tg.stop() && logger.stop());

    let s = states(&mcap);
    let held: Vec<&State> = s
        .iter()
        .filter(|s| s.tick >= stop_tick + 300 && s.tick <= held_until)
        .collect();
    assert!(held.len() > 1000, "{} held states logged", held.len());
    let spread = (0..3)
        .map(|i| {
            let (lo, hi) = held.iter().fold((f64::MAX, f64::MIN), |(lo, hi), s| {
                (lo.min(s.x[i]), hi.max(s.x[i]))
            });
            hi - lo
        })
        .fold(0.0, f64::max);
    println!(
        "stopped at tick {stop_tick}: the plate moved {:.3} mm while held",
        spread * 1e3
    );
    assert!(spread < 1e-3, "the plate moved {spread} m while stopped");
    assert_within_limits(&s);
    // The stop and its reset on /NS/events (1 kHz here), and in `r4 report`.
    let events = safety_events(&mcap, &ns, 1_000_000);
    assert_eq!(events.len(), 2, "{events:?}");
    assert_event_is(&events[0], "stop", &stopped["safety"]);
    assert_event_is(&events[1], "reset", &stopped["safety"]);
    let reset_tick = events[1]["tick"].as_u64().unwrap();
    assert!(
        (held_until..after).contains(&reset_tick),
        "reset at tick {reset_tick}, asked after {held_until}"
    );
    let rep = report_json(&[&mcap]);
    assert_eq!(
        rep["safety_resets"],
        serde_json::json!([{ "tick": reset_tick }]),
        "{rep}"
    );
    assert_eq!(
        rep["safety_stops"][0]["text"], stopped["safety"]["text"],
        "{rep}"
    );
    // After the reset and the swap the robot moved again.
    let later = s.iter().filter(|s| s.tick > held_until + 200);
    assert!(
        later
            .clone()
            .any(|s| s.x_dot.iter().any(|v| v.abs() > 0.05)),
        "never moved again"
    );
}

/// The supervisor's stop and reset in `r4 status`'s text too, naming the cause.
#[test]
fn r4_status_names_a_stop_and_r4_reset_refuses_nothing_when_not_stopped() {
    let _g = one_at_a_time();
    let ns = unique_namespace("safety-text");
    let drv = Daemon::start("r4-driver", &ns, &["--mode", "realtime"]);
    wait_ticks(&ns, 10);
    let reset = r4_json(&["reset", "--namespace", &ns]);
    assert_eq!(reset["ok"], true, "{reset}");
    assert!(
        reset["message"]
            .as_str()
            .unwrap()
            .contains("nothing to reset"),
        "{reset}"
    );
    let out = r4(&["stop", "--category", "1", "--namespace", &ns]);
    assert!(out.status.success());
    let text = r4(&["status", "--namespace", &ns]);
    let text = String::from_utf8_lossy(&text.stdout).to_string();
    assert!(
        text.contains("SAFETY") && text.contains("stopped by an operator"),
        "{text}"
    );
    let bad = r4_unchecked(&["stop", "--category", "3", "--namespace", &ns]);
    assert_eq!(bad.status.code(), Some(2), "clap refuses a category 3");
    assert!(drv.stop());
}
