//! Issue 29, item 3 from Python: `r4_client.control.Driver` stops and resets a real-time
//! driver as `r4 stop` and `r4 reset` do, and `r4 status --json` agrees with what it reports;
//! a category 3 is refused before anything is sent; a namespace with no driver fails with a
//! sentence naming it, at once; a stalled driver fails with one after the client's timeout, and
//! the stop asked of it meanwhile is not carried out once it resumes (its deadline passed).
//!
//! The Python side is tests/python/r4_stop.py, run with the r4_client virtual environment
//! (`python_with_r4_client()`): one JSON line per step, the next step when this test writes a
//! line to its stdin, so the stack is checked between the steps.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;

use r4_system_tests::*;
use serde_json::Value;

/// The Python script, its stdin and its JSON lines (read on a thread, so a hung script fails
/// the test after a timeout instead of hanging it). Killed when dropped.
struct Script {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<String>,
    stderr: std::path::PathBuf,
    _dir: TempDir,
}

impl Script {
    fn start(args: &[&str]) -> Script {
        let dir = TempDir::new("py-stop");
        let stderr = dir.join("stderr");
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/r4_stop.py");
        let mut child = Command::new(python_with_r4_client())
            .arg(&script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).expect("a file for stderr"))
            .spawn()
            .expect("start tests/python/r4_stop.py");
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Script {
            child,
            stdin,
            lines,
            stderr,
            _dir: dir,
        }
    }

    /// The next step's JSON, which must be `step`.
    fn next(&mut self, step: &str) -> Value {
        let line = self
            .lines
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| {
                panic!(
                    "r4_stop.py printed no `{step}` within 60 s:\n{}",
                    std::fs::read_to_string(&self.stderr).unwrap_or_default()
                )
            });
        let v: Value = serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("r4_stop.py printed no JSON ({e}): {line:?}"));
        assert_eq!(v["step"], step, "{v}");
        println!("{step}: {v}");
        v
    }

    /// Lets the script go on to its next step.
    fn go_on(&mut self) {
        writeln!(self.stdin).expect("r4_stop.py is gone");
        self.stdin.flush().unwrap();
    }
}

impl Drop for Script {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) on a child process of this test, with a valid signal number.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

fn safety(ns: &str) -> Value {
    let s = status(ns).unwrap_or_else(|| panic!("no driver answers r4 status in {ns}"));
    s["driver"]["safety"].clone()
}

#[test]
fn python_stops_and_resets_a_real_time_driver_as_r4_stop_and_r4_reset_do() {
    let _g = one_at_a_time();
    let ns = unique_namespace("py-stop");
    let empty = unique_namespace("py-nodriver");
    let drv = Daemon::start("r4-driver", &ns, &["--mode", "realtime"]);
    wait_ticks(&ns, 10);
    assert_eq!(safety(&ns)["state"], "ok");

    let mut py = Script::start(&[&ns, &empty]);
    // The operator's stop, category 1: accepted, named, and latched.
    let stop = py.next("stop");
    assert_eq!(stop["ok"], true, "{stop}");
    let s = &stop["safety"];
    assert_eq!(s["kind"], "operator", "{stop}");
    assert_eq!(s["category"], 1, "{stop}");
    assert_eq!(s["stops"], 1, "{stop}");
    assert!(
        s["state"] == "stopping" || s["state"] == "stopped",
        "{stop}"
    );
    assert_eq!(s["text"], "stopped by an operator", "{stop}");
    assert!(
        s["joint"].is_null(),
        "an operator's stop names no joint: {stop}"
    );
    assert!(
        stop["message"]
            .as_str()
            .unwrap()
            .contains("stopped (category 1)"),
        "{stop}"
    );
    // `r4 status --json` agrees: the same stop, stopping and then, after its controlled
    // phase, stopped.
    let seen = safety(&ns);
    assert!(
        seen["state"] == "stopping" || seen["state"] == "stopped",
        "{seen}"
    );
    for k in ["kind", "tick", "category", "stops", "text"] {
        assert_eq!(seen[k], s[k], "r4 status --json disagrees on {k}: {seen}");
    }
    eventually(Duration::from_secs(20), || {
        Some(safety(&ns)).filter(|s| s["state"] == "stopped")
    })
    .unwrap_or_else(|| panic!("a category 1 stop never ended stopped: {}", safety(&ns)));

    // The reset: accepted, the state ok again, the cause kept.
    py.go_on();
    let reset = py.next("reset");
    assert_eq!(reset["ok"], true, "{reset}");
    assert_eq!(reset["safety"]["state"], "ok", "{reset}");
    assert_eq!(
        reset["safety"]["kind"], "operator",
        "the cause stays: {reset}"
    );
    assert!(
        reset["message"].as_str().unwrap().starts_with("reset"),
        "{reset}"
    );
    let seen = safety(&ns);
    assert_eq!(seen["state"], "ok", "{seen}");
    assert_eq!(seen["stops"], 1, "{seen}");

    // A category 3 is refused by r4_client, and nothing reached the driver.
    py.go_on();
    let bad = py.next("category3");
    assert_eq!(bad["ok"], false, "{bad}");
    assert_eq!(bad["type"], "ValueError", "{bad}");
    assert!(
        bad["error"].as_str().unwrap().contains("0, 1 or 2"),
        "{bad}"
    );
    // No driver in that namespace: a sentence naming it, well within the 1 s timeout.
    let nobody = py.next("no_driver");
    assert_eq!(nobody["type"], "NoDriver", "{nobody}");
    let why = nobody["error"].as_str().unwrap();
    assert!(
        why.contains(&format!("is the driver running in namespace {empty}?")),
        "{why}"
    );
    assert!(nobody["elapsed_s"].as_f64().unwrap() < 1.0, "{nobody}");
    let seen = safety(&ns);
    assert_eq!(seen["state"], "ok", "{seen}");
    assert_eq!(
        seen["stops"], 1,
        "the refused category 3 reached the driver: {seen}"
    );

    // A stalled driver: no answer within 500 ms, an error naming the namespace; resumed, it
    // does not carry out the stop asked of it meanwhile (expired).
    signal(drv.pid(), libc::SIGSTOP);
    py.go_on();
    let stalled = py.next("stalled");
    signal(drv.pid(), libc::SIGCONT);
    assert_eq!(stalled["type"], "NoAnswer", "{stalled}");
    let why = stalled["error"].as_str().unwrap();
    assert!(
        why.contains(&format!("the driver of namespace {ns} did not answer"))
            && why.contains("within 500 ms"),
        "{why}"
    );
    let took = stalled["elapsed_s"].as_f64().unwrap();
    assert!((0.5..3.0).contains(&took), "{stalled}");
    // Requests on one connection are answered in order: once this status is answered, the
    // late stop has been answered (as expired) too.
    py.go_on();
    let after = py.next("status");
    assert_eq!(after["ok"], true, "{after}");
    assert_eq!(
        after["safety"]["state"], "ok",
        "the late stop was carried out: {after}"
    );
    assert_eq!(after["safety"]["stops"], 1, "{after}");
    assert_eq!(safety(&ns)["stops"], 1);
    let ended = py.child.wait().expect("r4_stop.py ends");
    assert!(
        ended.success(),
        "{}",
        std::fs::read_to_string(&py.stderr).unwrap_or_default()
    );
    assert!(drv.stop(), "the driver ran throughout and stopped cleanly");
}
