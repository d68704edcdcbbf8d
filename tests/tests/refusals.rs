//! Refusals of input and files (issue 27): device, FIFO and oversized config paths, durations
//! that are not durations, a replay's `--out` that is one of its inputs, the same log given
//! twice, a truncated log, two loggers on one file, an invalid scheduled emulator fault, and
//! `--json` failures that print one object with `error`. Each is a clean refusal (exit 1 or
//! 2, a sentence naming the cause), never a panic, a hang or a silent wrong result.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use r4_system_tests::*;

/// What a finished command left: its exit code (None: killed by a signal) and its output.
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// Runs `BIN ARGS` with stdin closed and output to files, killed after `timeout` (a hang or an
/// unbounded read then fails the test, naming the command).
fn run_bounded(bin_name: &str, args: &[&str], timeout: Duration) -> Ran {
    let dir = TempDir::new("refusals-run");
    let (out, err) = (dir.join("stdout"), dir.join("stderr"));
    let mut child = Command::new(bin(bin_name))
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("start {bin_name}: {e}"));
    let t0 = std::time::Instant::now();
    let status = wait_exit(&mut child, timeout).expect("wait");
    let shown = format!("{bin_name} {}", args.join(" "));
    assert!(
        t0.elapsed() < timeout,
        "`{shown}` still ran after {timeout:?} (a hang or an unbounded read); killed"
    );
    Ran {
        code: status.code(),
        stdout: std::fs::read_to_string(&out).unwrap(),
        stderr: std::fs::read_to_string(&err).unwrap(),
    }
}

/// `BIN ARGS` must be refused within 20 s: exit 1 or 2 and a message on stderr holding each
/// of `words`. Returns stderr.
fn refused(bin_name: &str, args: &[&str], words: &[&str]) -> String {
    let r = run_bounded(bin_name, args, Duration::from_secs(20));
    let shown = format!("{bin_name} {}", args.join(" "));
    assert!(
        matches!(r.code, Some(1 | 2)),
        "`{shown}` exited with {:?}, not a refusal (1 or 2); stderr:\n{}",
        r.code,
        r.stderr
    );
    for w in words {
        assert!(
            r.stderr.contains(w),
            "`{shown}`: the refusal does not say `{w}`:\n{}",
            r.stderr
        );
    }
    r.stderr
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
}

/// Issue 27, item 6: devices, FIFOs, symlinks to them and huge files given as configuration
/// are refused at once, naming the file and why, by every binary that reads configuration.
#[test]
fn device_fifo_and_huge_config_paths_are_refused_at_once() {
    let dir = TempDir::new("refusals-devices");
    let fifo = dir.join("fifo.toml");
    mkfifo(&fifo);
    let link = dir.join("zero.toml");
    std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
    let huge = dir.join("huge.toml");
    std::fs::write(&huge, vec![b'#'; 2 << 20]).unwrap();
    let (fifo, link, huge) = (
        fifo.to_str().unwrap(),
        link.to_str().unwrap(),
        huge.to_str().unwrap(),
    );
    for (path, why) in [
        ("/dev/zero", "character device"),
        ("/dev/urandom", "character device"),
        (fifo, "FIFO"),
        (link, "character device"),
        (huge, "1 MiB"),
    ] {
        refused("r4", &["sim", "--scenario", path], &[path, why]);
        refused("r4", &["sim", "--controller", path], &[path, why]);
        let ns = unique_namespace("refdev");
        refused(
            "r4-controller",
            &["--namespace", &ns, "--name", path],
            &[path, why],
        );
    }
    // A config folder whose robot.toml is a FIFO, or whose scenario is a symlink to a device.
    let config = config_copy("refusals-devices-config");
    let robot = config.join("robot.toml");
    std::fs::rename(&robot, config.join("robot.toml.real")).unwrap();
    mkfifo(&robot);
    let c = config.path.to_str().unwrap();
    refused("r4", &["sim", "--config-dir", c], &["robot.toml", "FIFO"]);
    std::fs::remove_file(&robot).unwrap();
    std::fs::rename(config.join("robot.toml.real"), &robot).unwrap();
    let scenario = config.join("scenarios/zero.toml");
    std::os::unix::fs::symlink("/dev/zero", &scenario).unwrap();
    refused(
        "r4",
        &["sim", "--config-dir", c, "--scenario", "zero"],
        &["zero.toml", "character device"],
    );
    // A log given to report is not config, but a FIFO must not hang it either.
    refused("r4", &["report", fifo], &[fifo, "not a regular file"]);
}

/// Issue 27, item 12: every seconds-valued flag takes only a finite duration within bounds;
/// negative, non-finite and huge values are refused by the argument parser (exit 2), never a
/// panic (101) or a monitor that never ends.
#[test]
fn durations_that_are_not_durations_are_refused() {
    let flags: &[(&str, &[&str], &str)] = &[
        ("r4", &["swap", "x"], "--timeout-s"),
        ("r4", &["monitor", "--plain"], "--duration-s"),
        ("r4", &["run"], "--timeout-s"),
        ("r4", &["remote-probe", "--remote", "c1"], "--seconds"),
        ("r4-logger", &[], "--flush-s"),
        ("r4-logger", &[], "--rotate-s"),
        ("r4-driver", &[], "--startup-timeout-s"),
    ];
    for (bin_name, args, flag) in flags {
        for bad in ["-1", "nan", "inf", "-inf", "1e30", "ten"] {
            let value = format!("{flag}={bad}");
            let mut all = args.to_vec();
            all.push(&value);
            let r = run_bounded(bin_name, &all, Duration::from_secs(20));
            assert_eq!(
                r.code,
                Some(2),
                "`{bin_name} {}` was not refused by the parser:\n{}",
                all.join(" "),
                r.stderr
            );
            assert!(r.stderr.contains(flag), "{}", r.stderr);
        }
    }
}

/// A one-cycle lockstep run's log, in `dir`.
fn lockstep_log(dir: &TempDir) -> std::path::PathBuf {
    let ns = unique_namespace("reflog");
    let log = dir.join("run.mcap");
    let f = log.display().to_string();
    r4_json(&["run", "--namespace", &ns, "--cycles", "1", "--log", &f]);
    log
}

/// Issue 27, items 5 and 10: `r4 replay LOG --out LOG` (directly, through a symlink, through
/// a hard link) is refused and leaves the log as it was; the same log given twice, to replay
/// or report, is refused; a failed replay leaves no half file; a log cut at half its length
/// replays with the same cut-off note as `r4 report` gives, in text and in `--json`.
#[test]
fn replay_refuses_to_overwrite_its_input_and_to_count_a_log_twice() {
    let dir = TempDir::new("refusals-replay");
    let log = lockstep_log(&dir);
    let before = std::fs::read(&log).unwrap();
    let link = dir.join("link.mcap");
    std::os::unix::fs::symlink(&log, &link).unwrap();
    let hard = dir.join("hard.mcap");
    std::fs::hard_link(&log, &hard).unwrap();
    let f = log.to_str().unwrap();
    let dotted = format!("{}/./run.mcap", dir.path.display());
    for out in [f, link.to_str().unwrap(), hard.to_str().unwrap(), &dotted] {
        let args = ["replay", f, "--controller", "feedforward", "--out", out];
        refused("r4", &args, &["--out", "overwrite its input"]);
        assert!(
            std::fs::read(&log).unwrap() == before,
            "r4 replay --out {out} changed the log"
        );
    }
    for twice in [f, link.to_str().unwrap(), hard.to_str().unwrap(), &dotted] {
        let args = ["replay", f, twice, "--controller", "feedforward"];
        refused("r4", &args, &["same file", "given twice"]);
        refused("r4", &["report", f, twice], &["same file", "given twice"]);
    }
    // An --out that is a folder or a device is refused before the replay runs.
    let d = dir.path.to_str().unwrap();
    for out in [d, "/dev/null"] {
        let args = ["replay", f, "--controller", "feedforward", "--out", out];
        refused("r4", &args, &["--out", "not a regular file"]);
    }
    // A log cut at half its length: replay says so as report does.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &before[..before.len() / 2]).unwrap();
    let c = cut.to_str().unwrap();
    let report = report_json(&[&cut]);
    let note = report["cut_off"][0].as_str().expect("report notes the cut");
    let json = run_bounded(
        "r4",
        &["replay", c, "--controller", "feedforward", "--json"],
        Duration::from_secs(60),
    );
    assert_eq!(json.code, Some(0), "{}", json.stderr);
    let v: serde_json::Value = serde_json::from_str(&json.stdout).unwrap();
    assert_eq!(v["cut_off"][0].as_str(), Some(note), "{v}");
    let text = run_bounded(
        "r4",
        &["replay", c, "--controller", "feedforward"],
        Duration::from_secs(60),
    );
    assert!(
        text.stdout.contains(&format!("note: {note}")),
        "{}",
        text.stdout
    );
    // A replay that fails leaves nothing under --out (nor its temporary file).
    let stub = dir.join("stub.mcap");
    std::fs::write(&stub, &before[..before.len() / 50]).unwrap();
    let out = dir.join("copy.mcap");
    let args = [
        "replay",
        stub.to_str().unwrap(),
        "--controller",
        "feedforward",
        "--out",
    ];
    let mut args = args.to_vec();
    args.push(out.to_str().unwrap());
    refused("r4", &args, &["stub.mcap"]);
    let left: Vec<_> = std::fs::read_dir(&dir.path)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("copy"))
        .collect();
    assert!(left.is_empty(), "a failed replay left {left:?}");
    // And one that succeeds writes the copy whole.
    let ok = ["replay", f, "--controller", "feedforward", "--out"];
    let mut ok = ok.to_vec();
    ok.push(out.to_str().unwrap());
    let r = run_bounded("r4", &ok, Duration::from_secs(60));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        report_json(&[&out])["cut_off"]
            .as_array()
            .unwrap()
            .is_empty()
    );
}

/// Issue 27, item 7: a second logger on a file a logger is writing (one file, or the first of
/// a rotation's numbered files) is refused at its start, naming the file and the first
/// logger's pid, and the first logger's file is left whole.
#[test]
fn a_second_logger_on_the_same_file_is_refused() {
    let dir = TempDir::new("refusals-logger");
    for (name, extra, written) in [
        ("one.mcap", &[][..], "one.mcap"),
        ("rot.mcap", &["--rotate-s", "3600"][..], "rot-000.mcap"),
    ] {
        let out = dir.join(name);
        let o = out.to_str().unwrap();
        let file = dir.join(written);
        let mut args = vec!["--out", o];
        args.extend_from_slice(extra);
        let ns = unique_namespace("reflog1");
        let mut first = Daemon::start("r4-logger", &ns, &args);
        eventually(Duration::from_secs(20), || file.exists().then_some(()))
            .unwrap_or_else(|| panic!("the first logger did not create {}", file.display()));
        let pid = first.pid().to_string();
        let ns2 = unique_namespace("reflog2");
        let mut second = vec!["--namespace", &ns2];
        second.extend_from_slice(&args);
        refused(
            "r4-logger",
            &second,
            &[written, "another logger", &format!("pid {pid}")],
        );
        assert!(first.is_running(), "the first logger stopped");
        assert!(first.stop(), "the first logger did not finish cleanly");
        let bytes = std::fs::read(&file).unwrap();
        assert!(
            bytes.starts_with(b"\x89MCAP0\r\n") && bytes.ends_with(b"\x89MCAP0\r\n"),
            "{} is not a whole MCAP file",
            file.display()
        );
    }
}

/// `r4 ARGS`, which must fail with exactly one JSON object on stdout whose `error` holds
/// `why`. Returns the error.
fn json_failure(args: &[&str], why: &str) -> String {
    let r = run_bounded("r4", args, Duration::from_secs(120));
    let shown = format!("r4 {}", args.join(" "));
    assert_eq!(r.code, Some(1), "`{shown}`: {}", r.stderr);
    let mut objects =
        serde_json::Deserializer::from_str(&r.stdout).into_iter::<serde_json::Value>();
    let v = objects
        .next()
        .unwrap_or_else(|| panic!("`{shown}` printed no JSON: {:?}", r.stdout))
        .unwrap_or_else(|e| panic!("`{shown}`: {e}: {:?}", r.stdout));
    assert!(
        objects.next().is_none(),
        "`{shown}` printed more: {:?}",
        r.stdout
    );
    let e = v["error"]
        .as_str()
        .unwrap_or_else(|| panic!("`{shown}`: no error: {v}"));
    assert!(e.contains(why), "`{shown}`: {e}");
    e.to_string()
}

/// Issue 27, item 11, and `--json` failures: a scheduled emulator fault naming a slave the
/// segment lacks is refused when the emulator starts, as `--fault` is, and `r4 run` fails at
/// once with that reason as its error; with `--json` every failing command prints one JSON
/// object with `error`.
#[test]
fn an_invalid_scheduled_fault_fails_the_run_at_once_and_json_failures_say_why() {
    need::root("r4 run --backend ethercat-emulated");
    let ns = unique_namespace("refat");
    let t0 = std::time::Instant::now();
    let e = json_failure(
        &[
            "run",
            "--namespace",
            &ns,
            "--cycles",
            "1",
            "--backend",
            "ethercat-emulated",
            "--emulator-arg=--at=10:link-down:9",
            "--json",
        ],
        "no slave 9",
    );
    assert!(e.contains("--at 10:link-down:9"), "{e}");
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "the refusal took {:?}",
        t0.elapsed()
    );
    // A run whose scenario is no file, a swap with no driver, a replay of a missing log.
    let ns = unique_namespace("refjson");
    json_failure(
        &[
            "run",
            "--namespace",
            &ns,
            "--scenario",
            "/dev/zero",
            "--json",
        ],
        "/dev/zero",
    );
    json_failure(&["swap", "adaptive", "--namespace", &ns, "--json"], "");
    json_failure(
        &[
            "replay",
            "/nonexistent/x.mcap",
            "--controller",
            "adaptive",
            "--json",
        ],
        "/nonexistent/x.mcap",
    );
}

/// `--json` of a lockstep run that fails under way (its controller's program exits at once):
/// one JSON object whose `error` tells the controller's exit once, not twice.
#[test]
fn a_lockstep_run_whose_controller_exits_fails_with_one_json_error_said_once() {
    let config = config_copy("refusals-exits");
    std::fs::write(
        config.join("controllers/quits.toml"),
        "law = \"external\"\ncommand = [\"false\"]\n",
    )
    .unwrap();
    let ns = unique_namespace("refquit");
    let c = config.path.to_str().unwrap();
    let e = json_failure(
        &[
            "run",
            "--namespace",
            &ns,
            "--config-dir",
            c,
            "--controller",
            "quits",
            "--cycles",
            "1",
            "--json",
        ],
        "r4-controller (quits) exited with exit status: 1",
    );
    assert_eq!(e.matches("exited with").count(), 1, "{e}");
}
