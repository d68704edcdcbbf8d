//! `r4 foxglove` judged by Foxglove's own parts: the npm protocol client `@foxglove/ws-protocol`
//! connects to a real-time stack through it, and Foxglove's ROS 2 parsers decode what it
//! receives by the schemas it was advertised (tests/node/foxglove_check.cjs). The test installs
//! the npm packages in a folder under the target directory (CI has Node.js and the registry).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use r4_system_tests::*;
use serde_json::Value;

/// `r4 foxglove` on a free port (`--bind 127.0.0.1:0`): the child, and the URL it printed.
fn serve(dir: &TempDir, ns: &str, extra: &[&str]) -> (r4_child::Child, String) {
    let log = dir.join(&format!("foxglove{}.log", extra.len()));
    let mut cmd = Command::new(bin("r4"));
    cmd.args([
        "foxglove",
        "--namespace",
        ns,
        "--bind",
        "127.0.0.1:0",
        "--rate-hz",
        "200",
    ])
    .args(extra)
    .stdin(Stdio::null())
    .stdout(Stdio::null())
    .stderr(std::fs::File::create(&log).unwrap());
    let child = r4_child::Child::spawn("r4 foxglove", &mut cmd).unwrap();
    let url = eventually(Duration::from_secs(30), || {
        let text = std::fs::read_to_string(&log).ok()?;
        let at = text.find("ws://")?;
        let rest = &text[at..];
        Some(rest[..rest.find([' ', ','])?].to_string())
    })
    .unwrap_or_else(|| {
        panic!(
            "r4 foxglove printed no address: {:?}",
            std::fs::read_to_string(&log)
        )
    });
    (child, url)
}

/// Runs the Node client against `url`, its socket offering `subprotocol` (None: the client's
/// own default); its JSON.
fn node_check(url: &str, ns: &str, arg: &str, subprotocol: Option<&str>) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("node/foxglove_check.cjs");
    let out = Command::new("node")
        .arg(&script)
        .args([url, ns, arg])
        .args(subprotocol)
        .env("NODE_PATH", node_modules_with_foxglove())
        .stdin(Stdio::null())
        .output()
        .expect("run node (Node.js is needed)");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "foxglove_check.cjs printed no JSON ({e}):\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(out.status.success(), "foxglove_check.cjs failed: {v}");
    v
}

fn param_value(ns: &str, name: &str, key: &str) -> f64 {
    let v = r4_json(&["param", "get", name, key, "--namespace", ns]);
    v["value"].as_f64().unwrap_or_else(|| panic!("{v}"))
}

#[test]
fn foxgloves_own_client_sees_the_live_topics_swaps_and_tunes_a_gain_through_r4_foxglove() {
    let ns = unique_namespace("fox");
    let dir = TempDir::new("fox");
    let start = |b: &str, args: &[&str]| Daemon::start(b, &ns, args);
    let _ff = start("r4-controller", &["--name", "feedforward"]);
    let _ad = start("r4-controller", &["--name", "adaptive"]);
    let _tg = start("r4-trajgen", &["--cycles", "0"]);
    let _drv = start(
        "r4-driver",
        &["--mode", "realtime", "--activate", "adaptive"],
    );
    eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| s["driver"]["active_controller"] == "adaptive")
    })
    .unwrap_or_else(|| panic!("adaptive never became active: {:?}", status(&ns)));
    let (mut fox, url) = serve(&dir, &ns, &[]);
    // The swap below goes through the driver's gate, which compares the candidate's standby
    // commands over its last 1000 ticks: a loaded machine may start feedforward late.
    wait_standby(&ns, "feedforward", 1000);
    // The client as it comes: its own subprotocol, the older name of the SDK's.
    let v = node_check(&url, &ns, "feedforward", None);
    assert_eq!(
        v["subprotocol"], "foxglove.websocket.v1",
        "{}",
        v["subprotocol"]
    );
    // The services under the stack's namespace, as its topics are (not the default `r4`).
    let services: Vec<&str> = v["services"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let want: Vec<String> = ["swap", "status", "stop", "reset"]
        .iter()
        .map(|s| format!("/{ns}/{s}"))
        .collect();
    assert!(
        ns != "r4" && want.iter().all(|w| services.contains(&w.as_str())),
        "{services:?}"
    );

    // Channels: the MCAP log's topics and schemas, decoded by Foxglove's parsers.
    for s in [
        "state",
        "reference",
        "command",
        "driver_status",
        "logger_status",
        "events",
    ] {
        let c = &v["channels"][format!("/{ns}/{s}")];
        assert_eq!(c["encoding"], "cdr", "{s}: {c}");
        assert_eq!(c["schemaEncoding"], "ros2msg", "{s}: {c}");
    }
    let state = &v["first"][format!("/{ns}/state")];
    let tick = state["tick"].as_u64().unwrap();
    assert!(tick > 0, "{state}");
    assert_eq!(
        state["timestamp_ns"].as_u64(),
        Some(tick * 100_000),
        "log time = tick × Δt: {state}"
    );
    assert_eq!(state["q"].as_array().map(Vec::len), Some(4), "{state}");
    assert_eq!(
        tick % 50,
        0,
        "--rate-hz 200 at 10 kHz sends every 50th tick: {state}"
    );
    let cmd = &v["first"][format!("/{ns}/command")];
    assert!(
        ["adaptive", "feedforward"].contains(&cmd["controller"].as_str().unwrap()),
        "{cmd}"
    );
    let refs = &v["first"][format!("/{ns}/reference")];
    assert_eq!(refs["x_d"].as_array().map(Vec::len), Some(3), "{refs}");

    // Services: the status, a swap the driver makes, a swap it refuses.
    assert_eq!(v["status"]["ok"], true, "{}", v["status"]);
    assert!(
        v["status"]["body"]["controllers"].is_array(),
        "{}",
        v["status"]
    );
    println!("swap retries (refusals of timing): {}", v["swap_retries"]);
    assert_eq!(v["swap"]["ok"], true, "{}", v["swap"]);
    assert_eq!(v["swap"]["body"]["to"], "feedforward", "{}", v["swap"]);
    let switch_tick = v["swap"]["body"]["switch_tick"].as_u64().unwrap();
    let st = status(&ns).unwrap();
    assert_eq!(st["driver"]["last_swap"]["to"], "feedforward", "{st}");
    // a hold and resume since (a loaded machine) is recorded as a later switch to it
    assert!(
        st["driver"]["last_swap"]["tick"].as_u64() >= Some(switch_tick),
        "{st}"
    );
    assert_eq!(v["swap_unknown"]["ok"], false);
    assert!(
        v["swap_unknown"]["message"]
            .as_str()
            .unwrap()
            .contains("unknown controller"),
        "{}",
        v["swap_unknown"]
    );

    // The safety supervisor's stop and reset: a bad category refused with the reason, a stop
    // latched with its cause, r4 status agreeing, the reset accepted.
    assert_eq!(v["stop_bad"]["ok"], false, "{}", v["stop_bad"]);
    let why = v["stop_bad"]["message"].as_str().unwrap_or_default();
    assert!(why.contains("0, 1 or 2"), "{why}");
    assert_eq!(v["stop"]["ok"], true, "{}", v["stop"]);
    assert_eq!(
        v["stop"]["body"]["safety"]["kind"], "operator",
        "{}",
        v["stop"]
    );
    assert_eq!(v["stop"]["body"]["safety"]["category"], 2, "{}", v["stop"]);
    let stopped = &v["status_stopped"]["body"]["driver"]["safety"];
    assert_eq!(stopped["state"], "stopped", "{stopped}");
    assert_eq!(v["reset"]["ok"], true, "{}", v["reset"]);
    assert_eq!(
        v["reset"]["body"]["safety"]["state"], "ok",
        "{}",
        v["reset"]
    );
    assert_eq!(status(&ns).unwrap()["driver"]["safety"]["stops"], 1);
    // Both as live events on /NS/events, in the MCAP log's SafetyEvent schema.
    let ev = v["safety_events"].as_array().unwrap();
    let stop_tick = v["stop"]["body"]["safety"]["tick"].as_u64();
    assert_eq!(
        (ev[0]["event"].as_u64(), ev[0]["tick"].as_u64()),
        (Some(r4_bus::safety_event::STOP), stop_tick),
        "{ev:?}"
    );
    assert_eq!(ev[0]["kind_name"], "operator", "{ev:?}");
    assert_eq!(ev[0]["category"], 2, "{ev:?}");
    assert!(
        ev[0]["text"].as_str().unwrap().contains("operator"),
        "{ev:?}"
    );
    assert_eq!(
        ev[1]["event"].as_u64(),
        Some(r4_bus::safety_event::RESET),
        "{ev:?}"
    );

    // Parameters: every controller's gains; feedforward.kp set and read back, also by r4 param;
    // out of bounds: an error status, and nothing changed.
    let names: Vec<&str> = v["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for p in [
        "feedforward.kp",
        "feedforward.ki",
        "adaptive.kp",
        "adaptive.m_tot.gamma",
    ] {
        assert!(names.contains(&p), "{p} not in {names:?}");
    }
    assert_eq!(v["kp_before"], 8000.0);
    assert_eq!(v["kp_set_answer"], 9000.0);
    assert_eq!(v["kp_read_back"], 9000.0);
    assert_eq!(param_value(&ns, "feedforward", "kp"), 9000.0);
    assert_eq!(
        v["bad_status"]["level"], 2,
        "an error status: {}",
        v["bad_status"]
    );
    let msg = v["bad_status"]["message"].as_str().unwrap();
    assert!(
        msg.contains("out of bounds") && msg.contains("nothing changed"),
        "{msg}"
    );
    assert_eq!(v["kp_bad_answer"], 9000.0);
    assert_eq!(v["kp_after_bad"], 9000.0);
    assert_eq!(param_value(&ns, "feedforward", "kp"), 9000.0);
    let ev = &v["first"][format!("/{ns}/events")];
    assert_eq!(ev["key"], "kp", "{ev}");
    assert_eq!(ev["new"], 9000.0, "{ev}");
    assert_eq!(ev["origin"], "foxglove", "{ev}");

    // --read-only: channels, no parameters, no services; the client speaking the SDK's name of
    // the protocol this time, subscribing and decoding as before.
    let (mut ro, url) = serve(&dir, &ns, &["--read-only"]);
    let r = node_check(&url, &ns, "--read-only", Some("foxglove.sdk.v1"));
    assert_eq!(r["subprotocol"], "foxglove.sdk.v1", "{}", r["subprotocol"]);
    assert!(r["channels"][format!("/{ns}/state")].is_object(), "{r}");
    let state = &r["first"][format!("/{ns}/state")];
    assert_eq!(
        state["q"].as_array().map(Vec::len),
        Some(4),
        "decoded: {state}"
    );
    assert_eq!(r["services"], serde_json::json!([]), "{r}");
    let caps: Vec<&str> = r["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        !caps.contains(&"parameters") && !caps.contains(&"services"),
        "{caps:?}"
    );
    assert!(ro.stop(Duration::from_secs(10)).success());
    assert!(
        fox.stop(Duration::from_secs(10)).success(),
        "r4 foxglove ends cleanly at SIGTERM"
    );
}
