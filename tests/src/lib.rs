//! Helpers for the system tests: find the built binaries, give each test its own namespace,
//! run `r4` and parse its JSON, start and stop daemons.
//!
//! The binaries come from the same target directory as the test executable, so run
//! `cargo build --release --workspace` before `cargo test --release --workspace` (the README's
//! test command does both).

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The directory holding r4, r4-driver, ... (target/<profile>).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir").to_path_buf();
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
    format!("t{}-{}-{}", tag, std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// Runs `r4 ARGS` and returns its output; panics with stderr when it fails.
pub fn r4(args: &[&str]) -> Output {
    let out = Command::new(bin("r4")).args(args).stdin(Stdio::null()).output().expect("run r4");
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
    let mut a = args.to_vec();
    a.push("--json");
    let out = r4(&a);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("r4 {} printed no JSON ({e}): {}", args.join(" "), String::from_utf8_lossy(&out.stdout)))
}

/// A daemon started by a test; killed when dropped.
pub struct Daemon {
    pub child: Child,
    pub name: String,
}

impl Daemon {
    pub fn start(bin_name: &str, namespace: &str, args: &[&str]) -> Daemon {
        let mut cmd = Command::new(bin(bin_name));
        cmd.args(args).env("R4_NAMESPACE", namespace).stdin(Stdio::null()).stdout(Stdio::null());
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        let child = cmd.spawn().unwrap_or_else(|e| panic!("start {bin_name}: {e}"));
        Daemon { child, name: format!("{bin_name} {}", args.join(" ")) }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// SIGTERM, then waits; returns whether it exited 0.
    pub fn stop(mut self) -> bool {
        unsafe { libc::kill(self.pid(), libc::SIGTERM) };
        let ok = wait_exit(&mut self.child, Duration::from_secs(10)).is_some_and(|s| s.success());
        std::mem::forget(self);
        ok
    }

    /// SIGKILL, then reaps.
    pub fn kill9(mut self) {
        unsafe { libc::kill(self.pid(), libc::SIGKILL) };
        let _ = self.child.wait();
        std::mem::forget(self);
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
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
    let out = Command::new(bin("r4")).args(["status", "--json", "--namespace", namespace]).stdin(Stdio::null()).output().ok()?;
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
        if let Some((d, how)) = details {
            if d.name().as_str().starts_with(&prefix) {
                found.push(format!("node {} ({how})", d.name().as_str()));
            }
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
