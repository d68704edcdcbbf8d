//! The driver's EtherCAT backend end to end: `r4 run --backend ethercat-emulated` makes a
//! network namespace and a veth pair, starts the emulated segment (r4-ecat-sim) at its far
//! end and the stack with the driver's ethercrab master at the near end. Judged by tools we did
//! not write: Wireshark's dissector (tshark) for the frames, and `r4 sim` for the results.
//!
//! Needs root (namespaces, raw sockets) and tshark: without them a test fails, naming what is
//! missing (README's test command, tools/test.sh, runs as root and installs tshark).

use std::collections::BTreeSet;
use std::process::{Command, Stdio};
use std::time::Duration;

use r4_system_tests::*;

// One emulated segment at a time (`one_at_a_time`): each run keeps both cores busy.

/// Fails the test unless it runs as root.
fn needs_root() {
    need::root("a network namespace, a veth pair, raw sockets");
}

/// `r4 run --backend ethercat-emulated --mode lockstep` with `extra`, in `namespace`:
/// (success, stdout, stderr).
fn run_emulated(namespace: &str, extra: &[&str]) -> (bool, String, String) {
    run_emulated_logging(namespace, extra, "warn")
}

fn run_emulated_logging(namespace: &str, extra: &[&str], log: &str) -> (bool, String, String) {
    let out = Command::new(bin("r4"))
        .env("RUST_LOG", log)
        .args([
            "run",
            "--backend",
            "ethercat-emulated",
            "--mode",
            "lockstep",
            "--namespace",
            namespace,
        ])
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(stdout: &str, stderr: &str) -> serde_json::Value {
    serde_json::from_str(stdout)
        .unwrap_or_else(|e| panic!("no JSON ({e}): {stdout}\nstderr:\n{stderr}"))
}

/// Lines of `tshark -r FILE -Y FILTER -T fields -e FIELD…`.
fn tshark(file: &std::path::Path, filter: &str, fields: &[&str]) -> Vec<String> {
    let mut cmd = Command::new(need::tool("tshark", "tshark"));
    cmd.arg("-r").arg(file).args(["-Y", filter, "-T", "fields"]);
    for f in fields {
        cmd.args(["-e", f]);
    }
    let out = cmd.stdin(Stdio::null()).output().expect("run tshark");
    assert!(
        out.status.success(),
        "tshark failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect()
}

fn rel_diff(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

#[test]
fn lockstep_runs_on_an_emulated_segment_repeat_bit_for_bit_track_like_r4_sim_and_decode_in_tshark()
{
    needs_root();
    let _one = one_at_a_time();
    let dir = TempDir::new("ecat-lockstep");
    let pcap = dir.join("run.pcap");
    let ns = unique_namespace("ecat");
    let pcap_arg = pcap.display().to_string();
    let (ok, out, err) = run_emulated(&ns, &["--json", "--pcap", &pcap_arg]);
    assert!(ok, "{err}");
    let a = json(&out, &err);
    let (ok, out, err) = run_emulated_logging(&unique_namespace("ecat"), &["--json"], "info");
    assert!(ok, "{err}");
    let b = json(&out, &err);
    // The driver's loop, process-data exchanges included, allocates nothing (its own audit,
    // the same line as the controller's).
    let audits: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("control loop after warm-up"))
        .collect();
    assert_eq!(audits.len(), 2, "driver and controller audits: {err}");
    for a in &audits {
        assert!(a.contains(" 0 system allocations"), "{a}");
    }
    assert_eq!(a["trace_sha256"], b["trace_sha256"], "two runs, two traces");
    assert_eq!(a["backend"], "ethercat-emulated");
    let e = &a["ethercat"];
    assert_eq!(e["slaves"], 4, "{e}");
    assert_eq!(
        e["cycles"], a["ticks"],
        "one process-data exchange per tick: {e}"
    );
    assert_eq!(e["wkc_errors"], 0, "{e}");
    assert_eq!(e["faults"], 0, "{e}");

    // The same experiment in one process on the simulator: the drives quantise torque to
    // 1/1000 of their rated torque (0.04 N·m), the rest is the same plant.
    let sim = r4_json(&["sim"]);
    assert_ne!(
        sim["trace_sha256"], a["trace_sha256"],
        "quantisation must show"
    );
    for key in ["rmse_m", "p2p_m"] {
        for axis in ["x", "y", "z"] {
            let (got, want) = (
                a[key][axis].as_f64().unwrap(),
                sim[key][axis].as_f64().unwrap(),
            );
            assert!(
                rel_diff(got, want) < 0.05,
                "{key}.{axis}: {got} on EtherCAT, {want} in r4 sim"
            );
        }
    }
    let (got, want) = (
        a["m_hat_final_kg"].as_f64().unwrap(),
        sim["m_hat_final_kg"].as_f64().unwrap(),
    );
    assert!(rel_diff(got, want) < 0.05, "M̂ {got} vs {want}");
    println!(
        "torque quantisation: RMSE {:.7} m on EtherCAT, {:.7} m in r4 sim ({:+.4} %)",
        a["rmse_m"]["total"].as_f64().unwrap(),
        sim["rmse_m"]["total"].as_f64().unwrap(),
        100.0
            * (a["rmse_m"]["total"].as_f64().unwrap() / sim["rmse_m"]["total"].as_f64().unwrap()
                - 1.0)
    );

    // Wireshark's dissector: every frame EtherCAT, none malformed, one LRW per tick at least,
    // each answered with the full working counter (3 per drive) once the drives are up.
    let malformed = tshark(&pcap, "_ws.malformed", &["frame.number"]);
    assert!(malformed.is_empty(), "malformed frames: {malformed:?}");
    let all = tshark(&pcap, "", &["frame.number"]).len();
    let ecat = tshark(&pcap, "ecat", &["frame.number"]).len();
    assert_eq!(all, ecat, "every captured frame is EtherCAT");
    let lrw_answers = tshark(
        &pcap,
        "ecat.cmd == 12 && eth.src == 12:10:10:10:10:10",
        &["ecat.cnt"],
    );
    let ticks = a["ticks"].as_u64().unwrap() as usize;
    assert!(
        lrw_answers.len() >= ticks,
        "{} LRW answers",
        lrw_answers.len()
    );
    let full = lrw_answers
        .iter()
        .filter(|l| l.split(',').next() == Some("12"))
        .count();
    assert!(
        full >= ticks,
        "{full} LRWs with working counter 12 of {ticks} ticks"
    );
    drives_are_disabled_before_the_bus_leaves_op(&pcap);
}

/// The statuswords of the four drives in an LRW answer: ethercrab's image holds the inputs
/// first, 19 bytes per drive (r4-cia402's `TxPdo::LEN`), the statusword in the first two (little-endian).
fn statuswords(lrw_data_hex: &str) -> Option<[u16; 4]> {
    const IN: usize = 19; // r4_cia402::TxPdo::LEN
    let b: Vec<u8> = (0..lrw_data_hex.len() / 2)
        .map(|i| u8::from_str_radix(&lrw_data_hex[2 * i..2 * i + 2], 16).ok())
        .collect::<Option<_>>()?;
    (b.len() >= 4 * IN)
        .then(|| std::array::from_fn(|i| u16::from_le_bytes([b[IN * i], b[IN * i + 1]])))
}

/// From the capture: while the robot moved the drives were Operation Enabled, and on stop
/// every drive was Switch On Disabled in the last exchange before the first request to leave
/// OP (AL control 0x0120 ← SAFE-OP, as Wireshark decodes it).
fn drives_are_disabled_before_the_bus_leaves_op(pcap: &std::path::Path) {
    let replies = tshark(
        pcap,
        "eth.src == 12:10:10:10:10:10",
        &["ecat.cmd", "ecat.reg.alctrl", "ecat.data"],
    );
    let mut last: Option<[u16; 4]> = None;
    let mut enabled_seen = false;
    for line in &replies {
        let f: Vec<&str> = line.split('\t').collect();
        let field = |i: usize| f.get(i).copied().unwrap_or("");
        if field(0).starts_with("0x0c") {
            last = statuswords(field(2).split(',').next().unwrap_or(""));
            // Operation Enabled: xxxx xxxx x01x 0111.
            enabled_seen |= last.is_some_and(|s| s.iter().all(|w| w & 0x006F == 0x0027));
        } else if field(0) == "0x05" && field(1) == "0x0004" && enabled_seen {
            let s = last.expect("an exchange before the bus left OP");
            // Switch On Disabled: xxxx xxxx x1xx 0000.
            assert!(
                s.iter().all(|w| w & 0x004F == 0x0040),
                "statuswords when the bus left OP: {s:04x?}"
            );
            return;
        }
    }
    panic!(
        "no request to leave OP after the drives were enabled ({} replies)",
        replies.len()
    );
}

/// Polls the status of `ns` until it reports a fault; returns it, with the tick at which the
/// status was read.
fn wait_for_fault(ns: &str) -> serde_json::Value {
    eventually(Duration::from_secs(60), || {
        status(ns).filter(|s| !s["driver"]["fault"].is_null())
    })
    .unwrap_or_else(|| panic!("no fault in the status of {ns}"))
}

/// Starts `r4 run` on an emulated segment in the background.
fn start_emulated(ns: &str, emulator_arg: &str) -> std::process::Child {
    Command::new(bin("r4"))
        .args([
            "run",
            "--backend",
            "ethercat-emulated",
            "--mode",
            "lockstep",
            "--namespace",
            ns,
            "--cycles",
            "4",
        ])
        .arg(format!("--emulator-arg={emulator_arg}"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start r4 run")
}

fn finish(mut child: std::process::Child) -> (bool, String) {
    let status = wait_exit(&mut child, Duration::from_secs(120)).expect("r4 run ends");
    let mut err = String::new();
    use std::io::Read;
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    (status.success(), err)
}

#[test]
fn a_link_down_mid_motion_faults_within_three_cycles_and_the_living_driver_names_the_slave() {
    needs_root();
    let _one = one_at_a_time();
    let ns = unique_namespace("ecatld");
    // Scheduled by physics step: deterministic in lockstep, in the middle of a move.
    let child = start_emulated(&ns, "--at=2500:link-down:2");
    let s = wait_for_fault(&ns);
    let f = &s["driver"]["fault"];
    assert_eq!(f["slave"], 2, "{f}");
    assert_eq!(f["kind"], "working counter short (link down)", "{f}");
    let tick = f["tick"].as_u64().unwrap();
    assert!(
        (2499..=2503).contains(&tick),
        "link down at step 2500, fault at tick {tick}"
    );
    assert!(f["text"].as_str().unwrap().contains("slave 2"), "{f}");
    assert_eq!(s["driver"]["fallback"], "hold (robot fault)");
    assert!(s["driver"]["ethercat"]["wkc_errors"].as_u64().unwrap() >= 1);
    assert_eq!(s["driver"]["ethercat"]["faults"], 1);
    // Alive and still ticking: it keeps serving status and holding.
    let later = eventually(Duration::from_secs(30), || {
        status(&ns).filter(|t| t["driver"]["tick"].as_u64() > s["driver"]["tick"].as_u64())
    });
    assert!(
        later.is_some(),
        "the driver stopped ticking after the fault"
    );
    let text = r4(&["status", "--namespace", &ns]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("FAULT") && text.contains("slave 2"), "{text}");
    let (ok, err) = finish(child);
    assert!(!ok && err.contains("robot faulted"), "{err}");
}

#[test]
fn an_injected_drive_fault_shows_its_error_code_in_the_status() {
    needs_root();
    let _one = one_at_a_time();
    let ns = unique_namespace("ecatdf");
    let child = start_emulated(&ns, "--at=2000:fault:1:0x2310");
    let s = wait_for_fault(&ns);
    let f = &s["driver"]["fault"];
    assert_eq!(f["kind"], "drive fault", "{f}");
    assert_eq!(f["slave"], 1, "{f}");
    assert_eq!(f["code"], 0x2310, "{f}");
    assert_eq!(f["code_hex"], "0x2310", "{f}");
    let (ok, err) = finish(child);
    assert!(!ok && err.contains("0x2310"), "{err}");
}

fn netns_and_links() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for args in [&["netns", "list"][..], &["-o", "link", "show"][..]] {
        let o = Command::new("ip").args(args).output().expect("ip");
        for line in String::from_utf8_lossy(&o.stdout).lines() {
            if let Some(w) = line
                .split(|c: char| c.is_whitespace() || c == ':' || c == '@')
                .find(|w| w.starts_with("r4e-") || w.starts_with("r4m-") || w.starts_with("r4s-"))
            {
                out.insert(w.to_string());
            }
        }
    }
    out
}

#[test]
fn a_slave_missing_at_start_is_a_clear_error_that_leaves_nothing_behind() {
    needs_root();
    let _one = one_at_a_time();
    let before = netns_and_links();
    let ns = unique_namespace("ecatmiss");
    let (ok, _, err) = run_emulated(&ns, &["--emulator-arg=--slaves=3"]);
    assert!(!ok, "a run with a drive missing must fail");
    assert!(
        err.contains("has 3 slave(s)") && err.contains("joint 4's drive at position 3"),
        "{err}"
    );
    assert_eq!(
        err.matches("r4-driver exited").count(),
        1,
        "the driver's failure once: {err}"
    );
    let after = netns_and_links();
    let left: Vec<_> = after.difference(&before).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    let shm = eventually(Duration::from_secs(5), || {
        namespace_resources(&ns).is_empty().then_some(())
    });
    assert!(
        shm.is_some(),
        "left in shared memory: {:?}",
        namespace_resources(&ns)
    );
}

#[test]
fn a_slave_that_never_reaches_op_is_named_with_its_state_and_al_status_code() {
    needs_root();
    let _one = one_at_a_time();
    let before = netns_and_links();
    let (ok, _, err) = run_emulated(
        &unique_namespace("ecatop"),
        &["--emulator-arg=--never-op=1"],
    );
    assert!(!ok, "a run whose slave stays out of OP must fail");
    assert!(
        err.contains("slave 1") && err.contains("on the way to OP") && err.contains("0x0019"),
        "{err}"
    );
    let after = netns_and_links();
    assert!(
        after.difference(&before).next().is_none(),
        "left behind: {after:?}"
    );
}

/// `r4-driver --backend ethercat` alone, in lockstep for one tick: (success, stderr).
fn driver_alone(args: &[&str]) -> (bool, String) {
    let out = Command::new(bin("r4-driver"))
        .args([
            "--backend",
            "ethercat",
            "--mode",
            "lockstep",
            "--ticks",
            "1",
        ])
        .args(["--namespace", &unique_namespace("ecatbad")])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run r4-driver");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn without_root_the_emulated_backend_says_what_it_needs() {
    let mut cmd = if need::is_root() {
        // As nobody: setpriv (util-linux) drops to uid/gid 65534.
        let mut c = Command::new("setpriv");
        c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(bin("r4"));
        c
    } else {
        Command::new(bin("r4"))
    };
    let out = cmd
        .args(["run", "--backend", "ethercat-emulated"])
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("needs root")
            && err.contains("CAP_NET_ADMIN")
            && err.contains("--backend sim"),
        "{err}"
    );
    // And --pcap without the emulated backend is refused, not ignored.
    let out = Command::new(bin("r4"))
        .args(["run", "--pcap", "/nonexistent/x.pcap"])
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--pcap and --emulator-arg"));
}

#[test]
fn bad_ethercat_configuration_is_refused_with_a_clear_error() {
    // No such interface: the raw socket cannot be bound (as root) or opened (without).
    let (ok, err) = driver_alone(&["--ethercat-interface", "nosuch0"]);
    assert!(!ok);
    if need::is_root() {
        assert!(
            err.contains("nosuch0") && err.contains("no network interface"),
            "{err}"
        );
    } else {
        assert!(err.contains("CAP_NET_RAW"), "{err}");
    }
    // An interface name the kernel cannot take.
    let (ok, err) = driver_alone(&["--ethercat-interface", "a-name-far-too-long"]);
    assert!(!ok && err.contains("not a network interface name"), "{err}");
    // Rated torque 0: refused before anything opens, with file, key and range.
    let cfg = config_copy("ecat-bad");
    let robot = cfg.join("robot.toml");
    let body = std::fs::read_to_string(&robot).unwrap();
    std::fs::write(
        &robot,
        body.replacen("rated_torque_nm = 40.0", "rated_torque_nm = 0.0", 1),
    )
    .unwrap();
    let dir = cfg.path.display().to_string();
    let (ok, err) = driver_alone(&["--config-dir", &dir]);
    assert!(!ok);
    assert!(
        err.contains("robot.toml") && err.contains("ethercat.joint[0].rated_torque_nm"),
        "{err}"
    );
}

/// One command to the emulator's control socket `sock` (from a socket of our own in `dir`);
/// its answer.
fn emulator_control(dir: &TempDir, sock: &std::path::Path, command: &str) -> String {
    let me = dir.join("client.sock");
    let _ = std::fs::remove_file(&me);
    let s = std::os::unix::net::UnixDatagram::bind(&me).expect("bind a client socket");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.send_to(command.as_bytes(), sock)
        .unwrap_or_else(|e| panic!("the emulator's control socket {}: {e}", sock.display()));
    let mut buf = [0u8; 4096];
    let n = s
        .recv(&mut buf)
        .expect("an answer from the emulator's control socket");
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

/// The emulator's status line, once the control socket answers.
fn emulator_status_where(
    dir: &TempDir,
    sock: &std::path::Path,
    what: &str,
    ok: impl Fn(&str) -> bool,
) -> String {
    eventually(Duration::from_secs(60), || {
        sock.exists()
            .then(|| emulator_control(dir, sock, "status"))
            .filter(|s| ok(s))
    })
    .unwrap_or_else(|| {
        panic!(
            "the emulator never reported {what}: {}",
            emulator_control(dir, sock, "status")
        )
    })
}

/// Every drive of a status line (`slave0=OP/SwitchOnDisabled/0x0000/123 …`) in OP and in
/// power state `state`.
fn all_drives(status: &str, state: &str) -> bool {
    (0..4).all(|k| status.contains(&format!("slave{k}=OP/{state}/")))
}

#[test]
fn the_emergency_stop_input_quick_stops_the_drives_and_a_reset_waits_for_its_release() {
    needs_root();
    let _one = one_at_a_time();
    let ns = unique_namespace("ecates");
    let dir = TempDir::new("ecat-estop");
    let sock = dir.join("control.sock");
    // Category 0: torque off at once, the drives' quick stop (the shipped 2 would be a 1 for
    // an emergency stop, the quick stop after the controlled phase).
    let cfg = config_copy("ecat-estop");
    edit_config(&cfg, "robot.toml", "stop_category = 2", "stop_category = 0");
    let mut child = Command::new(bin("r4"))
        .env("RUST_LOG", "warn")
        .args([
            "run",
            "--backend",
            "ethercat-emulated",
            "--mode",
            "lockstep",
            "--namespace",
            &ns,
            // Long enough that the presses and resets below (a few CLI calls after the stop)
            // come well before the run ends: 40 cycles take ~14 s here, the calls < 1 s.
            "--cycles",
            "40",
            "--json",
            "--config-dir",
        ])
        .arg(&cfg.path)
        .arg(format!("--emulator-arg=--control={}", sock.display()))
        .arg("--emulator-arg=--at=2000:estop")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start r4 run");
    // The driver latches an emergency stop right after the step the button was pressed at.
    let s = eventually(Duration::from_secs(60), || {
        status(&ns).filter(|s| s["driver"]["safety"]["state"] == "stopped")
    })
    .unwrap_or_else(|| panic!("no safety stop in the status of {ns}"));
    let safety = &s["driver"]["safety"];
    assert_eq!(safety["kind"], "estop", "{safety}");
    assert_eq!(safety["category"], 0, "{safety}");
    let tick = safety["tick"].as_u64().unwrap();
    assert!(
        (2000..=2003).contains(&tick),
        "pressed after step 2000, stopped at tick {tick}"
    );
    assert!(
        s["driver"]["fault"].is_null(),
        "the driver's own quick stop is no fault: {}",
        s["driver"]["fault"]
    );
    let text = String::from_utf8_lossy(&r4(&["status", "--namespace", &ns]).stdout).into_owned();
    assert!(
        text.contains("emergency") || text.contains("estop"),
        "{text}"
    );
    // The drives: quick stop active, then switch on disabled, the bus still in OP.
    let st = emulator_status_where(&dir, &sock, "the drives switched on disabled", |s| {
        all_drives(s, "SwitchOnDisabled")
    });
    assert!(st.contains("estop=pressed@0:16"), "{st}");
    // Stopped drives brake the robot: the physics no longer steps.
    let steps = |s: &str| -> u64 {
        s.split_whitespace()
            .find_map(|w| w.strip_prefix("steps="))
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no steps= in {s}"))
    };
    let frozen = steps(&st);
    assert!(
        frozen <= tick + 1,
        "{frozen} steps after a stop at tick {tick}"
    );
    // Refused while the button is pressed, with the reason.
    let reset = || {
        Command::new(bin("r4"))
            .args(["reset", "--namespace", &ns, "--json"])
            .stdin(Stdio::null())
            .output()
            .expect("run r4 reset")
    };
    let out = reset();
    let answer: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "r4 reset --json: {e}: {}",
            String::from_utf8_lossy(&out.stdout)
        )
    });
    assert!(!out.status.success(), "reset while pressed: {answer}");
    assert_eq!(answer["ok"], false, "{answer}");
    let why = answer["error"].as_str().unwrap_or_default().to_lowercase();
    assert!(
        why.contains("emergency") || why.contains("estop"),
        "{answer}"
    );
    assert_eq!(
        status(&ns).unwrap()["driver"]["safety"]["state"],
        "stopped",
        "still stopped"
    );
    // Released: the reset is taken once the driver has read the input closed again.
    assert_eq!(emulator_control(&dir, &sock, "estop-release"), "ok");
    let reset = eventually(Duration::from_secs(30), || {
        let out = reset();
        out.status.success().then_some(out)
    });
    assert!(reset.is_some(), "r4 reset never accepted after the release");
    let s = eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| s["driver"]["safety"]["state"] == "ok")
    })
    .expect("safety ok after the reset");
    assert!(s["driver"]["fault"].is_null(), "{}", s["driver"]["fault"]);
    assert_eq!(s["driver"]["fallback"], "hold (no controller)");
    // The drives are enabled again through the power state machine, and the robot moves
    // (the driver's hold) again.
    let st = emulator_status_where(&dir, &sock, "the drives enabled again", |s| {
        all_drives(s, "OperationEnabled") && steps(s) > frozen
    });
    assert!(st.contains("estop=released@0:16"), "{st}");
    // The run's end: exit status 3, its JSON naming the stop.
    let status = wait_exit(&mut child, Duration::from_secs(300)).expect("r4 run ends");
    let mut out = String::new();
    let mut err = String::new();
    use std::io::Read;
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(status.code(), Some(3), "{err}");
    let j = json(&out, &err);
    let stops = j["safety_stops"].as_array().expect("safety_stops");
    assert_eq!(stops.len(), 1, "{j}");
    assert_eq!(stops[0]["kind"], "estop", "{j}");
    assert_eq!(stops[0]["category"], 0, "{j}");
    assert!(stops[0]["tick"].as_u64().unwrap() >= 2000, "{j}");
    assert!(j["error"].as_str().is_some_and(|e| !e.is_empty()), "{j}");
    assert_eq!(j["ethercat"]["faults"], 0, "{j}");
}
