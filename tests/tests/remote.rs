//! Issue 18: a cell seen from another machine over Zenoh. Two network namespaces joined by a
//! veth pair stand for the control PC (side a: the stack and its r4-bridge) and the desk
//! (side b: remote logger, monitor and tool); they reach each other only through that wire.
//! Judged by tools we did not write: the Python MCAP reader compares the remote recording with
//! the local one message for message.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

use r4_system_tests::netns::{NetPair, Side};
use r4_system_tests::{
    Daemon, READY_TIMEOUT, TempDir, bin, eventually, one_at_a_time, python_with_mcap, status,
    unique_namespace,
};

const PORT: u16 = 7447;

// One test at a time (`one_at_a_time`): each runs a whole stack, a bridge and remote clients,
// and the fault test counts the stack's missed deadlines, which three stacks at once make.

fn endpoint(side: &Side) -> String {
    format!("tcp/{}:{PORT}", side.ip)
}

/// r4-bridge on side a, publishing `ns` as `cell`.
fn bridge(
    net: &NetPair,
    ns: &str,
    cell: &str,
    extra: &[&str],
    dir: &TempDir,
    config: Option<&Path>,
) -> Daemon {
    let listen = endpoint(&net.a);
    let mut args = vec!["--namespace", ns, "--cell", cell, "--listen", &listen];
    let config_dir = config.map(|c| c.display().to_string());
    if let Some(c) = &config_dir {
        args.extend(["--config-dir", c]);
    }
    args.extend(extra);
    let log = dir.join(&format!(
        "bridge-{}.log",
        extra.join("_").replace(['/', ':'], "-")
    ));
    Daemon::spawn(
        "r4-bridge",
        NetPair::command(&net.a, &bin("r4-bridge"), &args),
        &log,
    )
}

/// r4-logger --remote on side b; waits until it records (it has reached the bridge).
/// The desk's own namespace beside the stack's `ns`, where its remote logger's status goes.
fn desk(ns: &str) -> String {
    format!("{ns}-desk")
}

/// Waits until the remote logger of the stack `ns` has the cell's State `tick` (everything a
/// run up to it published, then: the tick log carries them together).
fn remote_logger_past(ns: &str, tick: u64) {
    r4_system_tests::wait_logger_past(&desk(ns), tick);
}

/// r4-logger --remote on side b for the stack `ns`; waits until it records (it has reached
/// the bridge). Its status goes out in [`desk`]`(ns)`.
fn remote_logger(net: &NetPair, ns: &str, cell: &str, out: &Path, log: &Path) -> Daemon {
    let connect = endpoint(&net.a);
    let out = out.display().to_string();
    let desk = desk(ns);
    let args = [
        "--remote",
        cell,
        "--connect",
        &connect,
        "--out",
        &out,
        "--namespace",
        &desk,
    ];
    let d = Daemon::spawn(
        "r4-logger --remote",
        NetPair::command(&net.b, &bin("r4-logger"), &args),
        log,
    );
    let up = r4_system_tests::eventually(Duration::from_secs(30), || {
        std::fs::read_to_string(log)
            .ok()?
            .contains("logger up, recording")
            .then_some(())
    });
    assert!(
        up.is_some(),
        "the remote logger never started recording:\n{}",
        read(log)
    );
    d
}

/// `r4 ARGS` on side b (the desk).
fn r4_remote(net: &NetPair, args: &[&str]) -> Output {
    NetPair::command(&net.b, &bin("r4"), args)
        .output()
        .expect("run r4 on side b")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// compare_mcap.py's verdict on two logs (LoggerStatus skipped: each logger writes its own).
fn compare(a: &Path, b: &Path, ns: &str) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/compare_mcap.py");
    let out = std::process::Command::new(python_with_mcap())
        .arg(script)
        .args([a.as_os_str(), b.as_os_str()])
        .arg(format!("/{ns}/logger_status"))
        .output()
        .expect("run compare_mcap.py");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "compare_mcap.py: {e}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn run_json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "r4 run failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("r4 run --json")
}

/// A recording from the desk: a temporary folder, the two namespaces, the stack's namespace,
/// the cell's bridge (watch only) and a remote logger at the desk, and the files of the local
/// recording, the remote one and the remote logger's log. In drop order: the daemons go
/// before the namespaces they run in.
type Recording = (TempDir, NetPair, String, Daemon, Daemon, [PathBuf; 3]);

fn remote_recording(tag: &str, cell: &str) -> Recording {
    let dir = TempDir::new(&format!("remote-{tag}"));
    let net = NetPair::new();
    let ns = unique_namespace(tag);
    let bridge = bridge(&net, &ns, cell, &[], &dir, None);
    let (local, remote) = (dir.join("local.mcap"), dir.join("remote.mcap"));
    let rlog = dir.join("remote-logger.log");
    let logger = remote_logger(&net, &ns, cell, &remote, &rlog);
    (dir, net, ns, bridge, logger, [local, remote, rlog])
}

#[test]
fn a_lockstep_run_recorded_from_the_desk_equals_the_local_recording() {
    let _serial = one_at_a_time();
    let cell = "cell-a";
    let (_dir, net, ns, _bridge, logger, [local, remote, rlog]) = remote_recording("rlk", cell);
    let local_s = local.display().to_string();
    let run = NetPair::command(
        &net.a,
        &bin("r4"),
        &[
            "run",
            "--namespace",
            &ns,
            "--cycles",
            "2",
            "--log",
            &local_s,
            "--json",
        ],
    )
    .output()
    .unwrap();
    let v = run_json(&run);
    assert_eq!(v["log"]["lost_total"], 0, "{v}");
    // The run is over and the local logger has everything; the remote one once its status says
    // it has the last State.
    remote_logger_past(&ns, v["ticks"].as_u64().unwrap());
    assert!(
        logger.stop(),
        "the remote logger did not exit cleanly:\n{}",
        read(&rlog)
    );
    let c = compare(&local, &remote, &ns);
    assert_eq!(c["equal"], true, "remote and local recordings differ: {c}");
    let ticks = v["ticks"].as_u64().unwrap();
    assert_eq!(c["topics"][format!("/{ns}/state")]["b"], ticks + 1, "{c}");
    let meta = &c["metadata"]["b"]["r4_logger"];
    assert_eq!(meta["remote_cell"], cell, "{c}");
    assert_eq!(meta["lost_total"], "0", "{c}");
    assert_eq!(meta["link_drops"], "0", "{c}");
}

/// The value of a key in the remote logger's closing metadata.
fn meta_u64(c: &serde_json::Value, key: &str) -> u64 {
    c["metadata"]["b"]["r4_logger"][key]
        .as_str()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in the remote log's metadata: {c}"))
}

/// The trace hash of `r4 sim` for `cycles` of the default scenario.
fn sim_trace(cycles: &str) -> serde_json::Value {
    r4_system_tests::r4_json(&["sim", "--cycles", cycles])["trace_sha256"].clone()
}

#[test]
fn a_link_down_for_two_seconds_leaves_the_stack_alone_and_both_ends_recover() {
    let _serial = one_at_a_time();
    let cell = "cell-f";
    let (dir, net, ns, _bridge, logger, [local, remote, rlog]) = remote_recording("rft", cell);
    let connect = endpoint(&net.a);
    let monitor_out = dir.join("monitor.out");
    let mut monitor = NetPair::command(
        &net.b,
        &bin("r4"),
        &[
            "monitor",
            "--plain",
            "--remote",
            cell,
            "--connect",
            &connect,
        ],
    )
    .stdout(std::fs::File::create(&monitor_out).unwrap())
    .spawn()
    .expect("start r4 monitor --remote");
    // Lockstep: what the stack computes depends on nothing but its inputs, so "unaffected"
    // is exact: its trace equals the one-process simulation's. 45 cycles (180 000 ticks) run
    // for many seconds at lockstep speed, and the link goes down 2 s once 20 000 are done.
    let (cycles, local_s) = ("45", local.display().to_string());
    let run = NetPair::command(
        &net.a,
        &bin("r4"),
        &[
            "run",
            "--namespace",
            &ns,
            "--cycles",
            cycles,
            "--log",
            &local_s,
            "--json",
        ],
    )
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    // Polled slowly: each `r4 status` is a process of its own on the stack's cores.
    let t0 = std::time::Instant::now();
    let started = loop {
        let tick = r4_system_tests::status(&ns).and_then(|v| v["driver"]["tick"].as_u64());
        match tick {
            Some(t) if t > 20_000 => break Some(t),
            _ if t0.elapsed() > Duration::from_secs(300) => break None,
            _ => std::thread::sleep(Duration::from_millis(250)),
        }
    };
    // Time is the point: the link is down for two seconds.
    net.set_link(false);
    std::thread::sleep(Duration::from_secs(2));
    net.set_link(true);
    let v = run_json(&run.wait_with_output().unwrap());
    assert!(
        started.is_some(),
        "the stack never reached tick 20 000: {v}"
    );
    let after = v["ticks"].as_u64().unwrap() - started.unwrap();
    assert_eq!(
        v["trace_sha256"],
        sim_trace(cycles),
        "the stack was affected: {v}"
    );
    // Both ends recover: the remote logger reaches the run's last State, the monitor says the
    // link is connected again after it said disconnected.
    remote_logger_past(&ns, v["ticks"].as_u64().unwrap());
    let recovered = |text: String| {
        let mut lines = text
            .lines()
            .skip_while(|l| !l.contains("link=disconnected"));
        lines.any(|l| l.contains("link=connected"))
    };
    eventually(READY_TIMEOUT, || {
        recovered(read(&monitor_out)).then_some(())
    });
    let _ = monitor.kill();
    let _ = monitor.wait();
    assert!(
        logger.stop(),
        "the remote logger did not exit cleanly:\n{}",
        read(&rlog)
    );
    let c = compare(&local, &remote, &ns);
    let log = read(&rlog);
    // The remote logger saw the link go and come back, and counts the gap, by range.
    assert!(meta_u64(&c, "link_drops") >= 1, "{c}\n{log}");
    assert!(meta_u64(&c, "lost_state") >= 1, "{c}");
    assert!(
        !c["metadata"]["b"]["r4_logger"]["gaps"]
            .as_str()
            .unwrap()
            .is_empty(),
        "{c}"
    );
    for needle in [
        "link to the cell lost",
        "link to the cell back",
        "gap in the remote tick log",
    ] {
        assert!(
            log.contains(needle),
            "no `{needle}` in the remote logger's log:\n{log}"
        );
    }
    // Both ends recovered: the remote recording goes on to the run's last tick. Every tick is
    // in each file or counted lost by its logger (the local one too: on a loaded machine a
    // lockstep run can outpace any logger, which then says so).
    let st = &c["topics"][format!("/{ns}/state")];
    assert_eq!(
        st["a_last_log_time"], st["b_last_log_time"],
        "{c} ({after} ticks after the outage began)"
    );
    let ticks = v["ticks"].as_u64().unwrap() + 1;
    let lost_a: u64 = c["metadata"]["a"]["r4_logger"]["lost_state"]
        .as_str()
        .and_then(|v| v.parse().ok())
        .expect("the local log's lost_state");
    assert_eq!(st["a"].as_u64().unwrap() + lost_a, ticks, "{c}");
    assert_eq!(
        st["b"].as_u64().unwrap() + meta_u64(&c, "lost_state"),
        ticks,
        "{c}"
    );
    let lines = read(&monitor_out);
    let down = lines.lines().position(|l| l.contains("link=disconnected"));
    let down = down.unwrap_or_else(|| panic!("the monitor never said disconnected:\n{lines}"));
    let back = lines
        .lines()
        .skip(down)
        .any(|l| l.contains("link=connected"));
    assert!(back, "the monitor did not recover:\n{lines}");
}

/// A real-time stack at 1 kHz on side a (`config_s`), adaptive active and feedforward in
/// standby for the whole run (its scheduled swap is at the very end), about 16 s.
fn standby_stack(net: &NetPair, dir: &TempDir, config_s: &str, ns: &str) -> Daemon {
    let args = [
        "run",
        "--mode",
        "realtime",
        "--config-dir",
        config_s,
        "--namespace",
        ns,
        "--cycles",
        "40",
        "--swap-to",
        "feedforward",
        "--swap-at-tick",
        "15900",
    ];
    Daemon::spawn(
        "r4 run",
        NetPair::command(&net.a, &bin("r4"), &args),
        &dir.join("run.log"),
    )
}

/// Waits until the stack of `ns` runs with feedforward in standby, ready to be swapped in.
fn stack_up(ns: &str) {
    r4_system_tests::wait_standby(ns, "feedforward", 100);
}

/// `r4 swap --remote` from side b, as JSON when it succeeds.
/// `r4 stop` or `r4 reset` (`what`) over Zenoh to `cell`: (success, stdout and stderr).
fn remote_safety(net: &NetPair, cell: &str, what: &str) -> (bool, String) {
    let connect = endpoint(&net.a);
    let out = r4_remote(
        net,
        &[what, "--remote", cell, "--connect", &connect, "--json"],
    );
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn remote_swap(net: &NetPair, cell: &str, to: &str) -> (bool, String) {
    let connect = endpoint(&net.a);
    let out = r4_remote(
        net,
        &[
            "swap",
            to,
            "--remote",
            cell,
            "--connect",
            &connect,
            "--json",
            // The remote path is under test here, not the shadow gate (swapcheck.rs): a gate
            // refusal at 1 kHz on a loaded machine would only hide what this test looks at.
            "--force",
        ],
    );
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn a_remote_swap_is_refused_without_the_allow_list_and_accepted_with_it() {
    let _serial = one_at_a_time();
    let dir = TempDir::new("remote-swap");
    let config = r4_system_tests::config_copy("remote-swap");
    r4_system_tests::at_one_khz(&config);
    let net = NetPair::new();
    let ns = unique_namespace("rsw");
    let cell = "cell-s";
    let config_s = config.path.display().to_string();
    let mut run = standby_stack(&net, &dir, &config_s, &ns);
    stack_up(&ns);

    // No allow-list: refused by the bridge, in words, and logged.
    let b = bridge(&net, &ns, cell, &[], &dir, Some(&config.path));
    let (ok, text) = remote_swap(&net, cell, "feedforward");
    assert!(
        !ok && text.contains("remote operation is off on cell cell-s"),
        "{text}"
    );
    // The safety supervisor's stop goes by the same rule (issue 29).
    let (ok, text) = remote_safety(&net, cell, "stop");
    assert!(!ok && text.contains("remote operation is off"), "{text}");
    assert!(b.stop());
    let blog = read(&dir.join("bridge-.log"));
    assert!(
        blog.contains("remote control request refused: remote operation is off"),
        "{blog}"
    );

    // An allow-list that names another interface: Zenoh's access control keeps this client out.
    let b = bridge(
        &net,
        &ns,
        cell,
        &["--allow", "interface:lo"],
        &dir,
        Some(&config.path),
    );
    let (ok, text) = remote_swap(&net, cell, "feedforward");
    assert!(!ok && text.contains("does not allow this client"), "{text}");
    let (ok, text) = remote_safety(&net, cell, "stop");
    assert!(!ok && text.contains("does not allow this client"), "{text}");
    assert!(b.stop());

    // The interface this client comes in through: accepted, the driver switched.
    let allow = format!("interface:{}", net.a.veth);
    let _b = bridge(
        &net,
        &ns,
        cell,
        &["--allow", &allow],
        &dir,
        Some(&config.path),
    );
    let (ok, text) = remote_swap(&net, cell, "feedforward");
    assert!(ok, "{text}");
    let v: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).expect(&text);
    assert_eq!(v["switched"], true, "{v}");
    assert_eq!(v["to"], "feedforward", "{v}");
    // A stop and a reset over Zenoh, allowed as the swap is: latched, then cleared.
    let (ok, text) = remote_safety(&net, cell, "stop");
    assert!(ok, "{text}");
    let v: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).expect(&text);
    assert_eq!(v["safety"]["kind"], "operator", "{v}");
    assert_eq!(status(&ns).unwrap()["driver"]["safety"]["state"], "stopped");
    let (ok, text) = remote_safety(&net, cell, "reset");
    assert!(ok, "{text}");
    assert_eq!(status(&ns).unwrap()["driver"]["safety"]["state"], "ok");
    let blog = read(&dir.join(&format!("bridge---allow_{}.log", allow.replace(':', "-"))));
    assert!(blog.contains("remote control request: Swap"), "{blog}");
    assert!(blog.contains("remote control request: Stop"), "{blog}");
    assert!(
        run.is_running(),
        "the stack ended early:\n{}",
        read(&dir.join("run.log"))
    );
    run.kill9();
}

/// A CA, a server certificate for `ip` and client certificates, made with openssl in `dir`.
fn certificates(dir: &TempDir, ip: &str, clients: &[&str]) {
    let sh = |script: &str| {
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(script)
            .current_dir(&dir.path)
            .output()
            .expect("sh");
        assert!(
            out.status.success(),
            "{script}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    sh(
        "openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.crt -days 2 -subj /CN=r4-test-ca",
    );
    for (name, san) in std::iter::once(("server", format!("IP:{ip}")))
        .chain(clients.iter().map(|c| (*c, "DNS:desk".to_string())))
    {
        sh(&format!(
            "openssl req -newkey rsa:2048 -nodes -keyout {name}.key -out {name}.csr -subj /CN={name} && \
             printf 'subjectAltName={san}\\n' > {name}.ext && \
             openssl x509 -req -in {name}.csr -CA ca.crt -CAkey ca.key -CAcreateserial -out {name}.crt -days 2 -extfile {name}.ext"
        ));
    }
}

/// A Zenoh configuration file with mutual TLS: the listening side's or a client's.
fn tls_config(dir: &TempDir, name: &str, listen: bool) -> String {
    let d = dir.path.display();
    let (key, cert) = if listen {
        ("listen_private_key", "listen_certificate")
    } else {
        ("connect_private_key", "connect_certificate")
    };
    let path = dir.join(&format!("{name}.json5"));
    std::fs::write(
        &path,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: '{d}/ca.crt', {key}: '{d}/{name}.key', {cert}: '{d}/{name}.crt', enable_mtls: true }} }} }} }}"
        ),
    )
    .unwrap();
    path.display().to_string()
}

/// How a credentials test reaches the bridge: its own Zenoh configuration and endpoint, the
/// allow-list, the configurations of an operator and of a watcher, and an outsider's
/// arguments that must get nothing.
struct Credentials<'a> {
    tag: &'a str,
    server: String,
    listen: String,
    allow: &'a str,
    operator: String,
    watcher: String,
    outsider: Vec<String>,
}

/// The real-time stack with its bridge listening as `c` says: the watcher's status works and
/// its swap is refused by Zenoh's access control, the operator's swap is applied, and the
/// outsider's status gets no answer at all; the stack runs on throughout.
fn only_the_listed_operate(dir: &TempDir, net: &NetPair, c: Credentials<'_>) {
    let config = r4_system_tests::config_copy(c.tag);
    r4_system_tests::at_one_khz(&config);
    let ns = unique_namespace(c.tag);
    let cell = "cell-c";
    let config_s = config.path.display().to_string();
    let mut run = standby_stack(net, dir, &config_s, &ns);
    stack_up(&ns);
    let bridge_args = [
        "--namespace",
        &ns,
        "--cell",
        cell,
        "--config-dir",
        &config_s,
        "--zenoh-config",
        &c.server,
        "--listen",
        &c.listen,
        "--allow",
        c.allow,
    ];
    let _bridge = Daemon::spawn(
        "r4-bridge",
        NetPair::command(&net.a, &bin("r4-bridge"), &bridge_args),
        &dir.join("bridge.log"),
    );
    let r4 = |cfg: &str, args: &[&str]| {
        let mut a = args.to_vec();
        a.extend([
            "--remote",
            cell,
            "--connect",
            &c.listen,
            "--zenoh-config",
            cfg,
        ]);
        let out = r4_remote(net, &a);
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.success(), text)
    };
    // Any authenticated client may watch (asked until the bridge is reachable).
    let (ok, text) = eventually(READY_TIMEOUT, || {
        Some(r4(&c.watcher, &["status"])).filter(|r| r.0)
    })
    .unwrap_or_else(|| r4(&c.watcher, &["status"]));
    assert!(ok && text.contains("bridge   cell cell-c"), "{text}");
    // Only the listed one may operate.
    let (ok, text) = r4(&c.watcher, &["swap", "feedforward", "--force"]);
    assert!(!ok && text.contains("does not allow this client"), "{text}");
    let (ok, text) = r4(&c.operator, &["swap", "feedforward", "--force"]);
    assert!(ok && text.contains("→ feedforward"), "{text}");
    // Without the credentials there is no way in at all.
    let mut outsider: Vec<&str> = vec!["status", "--remote", cell];
    outsider.extend(c.outsider.iter().map(String::as_str));
    let out = r4_remote(net, &outsider);
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        run.is_running(),
        "the stack ended early:\n{}",
        read(&dir.join("run.log"))
    );
    run.kill9();
}

#[test]
fn over_mutual_tls_a_certificate_named_in_the_allow_list_may_operate_and_others_only_watch() {
    let _serial = one_at_a_time();
    let dir = TempDir::new("remote-tls");
    let net = NetPair::new();
    let ip = net.a.ip.clone();
    certificates(&dir, &ip, &["desk1", "intruder"]);
    let c = Credentials {
        tag: "rtl",
        server: tls_config(&dir, "server", true),
        listen: format!("tls/{ip}:{PORT}"),
        allow: "cert:desk1",
        operator: tls_config(&dir, "desk1", false),
        watcher: tls_config(&dir, "intruder", false),
        outsider: vec!["--connect".into(), format!("tcp/{ip}:{PORT}")],
    };
    only_the_listed_operate(&dir, &net, c);
}

/// A Zenoh configuration with user/password authentication: a client's credentials, or the
/// listening side's dictionary of the users it knows.
fn usrpwd_config(dir: &TempDir, name: &str, body: &str) -> String {
    let path = dir.join(&format!("{name}.json5"));
    std::fs::write(
        &path,
        format!("{{ transport: {{ auth: {{ usrpwd: {{ {body} }} }} }} }}"),
    )
    .unwrap();
    path.display().to_string()
}

/// Zenoh's user/password authentication: `--allow user:desk1` operates, another user of the
/// bridge's dictionary only watches, a wrong password gets nothing.
#[test]
fn with_user_and_password_the_user_named_in_the_allow_list_may_operate_and_others_only_watch() {
    let _serial = one_at_a_time();
    let dir = TempDir::new("remote-usrpwd");
    let net = NetPair::new();
    let ip = net.a.ip.clone();
    let users = dir.join("users.txt");
    std::fs::write(&users, "desk1:pw-desk1\nviewer:pw-viewer\n").unwrap();
    let c = Credentials {
        tag: "rup",
        server: usrpwd_config(
            &dir,
            "server",
            &format!("dictionary_file: '{}'", users.display()),
        ),
        listen: format!("tcp/{ip}:{PORT}"),
        allow: "user:desk1",
        operator: usrpwd_config(&dir, "desk1", "user: 'desk1', password: 'pw-desk1'"),
        watcher: usrpwd_config(&dir, "viewer", "user: 'viewer', password: 'pw-viewer'"),
        outsider: vec![
            "--connect".into(),
            format!("tcp/{ip}:{PORT}"),
            "--zenoh-config".into(),
            usrpwd_config(&dir, "guess", "user: 'desk1', password: 'guess'"),
        ],
    };
    only_the_listed_operate(&dir, &net, c);
}
