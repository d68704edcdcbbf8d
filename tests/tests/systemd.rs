//! The stack as systemd services (config/systemd, `r4 install`): the unit files pass
//! `systemd-analyze verify` without a word, the daemons speak sd_notify (READY, a watchdog fed
//! only while the control loop advances, STOPPING), another OS user can neither read the
//! samples nor send a request, and a real systemd booted in a container starts, swaps,
//! restarts and stops the stack.
//!
//! Tests that need root or tools this machine lacks print why and return (a skip), never
//! fail for it; CI (.ci/run) runs as root and installs the tools.

use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use r4_system_tests::*;

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

fn skip(test: &str, why: &str) {
    println!("SKIPPED {test}: {why}");
}

/// Finds `cmd` on PATH (or in the sbin folders, which a non-login PATH may lack).
fn which(cmd: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(cmd))
        .find(|p| p.is_file())
}

fn run(cmd: &mut Command) -> Output {
    cmd.stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"))
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// `r4 install --root ROOT EXTRA...` from the built binaries; panics with its output on failure.
fn install_into(root: &Path, extra: &[&str]) -> String {
    let out = run(Command::new(bin("r4"))
        .arg("install")
        .arg("--root")
        .arg(root)
        .args(extra));
    assert!(
        out.status.success(),
        "r4 install --root {} failed:\n{}",
        root.display(),
        text(&out)
    );
    text(&out)
}

// ---------------------------------------------------------------------------------------------
// Unit files

/// Every installed unit, ExecStart pointed at the binaries installed under a temporary root,
/// verified by `systemd-analyze verify`: it exits 0 on unknown keys and typos and only prints a
/// warning, so any output at all is a failure.
#[test]
fn systemd_analyze_verify_prints_nothing_for_every_unit() {
    let Some(analyze) = which("systemd-analyze") else {
        return skip(
            "systemd_analyze_verify_prints_nothing_for_every_unit",
            "systemd-analyze is not installed (Debian package systemd; .ci/run installs it)",
        );
    };
    let root = TempDir::new("units");
    install_into(&root.path, &[]);
    let units = root.path.join("etc/systemd/system");
    let bin = root.path.join("usr/local/bin");
    // The units as installed, with /usr/local/bin/ resolved under the temporary root, so that
    // verify also checks that each ExecStart binary exists and is executable.
    let checked = root.join("verify");
    std::fs::create_dir_all(checked.join("r4-driver.service.d")).unwrap();
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&units).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if !(name.ends_with(".service") || name.ends_with(".target")) || p.is_dir() {
            continue;
        }
        let body = std::fs::read_to_string(&p).unwrap();
        let body = body.replace(
            "ExecStart=/usr/local/bin/",
            &format!("ExecStart={}/", bin.display()),
        );
        std::fs::write(checked.join(&name), body).unwrap();
        names.push(name);
    }
    names.sort();
    for expected in [
        "r4-controller@.service",
        "r4-driver.service",
        "r4-logger.service",
        "r4-trajgen.service",
        "r4.target",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "r4 install did not install {expected}: {names:?}"
        );
    }
    // The shipped CPU drop-in, loaded as a real drop-in of the driver.
    std::fs::copy(
        units.join("r4-driver.service.d/cpu.conf.example"),
        checked.join("r4-driver.service.d/cpu.conf"),
    )
    .unwrap();
    // A template is verified through an instance, as systemd would load it.
    std::os::unix::fs::symlink(
        "r4-controller@.service",
        checked.join("r4-controller@adaptive.service"),
    )
    .unwrap();
    let mut args: Vec<PathBuf> = names
        .iter()
        .filter(|n| !n.ends_with("@.service"))
        .map(|n| checked.join(n))
        .collect();
    args.push(checked.join("r4-controller@adaptive.service"));
    let out = run(Command::new(analyze).arg("verify").args(&args));
    let said = text(&out);
    assert!(
        out.status.success() && said.trim().is_empty(),
        "systemd-analyze verify {names:?} ({}):\n{said}",
        out.status
    );
    println!("systemd-analyze verify: {} units, no output", args.len());
}

#[test]
fn install_dry_run_changes_nothing_and_uninstall_removes_what_install_put() {
    let root = TempDir::new("install");
    let dry = run(Command::new(bin("r4"))
        .args(["install", "--dry-run", "--root"])
        .arg(&root.path));
    assert!(dry.status.success(), "r4 install --dry-run: {}", text(&dry));
    assert!(
        text(&dry).contains("would install"),
        "the dry run prints its plan: {}",
        text(&dry)
    );
    assert_eq!(
        std::fs::read_dir(&root.path).unwrap().count(),
        0,
        "a dry run wrote files"
    );

    let said = install_into(&root.path, &["--prefix", "/opt/r4"]);
    let driver_unit =
        std::fs::read_to_string(root.path.join("etc/systemd/system/r4-driver.service")).unwrap();
    assert!(
        driver_unit.contains("ExecStart=/opt/r4/bin/r4-driver "),
        "ExecStart follows --prefix:\n{driver_unit}"
    );
    assert!(root.path.join("opt/r4/bin/r4-driver").is_file(), "{said}");
    let wants = root.path.join("etc/systemd/system/r4.target.wants");
    assert_eq!(
        std::fs::read_link(wants.join("r4-controller@adaptive.service")).unwrap(),
        Path::new("/etc/systemd/system/r4-controller@.service")
    );
    assert!(
        root.path.join("etc/r4/robot.toml").is_file()
            && root
                .path
                .join("etc/r4/controllers/feedforward.toml")
                .is_file()
    );
    let env = std::fs::read_to_string(root.path.join("etc/r4/r4.env")).unwrap();
    assert!(env.contains("R4_DEFAULT_CONTROLLER=adaptive"), "{env}");

    // A second install keeps the site's configuration.
    std::fs::write(
        root.path.join("etc/r4/r4.env"),
        "R4_NAMESPACE=site\nR4_DEFAULT_CONTROLLER=feedforward\n",
    )
    .unwrap();
    let again = install_into(&root.path, &["--prefix", "/opt/r4"]);
    assert!(
        again.contains("kept")
            && std::fs::read_to_string(root.path.join("etc/r4/r4.env"))
                .unwrap()
                .contains("site"),
        "{again}"
    );
    assert!(
        std::fs::symlink_metadata(wants.join("r4-controller@feedforward.service")).is_ok(),
        "the default controller of r4.env is linked:\n{again}"
    );

    let out = run(Command::new(bin("r4"))
        .args(["uninstall", "--prefix", "/opt/r4", "--root"])
        .arg(&root.path));
    assert!(out.status.success(), "r4 uninstall: {}", text(&out));
    assert!(
        !root
            .path
            .join("etc/systemd/system/r4-driver.service")
            .exists()
            && !wants.exists()
    );
    assert!(!root.path.join("opt/r4/bin/r4-driver").exists());
    assert!(
        root.path.join("etc/r4/robot.toml").is_file(),
        "uninstall keeps the configuration"
    );
}

// ---------------------------------------------------------------------------------------------
// sd_notify without systemd

/// A notify socket like systemd's: the test binds it, the child sends to it.
struct NotifySocket {
    sock: UnixDatagram,
    path: PathBuf,
}

impl NotifySocket {
    fn bind(path: PathBuf) -> NotifySocket {
        let sock =
            UnixDatagram::bind(&path).unwrap_or_else(|e| panic!("bind {}: {e}", path.display()));
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        NotifySocket { sock, path }
    }

    /// Every message that arrives within `window`, one string per variable ("READY=1").
    fn collect(&self, window: Duration) -> Vec<String> {
        let end = Instant::now() + window;
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        while Instant::now() < end {
            if let Ok(n) = self.sock.recv(&mut buf) {
                got.extend(
                    String::from_utf8_lossy(&buf[..n])
                        .lines()
                        .map(str::to_string),
                );
            }
        }
        got
    }

    /// Waits up to `timeout` for `what`; returns what came before it.
    fn expect(&self, what: &str, timeout: Duration) -> Vec<String> {
        let end = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < end {
            for m in self.collect(Duration::from_millis(100)) {
                if m == what {
                    return seen;
                }
                seen.push(m);
            }
        }
        panic!("no {what} within {timeout:?}; got {seen:?}");
    }
}

fn count(msgs: &[String], what: &str) -> usize {
    msgs.iter().filter(|m| *m == what).count()
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) with a pid this test started.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

/// The driver tells systemd READY=1 after its first tick, feeds the watchdog only while its
/// control loop advances, and says STOPPING=1 on SIGTERM; the controller says READY and
/// STOPPING too. No systemd: the test binds the notify socket itself.
///
/// How the control loop alone is stalled: a lockstep driver waits for the active controller's
/// Command(k) before tick k+1. SIGSTOP on the controller process (not the driver) leaves the
/// driver's loop blocked in that wait, as a hung peer would, while the driver's other threads
/// (including the notify thread) run on. The lockstep timeout is raised to 10 minutes in a
/// config folder of the test, so the wait does not end on its own during the test.
#[test]
fn driver_notifies_ready_feeds_the_watchdog_only_while_its_loop_advances_and_notifies_stopping() {
    let ns = unique_namespace("sdnotify");
    let dir = config_copy("sdnotify");
    let robot = std::fs::read_to_string(dir.join("robot.toml")).unwrap();
    let stalled = set_lockstep_timeout(&robot, 600000);
    std::fs::write(dir.join("robot.toml"), stalled).unwrap();
    let cfg = dir.path.to_string_lossy().into_owned();

    let drv_sock = NotifySocket::bind(dir.join("driver.sock"));
    let ctl_sock = NotifySocket::bind(dir.join("controller.sock"));
    let start = |b: &str, sock: &NotifySocket, args: &[&str]| {
        let mut cmd = Command::new(bin(b));
        cmd.args(args)
            .args(["--namespace", &ns, "--config-dir", &cfg])
            .env("NOTIFY_SOCKET", &sock.path)
            // 300 ms: the driver checks its heartbeat every 100 ms.
            .env("WATCHDOG_USEC", "300000")
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        cmd.spawn().unwrap_or_else(|e| panic!("start {b}: {e}"))
    };
    let mut controller = KillOnDrop(start("r4-controller", &ctl_sock, &["--name", "adaptive"]));
    ctl_sock.expect("READY=1", Duration::from_secs(30));
    let _trajgen = Daemon::start("r4-trajgen", &ns, &["--cycles", "0", "--config-dir", &cfg]);
    let mut driver = KillOnDrop(start(
        "r4-driver",
        &drv_sock,
        &["--mode", "lockstep", "--activate", "adaptive"],
    ));

    let before = drv_sock.expect("READY=1", Duration::from_secs(60));
    assert_eq!(
        count(&before, "WATCHDOG=1"),
        0,
        "WATCHDOG before READY: {before:?}"
    );
    // READY means the driver's services exist: it answers a status request.
    assert!(
        eventually(Duration::from_secs(10), || status(&ns)).is_some(),
        "READY=1 came but the driver does not answer"
    );
    let healthy = drv_sock.collect(Duration::from_secs(2));
    println!(
        "healthy, 2 s: {} × WATCHDOG=1",
        count(&healthy, "WATCHDOG=1")
    );
    assert!(
        count(&healthy, "WATCHDOG=1") >= 3,
        "the watchdog is not fed while the loop runs: {healthy:?}"
    );

    // Stall the loop: the driver now waits for a command that does not come.
    signal(controller.0.id() as i32, libc::SIGSTOP);
    let stalled = drv_sock.collect(Duration::from_secs(3));
    println!(
        "stalled, 3 s: {} × WATCHDOG=1",
        count(&stalled, "WATCHDOG=1")
    );
    // At most the one check that saw the last beats before the stall.
    assert!(
        count(&stalled, "WATCHDOG=1") <= 1,
        "the watchdog was fed while the loop was stalled: {stalled:?}"
    );

    signal(controller.0.id() as i32, libc::SIGCONT);
    drv_sock.expect("WATCHDOG=1", Duration::from_secs(30));

    signal(driver.0.id() as i32, libc::SIGTERM);
    drv_sock.expect("STOPPING=1", Duration::from_secs(30));
    assert!(
        wait_exit(&mut driver.0, Duration::from_secs(30)).is_some_and(|s| s.success()),
        "the driver did not exit 0 on SIGTERM"
    );
    signal(controller.0.id() as i32, libc::SIGTERM);
    ctl_sock.expect("STOPPING=1", Duration::from_secs(30));
    assert!(wait_exit(&mut controller.0, Duration::from_secs(30)).is_some_and(|s| s.success()));
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

// ---------------------------------------------------------------------------------------------
// Access control

/// A system user made for one test and deleted after it.
struct TempUser {
    name: String,
    uid: u32,
    gid: u32,
}

impl TempUser {
    fn create(tag: &str) -> TempUser {
        let name = format!("r4t{tag}{}", std::process::id() % 100_000);
        let out = run(Command::new(which("useradd").expect("useradd")).args([
            "--system",
            "--user-group",
            "--no-create-home",
            "--shell",
            "/usr/sbin/nologin",
            &name,
        ]));
        assert!(out.status.success(), "useradd {name}: {}", text(&out));
        let id = |flag: &str| -> u32 {
            let out = run(Command::new("id").args([flag, &name]));
            String::from_utf8_lossy(&out.stdout)
                .trim()
                .parse()
                .unwrap_or_else(|_| panic!("id {flag} {name}: {}", text(&out)))
        };
        let (uid, gid) = (id("-u"), id("-g"));
        TempUser { name, uid, gid }
    }

    /// `program` as this user, with no supplementary groups.
    fn command(&self, program: &Path) -> Command {
        let mut c = Command::new(program);
        // Started by root with a uid, std also drops the supplementary groups.
        c.uid(self.uid)
            .gid(self.gid)
            .env("HOME", "/nonexistent")
            .env_remove("R4_NAMESPACE");
        c
    }
}

impl Drop for TempUser {
    fn drop(&mut self) {
        if let Some(userdel) = which("userdel") {
            let _ = Command::new(userdel)
                .arg(&self.name)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
        }
    }
}

/// A stack run by one user is closed to another: `r4 status` and `r4 swap` are refused with a
/// message naming the owner, and none of iceoryx2's shared memory files can be opened.
#[test]
fn another_user_can_neither_read_the_samples_nor_send_a_swap() {
    const TEST: &str = "another_user_can_neither_read_the_samples_nor_send_a_swap";
    if !is_root() {
        return skip(TEST, "needs root to create a second user");
    }
    if which("useradd").is_none() {
        return skip(TEST, "useradd is not installed");
    }
    let ns = unique_namespace("access");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let _trajgen = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let _drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--no-rt", "--activate", "adaptive"],
    );
    assert!(
        eventually(Duration::from_secs(30), || status(&ns)).is_some(),
        "the stack's owner cannot reach its driver"
    );

    let other = TempUser::create("acc");
    // A copy the other user may execute wherever the build folder lives.
    let dir = TempDir::new("access");
    std::fs::set_permissions(&dir.path, std::fs::Permissions::from_mode(0o755)).unwrap();
    let r4 = dir.join("r4");
    std::fs::copy(bin("r4"), &r4).unwrap();
    std::fs::set_permissions(&r4, std::fs::Permissions::from_mode(0o755)).unwrap();

    for args in [vec!["status", "--json"], vec!["swap", "feedforward"]] {
        let out = run(other.command(&r4).args(&args).args(["--namespace", &ns]));
        let said = text(&out);
        println!("{} as {}: {}", args.join(" "), other.name, said.trim());
        assert!(
            !out.status.success(),
            "r4 {} as another user succeeded: {said}",
            args.join(" ")
        );
        assert!(
            said.contains("permission denied") && said.contains("belong to user root"),
            "r4 {} as another user: {said}",
            args.join(" ")
        );
    }

    // Below the tool: the samples themselves. iceoryx2 makes every segment 0600 for its creator.
    let mut files = Vec::new();
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let p = e.path();
        let meta = e.metadata().unwrap();
        use std::os::unix::fs::MetadataExt;
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // The one exception, by iceoryx2's design: its node counter (4 bytes, used to make
        // unique ids; no samples) is shared by every user of the machine, read-write.
        if name.ends_with(".global_mgmt") {
            continue;
        }
        if name.starts_with("iox2_") && meta.uid() == 0 {
            assert_eq!(
                meta.mode() & 0o077,
                0,
                "{} is open to group or others ({:o})",
                p.display(),
                meta.mode()
            );
            files.push(p);
        }
    }
    assert!(
        !files.is_empty(),
        "no iceoryx2 shared memory in /dev/shm while a stack runs"
    );
    let probe = r#"for f in "$@"; do head -c 1 "$f" >/dev/null 2>&1 && echo "$f"; done; true"#;
    let out = run(other
        .command(Path::new("/bin/sh"))
        .args(["-c", probe, "sh"])
        .args(&files));
    assert!(out.status.success(), "{}", text(&out));
    let readable = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        readable.is_empty(),
        "another user could read shared memory of the stack:\n{readable}"
    );
    println!(
        "{} shared memory files of root's stacks, none readable by {}",
        files.len(),
        other.name
    );
}

// ---------------------------------------------------------------------------------------------
// A real systemd in a container

/// The cached root file system: Debian bookworm with systemd, made by debootstrap once per
/// key. Bump the key when the recipe changes.
const ROOTFS_KEY: &str = "bookworm-minbase-systemd-dbus-1";
/// Where the root file systems are cached (persistent across builds); R4_TEST_ROOTFS_CACHE
/// overrides it.
const ROOTFS_CACHE: &str = "/var/cache/r4-test-rootfs";
const CONTAINER_PATH: &str = "PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin";

fn rootfs() -> PathBuf {
    let base = std::env::var_os("R4_TEST_ROOTFS_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(ROOTFS_CACHE));
    let dir = base.join(ROOTFS_KEY);
    if dir.join(".r4-complete").exists() {
        return dir;
    }
    std::fs::create_dir_all(&base).unwrap_or_else(|e| panic!("create {}: {e}", base.display()));
    let partial = base.join(format!("{ROOTFS_KEY}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&partial);
    let t0 = Instant::now();
    println!(
        "making the container's root file system with debootstrap (once; cached in {})",
        dir.display()
    );
    let out = run(Command::new(which("debootstrap").expect("debootstrap"))
        .args([
            "--variant=minbase",
            "--include=systemd,systemd-sysv,dbus",
            "bookworm",
        ])
        .arg(&partial));
    assert!(
        out.status.success(),
        "debootstrap failed (it needs the Debian mirror):\n{}",
        text(&out)
    );
    std::fs::write(partial.join(".r4-complete"), ROOTFS_KEY).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&partial, &dir).unwrap();
    println!("debootstrap took {:.0} s", t0.elapsed().as_secs_f64());
    dir
}

/// debootstrap and systemd-nspawn, installed from Debian's packages when missing.
fn container_tools() -> Result<(), String> {
    let missing = || {
        ["debootstrap", "systemd-nspawn", "nsenter"]
            .into_iter()
            .filter(|c| which(c).is_none())
            .collect::<Vec<_>>()
    };
    if missing().is_empty() {
        return Ok(());
    }
    if let Some(apt) = which("apt-get") {
        let _ = Command::new(&apt)
            .args(["-qq", "update"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = Command::new(&apt)
            .args([
                "install",
                "-y",
                "-qq",
                "debootstrap",
                "systemd-container",
                "util-linux",
            ])
            .env("DEBIAN_FRONTEND", "noninteractive")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
    match missing() {
        m if m.is_empty() => Ok(()),
        m => Err(format!(
            "{} not installed and not installable here (Debian packages debootstrap, systemd-container)",
            m.join(", ")
        )),
    }
}

/// A container booted with systemd as PID 1; powered off when dropped.
struct Container {
    nspawn: Child,
    pid1: i32,
}

impl Container {
    fn boot(root: &Path, log: &Path) -> Container {
        let log = std::fs::File::create(log).unwrap();
        let nspawn = Command::new(which("systemd-nspawn").unwrap())
            // No machined on the host to register with, and no scope unit to create.
            .args([
                "--quiet",
                "--boot",
                "--register=no",
                "--keep-unit",
                "--console=read-only",
                "-D",
            ])
            .arg(root)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .expect("start systemd-nspawn");
        let mut c = Container { nspawn, pid1: 0 };
        let nspawn_pid = c.nspawn.id();
        c.pid1 = eventually(Duration::from_secs(60), || {
            let children =
                std::fs::read_to_string(format!("/proc/{nspawn_pid}/task/{nspawn_pid}/children"))
                    .ok()?;
            let pid: i32 = children.split_whitespace().next()?.parse().ok()?;
            let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).ok()?;
            (comm.trim() == "systemd").then_some(pid)
        })
        .expect("systemd did not start as the container's PID 1");
        // systemctl cannot connect until PID 1 has set up its socket: ask again until it can.
        let mut last = String::new();
        let state = eventually(Duration::from_secs(120), || {
            let out = c.exec(&["systemctl", "is-system-running", "--wait"]);
            last = text(&out);
            let state = String::from_utf8_lossy(&out.stdout).trim().to_string();
            (state == "running" || state == "degraded").then_some(state)
        })
        .unwrap_or_else(|| panic!("the container's systemd did not finish booting: {last}"));
        if state == "degraded" {
            println!(
                "the container booted degraded: {}",
                c.sh("systemctl --failed --no-legend")
            );
        }
        c
    }

    /// Runs a command inside the container (all its namespaces), with a clean environment.
    fn exec(&self, argv: &[&str]) -> Output {
        run(Command::new("nsenter")
            .args([
                "-t",
                &self.pid1.to_string(),
                "-a",
                "env",
                "-i",
                CONTAINER_PATH,
            ])
            .args(argv))
    }

    /// Runs a shell line inside; panics with its output unless it succeeds; returns stdout.
    fn sh(&self, line: &str) -> String {
        let out = self.exec(&["sh", "-c", line]);
        assert!(
            out.status.success(),
            "in the container, `{line}` failed ({}):\n{}",
            out.status,
            text(&out)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    fn prop(&self, unit: &str, property: &str) -> String {
        self.sh(&format!("systemctl show -p {property} --value {unit}"))
    }

    fn status(&self) -> Option<serde_json::Value> {
        let out = self.exec(&["r4", "status", "--json"]);
        out.status
            .success()
            .then(|| serde_json::from_slice(&out.stdout).ok())
            .flatten()
    }

    fn wait_status(
        &self,
        what: &str,
        mut ok: impl FnMut(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        eventually(Duration::from_secs(60), || self.status().filter(|s| ok(s))).unwrap_or_else(
            || {
                panic!(
                    "the driver never reported {what}: {:?}\njournal:\n{}",
                    self.status(),
                    self.journal()
                )
            },
        )
    }

    /// `r4 swap NAME`, retried while the candidate is not yet healthy (it just started).
    fn swap(&self, name: &str) -> String {
        let mut last = String::new();
        eventually(Duration::from_secs(60), || {
            let out = self.exec(&["r4", "swap", name]);
            last = text(&out);
            out.status.success().then(|| last.clone())
        })
        .unwrap_or_else(|| panic!("r4 swap {name} never succeeded: {last}"))
    }

    fn journal(&self) -> String {
        String::from_utf8_lossy(
            &self
                .exec(&["journalctl", "-b", "--no-pager", "-n", "60", "-u", "r4*"])
                .stdout,
        )
        .into_owned()
    }

    fn restarts(&self, unit: &str) -> u64 {
        self.prop(unit, "NRestarts").parse().unwrap_or(0)
    }
}

impl Drop for Container {
    fn drop(&mut self) {
        let _ = self.exec(&["systemctl", "poweroff"]);
        let exited = eventually(Duration::from_secs(60), || {
            self.nspawn.try_wait().ok().flatten()
        })
        .is_some();
        if !exited {
            // SAFETY: the container's PID 1, started by this test; killing it ends the container.
            unsafe { libc::kill(self.pid1, libc::SIGKILL) };
            let _ = self.nspawn.kill();
            let _ = self.nspawn.wait();
        }
    }
}

struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn controller<'a>(s: &'a serde_json::Value, name: &str) -> Option<&'a serde_json::Value> {
    s["controllers"]
        .as_array()?
        .iter()
        .find(|c| c["name"] == name)
}

fn state_of(s: &serde_json::Value, name: &str) -> String {
    controller(s, name)
        .and_then(|c| c["state"].as_str())
        .unwrap_or("absent")
        .to_string()
}

fn active(s: &serde_json::Value) -> Option<&str> {
    s["driver"]["active_controller"].as_str()
}

/// Boots Debian's systemd in a container, installs r4 into it with `r4 install --root`, and
/// runs the daily operations: start r4.target (the driver reaches READY, the default controller
/// is auto-activated), start a second controller and swap to it (make before break), stop the
/// first, SIGKILL the active controller (systemd restarts it, the driver holds, and `r4 swap`
/// recovers), SIGKILL the driver (systemd restarts it; it comes back holding, not
/// auto-activating), refuse another user, stop the target cleanly, and `r4 uninstall`.
///
/// The driver runs in lockstep here (a drop-in replaces ExecStart's `--mode realtime`): this
/// machine shares two cores with other work and cannot hold 10 kHz deadlines, least of all
/// without SCHED_FIFO, which the container cannot grant (its systemd lacks CAP_SYS_RESOURCE to
/// raise RLIMIT_RTPRIO). A real-time driver here drops into its hold on missed deadlines at
/// random, which says nothing about systemd. Lockstep paces by the commands instead, so what
/// is checked — readiness, the watchdog, restarts, make before break, hold and recovery — is
/// the same and does not depend on timing. The installed robot.toml waits 500 ms (not 2 s) for
/// a lockstep command, well inside the driver's 2 s watchdog, so that a killed active
/// controller is taken as lost before systemd would take the driver as hung.
#[test]
fn systemd_in_a_container_runs_swaps_restarts_and_stops_the_stack() {
    const TEST: &str = "systemd_in_a_container_runs_swaps_restarts_and_stops_the_stack";
    if !is_root() {
        return skip(TEST, "needs root (debootstrap, systemd-nspawn)");
    }
    if let Err(why) = container_tools() {
        return skip(TEST, &why);
    }
    let t0 = Instant::now();
    let cached = rootfs();
    let work = TempDir::new("container");
    let root = work.join("root");
    // 250 MB: removed even when the test fails (after the container is down: `c` drops first).
    let _remove_root = RemoveOnDrop(root.clone());
    let out = run(Command::new("cp")
        .args(["-a", "--reflink=auto"])
        .arg(&cached)
        .arg(&root));
    assert!(
        out.status.success(),
        "copying the root file system: {}",
        text(&out)
    );
    let t_rootfs = t0.elapsed();

    let cfg = work.join("config");
    for sub in ["", "controllers", "scenarios"] {
        std::fs::create_dir_all(cfg.join(sub)).unwrap();
    }
    let repo_config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let robot = std::fs::read_to_string(repo_config.join("robot.toml")).unwrap();
    let shorter = set_lockstep_timeout(&robot, 500);
    std::fs::write(cfg.join("robot.toml"), shorter).unwrap();
    for sub in ["controllers", "scenarios"] {
        for e in std::fs::read_dir(repo_config.join(sub)).unwrap().flatten() {
            std::fs::copy(e.path(), cfg.join(sub).join(e.file_name())).unwrap();
        }
    }
    let said = install_into(&root, &["--config-from", cfg.to_str().unwrap()]);
    assert!(
        said.contains("useradd"),
        "r4 install did not create the user r4:\n{said}"
    );
    let dropin = root.join("etc/systemd/system/r4-driver.service.d/test-lockstep.conf");
    std::fs::write(
        &dropin,
        "[Service]\nExecStart=\nExecStart=/usr/local/bin/r4-driver --mode lockstep\n",
    )
    .unwrap();

    let c = Container::boot(&root, &work.join("console.log"));
    let t_boot = t0.elapsed();

    // The units as systemd loaded them.
    assert_eq!(c.prop("r4-driver", "Type"), "notify");
    assert_eq!(c.prop("r4-driver", "LimitRTPRIO"), "99");
    assert_eq!(c.prop("r4-driver", "LimitMEMLOCK"), "infinity");
    assert_eq!(c.prop("r4-driver", "User"), "r4");
    assert_eq!(c.prop("r4-controller@feedforward", "Restart"), "on-failure");
    assert_eq!(c.prop("r4-logger", "Type"), "notify");

    // Start: `systemctl start` returns once the driver sent READY=1 (Type=notify).
    c.sh("systemctl start r4.target");
    for unit in ["r4-driver", "r4-trajgen", "r4-controller@adaptive"] {
        assert_eq!(
            c.prop(unit, "ActiveState"),
            "active",
            "{unit}:\n{}",
            c.journal()
        );
    }
    // The watchdog in force (systemd reports it for a running service).
    assert_eq!(c.prop("r4-driver", "WatchdogUSec"), "2s");
    // The logger too (Type=notify: it said READY=1 once subscribed), and it says what it does.
    assert_eq!(
        c.prop("r4-logger", "ActiveState"),
        "active",
        "r4-logger:\n{}",
        c.journal()
    );
    eventually(Duration::from_secs(30), || {
        c.prop("r4-logger", "StatusText")
            .contains("messages written")
            .then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "r4-logger reports no status line: {:?}\n{}",
            c.prop("r4-logger", "StatusText"),
            c.journal()
        )
    });
    let s = c.wait_status("the default controller active", |s| {
        active(s) == Some("adaptive")
    });
    assert_eq!(s["driver"]["mode"], "lockstep");
    let journal = c.sh("journalctl -b -u r4-driver -o json --no-pager");
    assert!(
        // tracing-journald's own fields: written through the journal API, not as text.
        journal
            .lines()
            .any(|l| l.contains("auto-activating adaptive") && l.contains("\"CODE_FILE\"")),
        "the driver's logs are not structured journal entries:\n{}",
        c.journal()
    );

    // Make before break: a second instance, swap to it, then stop the first.
    c.sh("systemctl start r4-controller@feedforward");
    c.wait_status("feedforward in standby", |s| {
        state_of(s, "feedforward") == "standby"
    });
    println!("{}", c.swap("feedforward"));
    c.sh("systemctl stop r4-controller@adaptive");
    let s = c.wait_status("feedforward active after adaptive stopped", |s| {
        state_of(s, "adaptive") != "active"
    });
    assert_eq!(active(&s), Some("feedforward"), "{s}");

    // The active controller killed: the driver holds, systemd restarts it, it comes back in
    // standby, and an operator's swap activates it again.
    let restarts = c.restarts("r4-controller@feedforward");
    c.sh("systemctl kill -s KILL r4-controller@feedforward");
    c.wait_status("a hold after the active controller died", |s| {
        active(s).is_none()
            && s["driver"]["fallback"]
                .as_str()
                .is_some_and(|f| f.contains("died"))
    });
    eventually(Duration::from_secs(60), || {
        (c.restarts("r4-controller@feedforward") > restarts
            && c.prop("r4-controller@feedforward", "ActiveState") == "active")
            .then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "systemd did not restart r4-controller@feedforward:\n{}",
            c.journal()
        )
    });
    let s = c.wait_status("the restarted controller in standby", |s| {
        state_of(s, "feedforward") == "standby"
    });
    assert!(
        active(&s).is_none(),
        "the driver activated a controller by itself after a failure: {s}"
    );
    println!("{}", c.swap("feedforward"));
    c.wait_status("feedforward active again", |s| {
        active(s) == Some("feedforward")
    });

    // The driver killed: systemd restarts it, and it holds instead of auto-activating the
    // default controller, although that one runs and is healthy. (feedforward is made the
    // default here, as the one running: the restarted driver reads r4.env again.)
    c.sh("sed -i 's/^R4_DEFAULT_CONTROLLER=.*/R4_DEFAULT_CONTROLLER=feedforward/' /etc/r4/r4.env");
    let restarts = c.restarts("r4-driver");
    c.sh("systemctl kill -s KILL r4-driver");
    eventually(Duration::from_secs(60), || {
        (c.restarts("r4-driver") > restarts && c.prop("r4-driver", "ActiveState") == "active")
            .then_some(())
    })
    .unwrap_or_else(|| panic!("systemd did not restart r4-driver:\n{}", c.journal()));
    // Long past the point where an auto-activation would have happened (20 valid commands in
    // a row, then the next status period of 100 ticks).
    let s = c.wait_status("feedforward healthy in standby after the restart", |s| {
        controller(s, "feedforward").is_some_and(|c| {
            c["state"] == "standby" && c["consecutive_valid"].as_u64().unwrap_or(0) > 2000
        })
    });
    assert!(
        active(&s).is_none(),
        "a restarted driver auto-activated a controller: {s}"
    );
    assert!(
        c.sh("journalctl -b -u r4-driver --no-pager -o cat")
            .contains("not auto-activating feedforward")
    );
    println!("{}", c.swap("feedforward"));

    // Another user of the container is refused.
    let out = c.exec(&[
        "setpriv",
        "--reuid=nobody",
        "--regid=nogroup",
        "--clear-groups",
        "r4",
        "status",
    ]);
    assert!(
        !out.status.success() && text(&out).contains("belong to user r4"),
        "nobody ran r4 status: {}",
        text(&out)
    );
    // Root acts as the stack's user.
    assert!(
        c.status().is_some(),
        "root's r4 status inside the container failed"
    );

    // Stop: everything goes down, each service exiting 0 on SIGTERM.
    c.sh("systemctl stop r4.target");
    for unit in [
        "r4-driver",
        "r4-trajgen",
        "r4-controller@feedforward",
        "r4-logger",
    ] {
        eventually(Duration::from_secs(60), || {
            (c.prop(unit, "ActiveState") == "inactive").then_some(())
        })
        .unwrap_or_else(|| panic!("{unit} did not stop:\n{}", c.journal()));
        assert_eq!(
            c.prop(unit, "Result"),
            "success",
            "{unit} did not stop cleanly:\n{}",
            c.journal()
        );
    }
    // Uninstall on the live system: units and binaries gone, systemd reloaded.
    let said = c.sh("r4 uninstall");
    assert!(said.contains("daemon-reload"), "{said}");
    assert_eq!(
        c.sh("systemctl list-unit-files --no-legend 'r4*' | wc -l"),
        "0",
        "units left after r4 uninstall:\n{said}"
    );
    assert_eq!(
        c.sh("ls /usr/local/bin | grep -c '^r4' || true"),
        "0",
        "binaries left after r4 uninstall:\n{said}"
    );
    println!(
        "container test: root file system ready after {:.0} s, booted after {:.0} s, done after {:.0} s",
        t_rootfs.as_secs_f64(),
        t_boot.as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
    let _ = std::io::stdout().flush();
}

/// robot.toml with `lockstep_timeout_ms` set to `ms`, whatever the shipped value.
fn set_lockstep_timeout(robot: &str, ms: u64) -> String {
    let mut found = false;
    let out: Vec<String> = robot
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("lockstep_timeout_ms") {
                found = true;
                format!("lockstep_timeout_ms = {ms}")
            } else {
                l.to_string()
            }
        })
        .collect();
    assert!(
        found,
        "robot.toml has no `lockstep_timeout_ms`: update this test"
    );
    out.join("\n") + "\n"
}
