//! The Python controller package (python/, `r4_client`) in the stack: its layouts are the
//! Rust bus's, its model is the Rust model's, its example law runs in lockstep
//! deterministically and tracks like the Rust feedforward law without integral, it swaps in
//! and out make before break, and the driver's rules hold for it as for any controller.
//!
//! The package is installed into a virtual environment under the target directory as a user
//! would (`pip install ./python`: iceoryx2 0.10.0 and numpy from PyPI). `r4-controller --name
//! python-pd` execs `python3 -m r4_client.examples.pd`, so the stack's processes get that
//! environment's `bin` first in their PATH. The real-time test shares two cores with
//! everything else: it asserts behaviour, never a latency.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use r4_system_tests::*;
use serde_json::Value;

/// The shipped example instance (config/controllers/python-pd.toml).
const PYTHON_PD: &str = "python-pd";

// Its real-time tests run one at a time (`one_at_a_time`): two stacks would share the cores.

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// `r4 ARGS --json` with the r4_client environment first in PATH (for `r4-controller`'s exec
/// of an external controller); panics with the output when it fails.
fn r4_run_json(args: &[&str]) -> Value {
    r4_json_with_env(args, &[("PATH", path_with_r4_client())])
}

/// An instance started as `r4-controller --name NAME` (as `r4 run` and systemd start it),
/// with the r4_client environment first in PATH: for an external law it execs the program with
/// the R4_* contract, keeping its pid. Killed when dropped; its standard error goes to a file.
struct Instance {
    child: r4_child::Child,
    stderr: std::path::PathBuf,
    _dir: TempDir,
}

impl Instance {
    fn start(ns: &str, name: &str, config: Option<&TempDir>) -> Instance {
        let dir = TempDir::new("py-ctl");
        let stderr = dir.join("stderr");
        let mut cmd = Command::new(bin("r4-controller"));
        cmd.args(["--name", name]);
        if let Some(c) = config {
            cmd.arg("--config-dir").arg(&c.path);
        }
        cmd.env("R4_NAMESPACE", ns)
            .env("PATH", path_with_r4_client())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).expect("a file for stderr"));
        let child = r4_child::Child::spawn(format!("r4-controller --name {name}"), &mut cmd)
            .expect("start r4-controller");
        Instance {
            child,
            stderr,
            _dir: dir,
        }
    }

    /// What it wrote to standard error so far.
    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

/// A copy of the config with instance `name` = python-pd.toml (same [params]) running
/// `command` instead.
fn config_with_external(name: &str, command: &[&str]) -> TempDir {
    let config = config_copy("py-external");
    let pd = std::fs::read_to_string(config.join("controllers/python-pd.toml")).unwrap();
    let shipped = r#"command = ["python3", "-m", "r4_client.examples.pd"]"#;
    assert!(
        pd.contains(shipped),
        "python-pd.toml changed: update this test"
    );
    let quoted: Vec<String> = command.iter().map(|a| format!("{a:?}")).collect();
    let file = pd.replace(shipped, &format!("command = [{}]", quoted.join(", ")));
    std::fs::write(config.join(&format!("controllers/{name}.toml")), file).unwrap();
    config
}

/// Runs `python -m r4_client.schema_check FILE`: (exit status 0, what it printed).
fn schema_check(file: &Path) -> (bool, String) {
    let out = Command::new(python_with_r4_client())
        .args(["-m", "r4_client.schema_check"])
        .arg(file)
        .output()
        .expect("run r4_client.schema_check");
    (out.status.success(), text(&out))
}

#[test]
fn python_unit_tests_pass() {
    let out = Command::new(python_with_r4_client())
        .args(["-m", "unittest", "discover", "-s", "tests", "-v"])
        .current_dir(python_package_dir())
        .output()
        .expect("run the Python unit tests");
    println!("{}", text(&out));
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn python_layouts_equal_r4_schema_and_a_rust_field_changed_without_its_mirror_is_caught() {
    let dir = TempDir::new("py-schema");
    let schema = r4(&["schema", "--json"]).stdout;
    let file = dir.join("schema.json");
    std::fs::write(&file, &schema).unwrap();
    let (ok, out) = schema_check(&file);
    println!("{out}");
    assert!(
        ok,
        "the Python mirrors differ from r4 schema --json:\n{out}"
    );
    assert!(out.contains("r4_client matches the Rust bus"), "{out}");

    // This is what a change of a Rust sample without its Python mirror looks like to the
    // checker: here State gets a fifth joint (`q: [f64; 5]`), so q grows by 8 bytes and
    // every later field moves by 8, as `r4 schema --json` would print it after that change.
    let mut v: Value = serde_json::from_slice(&schema).unwrap();
    let types = v["types"].as_array_mut().unwrap();
    let state = types.iter_mut().find(|t| t["name"] == "State").unwrap();
    let q_offset = state["fields"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["name"] == "q")
        .map(|f| u(&f["offset"]))
        .unwrap();
    for field in state["fields"].as_array_mut().unwrap() {
        if field["name"] == "q" {
            field["array_len"] = 5.into();
            field["size"] = 40.into();
        } else if u(&field["offset"]) > q_offset {
            field["offset"] = (u(&field["offset"]) + 8).into();
        }
    }
    state["size"] = (u(&state["size"]) + 8).into();
    let drifted = dir.join("state-q5.json");
    std::fs::write(&drifted, serde_json::to_vec(&v).unwrap()).unwrap();
    let (ok, out) = schema_check(&drifted);
    println!("{out}");
    assert!(!ok, "a fifth joint in State went unnoticed:\n{out}");
    assert!(
        out.contains("State.q: array_len is 5 in Rust, 4 in Python"),
        "{out}"
    );
    assert!(out.contains("State.q_dot: offset"), "{out}");
    assert!(
        out.contains("State: size is 264 in Rust, 256 in Python"),
        "{out}"
    );

    // A renamed Rust field (same size, same offsets: iceoryx2 would not notice, the numbers
    // would be read under the wrong name) is caught too.
    let mut v: Value = serde_json::from_slice(&schema).unwrap();
    let reference = v["types"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|t| t["name"] == "Reference")
        .unwrap();
    for field in reference["fields"].as_array_mut().unwrap() {
        if field["name"] == "x_ddot_d" {
            field["name"] = "x_acc_d".into();
        }
    }
    let renamed = dir.join("reference-renamed.json");
    std::fs::write(&renamed, serde_json::to_vec(&v).unwrap()).unwrap();
    let (ok, out) = schema_check(&renamed);
    println!("{out}");
    assert!(!ok, "a renamed Reference field went unnoticed:\n{out}");
    assert!(
        out.contains("Reference.x_acc_d: field of the Rust type, missing in Python"),
        "{out}"
    );
    assert!(out.contains("Reference.x_ddot_d"), "{out}");

    // The control service's payloads and limits, which r4_client.control asks the driver
    // with, are compared too: a new ControlRequest version and another client limit are
    // caught, and no type of the schema goes unmirrored.
    assert!(!out.contains("not mirrored"), "{out}");
    let mut v: Value = serde_json::from_slice(&schema).unwrap();
    let request = v["types"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|t| t["name"] == "ControlRequest")
        .expect("ControlRequest in r4 schema --json");
    request["type_name"] = "r4.ControlRequest.v5".into();
    v["control"]["max_clients"] = 9.into();
    let control = dir.join("control-v5.json");
    std::fs::write(&control, serde_json::to_vec(&v).unwrap()).unwrap();
    let (ok, out) = schema_check(&control);
    println!("{out}");
    assert!(!ok, "a new ControlRequest went unnoticed:\n{out}");
    assert!(
        out.contains(
            "ControlRequest: type_name is 'r4.ControlRequest.v5' in Rust, \
             'r4.ControlRequest.v4' in Python"
        ),
        "{out}"
    );
    assert!(
        out.contains("control.max_clients: 9 in Rust, 8 in Python"),
        "{out}"
    );
}

#[test]
fn python_jm_equals_the_rust_jacobian_and_finite_differences_of_the_rust_ik() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/r4_check_model.py");
    let out = Command::new(python_with_r4_client())
        .arg(&script)
        .arg(bin("r4"))
        .output()
        .expect("run r4_check_model.py");
    println!("{}", text(&out));
    assert!(out.status.success(), "{}", text(&out));
}

fn rmse_total(v: &Value) -> f64 {
    f(&v["rmse_m"]["total"])
}

#[test]
fn python_pd_in_lockstep_twice_gives_one_trace_and_tracks_like_the_rust_feedforward_law_without_integral()
 {
    let run = |ns: &str| {
        r4_run_json(&[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            ns,
            "--scenario",
            "paper-20g-200g",
            "--controller",
            PYTHON_PD,
        ])
    };
    let (ns_a, ns_b) = (unique_namespace("py-ls"), unique_namespace("py-ls"));
    let (a, b) = (run(&ns_a), run(&ns_b));
    for v in [&a, &b] {
        assert_eq!(v["missed_ticks"], 0, "{v}");
        assert_eq!(v["rejected_commands"], 0, "{v}");
        assert_eq!(v["lost_samples"], 0, "{v}");
        assert_eq!(v["missing_references"], 0, "{v}");
    }
    assert_eq!(
        a["trace_sha256"], b["trace_sha256"],
        "two lockstep runs of the Python controller differ"
    );
    for ns in [&ns_a, &ns_b] {
        let left = namespace_resources(ns);
        assert!(left.is_empty(), "the run left iceoryx2 resources: {left:?}");
    }

    // The same law in Rust: feedforward.toml with K_i = 0, in process (r4 sim computes what
    // r4 run does, bit for bit: the golden test).
    let config = config_copy("py-ff-ki0");
    let ff = std::fs::read_to_string(config.join("controllers/feedforward.toml")).unwrap();
    let ki0: String = ff
        .lines()
        .map(|l| if l.starts_with("ki ") { "ki = 0.0" } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(ki0, ff);
    std::fs::write(config.join("controllers/feedforward-ki0.toml"), ki0).unwrap();
    let rust = r4_json(&[
        "sim",
        "--config-dir",
        &config.path.display().to_string(),
        "--scenario",
        "paper-20g-200g",
        "--controller",
        "feedforward-ki0",
    ]);
    let (py, rs) = (rmse_total(&a), rmse_total(&rust));
    let rel = (py - rs).abs() / rs;
    println!(
        "paper-20g-200g total RMSE: Python PD {:.4} mm, Rust feedforward (ki = 0) {:.4} mm, relative difference {rel:.2e}; {} ticks/s (steady {})",
        py * 1e3,
        rs * 1e3,
        a["ticks_per_s"],
        a["steady_ticks_per_s"]
    );
    // Bound, 4.5 mm: on this scenario the Rust dual-space law tracks at 3.94 mm with K_i = 600
    // (as shipped) and 3.93 mm with K_i = 0, the adaptive law at 4.11 mm; the same PD without
    // the Cartesian feedforward K_ffc ẍ_d gives 17 mm, without any feedforward 31 mm. So any
    // feedforward term lost or wrong fails it, with room above the law's own figure.
    assert!(py < 4.5e-3, "RMSE {py} m");
    // The same law computed in another order (numpy, H by the adjugate): the traces differ in
    // the last bits of the torques, but on this plant the RMSE agreed to every printed digit
    // (relative difference 0 when measured). 1e-6 is far above that and far below what a
    // real difference of the laws gives: K_d 0.1 % off moves this RMSE by 5.5e-4.
    assert!(
        rel < 1e-6,
        "Python {py} m against Rust {rs} m: not the same law"
    );
}

/// A config folder whose scenario `python-round-trip` is paper-20g-200g with swaps to
/// python-pd at `k1` and back to adaptive at `k2`.
fn round_trip_config(k1: u64, k2: u64) -> TempDir {
    let config = config_copy("py-round-trip");
    let base = std::fs::read_to_string(config.join("scenarios/paper-20g-200g.toml")).unwrap();
    let scenario = format!(
        "{}\n[[events]]\ntick = {k1}\nswap_to = \"{PYTHON_PD}\"\n\n[[events]]\ntick = {k2}\nswap_to = \"adaptive\"\n",
        base.replace(
            "description = \"paper section IV",
            "description = \"adaptive -> python-pd -> adaptive; paper section IV"
        )
    );
    std::fs::write(config.join("scenarios/python-round-trip.toml"), scenario).unwrap();
    config
}

#[test]
fn adaptive_to_python_and_back_in_lockstep_misses_no_tick_and_is_deterministic() {
    // K1 in the middle of move 3 of the first cycle, K2 in the middle of move 2 of the second.
    let (k1, k2) = (2500, 5500);
    let config = round_trip_config(k1, k2);
    let dir = config.path.display().to_string();
    let run = || {
        let ns = unique_namespace("py-swap");
        r4_run_json(&[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            &ns,
            "--config-dir",
            &dir,
            "--scenario",
            "python-round-trip",
            "--controller",
            "adaptive",
        ])
    };
    let (a, b) = (run(), run());
    for v in [&a, &b] {
        // r4 run itself refuses a run whose scheduled swap did not happen.
        assert_eq!(v["missed_ticks"], 0, "{v}");
        assert_eq!(v["rejected_commands"], 0, "{v}");
        assert_eq!(v["lost_samples"], 0, "{v}");
        let (step, tracking) = (f(&v["last_swap_step_nm"]), f(&v["max_tracking_step_nm"]));
        println!(
            "back to adaptive at tick {k2}: torque step {step:.4} N·m, largest tick-to-tick change in tracking {tracking:.4} N·m; RMSE {:.4} mm",
            rmse_total(v) * 1e3
        );
        assert!(
            step <= tracking,
            "the swap back is a bump: {step} > {tracking}"
        );
    }
    assert_eq!(
        a["trace_sha256"], b["trace_sha256"],
        "the round trip through the Python controller is not deterministic"
    );
}

#[test]
fn python_commands_with_nan_or_stale_ticks_are_refused_by_r4_client_and_rejected_and_counted_by_the_driver()
 {
    let ns = unique_namespace("py-bad");
    let name = "python-hostile";
    let bad_ticks: u64 = 400;
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &[
            "--mode",
            "lockstep",
            "--activate",
            name,
            "--ticks",
            "1000000",
        ],
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/r4_hostile.py");
    let script = script.display().to_string();
    let config = config_with_external(name, &["python3", &script, &bad_ticks.to_string()]);
    let mut py = Instance::start(&ns, name, Some(&config));
    // Its counts, once every bad command is out (it then sends valid ones only).
    let mut line = String::new();
    BufReader::new(py.child.take_stdout().unwrap())
        .read_line(&mut line)
        .unwrap();
    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| {
        py.child.stop(Duration::from_secs(5));
        panic!(
            "the hostile controller printed no counts ({e}): {line:?}\n{}",
            py.stderr()
        )
    });
    println!("hostile controller: {v}");
    assert_eq!(u(&v["bad_sent"]), bad_ticks, "{v}");
    assert_eq!(u(&v["nan_sent"]), bad_ticks / 2, "{v}");
    assert_eq!(u(&v["stale_sent"]), bad_ticks / 2, "{v}");
    // r4_client refused every one of them before the check was turned off.
    assert_eq!(u(&v["refused_locally"]), bad_ticks, "{v}");
    // What the driver applied over each tick was the valid command, bit for bit, or after a
    // NaN (the tick's answer, rejected) the torque of the tick before: never a NaN, never the
    // stale one.
    assert_eq!(
        u(&v["nonfinite_applied"]),
        0,
        "a NaN reached the motors: {v}"
    );
    assert_eq!(
        u(&v["applied_mismatch"]),
        0,
        "a bad command was applied: {v}"
    );
    assert!(u(&v["applied_checked"]) >= bad_ticks - 2, "{v}");
    assert!(u(&v["repeated_after_nan"]) >= bad_ticks / 2 - 2, "{v}");
    // The driver rejected and counted each bad command and the valid duplicate after each NaN
    // (the first command for a tick is its answer), and only those.
    let s = eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| u(&s["driver"]["tick"]) > bad_ticks + 200)
    })
    .unwrap_or_else(|| panic!("the driver did not go on: {:?}", status(&ns)));
    let c = s["controllers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("{name} unknown to the driver: {s}"));
    println!("driver: {}", s["driver"]);
    assert_eq!(u(&c["rejected"]), bad_ticks + bad_ticks / 2, "{c}");
    assert_eq!(c["last_reject"], "stale tick", "{c}");
    assert_eq!(c["state"], "active", "{c}");
    assert_eq!(
        u(&s["driver"]["rejected_commands"]),
        bad_ticks + bad_ticks / 2,
        "{s}"
    );
    assert_eq!(u(&s["driver"]["missed_ticks"]), 0, "{s}");
    assert!(
        py.child.stop(Duration::from_secs(10)).success(),
        "SIGTERM ends it cleanly: {}",
        py.stderr()
    );
}

/// A copy of the config at 1 kHz with a 900 µs command budget (robot.toml), everything else
/// as shipped.
/// Issue 27, defect 3: an instance whose every command is rejected (NaN) stalled a lockstep
/// run: the driver waited its whole timeout for a command it had already received and
/// rejected, took the instance as lost, saw it return and waited again (`--timeout-s 60` ended
/// at tick 9 of 4001). A rejected command is the instance's answer: the run goes on at its
/// pace, and the swap to it is refused at its tick with the reason in `--json`.
#[test]
fn an_instance_sending_only_nan_neither_stalls_a_lockstep_run_nor_is_swapped_in() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/r4_nan.py");
    let config = config_with_external("py-nan", &["python3", &script.display().to_string()]);
    let ns = unique_namespace("py-nan");
    let dir = config.path.display().to_string();
    // Bounded, as the hang it was is not: a healthy run takes seconds.
    let out = Command::new(bin("r4"))
        .args([
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            &ns,
            "--config-dir",
            &dir,
            "--controller",
            "adaptive",
            "--swap-to",
            "py-nan",
            "--swap-at-tick",
            "3000",
            "--timeout-s",
            "120",
            "--json",
        ])
        .env("PATH", path_with_r4_client())
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    let v: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no JSON ({e}): {}", text(&out)));
    assert!(out.status.success(), "{}", text(&out));
    // The swap was decided at its tick and recorded with its reason, not lost in a warning.
    let swaps = v["swaps"].as_array().unwrap_or_else(|| panic!("{v}"));
    assert_eq!(swaps.len(), 1, "{v}");
    let r = &swaps[0];
    assert_eq!(
        (r["outcome"].as_str(), r["tick"].as_u64()),
        (Some("refused"), Some(3000)),
        "{r}"
    );
    let reason = r["reason"].as_str().unwrap_or_default();
    assert!(
        reason.starts_with("py-nan not healthy: 0 valid commands in a row"),
        "{r}"
    );
    assert_eq!(v["swaps_refused"], 1, "{v}");
    assert_eq!(u(&v["ticks"]), 8001, "the run went to its end: {v}");
    assert_eq!(
        u(&v["rejected_commands"]),
        8001,
        "every NaN answer rejected, one a tick: {v}"
    );
    assert_eq!(v["missed_ticks"], 0, "{v}");
}

fn one_khz_config() -> TempDir {
    let config = config_copy("py-1khz");
    at_one_khz(&config);
    config
}

/// The States and `me`'s latest command tick from what the tick log holds now.
fn drain_commands(
    log: &mut r4_bus::Subscriber<r4_bus::TickLog>,
    me: r4_bus::Name,
    states: &mut std::collections::HashMap<u64, r4_bus::State>,
    last: &mut Option<u64>,
) {
    log.drain(|b| {
        for r in b.records() {
            states.insert(r.state.tick, r.state);
        }
        for c in b.commands().iter().filter(|c| c.controller == me) {
            *last = (*last).max(Some(c.tick));
        }
    })
    .unwrap();
}

#[test]
fn killing_the_active_python_controller_holds_within_5_ticks_and_the_driver_stays_up() {
    // Real time at 1 kHz with a 900 µs command budget, python-pd at SCHED_FIFO 70 on CPU 0
    // (r4-controller --rt-priority/--cpu; the driver is at 80 on CPU 1). On this shared 2-core
    // machine the Python controller answers State(k) in 100-300 µs (p50, more when another
    // process has its caches), far above the shipped 40 µs budget at 10 kHz: there the driver
    // holds it for missed deadlines and resumes it hundreds of times a second, and a kill
    // could not be made while it is active. What is tested is the driver's rule, which does
    // not depend on the period: the active controller's death means hold within
    // missed_ticks_to_hold (5) ticks, and the driver stays up.
    let _g = one_at_a_time();
    let ns = unique_namespace("py-kill");
    let config = one_khz_config();
    let dir = config.path.display().to_string();
    let common = ["--config-dir", dir.as_str()];
    let start_python = || {
        let mut cmd = Command::new(bin("r4-controller"));
        cmd.args(["--name", PYTHON_PD, "--rt-priority", "70", "--cpu", "0"])
            .args(common)
            .env("R4_NAMESPACE", &ns)
            .env("PATH", path_with_r4_client())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        r4_child::Child::spawn("r4-controller --name python-pd", &mut cmd)
            .expect("start r4-controller")
    };
    let mut py = start_python();
    let mut tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0", common[0], common[1]]);
    let mut drv = Daemon::start(
        "r4-driver",
        &ns,
        &[
            "--mode",
            "realtime",
            "--activate",
            PYTHON_PD,
            common[0],
            common[1],
        ],
    );
    // Every State and every command that reached the driver, from its tick log: whether
    // python-pd was active at its last command, i.e. when it died.
    let probe = r4_bus::Bus::open(&ns, "test-probe").unwrap();
    let mut log = probe.subscriber::<r4_bus::TickLog>(1024).unwrap();
    let me = r4_bus::Name::new(PYTHON_PD).unwrap();
    let bound = 5; // robot.toml: driver.missed_ticks_to_hold
    let (mut kills, mut attempts) = (Vec::new(), 0);
    while kills.len() < 3 {
        attempts += 1;
        assert!(
            attempts <= 10,
            "python-pd was never active when it was killed, in {} attempts",
            attempts - 1
        );
        eventually(Duration::from_secs(60), || {
            status(&ns).filter(|s| s["driver"]["active_controller"] == PYTHON_PD)
        })
        .unwrap_or_else(|| panic!("python-pd never became active: {:?}", status(&ns)));
        // Everything up to the kill is kept: the tick log is batched, so python-pd's last
        // command may have been published before this line.
        let (mut states, mut last) = (std::collections::HashMap::new(), None);
        drain_commands(&mut log, me, &mut states, &mut last);
        // SIGKILL. `r4-controller` execs the Python program: its pid is the controller's.
        py.kill();
        let held = eventually(Duration::from_secs(10), || {
            status(&ns).filter(|s| s["driver"]["fallback"] == "hold (controller died)")
        })
        .unwrap_or_else(|| panic!("the driver did not hold: {:?}", status(&ns)));
        let ticks = u(&held["driver"]["last_loss_to_hold_ticks"]);
        assert!(held["driver"]["active_controller"].is_null(), "{held}");
        assert!(
            ticks <= bound,
            "{ticks} ticks from the loss to the hold: {held}"
        );
        let entry = controller(&held, PYTHON_PD).unwrap_or_else(|| panic!("{held}"));
        assert_eq!(entry["state"], "lost", "{entry}");
        // The driver stays up and keeps ticking.
        let t0 = u(&held["driver"]["tick"]);
        eventually(Duration::from_secs(10), || {
            status(&ns).filter(|s| u(&s["driver"]["tick"]) > t0 + 100)
        })
        .unwrap_or_else(|| panic!("the driver stopped ticking: {:?}", status(&ns)));
        assert!(drv.is_running() && tg.is_running());
        // Its last command, and whether the driver applied it as the active one's.
        drain_commands(&mut log, me, &mut states, &mut last);
        let k = last.expect("python-pd's commands in the tick log");
        let at_death = states
            .get(&k)
            .expect("its last command's State in the tick log");
        let active =
            at_death.active == me && at_death.driver_flags & r4_bus::driver_flags::HOLD == 0;
        println!(
            "attempt {attempts}: last command for tick {k}, {}; {ticks} ticks from the loss to the hold",
            if active {
                "active"
            } else {
                "not active (the machine had stalled it: not counted)"
            }
        );
        if active {
            kills.push(ticks);
        }
        // A restarted controller re-attaches in standby and is swapped in again.
        py = start_python();
        wait_standby(&ns, PYTHON_PD, 20);
        swap(&ns, PYTHON_PD, &[]).switched();
    }
    println!(
        "ticks from the death of the active python-pd to the hold: {kills:?} ({attempts} attempts)"
    );
    assert!(drv.is_running(), "the driver stayed up");
    assert!(py.stop(Duration::from_secs(10)).success());
    let left = namespace_resources(&ns);
    assert!(!left.iter().any(|r| r.contains("(dead)")), "{left:?}");
}

#[test]
fn a_second_python_controller_of_the_same_name_is_refused_naming_the_first() {
    let ns = unique_namespace("py-claim");
    let mut first = Instance::start(&ns, PYTHON_PD, None);
    // Up once it says so (its role is claimed before that line).
    eventually(Duration::from_secs(30), || {
        first
            .stderr()
            .contains("standby until the driver")
            .then_some(())
    })
    .unwrap_or_else(|| panic!("the first controller never came up: {}", first.stderr()));
    let mut second = Instance::start(&ns, PYTHON_PD, None);
    let status = second
        .child
        .wait_for(Duration::from_secs(60))
        .expect("the second controller must exit");
    let err = second.stderr();
    println!("{err}");
    assert!(!status.success(), "a second python-pd ran: {err}");
    assert!(
        err.contains(&format!(
            "`controller/{PYTHON_PD}` already runs in namespace {ns}"
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!("(process {})", first.child.pid())),
        "{err}"
    );
    assert!(!err.contains("Traceback"), "an error is a sentence: {err}");
    assert!(first.child.is_running(), "the first one goes on");
    assert!(
        first.child.stop(Duration::from_secs(10)).success(),
        "SIGTERM ends it cleanly: {}",
        first.stderr()
    );
}

#[test]
fn a_python_controller_on_another_period_than_the_driver_stops_with_a_clear_error() {
    let ns = unique_namespace("py-dt");
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &[
            "--mode",
            "lockstep",
            "--activate",
            PYTHON_PD,
            "--ticks",
            "1000",
        ],
    );
    // The controller's robot.toml says 5 kHz, the driver's (the built-in one) 10 kHz.
    let config = config_copy("py-dt");
    edit_config(&config, "robot.toml", "dt_s = 1e-4 ", "dt_s = 2e-4 ");
    let mut py = Instance::start(&ns, PYTHON_PD, Some(&config));
    let status = py
        .child
        .wait_for(Duration::from_secs(60))
        .expect("the controller must stop");
    let err = py.stderr();
    println!("{err}");
    assert!(!status.success(), "{err}");
    assert!(
        err.contains("the driver runs at Δt = 0.0001 s, this controller at 0.0002 s"),
        "{err}"
    );
}

#[test]
fn a_python_controller_started_without_its_environment_says_how_to_start_it() {
    let out = Command::new(python_with_r4_client())
        .args(["-m", "r4_client.examples.pd"])
        .env_remove("R4_NAMESPACE")
        .env_remove("R4_CONTROLLER")
        .env_remove("R4_DT")
        .env_remove("R4_POLL_US")
        .env_remove("R4_LOCKSTEP_TIMEOUT_MS")
        .env_remove("R4_ROBOT_JSON")
        .env_remove("R4_PARAMS_JSON")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    println!("{err}");
    assert!(!out.status.success());
    assert!(err.contains("R4_CONTROLLER, R4_DT, R4_POLL_US"), "{err}");
    assert!(err.contains("r4-controller --name NAME"), "{err}");
    assert!(!err.contains("Traceback"), "an error is a sentence: {err}");
}

#[test]
fn python_pd_under_systemd_says_ready_once_up_and_stopping_at_sigterm() {
    // r4-controller@python-pd.service is Type=notify and the Python program takes
    // r4-controller's place in it (exec): the program itself must send READY=1 and STOPPING=1
    // to the socket systemd names in NOTIFY_SOCKET.
    let dir = TempDir::new("py-notify");
    let path = dir.join("notify");
    let socket = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let ns = unique_namespace("py-notify");
    let mut cmd = Command::new(bin("r4-controller"));
    cmd.args(["--name", PYTHON_PD])
        .env("R4_NAMESPACE", &ns)
        .env("NOTIFY_SOCKET", &path)
        .env("PATH", path_with_r4_client())
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    let mut py = r4_child::Child::spawn("r4-controller --name python-pd", &mut cmd).unwrap();
    let mut buf = [0u8; 256];
    let mut next = || {
        let n = socket.recv(&mut buf).expect("a notification within 60 s");
        String::from_utf8_lossy(&buf[..n]).to_string()
    };
    assert_eq!(next(), "READY=1");
    // Up means its ports exist: the node is on the bus.
    let node = format!("node {ns}/controller/{PYTHON_PD} (alive)");
    assert!(namespace_resources(&ns).contains(&node));
    py.signal(libc::SIGTERM);
    assert_eq!(next(), "STOPPING=1");
    let ended = py.wait_for(Duration::from_secs(10)).expect("it exits");
    assert!(ended.success(), "{ended}");
}

/// The Python example's own gains are live parameters as a built-in law's are: `r4 param`
/// lists them with the bounds of the file's `[tunable]`, a change applies after the tick it
/// was taken at (ramped if asked), refusals change nothing, and each change is in the
/// controller's journal and in the MCAP (`/r4/events`, read by the Python MCAP reader and by
/// `r4 report`). At 1 kHz (as the kill test, for the same reason).
#[test]
fn python_pd_s_gains_are_live_parameters_refused_out_of_bounds_and_logged() {
    let _g = one_at_a_time();
    let ns = unique_namespace("py-gains");
    let config = one_khz_config();
    let pd = config.join("controllers/python-pd.toml");
    let mut file = std::fs::read_to_string(&pd).unwrap();
    file.push_str("\n[tunable]\nkp = [0.0, 20000.0]\n");
    std::fs::write(&pd, file).unwrap();
    let dir = config.path.display().to_string();
    let common = ["--config-dir", dir.as_str()];
    let py = Instance::start(&ns, PYTHON_PD, Some(&config));
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0", common[0], common[1]]);
    let mcap = config.join("gains.mcap");
    let out = mcap.display().to_string();
    let logger = Daemon::start("r4-logger", &ns, &["--out", &out, common[0], common[1]]);
    wait_logger_attached(&ns);
    let args = ["--mode", "realtime", "--activate", PYTHON_PD];
    let drv = Daemon::start("r4-driver", &ns, &[&args[..], &common[..]].concat());
    eventually(Duration::from_secs(60), || {
        status(&ns).filter(|s| s["driver"]["active_controller"] == PYTHON_PD)
    })
    .unwrap_or_else(|| panic!("python-pd never became active: {:?}", status(&ns)));

    let keys = ["kp", "kd", "k_ffc", "k_ffj"];
    let made = exercise_live_gains(&ns, PYTHON_PD, &keys, ("kp", 20000.0));
    wait_changes_logged(&ns, &made);
    assert!(drv.stop(), "the driver stopped cleanly");
    let mut py = py;
    assert!(py.child.stop(Duration::from_secs(10)).success());
    assert!(tg.stop() && logger.stop());
    check_gain_changes_recorded(&made, &py.stderr(), &mcap, &ns, 1_000_000);
}
