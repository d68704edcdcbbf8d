//! Helpers for the system tests: find the built binaries, give each test its own namespace,
//! run `r4` and parse its JSON, start and stop daemons.
//!
//! The binaries come from the same target directory as the test executable, so run
//! `cargo build --release --workspace` before `cargo test --release --workspace` (the README's
//! test command does both).

pub mod need;
pub mod netns;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The directory holding r4, r4-driver, ... (target/<profile>).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // A test: target/<profile>/deps/<test>-<hash>; a binary of this package (r4-test-setup):
    // target/<profile>/<name>.
    let mut dir = exe.parent().expect("target dir").to_path_buf();
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.pop();
    }
    for b in ["r4", "r4-driver", "r4-trajgen", "r4-controller"] {
        assert!(
            dir.join(b).exists(),
            "{} is missing: build the workspace first (cargo build --release --workspace)",
            dir.join(b).display()
        );
    }
    dir
}

pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// A namespace no other test (or stack) uses.
pub fn unique_namespace(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{}-{}",
        tag,
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Runs `r4 ARGS` and returns its output; panics with stderr when it fails.
pub fn r4(args: &[&str]) -> Output {
    r4_with_env(args, &[])
}

/// [`r4`] with these environment variables set (`PATH` with a virtual environment first, say).
pub fn r4_with_env(args: &[&str], env: &[(&str, std::ffi::OsString)]) -> Output {
    let out = Command::new(bin("r4"))
        .args(args)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdin(Stdio::null())
        .output()
        .expect("run r4");
    assert!(
        out.status.success(),
        "r4 {} failed with {}:\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `r4 ARGS --json` and parses the JSON object it prints.
pub fn r4_json(args: &[&str]) -> serde_json::Value {
    r4_json_with_env(args, &[])
}

/// [`r4_json`] with these environment variables set.
pub fn r4_json_with_env(args: &[&str], env: &[(&str, std::ffi::OsString)]) -> serde_json::Value {
    let mut a = args.to_vec();
    a.push("--json");
    let out = r4_with_env(&a, env);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "r4 {} printed no JSON ({e}): {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// A daemon started by a test: an [`r4_child::Child`], so it is killed when dropped and dies
/// with the test process.
pub struct Daemon {
    pub child: r4_child::Child,
    pub name: String,
}

impl Daemon {
    pub fn start(bin_name: &str, namespace: &str, args: &[&str]) -> Daemon {
        // the launcher's command, as `r4 run` starts its daemons
        let mut cmd = r4_ops::launch::daemon_command(&bin(bin_name), args);
        cmd.env("R4_NAMESPACE", namespace);
        let name = format!("{bin_name} {}", args.join(" "));
        let child = r4_child::Child::spawn(name.clone(), &mut cmd)
            .unwrap_or_else(|e| panic!("start {bin_name}: {e}"));
        Daemon { child, name }
    }

    /// A daemon from a prepared command (one inside a network namespace, say), its standard
    /// error to `stderr` (RUST_LOG=info unless the test's environment says otherwise).
    pub fn spawn(name: &str, mut cmd: Command, stderr: &Path) -> Daemon {
        let err = std::fs::File::create(stderr)
            .unwrap_or_else(|e| panic!("create {}: {e}", stderr.display()));
        cmd.stdout(Stdio::null()).stderr(err);
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        let child = r4_child::Child::spawn(name.to_string(), &mut cmd)
            .unwrap_or_else(|e| panic!("start {name}: {e}"));
        Daemon {
            child,
            name: name.to_string(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.pid()
    }

    /// SIGTERM, then waits; returns whether it exited 0.
    pub fn stop(mut self) -> bool {
        self.child.stop(Duration::from_secs(10)).success()
    }

    /// SIGKILL, then reaps.
    pub fn kill9(mut self) {
        self.child.kill();
    }

    pub fn is_running(&mut self) -> bool {
        self.child.is_running()
    }
}

pub fn wait_exit(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            return child.wait().ok();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Polls `f` until it returns Some or `timeout` passes.
pub fn eventually<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if t0.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `r4 status --json` of a namespace, or None while no driver answers.
pub fn status(namespace: &str) -> Option<serde_json::Value> {
    let out = Command::new(bin("r4"))
        .args(["status", "--json", "--namespace", namespace])
        .stdin(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

/// What iceoryx2 still holds for a namespace: its nodes (alive or dead) and services, by name.
/// iceoryx2 names its files by hashes, so this asks iceoryx2 itself; a service whose last
/// user is gone is removed with its files, and a node's files go with the node.
pub fn namespace_resources(namespace: &str) -> Vec<String> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    r4_bus::ipc::init_iceoryx_logging();
    let prefix = format!("{namespace}/");
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        let details = match &state {
            NodeState::Alive(v) => v.details().clone().map(|d| (d, "alive")),
            NodeState::Dead(v) => v.details().clone().map(|d| (d, "dead")),
            _ => None,
        };
        if let Some((d, how)) = details
            && d.name().as_str().starts_with(&prefix)
        {
            found.push(format!("node {} ({how})", d.name().as_str()));
        }
        CallbackProgression::Continue
    });
    let _ = <ipc::Service as iceoryx2::service::Service>::list(Config::global_config(), |svc| {
        let name = svc.static_details.name().as_str().to_string();
        if name.starts_with(&prefix) {
            found.push(format!("service {name}"));
        }
        CallbackProgression::Continue
    });
    found
}

/// A temporary folder of its own for a test, removed when dropped (kept when the test fails,
/// so its files can be looked at: set R4_KEEP_TEST_FILES=1 to keep it always).
pub struct TempDir {
    pub path: PathBuf,
}

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        static N: AtomicU32 = AtomicU32::new(0);
        let path = std::env::temp_dir().join(format!(
            "r4-test-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap_or_else(|e| panic!("create {}: {e}", path.display()));
        TempDir { path }
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }
}

/// A copy of the repository's whole config folder in a temporary folder, for a test to edit:
/// a folder given with --config-dir is the whole config (nothing falls back to the built-in
/// files), so a test's folder holds every file.
pub fn config_copy(tag: &str) -> TempDir {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let target = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                copy(&e.path(), &target);
            } else {
                std::fs::copy(e.path(), &target).unwrap();
            }
        }
    }
    let dir = TempDir::new(tag);
    copy(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../config"),
        &dir.path,
    );
    dir
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() && std::env::var_os("R4_KEEP_TEST_FILES").is_none() {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// Whether `python` runs `code` (an import line) without error.
fn python_runs(python: &Path, code: &str) -> bool {
    Command::new(python)
        .args(["-c", code])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// `python -m pip install --quiet ARGS`.
fn pip_install(python: &Path, args: &[&std::ffi::OsStr]) -> Output {
    Command::new(python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .args(args)
        .output()
        .expect("run pip")
}

/// Makes the virtual environment `name` under the target directory with `packages` installed
/// from PyPI, so that it runs `check`: built beside its place, then renamed into it, so a
/// half-made environment is never reused. `also` runs in the new environment before the
/// rename. Panics with `why` when PyPI cannot be reached: these tests need it (CI has it).
fn make_venv(
    name: &str,
    packages: &[&std::ffi::OsStr],
    check: &str,
    why: &str,
    also: impl FnOnce(&Path),
) -> PathBuf {
    let target = bin_dir().parent().expect("target dir").to_path_buf();
    let venv = target.join(name);
    let tmp = target.join(format!("{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let out = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&tmp)
        .output()
        .expect("python3 (3.9 or newer, with venv) must be installed to run the Python tests");
    assert!(
        out.status.success(),
        "python3 -m venv {} failed:\n{}",
        tmp.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let out = pip_install(&tmp.join("bin").join("python"), packages);
    if !out.status.success() {
        let _ = std::fs::remove_dir_all(&tmp);
        panic!("{why}:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    also(&tmp);
    let _ = std::fs::remove_dir_all(&venv);
    std::fs::rename(&tmp, &venv)
        .unwrap_or_else(|e| panic!("move {} to {}: {e}", tmp.display(), venv.display()));
    let python = venv.join("bin").join("python");
    assert!(
        python_runs(&python, check),
        "the virtual environment {} cannot run `{check}`",
        venv.display()
    );
    python
}

/// The Python of a virtual environment with the independent MCAP readers (PyPI `mcap` and
/// `mcap-ros2-support`), made once under the target directory and reused. Panics with a clear
/// message when PyPI cannot be reached: these tests need it (CI has it).
pub fn python_with_mcap() -> PathBuf {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let check = "import mcap, mcap_ros2.decoder";
    let python = bin_dir()
        .parent()
        .expect("target dir")
        .join("python-mcap/bin/python");
    if python_runs(&python, check) {
        return python;
    }
    make_venv(
        "python-mcap",
        &["mcap".as_ref(), "mcap-ros2-support".as_ref()],
        check,
        "pip could not install the Python MCAP readers (mcap, mcap-ros2-support) from PyPI; this test needs PyPI access",
        |_| {},
    )
}

/// Runs tests/python/check_mcap.py on a log; returns its JSON and whether its checks passed.
pub fn check_mcap(file: &std::path::Path, namespace: &str) -> (serde_json::Value, bool) {
    check_mcap_at(file, namespace, 100_000)
}

/// [`check_mcap`] of a stack whose period is `dt_ns`.
pub fn check_mcap_at(
    file: &std::path::Path,
    namespace: &str,
    dt_ns: u64,
) -> (serde_json::Value, bool) {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("python")
        .join("check_mcap.py");
    let out = Command::new(python_with_mcap())
        .arg(&script)
        .arg(file)
        .arg(namespace)
        .arg(dt_ns.to_string())
        .output()
        .expect("run check_mcap.py");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "check_mcap.py printed no JSON ({e}); stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (v, out.status.success())
}

/// `r4 report FILES --json`.
pub fn report_json(files: &[&std::path::Path]) -> serde_json::Value {
    let mut args: Vec<String> = vec!["report".into()];
    args.extend(files.iter().map(|f| f.display().to_string()));
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    r4_json(&a)
}

/// The repository's Python package `r4_client` (python/).
pub fn python_package_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../python")
}

/// A fingerprint of the Python package's sources (pyproject.toml and every .py file), so a
/// virtual environment built from older sources is refreshed rather than reused.
fn python_package_fingerprint() -> String {
    use std::collections::hash_map::DefaultHasher;
    use std::hash::{Hash, Hasher};
    fn walk(dir: &Path, files: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name();
            let name = name.to_string_lossy();
            if p.is_dir() {
                if !(name.starts_with('.') || name == "build" || name.ends_with(".egg-info")) {
                    walk(&p, files);
                }
            } else if name.ends_with(".py") || name == "pyproject.toml" {
                files.push(p);
            }
        }
    }
    let root = python_package_dir();
    let mut files = Vec::new();
    walk(&root, &mut files);
    files.sort();
    let mut h = DefaultHasher::new();
    for f in &files {
        f.strip_prefix(&root).unwrap_or(f).hash(&mut h);
        std::fs::read(f).unwrap_or_default().hash(&mut h);
    }
    format!("{:016x}", h.finish())
}

/// The Python of a virtual environment with the repository's `r4_client` installed as a user
/// would (`pip install ./python`, which takes iceoryx2 0.10.0 and numpy from PyPI), made once
/// under the target directory; when the package's sources change it is reinstalled (without
/// its dependencies, so no network is needed then). Panics with a clear message when PyPI
/// cannot be reached the first time: these tests need it (CI has it).
pub fn python_with_r4_client() -> PathBuf {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let check = "import r4_client, iceoryx2, numpy";
    let venv = bin_dir()
        .parent()
        .expect("target dir")
        .join("python-r4-client");
    let python = venv.join("bin").join("python");
    let stamp = "r4-client-sources";
    let fingerprint = python_package_fingerprint();
    let package = python_package_dir();
    if python_runs(&python, check) {
        if std::fs::read_to_string(venv.join(stamp)).ok().as_deref() == Some(fingerprint.as_str()) {
            return python;
        }
        let out = pip_install(
            &python,
            &[
                "--no-deps".as_ref(),
                "--force-reinstall".as_ref(),
                package.as_os_str(),
            ],
        );
        assert!(
            out.status.success(),
            "pip could not reinstall {} into {}:\n{}",
            package.display(),
            venv.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::write(venv.join(stamp), &fingerprint).expect("write the venv's stamp");
        return python;
    }
    make_venv(
        "python-r4-client",
        &[package.as_os_str()],
        check,
        "pip install ./python failed: it takes iceoryx2 0.10.0 and numpy from PyPI, and these tests need PyPI access",
        |tmp| std::fs::write(tmp.join(stamp), &fingerprint).expect("write the venv's stamp"),
    )
}

/// `PATH` with the r4_client virtual environment's `bin` first, so `python3` there is the one
/// that has r4_client (what `r4-controller` execs for an external controller).
pub fn path_with_r4_client() -> std::ffi::OsString {
    let bin = python_with_r4_client()
        .parent()
        .expect("the venv's bin")
        .to_path_buf();
    let mut dirs = vec![bin];
    if let Some(p) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&p));
    }
    std::env::join_paths(dirs).expect("PATH")
}

/// Foxglove's own JavaScript packages, pinned: the WebSocket protocol client, its socket on
/// Node, and the ROS 2 message parsers the app decodes `ros2msg`/CDR channels with.
pub const FOXGLOVE_NPM: &[&str] = &[
    "@foxglove/ws-protocol@0.8.0",
    "ws@8.18.0",
    "@foxglove/rosmsg@5.0.5",
    "@foxglove/rosmsg2-serialization@3.1.0",
];

/// A `node_modules` folder with [`FOXGLOVE_NPM`], installed from the npm registry once under
/// the target directory (a temporary folder first, renamed when complete) and reused. Panics
/// with a clear message when node or npm is missing or the registry cannot be reached: these
/// tests need them (CI has them).
pub fn node_modules_with_foxglove() -> PathBuf {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let target = bin_dir().parent().expect("target dir").to_path_buf();
    let dir = target.join("node-foxglove");
    let stamp = dir.join("r4-packages");
    let want = FOXGLOVE_NPM.join(" ");
    if std::fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) {
        return dir.join("node_modules");
    }
    let tmp = target.join(format!("node-foxglove.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).expect("make the npm folder");
    let out = Command::new("npm")
        .args([
            "install",
            "--no-save",
            "--no-audit",
            "--no-fund",
            "--prefix",
        ])
        .arg(&tmp)
        .args(FOXGLOVE_NPM)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("cannot run npm (Node.js and npm are needed: {e})"));
    assert!(
        out.status.success(),
        "npm install {want} failed (the npm registry is needed):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(tmp.join("r4-packages"), &want).expect("write the stamp");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&tmp, &dir).expect("move the npm folder in place");
    dir.join("node_modules")
}

/// `r4 param ARGS --namespace NS`: (exit code, stdout, stderr).
pub fn param(ns: &str, args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(bin("r4"))
        .arg("param")
        .args(args)
        .args(["--namespace", ns])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `r4 param ARGS --json`, parsed; panics with the error when it fails.
pub fn param_json(ns: &str, args: &[&str]) -> serde_json::Value {
    let mut a = args.to_vec();
    a.push("--json");
    let (code, out, err) = param(ns, &a);
    assert_eq!(code, Some(0), "r4 param {args:?}: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("r4 param {args:?}: {e}: {out}"))
}

/// A live gain change a test made: controller, key, value, the tick it applied from, old value.
pub type MadeChange = (String, String, f64, u64, f64);

/// Drives controller `name`'s live gains in running stack `ns` through `r4 param`, as a user
/// would: lists them (`keys` among them, `bounded` = (key, max) as its `[tunable]` says),
/// changes `keys[0]` at once and `keys[1]` ramped, each applied after the tick it was taken at,
/// and checks the refusals (out of bounds, NaN, unknown key, too long a ramp) changed nothing.
/// Returns the changes made, in order.
pub fn exercise_live_gains(
    ns: &str,
    name: &str,
    keys: &[&str],
    bounded: (&str, f64),
) -> Vec<MadeChange> {
    let listed = param_json(ns, &["list", name]);
    let gains = listed["gains"].as_array().expect("a gains array");
    let listed_keys: Vec<&str> = gains.iter().filter_map(|g| g["key"].as_str()).collect();
    assert_eq!(listed_keys, keys, "{listed}");
    let b = gains.iter().find(|g| g["key"] == bounded.0).unwrap();
    assert_eq!(b["max"].as_f64(), Some(bounded.1), "[tunable] bound: {b}");
    let mut made = Vec::new();
    // short decimals: serde_json parses them exactly
    for (key, text, ramp) in [(keys[0], "9000", "0"), (keys[1], "60", "100")] {
        let v = param_json(ns, &["set", name, key, text, "--ramp-ticks", ramp]);
        let (applied, taken) = (
            v["tick"].as_u64().unwrap(),
            v["taken_tick"].as_u64().unwrap(),
        );
        assert!(
            applied > taken,
            "{name}.{key}: applied at {applied}, taken after {taken}: {v}"
        );
        let value: f64 = text.parse().unwrap();
        assert_eq!(v["new"].as_f64(), Some(value), "{v}");
        let old = v["old"].as_f64().unwrap();
        made.push((name.to_string(), key.to_string(), value, applied, old));
    }
    let got = param_json(ns, &["get", name, keys[0]]);
    assert_eq!(got["value"].as_f64(), Some(9000.0), "{got}");
    assert_ne!(got["configured"].as_f64(), Some(9000.0), "{got}");
    let too_big = format!("{}", bounded.1 * 2.0);
    for (args, says) in [
        (
            vec!["set", name, bounded.0, too_big.as_str()],
            "out of bounds",
        ),
        (vec!["set", name, keys[0], "NaN"], "not a finite number"),
        (
            vec!["set", name, "kq", "1"],
            &format!("its gains: {}", keys.join(", "))[..],
        ),
        (
            vec!["set", name, keys[0], "1", "--ramp-ticks", "200000"],
            "200000",
        ),
    ] {
        let (code, _, err) = param(ns, &args);
        assert_ne!(code, Some(0), "{args:?} was accepted");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    let after = param_json(ns, &["get", name, keys[0]]);
    assert_eq!(after["value"], got["value"], "a refusal changed nothing");
    made
}

/// Waits until `ns`'s logger has every tick of the changes `made` (the last one's ramp of
/// [`exercise_live_gains`], 100 ticks, included), and so their events too.
pub fn wait_changes_logged(ns: &str, made: &[MadeChange]) {
    let last = made.iter().map(|m| m.3).max().unwrap_or(0);
    wait_logger_past(ns, last + 101);
}

/// Every change of `made` in the controller's journal `log` and, read by the independent
/// Python MCAP reader and by `r4 report`, on `/NS/events` of `mcap` (of a stack whose period
/// is `dt_ns`).
pub fn check_gain_changes_recorded(
    made: &[MadeChange],
    log: &str,
    mcap: &Path,
    ns: &str,
    dt_ns: u64,
) {
    for (name, key, value, applied, _) in made {
        let line = format!("tick {applied}: controller {name} gain {key}: ");
        let found = log.lines().find(|l| l.contains(&line));
        assert!(
            found
                .is_some_and(|l| l.contains(&format!("-> {value}")) && l.contains("from r4 param")),
            "no journal line `{line}… -> {value}`:\n{log}"
        );
    }
    let (checked, ok) = check_mcap_at(mcap, ns, dt_ns);
    assert!(ok, "{checked}");
    let events = checked["events"].as_array().expect("an events array");
    assert_eq!(events.len(), made.len(), "{events:?}");
    for (e, (name, key, value, applied, old)) in events.iter().zip(made) {
        assert_eq!(e["controller"], name.as_str());
        assert_eq!(e["key"], key.as_str());
        assert_eq!(e["new"].as_f64(), Some(*value));
        assert_eq!(e["old"].as_f64(), Some(*old));
        assert_eq!(e["tick"].as_u64(), Some(*applied));
        assert_eq!(e["origin"], "r4 param");
    }
    let rep = report_json(&[mcap]);
    assert_eq!(
        rep["gain_changes"].as_array().map(Vec::len),
        Some(made.len()),
        "{rep}"
    );
}

/// Rewrites `config`'s robot.toml to 1 kHz with a 900 µs command budget, everything else as it
/// was: real-time tests whose processes would not all keep up with 10 kHz on two shared cores.
/// Replaces `from` with `to` in `file` of a [`config_copy`]; panics, naming the line, when
/// `file` has no `from` (the shipped file changed: the test that edits it must follow).
pub fn edit_config(config: &TempDir, file: &str, from: &str, to: &str) {
    let path = config.join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let edited = text.replace(from, to);
    assert_ne!(
        edited,
        text,
        "{file} has no `{}` line any more: update this test",
        from.trim()
    );
    std::fs::write(&path, edited).unwrap();
}

/// Opens the safety supervisor's limits of a config copy wide (robot.toml `[safety]`), for the
/// tests of what lies behind it (the command checks under a saturating flood, the simulator's
/// own fault): it would stop the robot first.
pub fn without_safety_limits(config: &TempDir) {
    let wide = [
        (
            "joint_min_rad = [-0.25, -0.25, -0.25, -0.25]",
            "joint_min_rad = [-3.1, -3.1, -3.1, -3.1]",
        ),
        (
            "joint_max_rad = [1.25, 1.25, 1.25, 1.25]",
            "joint_max_rad = [3.1, 3.1, 3.1, 3.1]",
        ),
        (
            "joint_speed_max_rad_s = [25.0, 25.0, 25.0, 25.0]",
            "joint_speed_max_rad_s = [1e9, 1e9, 1e9, 1e9]",
        ),
        (
            "joint_decel_rad_s2 = [600.0, 600.0, 600.0, 600.0]",
            "joint_decel_rad_s2 = [1e9, 1e9, 1e9, 1e9]",
        ),
        ("plate_decel_m_s2 = 150.0", "plate_decel_m_s2 = 1e9"),
        ("workspace_radius_m = 0.22 ", "workspace_radius_m = 1e9 "),
        ("workspace_z_min_m = -0.60 ", "workspace_z_min_m = -1e9 "),
        ("workspace_z_max_m = -0.48 ", "workspace_z_max_m = 1e9 "),
        (
            "tracking_error_max_m = 0.05 ",
            "tracking_error_max_m = 1e9 ",
        ),
    ];
    for (from, to) in wide {
        edit_config(config, "robot.toml", from, to);
    }
}

pub fn at_one_khz(config: &TempDir) {
    let path = config.join("robot.toml");
    let robot = std::fs::read_to_string(&path).unwrap();
    let slow = robot
        .replace("dt_s = 1e-4 ", "dt_s = 1e-3 ")
        .replace("command_budget_us = 40\n", "command_budget_us = 900\n");
    assert!(
        slow.contains("dt_s = 1e-3 ") && slow.contains("command_budget_us = 900\n"),
        "robot.toml's dt_s or command_budget_us lines changed: update at_one_khz"
    );
    std::fs::write(&path, slow).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Waiting on conditions, not clocks

/// How long a wait for a stack's condition may take before the test fails: generous, since a
/// shared two-core machine can stall any process for seconds; a condition met returns at once.
pub const READY_TIMEOUT: Duration = Duration::from_secs(60);

/// The newest LoggerStatus of `ns`'s logger, waiting up to `timeout` for one that satisfies
/// `done` (the logger publishes one about every 100 ms); None when none did.
pub fn logger_status_where(
    ns: &str,
    timeout: Duration,
    mut done: impl FnMut(&r4_bus::LoggerStatus) -> bool,
) -> Option<r4_bus::LoggerStatus> {
    let bus = r4_bus::Bus::open(ns, "test-probe").expect("open the bus as a test probe");
    let mut sub = bus
        .subscriber::<r4_bus::LoggerStatus>(16)
        .expect("subscribe to the logger's status");
    let mut newest = None;
    eventually(timeout, || {
        sub.drain(|s| newest = Some(*s))
            .expect("read the logger's status");
        newest.filter(|s| done(s))
    })
}

/// Waits until `ns`'s logger has subscribed to every topic (it publishes its status only
/// then), so a driver started now is recorded from its first State.
pub fn wait_logger_attached(ns: &str) {
    assert!(
        logger_status_where(ns, READY_TIMEOUT, |_| true).is_some(),
        "the logger of {ns} published no status within {READY_TIMEOUT:?}"
    );
}

/// Waits until `ns`'s logger has received every State up to `tick` (and so what the stack
/// published before it: its queues are drained together).
pub fn wait_logger_past(ns: &str, tick: u64) -> r4_bus::LoggerStatus {
    logger_status_where(ns, READY_TIMEOUT, |s| s.tick >= tick).unwrap_or_else(|| {
        panic!("the logger of {ns} did not reach tick {tick} within {READY_TIMEOUT:?}")
    })
}

/// The driver's tick in `ns` (`r4 status`), or None while no driver answers.
pub fn driver_tick(ns: &str) -> Option<u64> {
    status(ns)?["driver"]["tick"].as_u64()
}

/// The pid of the controller process `r4 run` started in namespace `ns` (its first, when it
/// started several).
pub fn run_controller_pid(ns: &str) -> i32 {
    let pgrep = Command::new("pgrep")
        .args(["-f", &format!("r4-controller --namespace {ns} ")])
        .output()
        .expect("pgrep");
    String::from_utf8_lossy(&pgrep.stdout)
        .split_whitespace()
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no r4-controller runs in {ns}"))
}

/// Waits until `ns`'s driver has run `ticks` more ticks than now, and returns its tick then:
/// "a while" counted in the stack's own time, so a slow machine only waits longer.
pub fn wait_ticks(ns: &str, ticks: u64) -> u64 {
    let from = eventually(READY_TIMEOUT, || driver_tick(ns))
        .unwrap_or_else(|| panic!("no driver answers in {ns}"));
    eventually(READY_TIMEOUT, || {
        driver_tick(ns).filter(|&t| t >= from + ticks)
    })
    .unwrap_or_else(|| panic!("the driver of {ns} did not run {ticks} ticks past {from}"))
}

/// Controller `name`'s entry in a `r4 status --json`.
pub fn controller<'a>(s: &'a serde_json::Value, name: &str) -> Option<&'a serde_json::Value> {
    s["controllers"]
        .as_array()?
        .iter()
        .find(|c| c["name"] == name)
}

/// Waits until controller `name` of `ns` is in standby with at least `valid` valid commands
/// in a row (what a swap to it needs), and returns that status.
pub fn wait_standby(ns: &str, name: &str, valid: u64) -> serde_json::Value {
    eventually(READY_TIMEOUT, || {
        status(ns).filter(|s| {
            controller(s, name).is_some_and(|c| {
                c["state"] == "standby" && c["consecutive_valid"].as_u64() >= Some(valid)
            })
        })
    })
    .unwrap_or_else(|| {
        panic!(
            "{name} never in standby with {valid} valid commands: {:?}",
            status(ns)
        )
    })
}

/// Waits until `name` is `ns`'s active controller, and returns that status; None when it was
/// not within [`READY_TIMEOUT`].
pub fn becomes_active(ns: &str, name: &str) -> Option<serde_json::Value> {
    eventually(READY_TIMEOUT, || {
        status(ns).filter(|s| s["driver"]["active_controller"] == name)
    })
}

/// [`becomes_active`], failing the test when it does not.
pub fn wait_active(ns: &str, name: &str) -> serde_json::Value {
    becomes_active(ns, name)
        .unwrap_or_else(|| panic!("{name} never became active: {:?}", status(ns)))
}

/// One test at a time within a test binary, for the tests that need the machine's two cores
/// to themselves (a real-time stack, an emulated segment, a bridge and its desk): cargo runs
/// test binaries one after the other, so this serialises them across the whole suite.
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

// ---------------------------------------------------------------------------------------------
// Swaps

/// What one `r4 swap` answered: whether it switched, its JSON (asked with --json) and its
/// words (stdout and stderr).
#[derive(Debug)]
pub struct SwapAnswer {
    pub ok: bool,
    pub json: Option<serde_json::Value>,
    pub text: String,
}

impl SwapAnswer {
    /// The swap's JSON; panics, with the answer, when it did not switch.
    pub fn switched(&self) -> &serde_json::Value {
        assert!(self.ok, "the swap did not switch: {}", self.text);
        self.json.as_ref().expect("r4 swap --json printed its JSON")
    }
}

/// `r4 swap ARGS --json --namespace NS`, once.
pub fn swap_once(ns: &str, args: &[&str]) -> SwapAnswer {
    let out = Command::new(bin("r4"))
        .arg("swap")
        .args(args)
        .args(["--json", "--namespace", ns])
        .stdin(Stdio::null())
        .output()
        .expect("run r4 swap");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    SwapAnswer {
        ok: out.status.success(),
        json: serde_json::from_slice(&out.stdout).ok(),
        text,
    }
}

/// Why the driver's refusal `text` was the machine's timing rather than the request, if it
/// was: a candidate that had just started, or that a stall on these shared cores kept from
/// sending, has too few valid commands in a row, none yet, or none in the shadow gate's
/// window. Those are correct refusals, and the same request a moment later is expected to
/// pass; any other refusal (already active, a gate's verdict on the commands it did see) is
/// the answer.
pub fn refused_by_timing(text: &str) -> Option<&'static str> {
    if text.contains("not healthy") || text.contains("refused the candidate at the boundary") {
        Some("the candidate missed a tick (not healthy)")
    } else if text.contains("unknown controller") {
        Some("the candidate's commands have not reached the driver yet")
    } else if text.contains("lost: its commands stopped reaching the driver") {
        // a restarted (or stalled) candidate re-attaches in standby with its next command
        Some("the candidate was taken as lost and has not sent its next command yet")
    } else if text.contains(r4_bus::swap_reason::label(
        r4_bus::swap_reason::SHADOW_UNSEEN,
    )) {
        Some("the candidate sent no standby command in the gate's window (it was stalled)")
    } else if text.contains(r4_bus::swap_reason::label(
        r4_bus::swap_reason::SHADOW_REJECTED,
    )) {
        // A stalled controller's commands arrive for past ticks, rejected as stale; a
        // candidate that sends NaN is refused the same way, and after READY_TIMEOUT of it the
        // test fails with the refusal.
        Some("the candidate had commands rejected in the gate's window (stale after a stall)")
    } else {
        None
    }
}

/// The one swap helper of the tests and its one retry policy: `r4 swap TO EXTRA`, asked again
/// every 300 ms for up to [`READY_TIMEOUT`] only while the driver refuses for a reason of
/// timing ([`refused_by_timing`]), each retry printed with its reason. Returns the answer that
/// ended it: a switch, or a refusal of another kind (already active, the shadow gate, ...)
/// for the caller to judge.
pub fn swap(ns: &str, to: &str, extra: &[&str]) -> SwapAnswer {
    let args = [&[to][..], extra].concat();
    let t0 = Instant::now();
    let mut retries = 0;
    loop {
        let answer = swap_once(ns, &args);
        let Some(why) = (!answer.ok)
            .then(|| refused_by_timing(&answer.text))
            .flatten()
        else {
            return answer;
        };
        assert!(
            t0.elapsed() < READY_TIMEOUT,
            "r4 swap {to}: refused for {READY_TIMEOUT:?} ({retries} retries); last: {}",
            answer.text
        );
        retries += 1;
        println!("r4 swap {to}: retry {retries}, refused because {why}");
        std::thread::sleep(Duration::from_millis(300));
    }
}
