//! The stack used as a hostile or clumsy user would (issue 12): bad config folders, points
//! outside the workspace, sizes past every bound, a second process of a role, a killed
//! `r4 run`, a closed pipe, a damaged log. Each is refused with a sentence, never a panic, a
//! silent default or an orphan.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use r4_system_tests::*;

// The tests of this file run one at a time (`one_at_a_time`): a real-time stack beside another
// test's stack (a lockstep run takes both cores) misses its deadlines for it, and what a test
// asserts is the stack's own behaviour.

/// Runs `r4 ARGS`, which must fail cleanly: a non-zero exit that is not a panic (101) or a
/// signal, and a message on stderr. Returns stderr.
fn r4_refuses(args: &[&str]) -> String {
    let out = Command::new(bin("r4"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    refused(&format!("r4 {}", args.join(" ")), &out)
}

fn refused(what: &str, out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let code = out.status.code();
    assert!(
        matches!(code, Some(c) if c != 0 && c != 101),
        "{what}: expected a refusal, got {} with\nstdout: {}\nstderr: {err}",
        out.status,
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(!err.contains("panicked"), "{what} panicked: {err}");
    assert!(!err.trim().is_empty(), "{what} failed without a word");
    err
}

// ---------------------------------------------------------------------------------------------
// Defect 1: a config folder that is not there, or not whole

#[test]
fn a_config_folder_that_is_missing_or_incomplete_is_refused_not_replaced_by_the_built_in_one() {
    let _serial = one_at_a_time();
    let empty = TempDir::new("cfg-empty");
    let file = empty.join("robot.toml.txt");
    std::fs::write(&file, "not a folder").unwrap();
    let partial = config_copy("cfg-partial");
    std::fs::remove_file(partial.join("controllers/adaptive.toml")).unwrap();
    let cases: [(&Path, &str); 4] = [
        (Path::new("/nonexistent/r4"), "cannot be opened"),
        (&file, "not a folder"),
        (&empty.path, "robot.toml"),
        (&partial.path, "adaptive"),
    ];
    for (dir, says) in cases {
        let d = dir.to_string_lossy();
        let err = r4_refuses(&["sim", "--config-dir", &d, "--cycles", "1"]);
        assert!(
            err.contains(&*d) && err.contains(says),
            "--config-dir {d}: the error should name the folder and say `{says}`: {err}"
        );
        // A daemon refuses it too, at once (under systemd: R4_CONFIG_DIR=/etc/r4).
        let out = Command::new(bin("r4-controller"))
            .args([
                "--name",
                "adaptive",
                "--namespace",
                &unique_namespace("cfg"),
            ])
            .env("R4_CONFIG_DIR", &*d)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = refused(&format!("r4-controller with R4_CONFIG_DIR={d}"), &out);
        assert!(err.contains(&*d), "{err}");
    }
}

#[test]
fn each_daemon_says_where_every_file_came_from() {
    let _serial = one_at_a_time();
    let cfg = config_copy("cfg-origin");
    let d = cfg.path.to_string_lossy().into_owned();
    let mut child = Command::new(bin("r4-controller"))
        .args([
            "--name",
            "adaptive",
            "--namespace",
            &unique_namespace("origin"),
        ])
        .args(["--config-dir", &d])
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = Vec::new();
    while seen.len() < 3 {
        let Some(Ok(l)) = lines.next() else { break };
        if l.contains("config: ") {
            seen.push(l);
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let said = seen.join("\n");
    for expected in [
        format!("robot from {d}/robot.toml"),
        format!("from {d}/scenarios/paper-20g-200g.toml"),
        format!("controller `adaptive` from {d}/controllers/adaptive.toml"),
    ] {
        assert!(said.contains(&expected), "no `{expected}` in:\n{said}");
    }
    // Without a folder, the built-in files say so.
    let out = Command::new(bin("r4-controller"))
        .args([
            "--name",
            "nosuch",
            "--namespace",
            &unique_namespace("origin"),
        ])
        .env("RUST_LOG", "info")
        .env_remove("R4_CONFIG_DIR")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("robot from built-in config/robot.toml"),
        "{err}"
    );
}

// ---------------------------------------------------------------------------------------------
// Defects 2 and 3: points outside the workspace

#[test]
fn ik_refuses_non_finite_points_and_points_outside_the_workspace() {
    let _serial = one_at_a_time();
    for p in [
        ["0", "0", "-1e155"],
        ["0", "0", "0.55"],
        ["0", "0", "0"],
        ["nan", "0", "-0.55"],
        ["0", "inf", "-0.55"],
    ] {
        let err = r4_refuses(&["kin", "ik", "--", p[0], p[1], p[2]]);
        assert!(
            err.contains("unreachable") || err.contains("outside"),
            "{p:?}: {err}"
        );
    }
    let ok = r4(&["kin", "ik", "--", "0", "0", "-0.55"]);
    assert!(!String::from_utf8_lossy(&ok.stdout).contains("NaN"));
}

#[test]
fn a_scenario_starting_outside_the_workspace_is_refused_before_anything_moves() {
    let _serial = one_at_a_time();
    let dir = TempDir::new("outside");
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/paper-20g-200g.toml"),
    )
    .unwrap();
    for (tag, at) in [("above", "[0, 0, 0.55]"), ("far", "[0, 0, -1e155]")] {
        let text = base.replace(
            "initial_position = [-0.1, 0.1, -0.55]",
            &format!("initial_position = {at}"),
        );
        assert_ne!(text, base, "the scenario file changed: adapt the test");
        let file = dir.join(&format!("{tag}.toml"));
        std::fs::write(&file, text).unwrap();
        let f = file.to_string_lossy();
        for cmd in ["sim", "run"] {
            let ns = unique_namespace("outside");
            let mut args = vec![cmd, "--scenario", &*f];
            if cmd == "run" {
                args.extend(["--namespace", &ns]);
            }
            let err = r4_refuses(&args);
            assert!(
                err.contains(&*f) && err.contains("initial_position"),
                "r4 {cmd} with initial_position = {at}: the error should name the file and key: {err}"
            );
            assert!(
                namespace_resources(&ns).is_empty(),
                "r4 {cmd} started something"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Defects 4 and 5: sizes past their bounds

#[test]
fn sizes_past_their_bounds_are_refused_not_allocated_or_wrapped() {
    let _serial = one_at_a_time();
    for args in [
        &["sim", "--cycles", "18446744073709551615"][..],
        &["sim", "--cycles", "100000000"],
        &["run", "--cycles", "100000000"],
        &["sim", "--cycles", "0"],
        &[
            "sim",
            "--swap-to",
            "feedforward",
            "--swap-at-tick",
            "1000",
            "--blend-ticks",
            "18446744073709551615",
        ],
        &[
            "swap",
            "feedforward",
            "--blend-ticks",
            "18446744073709551615",
        ],
    ] {
        let err = r4_refuses(args);
        assert!(
            err.contains("cycles") || err.contains("blend"),
            "{args:?}: {err}"
        );
    }
    let dir = config_copy("bounds");
    let robot = std::fs::read_to_string(dir.join("robot.toml")).unwrap();
    let long = regex_free_set(&robot, "default_blend_ticks", "18446744073709551615");
    std::fs::write(dir.join("robot.toml"), long).unwrap();
    let d = dir.path.to_string_lossy();
    let err = r4_refuses(&["sim", "--config-dir", &d, "--cycles", "1"]);
    assert!(
        err.contains("default_blend_ticks") && err.contains("robot.toml"),
        "{err}"
    );
}

/// `key = value` set to `value` on its (first) line.
fn regex_free_set(text: &str, key: &str, value: &str) -> String {
    let mut done = false;
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if !done && l.trim_start().starts_with(&format!("{key} ")) {
                done = true;
                let comment = l.find('#').map_or("", |i| &l[i..]);
                format!("{key} = {value} {comment}")
            } else {
                l.to_string()
            }
        })
        .collect();
    assert!(done, "no `{key}` in the file");
    out.join("\n")
}

// ---------------------------------------------------------------------------------------------
// Defect 6: one process per role

#[test]
fn a_second_driver_generator_or_controller_of_the_same_name_is_refused_at_start() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("role");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "lockstep", "--activate", "adaptive"],
    );
    eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| s["driver"]["tick"].as_u64() > Some(100))
    })
    .expect("the stack did not start");
    for (b, args) in [
        ("r4-controller", &["--name", "adaptive"][..]),
        ("r4-trajgen", &["--cycles", "0"]),
        ("r4-driver", &["--mode", "lockstep"]),
    ] {
        let out = Command::new(bin(b))
            .args(args)
            .env("R4_NAMESPACE", &ns)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = refused(&format!("a second {b}"), &out);
        assert!(
            err.contains("already") && err.contains(&ns),
            "a second {b}: the error should say the role is taken in {ns}: {err}"
        );
    }
    // The first ones run on, undisturbed: the driver still has its active controller.
    let s = status(&ns).expect("status");
    assert_eq!(
        s["driver"]["active_controller"].as_str(),
        Some("adaptive"),
        "{s}"
    );
}

// ---------------------------------------------------------------------------------------------
// Defect 7: the children die with `r4 run`

fn processes_naming(ns: &str) -> Vec<String> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd: Vec<String> = cmd
            .split(|&b| b == 0)
            .map(|s| String::from_utf8_lossy(s).into_owned())
            .collect();
        if cmd.iter().any(|a| a == ns) {
            found.push(format!(
                "{}: {}",
                e.file_name().to_string_lossy(),
                cmd.join(" ")
            ));
        }
    }
    found
}

#[test]
fn kill_9_of_r4_run_leaves_no_child_behind() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("orphans");
    let log = TempDir::new("orphans");
    let file = log.join("run.mcap");
    let mut run = Command::new(bin("r4"))
        .args(["run", "--namespace", &ns, "--cycles", "1000", "--log"])
        .arg(&file)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    eventually(Duration::from_secs(60), || {
        status(&ns).filter(|s| s["driver"]["tick"].as_u64() > Some(1000))
    })
    .expect("the run did not start");
    assert!(
        processes_naming(&ns).len() >= 4,
        "{:?}",
        processes_naming(&ns)
    );
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(run.id() as i32, libc::SIGKILL) };
    let _ = run.wait();
    let left = eventually(Duration::from_secs(20), || {
        let p = processes_naming(&ns);
        p.is_empty().then_some(())
    });
    assert!(
        left.is_some(),
        "still running after kill -9 of r4 run: {:?}",
        processes_naming(&ns)
    );
}

// ---------------------------------------------------------------------------------------------
// Smaller ones

#[test]
fn a_closed_pipe_ends_r4_quietly() {
    let _serial = one_at_a_time();
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(bin("r4"))
        .args(["kin", "jacobian", "0", "0", "-0.55"])
        .stdin(Stdio::null())
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_ne!(out.status.code(), Some(101), "{err}");
}

#[test]
fn status_says_when_the_generator_is_gone() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("tggone");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--activate", "adaptive"],
    );
    let s = eventually(Duration::from_secs(30), || {
        status(&ns).filter(|s| s["driver"]["active_controller"].as_str() == Some("adaptive"))
    })
    .expect("the stack did not start");
    assert_eq!(s["trajgen"]["running"], true, "{s}");
    tg.kill9();
    let s = eventually(Duration::from_secs(10), || {
        status(&ns).filter(|s| s["trajgen"]["running"] == false)
    });
    assert!(
        s.is_some(),
        "status still shows the generator: {:?}",
        status(&ns)
    );
    let out = r4(&["status", "--namespace", &ns]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("trajgen  none running"), "{text}");
}

// ---------------------------------------------------------------------------------------------
// Defects 9 and 10: a stressed real-time stack neither floods its log nor allocates

/// A daemon whose stderr goes to a file of the test (RUST_LOG=info); an [`r4_child::Child`],
/// so it is killed when dropped.
struct Logged {
    child: r4_child::Child,
    file: std::path::PathBuf,
}

impl Logged {
    fn start(dir: &TempDir, tag: &str, b: &str, ns: &str, args: &[&str]) -> Logged {
        Logged::start_with(dir, tag, b, ns, args, &[])
    }

    /// [`Logged::start`] with more environment variables.
    fn start_with(
        dir: &TempDir,
        tag: &str,
        b: &str,
        ns: &str,
        args: &[&str],
        env: &[(&str, &str)],
    ) -> Logged {
        let file = dir.join(&format!("{tag}.log"));
        let mut cmd = Command::new(bin(b));
        cmd.args(args)
            .envs(env.iter().copied())
            .env("R4_NAMESPACE", ns)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&file).unwrap());
        let child = r4_child::Child::spawn(tag, &mut cmd).unwrap();
        Logged { child, file }
    }

    /// `r4-controller --name NAME`, its stderr in NAME.log.
    fn controller(dir: &TempDir, ns: &str, name: &str) -> Logged {
        Logged::start(dir, name, "r4-controller", ns, &["--name", name])
    }

    fn signal(&self, sig: i32) {
        self.child.signal(sig);
    }

    fn stop(mut self) -> String {
        self.child.stop(Duration::from_secs(10));
        self.text()
    }

    fn kill9(mut self) -> String {
        self.child.kill();
        self.text()
    }

    fn text(&self) -> String {
        std::fs::read_to_string(&self.file).unwrap_or_default()
    }

    fn lines(&self) -> usize {
        self.text().lines().count()
    }
}

/// "… after warm-up: A system allocations in I iterations, …" → (A, I).
fn audit(text: &str) -> Option<(u64, u64)> {
    let l = text.lines().find(|l| l.contains("after warm-up: "))?;
    let w: Vec<&str> = l[l.find("after warm-up: ")? + 15..]
        .split_whitespace()
        .collect();
    Some((w[0].parse().ok()?, w[4].parse().ok()?))
}

/// The system allocations of `who`'s loop, from its audit line; the audit must exist and
/// cover more than 100 iterations.
fn audited(who: &str, text: &str) -> u64 {
    let (system, iterations) =
        audit(text).unwrap_or_else(|| panic!("{who} reported no audit:\n{text}"));
    assert!(
        iterations > 100,
        "{who}: only {iterations} iterations audited"
    );
    system
}

/// A real-time stack whose processes log to files of a temporary folder: the controllers
/// named, a generator, a logger recording to TAG.mcap from before the driver's first tick, and
/// the driver with `active` activated; returned past every loop's warm-up.
struct LoggedStack {
    dir: TempDir,
    ns: String,
    controllers: Vec<Logged>,
    tg: Logged,
    logger: Logged,
    driver: Logged,
    mcap: std::path::PathBuf,
}

impl LoggedStack {
    fn start(tag: &str, controllers: &[&str], active: &str) -> LoggedStack {
        let ns = unique_namespace(tag);
        let dir = TempDir::new(tag);
        let controllers = controllers
            .iter()
            .map(|c| Logged::controller(&dir, &ns, c))
            .collect();
        let tg = Logged::start(&dir, "trajgen", "r4-trajgen", &ns, &["--cycles", "0"]);
        let mcap = dir.join(&format!("{tag}.mcap"));
        let mcap_arg = mcap.to_string_lossy().into_owned();
        let logger = Logged::start(&dir, "logger", "r4-logger", &ns, &["--out", &mcap_arg]);
        wait_logger_attached(&ns);
        let driver = Logged::start(
            &dir,
            "driver",
            "r4-driver",
            &ns,
            &["--mode", "realtime", "--activate", active],
        );
        assert!(becomes_active(&ns, active).is_some(), "{}", driver.text());
        // past every loop's warm-up
        eventually(Duration::from_secs(30), || {
            (driver_tick(&ns) > Some(5000)).then_some(())
        });
        LoggedStack {
            dir,
            ns,
            controllers,
            tg,
            logger,
            driver,
            mcap,
        }
    }
}

/// Holds and resumes forty times over (a stopped controller) and swaps, in real time: every
/// loop reports zero system allocations after its warm-up, the stack writes a few lines per
/// 10 000 ticks of the storm, not several per hold, and the report of the run's log folds the
/// holds into the segment of their controller.
#[test]
fn a_stressed_real_time_stack_allocates_nothing_and_logs_a_few_lines_per_10000_ticks() {
    let _serial = one_at_a_time();
    // The logger records the whole real-time run. It connects before the loops' audits start:
    // a logger attaching or leaving later is a connection change, the next test's subject.
    let LoggedStack {
        dir: _dir,
        ns,
        mut controllers,
        tg,
        logger,
        driver,
        mcap,
    } = LoggedStack::start("storm", &["adaptive", "feedforward"], "adaptive");
    let (ff, adaptive) = (controllers.pop().unwrap(), controllers.pop().unwrap());

    // The storm: 40 stops of the active controller, each long enough for a hold.
    let all = [&adaptive, &ff, &tg, &driver];
    let before: usize = all.iter().map(|l| l.lines()).sum();
    let tick0 = driver_tick(&ns).unwrap_or(0);
    // Time is the point here (fault injection): 15 ms stopped is 150 ticks without a command,
    // a hold; 40 ms running is long enough to resume.
    for _ in 0..40 {
        adaptive.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(15));
        adaptive.signal(libc::SIGCONT);
        std::thread::sleep(Duration::from_millis(40));
    }
    assert!(
        becomes_active(&ns, "adaptive").is_some(),
        "no resume after the storm: {}",
        driver.text()
    );
    let tick1 = driver_tick(&ns).unwrap_or(0);
    // Time is the point: the event logs write a kind's folded repeats at most once a second
    // of wall time (r4_daemon::events::LINE_EVERY, drained every 100 ms), so the lines of the
    // storm's last second are written up to 1.1 s after it.
    std::thread::sleep(Duration::from_millis(1500));
    let after: usize = all.iter().map(|l| l.lines()).sum();
    let storm_lines = after - before;
    let per_10k = storm_lines as f64 * 10_000.0 / (tick1 - tick0).max(1) as f64;
    println!(
        "storm: {storm_lines} lines over {} ticks = {per_10k:.1} per 10 000 ticks",
        tick1 - tick0
    );
    assert!(
        driver.text().contains("more like it"),
        "the storm made no folded hold line: was it a storm? {}",
        driver.text()
    );
    // At most a line per kind per second in each daemon: the driver's holds and resumes, the
    // controller's role changes, the generator's holds and plans, each told once plus their
    // folded summaries.
    assert!(
        per_10k <= 15.0,
        "{per_10k:.1} log lines per 10 000 ticks of the storm"
    );

    // Swaps back and forth, and status asked all along (each `r4 status` is a new client of
    // the control server).
    for to in ["feedforward", "adaptive", "feedforward"] {
        swap(&ns, to, &[]).switched();
        for _ in 0..5 {
            r4(&["status", "--namespace", &ns]);
        }
    }
    // SIGTERM to all at once, as systemd stops r4.target: a loop still in its last iteration
    // when a peer's ports go may pay iceoryx2's connection update; allowed once, as in
    // stack.rs's allocation test. Everything else (holds, resumes, swaps, status requests,
    // log events) must cost nothing.
    for l in [&driver, &adaptive, &ff, &tg] {
        l.signal(libc::SIGTERM);
    }
    let logs = [driver.stop(), adaptive.stop(), ff.stop(), tg.stop()];
    let _ = logger.stop();
    for (who, text) in ["driver", "adaptive", "feedforward", "generator"]
        .iter()
        .zip(&logs)
    {
        let system = audited(who, text);
        assert!(
            system <= 1,
            "{who}: {system} system allocations in its loop:\n{text}"
        );
    }

    // The log's report (defect 11): adaptive's segment with its holds counted, not a segment
    // per hold and per resume; a segment without tracked moves says so instead of zeros.
    let rep = report_json(&[&mcap]);
    let segs = rep["segments"].as_array().unwrap();
    let names: Vec<&str> = segs
        .iter()
        .filter_map(|s| s["controller"].as_str())
        .collect();
    // Five: the hold's, then the three swaps'. A segment per hold and per resume would be
    // some 80. (A rollback would add a pair: the swap guard judges only the new controller's
    // own missed commands, so the driver's overruns under the storm take no swap back.)
    assert!(segs.len() <= 5, "{} segments: {names:?}", segs.len());
    let main = segs
        .iter()
        .find(|s| s["controller"] == "adaptive")
        .expect("adaptive's segment");
    assert!(main["holds"].as_u64() >= Some(10), "{main}");
    assert!(main["held_ticks"].as_u64() > Some(0), "{main}");
    for s in segs {
        if s["tracked_ticks"] == 0 {
            assert!(s["rmse_m"].is_null(), "{s}");
        }
    }
    let text = r4(&["report", &mcap.to_string_lossy()]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.lines().count() < 60, "{text}");
}

/// Backtraces taken of a loop's system allocations (`R4_ALLOCATION_TRACE`), read from its log:
/// each the lines after "… system allocation N after warm-up at" that begin with a space.
fn allocation_traces(text: &str) -> Vec<String> {
    let mut traces = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(l) = lines.next() {
        if l.contains(" after warm-up at") && l.contains("system allocation ") {
            let mut t = String::new();
            while let Some(f) = lines.next_if(|f| f.starts_with(' ')) {
                t.push_str(f);
                t.push('\n');
            }
            traces.push(t);
        }
    }
    traces
}

/// Peers dying and starting under a running driver: a killed standby controller, a generator
/// killed and restarted, a killed active controller and a swap out of the hold. The control
/// loop keeps its ticks; iceoryx2 0.10 allocates inside a port when it updates its
/// connections to a peer that came or went (paths and connection records), which is the only
/// heap use allowed; the rest of the loop allocates nothing. Each loop takes a backtrace of
/// its allocations (`R4_ALLOCATION_TRACE`), and every one must be inside iceoryx2's
/// connection update.
#[test]
fn peers_dying_and_starting_cost_the_loops_only_iceoryx2s_connection_updates() {
    const TRACED: u64 = 400;
    let traced = TRACED.to_string();
    let trace = [("R4_ALLOCATION_TRACE", traced.as_str())];
    let _serial = one_at_a_time();
    let ns = unique_namespace("peers");
    let dir = TempDir::new("peers");
    let adaptive = Logged::controller(&dir, &ns, "adaptive");
    let ff = Logged::controller(&dir, &ns, "feedforward");
    let friction = Logged::start_with(
        &dir,
        "friction",
        "r4-controller",
        &ns,
        &["--name", "adaptive-friction"],
        &trace,
    );
    let tg = Logged::start(&dir, "trajgen", "r4-trajgen", &ns, &["--cycles", "0"]);
    let driver = Logged::start_with(
        &dir,
        "driver",
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--activate", "adaptive"],
        &trace,
    );
    assert!(
        becomes_active(&ns, "adaptive").is_some(),
        "{}",
        driver.text()
    );
    eventually(Duration::from_secs(30), || {
        (driver_tick(&ns) > Some(5000)).then_some(())
    });
    swap(&ns, "feedforward", &[]).switched();
    let _ = adaptive.kill9(); // a standby controller dies
    let _ = tg.kill9(); // the generator dies and comes back
    eventually(READY_TIMEOUT, || {
        status(&ns).filter(|s| {
            s["trajgen"]["running"] == false
                && controller(s, "adaptive").is_none_or(|c| c["state"] == "lost")
        })
    })
    .unwrap_or_else(|| panic!("the driver never saw the two go: {:?}", status(&ns)));
    let tg = Logged::start_with(
        &dir,
        "trajgen2",
        "r4-trajgen",
        &ns,
        &["--cycles", "0"],
        &trace,
    );
    eventually(READY_TIMEOUT, || {
        status(&ns).filter(|s| s["trajgen"]["running"] == true)
    })
    .unwrap_or_else(|| panic!("the new generator never came up: {:?}", status(&ns)));
    wait_ticks(&ns, 5000); // its window published and followed
    let _ = ff.kill9(); // the active controller dies: hold
    eventually(READY_TIMEOUT, || {
        status(&ns).filter(|s| s["driver"]["fallback"] != "none")
    })
    .unwrap_or_else(|| {
        panic!(
            "no hold after the active controller died: {:?}",
            status(&ns)
        )
    });
    swap(&ns, "adaptive-friction", &[]).switched();
    wait_ticks(&ns, 5000); // the loops audit their iterations after the last change
    let logs = [driver.stop(), friction.stop(), tg.stop()];
    // four peer changes (two controllers gone, a generator gone and a new one)
    for (who, text) in ["driver", "adaptive-friction", "restarted generator"]
        .iter()
        .zip(&logs)
    {
        let system = audited(who, text);
        println!("{who}: {system} system allocations");
        let traces = allocation_traces(text);
        assert_eq!(traces.len() as u64, system.min(TRACED), "{who}:\n{text}");
        for t in &traces {
            assert!(
                t.contains("update_connection"),
                "{who}: a system allocation outside iceoryx2's connection update:\n{t}"
            );
        }
        // Some 5 to 8 per connection a change makes or breaks (the driver also subscribes to
        // the generator's references, for the swap guard's tracking error): 22 for the
        // driver's four changes on an idle machine, 48 once in CI under load (an update that
        // meets a peer still setting up tries again). The bound catches an allocation per
        // tick or per sample (some 50 000 turns); the backtraces check where they come from.
        assert!(
            system <= 4 * 32,
            "{who}: {system} system allocations for 4 peer changes:\n{text}"
        );
    }
}

/// A controller started with another robot.toml than its driver (another Δt) would integrate
/// every error at the wrong rate: it refuses to run and says why.
#[test]
fn a_controller_with_another_control_period_than_its_driver_refuses_to_run() {
    let _serial = one_at_a_time();
    let ns = unique_namespace("dt");
    let cfg = config_copy("dt");
    let robot = std::fs::read_to_string(cfg.join("robot.toml")).unwrap();
    std::fs::write(
        cfg.join("robot.toml"),
        regex_free_set(&robot, "dt_s", "2e-4"),
    )
    .unwrap();
    let mut ctl = Command::new(bin("r4-controller"))
        .args(["--name", "adaptive", "--namespace", &ns, "--config-dir"])
        .arg(&cfg.path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start("r4-driver", &ns, &["--mode", "realtime"]);
    let status = wait_exit(&mut ctl, Duration::from_secs(30));
    let out = ctl.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        status.is_some_and(|s| !s.success()),
        "the controller ran on: {err}"
    );
    assert!(err.contains("Δt") && err.contains("robot.toml"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// A full disk

/// A tmpfs of `size` mounted on a folder of the test, unmounted when dropped.
struct SmallDisk {
    dir: TempDir,
}

impl SmallDisk {
    /// Fails the test when the tmpfs cannot be mounted (it needs root).
    fn mount(size: &str) -> SmallDisk {
        need::root("mounting a tmpfs");
        let dir = TempDir::new("disk");
        let out = Command::new(need::tool("mount", "mount"))
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir.path)
            .output()
            .expect("run mount");
        assert!(
            out.status.success(),
            "mount -t tmpfs on {} failed: {}",
            dir.path.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        SmallDisk { dir }
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir.path).status();
    }
}

/// The logger on a disk that fills up: it stops with a sentence, and the file it leaves is
/// complete up to its last chunk, with a footer, so that Python's seeking MCAP reader (not
/// ours) reads every message in it. Before: the last chunk's length stayed the placeholder
/// u64::MAX and the seeking reader refused the whole file.
#[test]
fn a_logger_on_a_full_disk_leaves_a_file_that_a_seeking_reader_reads() {
    let _serial = one_at_a_time();
    let disk = SmallDisk::mount("1m");
    let ns = unique_namespace("full");
    let file = disk.dir.join("run.mcap");
    let out = Command::new(bin("r4"))
        .args(["run", "--namespace", &ns, "--cycles", "20", "--log"])
        .arg(&file)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the disk did not fill: {err}");
    assert!(err.contains("cut back to its last complete chunk"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let script = r#"
import sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    n = sum(1 for _ in r.iter_messages())
print(n)
"#;
    let py = Command::new(python_with_mcap())
        .args(["-c", script])
        .arg(&file)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&py.stdout);
    assert!(
        py.status.success(),
        "the seeking reader refused the file: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let n: u64 = said.trim().parse().unwrap();
    assert!(n > 1000, "only {n} messages read");
    // Our own reader reads it too (a log of a part of the run).
    let rep = Command::new(bin("r4"))
        .args(["report", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    let rerr = String::from_utf8_lossy(&rep.stderr);
    assert!(rep.status.success(), "r4 report: {rerr}");
}

/// `r4 param ARGS --namespace NS`: (exit code, stdout, stderr).
/// Live gains in a real-time stack: `r4 param set` on the active and on a standby controller
/// takes effect at the next State the controller computes, each change is in the controller's
/// journal and in the MCAP (read by the Python MCAP reader and by `r4 report`), refusals
/// change nothing, and the controllers' loops allocate nothing for any of it.
#[test]
fn live_gain_changes_in_real_time_apply_at_the_next_tick_are_logged_and_allocate_nothing() {
    let _serial = one_at_a_time();
    let mut s = LoggedStack::start("gains", &["feedforward", "adaptive"], "feedforward");
    let (adaptive, ff) = (s.controllers.pop().unwrap(), s.controllers.pop().unwrap());
    let (ns, _dir, mcap) = (s.ns, s.dir, s.mcap);
    let (tg, logger, driver) = (s.tg, s.logger, s.driver);

    let listed = param_json(&ns, &["list"]);
    let keys: Vec<String> = listed["gains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            format!(
                "{}.{}",
                g["controller"].as_str().unwrap(),
                g["key"].as_str().unwrap()
            )
        })
        .collect();
    for k in [
        "adaptive.kp",
        "adaptive.m_tot.gamma",
        "feedforward.kp",
        "feedforward.ki",
    ] {
        assert!(keys.contains(&k.to_string()), "{k} not in {keys:?}");
    }
    // Twenty changes, on the active controller and on the standby one, some ramped.
    let (mut made, mut gaps) = (Vec::new(), Vec::new());
    for i in 0..20u64 {
        let (name, key) = if i % 2 == 0 {
            ("feedforward", "kp")
        } else {
            ("adaptive", "m_tot.gamma")
        };
        // short decimals: serde_json parses them exactly
        let text = if i % 2 == 0 {
            format!("{}", 8000 + 100 * i)
        } else {
            format!("0.{}", 20 + i)
        };
        let value: f64 = text.parse().unwrap();
        let ramp = if i % 4 < 2 { "0" } else { "50" };
        let v = param_json(&ns, &["set", name, key, &text, "--ramp-ticks", ramp]);
        let (applied, taken) = (
            v["tick"].as_u64().unwrap(),
            v["taken_tick"].as_u64().unwrap(),
        );
        // The change starts at the next State the controller computes: taken + 1, unless
        // States were lost while the machine had stalled the controller (the subscriber keeps
        // the newest 128).
        assert!(
            applied > taken,
            "{name}.{key} applied at {applied}, taken after {taken}: {v}"
        );
        gaps.push(applied - taken);
        assert_eq!(v["new"].as_f64(), Some(value), "{v}");
        made.push((name, key, value, applied, v["old"].as_f64().unwrap()));
        // The next change comes once this one's ramp is over.
        let ramp_end = applied + ramp.parse::<u64>().unwrap();
        eventually(READY_TIMEOUT, || {
            (driver_tick(&ns)? > ramp_end).then_some(())
        })
        .unwrap_or_else(|| panic!("the driver never passed tick {ramp_end}"));
    }
    println!("ticks from the take to the first tick with the change: {gaps:?}");
    let next = gaps.iter().filter(|&&g| g == 1).count();
    assert!(
        next * 2 >= gaps.len(),
        "most changes start at the next tick: {gaps:?}"
    );
    let g = param_json(&ns, &["get", "feedforward", "kp"]);
    assert_eq!(g["value"].as_f64(), Some(8000.0 + 100.0 * 18.0), "{g}");
    assert_eq!(g["configured"].as_f64(), Some(8000.0), "{g}");
    // Refused, nothing changed: out of bounds, not a number, no such key, no such controller.
    for (args, says) in [
        (vec!["set", "feedforward", "kp", "1e9"], "out of bounds"),
        (
            vec!["set", "feedforward", "kp", "NaN"],
            "not a finite number",
        ),
        (
            vec!["set", "feedforward", "kq", "1"],
            "its gains: kp, ki, kd",
        ),
        (
            vec!["set", "nobody", "kp", "1"],
            "is controller nobody running",
        ),
        (
            vec!["set", "feedforward", "kp", "1", "--ramp-ticks", "200000"],
            "200000",
        ),
    ] {
        let (code, _, err) = param(&ns, &args);
        assert_ne!(code, Some(0), "{args:?} was accepted");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    assert_eq!(
        param_json(&ns, &["get", "feedforward", "kp"])["value"],
        g["value"]
    );

    for l in [&driver, &adaptive, &ff, &tg] {
        l.signal(libc::SIGTERM);
    }
    let logs = [driver.stop(), adaptive.stop(), ff.stop(), tg.stop()];
    let _ = logger.stop();
    for (who, text) in ["adaptive", "feedforward"].iter().zip(&logs[1..3]) {
        let system = audited(who, text);
        assert!(
            system <= 1,
            "{who}: {system} system allocations in its loop:\n{text}"
        );
    }
    // The journal: one line per change, in the controller's own log.
    for (name, key, value, applied, _) in &made {
        let text = if *name == "adaptive" {
            &logs[1]
        } else {
            &logs[2]
        };
        let line = format!("tick {applied}: controller {name} gain {key}: ");
        let found = text.lines().find(|l| l.contains(&line));
        assert!(
            found
                .is_some_and(|l| l.contains(&format!("-> {value}")) && l.contains("from r4 param")),
            "no journal line `{line}… -> {value}`:\n{text}"
        );
    }
    // The MCAP, read by the independent Python reader: every change on /NS/events.
    let (checked, ok) = check_mcap(&mcap, &ns);
    assert!(ok, "{checked}");
    let events = checked["events"].as_array().unwrap();
    assert_eq!(events.len(), made.len(), "{events:?}");
    for (e, (name, key, value, applied, old)) in events.iter().zip(&made) {
        assert_eq!(e["controller"], *name);
        assert_eq!(e["key"], *key);
        assert_eq!(e["new"].as_f64(), Some(*value));
        assert_eq!(e["old"].as_f64(), Some(*old));
        assert_eq!(e["tick"].as_u64(), Some(*applied));
        assert_eq!(e["origin"], "r4 param");
    }
    // and by `r4 report`
    let rep = report_json(&[&mcap]);
    assert_eq!(
        rep["gain_changes"].as_array().map(Vec::len),
        Some(made.len()),
        "{rep}"
    );
}
