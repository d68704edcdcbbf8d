//! The stack as systemd services (config/systemd, the Debian package): the packaged unit files
//! pass `systemd-analyze verify` without a word, the daemons speak sd_notify (READY, a watchdog
//! fed only while the control loop advances, STOPPING), another OS user can neither read the
//! samples nor send a request, lintian finds no error in the package, which ships every file of
//! config/ as a conffile of /etc/r4, and a real systemd booted in a container gets the package
//! from apt, starts, swaps, restarts and stops the stack, and upgrades, removes and purges it.
//!
//! A test that needs root or a tool this machine lacks fails, naming it (README's test
//! command, tools/test.sh, runs as root and installs every tool).

use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use r4_system_tests::*;

use r4_system_tests::need::{self, which};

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

// ---------------------------------------------------------------------------------------------
// Unit files

/// Every packaged unit (`dpkg-deb -x` of the package), ExecStart pointed at the packaged
/// binaries, verified by `systemd-analyze verify`: it exits 0 on unknown keys and typos and
/// only prints a warning, so any output at all is a failure.
#[test]
fn systemd_analyze_verify_prints_nothing_for_every_unit() {
    let analyze = need::tool("systemd-analyze", "systemd");
    let deb = package();
    let root = TempDir::new("units");
    let out = run(Command::new("dpkg-deb").arg("-x").arg(&deb).arg(&root.path));
    assert!(out.status.success(), "dpkg-deb -x: {}", text(&out));
    let units = root.path.join("usr/lib/systemd/system");
    let bin = root.path.join("usr/bin");
    // The units as packaged, with /usr/bin/ resolved under the unpacked root, so that verify
    // also checks that each ExecStart binary is in the package and executable.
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
            "ExecStart=/usr/bin/",
            &format!("ExecStart={}/", bin.display()),
        );
        std::fs::write(checked.join(&name), body).unwrap();
        names.push(name);
    }
    names.sort();
    for expected in [
        "r4-controller@.service",
        "r4-driver.service",
        "r4-foxglove.service",
        "r4-bridge.service",
        "r4-logger.service",
        "r4-trajgen.service",
        "r4.target",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "the package does not ship {expected}: {names:?}"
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

// ---------------------------------------------------------------------------------------------
// The Debian package

/// cargo-deb, on PATH or where `cargo install` puts it.
fn cargo_deb() -> Option<PathBuf> {
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cargo")));
    which("cargo-deb").or_else(|| {
        cargo_home
            .map(|h| h.join("bin/cargo-deb"))
            .filter(|p| p.is_file())
    })
}

/// cargo-deb's path; fails the test when cargo-deb or dpkg-deb is not installed.
fn packaging_tools() -> PathBuf {
    need::tool("dpkg-deb", "dpkg");
    cargo_deb().unwrap_or_else(|| {
        panic!(
            "this test needs cargo-deb, which is not installed: {} installs it (cargo install cargo-deb --version 3.8.0 --locked)",
            need::SETUP
        )
    })
}

/// `cargo deb -p r4 --no-build` from the binaries this test runs with (the README's package,
/// and its r4-dbgsym .ddeb beside it), written to a folder of its own in the target folder;
/// returns the .deb. With `deb_version`, a later version of the same package, made quicker
/// (stripped without the .ddeb: an upgrade is about the package, not its debug symbols).
fn build_package(cargo_deb: &Path, deb_version: Option<&str>) -> PathBuf {
    let target = bin_dir()
        .parent()
        .expect("the target folder holds the profile's")
        .to_path_buf();
    let out_dir = target
        .join("r4-test-deb")
        .join(deb_version.unwrap_or("shipped"));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).unwrap();
    let mut cmd = Command::new(cargo_deb);
    cmd.current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .env("CARGO_TARGET_DIR", &target)
        .args(["-p", "r4", "--no-build", "--fast", "--output"])
        .arg(&out_dir);
    if let Some(v) = deb_version {
        cmd.args(["--deb-version", v, "--no-dbgsym", "--strip"]);
    }
    let t0 = Instant::now();
    let out = run(&mut cmd);
    assert!(out.status.success(), "cargo deb failed:\n{}", text(&out));
    let debs: Vec<PathBuf> = std::fs::read_dir(&out_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "deb"))
        .collect();
    assert_eq!(debs.len(), 1, "cargo deb made {debs:?}:\n{}", text(&out));
    println!(
        "cargo deb: {} in {:.1} s",
        debs[0].display(),
        t0.elapsed().as_secs_f64()
    );
    debs[0].clone()
}

/// The package as shipped, built once per test process (several tests read it).
fn package() -> PathBuf {
    static DEB: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DEB.get_or_init(|| build_package(&packaging_tools(), None))
        .clone()
}

/// A field of a package's control file (`dpkg-deb -f`).
fn deb_field(deb: &Path, field: &str) -> String {
    let out = run(Command::new("dpkg-deb").arg("-f").arg(deb).arg(field));
    assert!(out.status.success(), "dpkg-deb -f: {}", text(&out));
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// Every file under `dir` (not links or folders), relative to it.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let t = e.file_type().unwrap();
            if t.is_dir() {
                walk(base, &e.path(), out);
            } else if t.is_file() {
                out.push(e.path().strip_prefix(base).unwrap().to_path_buf());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// lintian, Debian's own package checker, on the package: no error (it exits non-zero on
/// one). Its warnings and notes are printed; the README lists the ones expected.
#[test]
fn lintian_finds_no_error_in_the_package() {
    let lintian = need::tool("lintian", "lintian");
    let deb = package();
    let out = run(Command::new(&lintian)
        .args(["--display-info", "--tag-display-limit", "0"])
        .arg(&deb));
    let said = text(&out);
    println!("lintian {}:\n{said}", deb.display());
    let errors: Vec<&str> = said.lines().filter(|l| l.starts_with("E: ")).collect();
    assert!(
        errors.is_empty() && out.status.success(),
        "lintian found errors ({}):\n{said}",
        out.status
    );
    // The package's one override (debian/r4.lintian-overrides): zenoh's pure-Rust libyaml,
    // linked in like every crate, which lintian takes for an embedded copy of a shared library.
    // (Shown overrides make lintian's exit status 2: this run is only read.)
    let shown = text(&run(Command::new(&lintian)
        .args(["--show-overrides", "--tag-display-limit", "0"])
        .arg(&deb)));
    assert!(
        shown
            .lines()
            .any(|l| l.starts_with("O: r4: embedded-library libyaml")),
        "the override is no longer used: remove it\n{shown}"
    );
    // Depends: what dpkg-shlibdeps found the binaries linked against, versioned.
    let depends = deb_field(&deb, "Depends");
    println!("Depends: {depends}");
    assert!(depends.contains("libc6 (>= "), "Depends: {depends}");
    for dep in depends.split(',').map(str::trim) {
        assert!(
            dep.starts_with("lib"),
            "a dependency the binaries do not link: {dep}"
        );
    }
}

/// Every file of config/ is in the package, under /etc/r4 (a new unit or controller file
/// cannot be left out by mistake), and every file of /etc/r4 is a conffile, and nothing else
/// is. The units, the drop-in example and the udev rule go to the vendor folders instead.
#[test]
fn the_package_ships_config_as_the_conffiles_of_etc_r4() {
    let deb = package();
    let work = TempDir::new("deb-files");
    let unpacked = work.join("deb");
    let out = run(Command::new("dpkg-deb").arg("-x").arg(&deb).arg(&unpacked));
    assert!(out.status.success(), "dpkg-deb -x: {}", text(&out));
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    for f in files_under(&config) {
        let shipped = match f.strip_prefix("systemd") {
            Ok(rest) if rest.extension().is_some_and(|x| x == "rules") => {
                Path::new("usr/lib/udev/rules.d").join(rest)
            }
            Ok(rest) if rest == Path::new("r4.env") => Path::new("etc/r4").join(rest),
            Ok(rest) => Path::new("usr/lib/systemd/system").join(rest),
            Err(_) => Path::new("etc/r4").join(&f),
        };
        let packaged = std::fs::read_to_string(unpacked.join(&shipped)).unwrap_or_else(|e| {
            panic!(
                "config/{} is not in the package at /{} ([package.metadata.deb] assets, tools/r4/Cargo.toml): {e}",
                f.display(),
                shipped.display()
            )
        });
        assert_eq!(
            packaged,
            std::fs::read_to_string(config.join(&f)).unwrap(),
            "/{} differs from config/{}",
            shipped.display(),
            f.display()
        );
    }

    let control = work.join("control");
    std::fs::create_dir_all(&control).unwrap();
    let out = run(Command::new("dpkg-deb").arg("-e").arg(&deb).arg(&control));
    assert!(out.status.success(), "dpkg-deb -e: {}", text(&out));
    let conffiles = std::fs::read_to_string(control.join("conffiles")).unwrap_or_default();
    let mut conffiles: Vec<&str> = conffiles.lines().collect();
    conffiles.sort();
    let etc: Vec<String> = files_under(&unpacked)
        .iter()
        .filter(|f| f.starts_with("etc"))
        .map(|f| format!("/{}", f.display()))
        .collect();
    assert!(etc.iter().any(|f| f == "/etc/r4/robot.toml"), "{etc:?}");
    assert_eq!(conffiles, etc, "the conffiles are the files of /etc/r4");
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
    need::root("creating a second user");
    need::tool("useradd", "passwd");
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

/// debootstrap, systemd-nspawn and nsenter; fails the test when one is not installed.
fn container_tools() {
    need::tool("debootstrap", "debootstrap");
    need::tool("systemd-nspawn", "systemd-container");
    need::tool("nsenter", "util-linux");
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

    /// `r4 swap NAME` in the container, with the tests' one retry policy: asked again only
    /// while the driver refuses for a reason of timing (`refused_by_timing`: the candidate
    /// just started), each retry printed with its reason.
    fn swap(&self, name: &str) -> String {
        let t0 = Instant::now();
        loop {
            let out = self.exec(&["r4", "swap", name]);
            let said = text(&out);
            if out.status.success() {
                return said;
            }
            let why = refused_by_timing(&said)
                .unwrap_or_else(|| panic!("r4 swap {name} in the container refused: {said}"));
            assert!(
                t0.elapsed() < READY_TIMEOUT,
                "r4 swap {name} refused for {READY_TIMEOUT:?}: {said}"
            );
            println!("r4 swap {name} in the container: retry, refused because {why}");
            std::thread::sleep(Duration::from_millis(300));
        }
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

fn state_of(s: &serde_json::Value, name: &str) -> String {
    controller(s, name)
        .and_then(|c| c["state"].as_str())
        .unwrap_or("absent")
        .to_string()
}

fn active(s: &serde_json::Value) -> Option<&str> {
    s["driver"]["active_controller"].as_str()
}

/// Boots Debian's systemd in a container, installs the Debian package into it with
/// `apt-get install ./r4_….deb` (the user r4 made, the services linked into r4.target, nothing
/// enabled at boot, nothing started), and runs the daily operations: start r4.target (the
/// driver reaches READY, the default controller is auto-activated), start a second controller
/// and swap to it (make before break), stop the first, SIGKILL the active controller (systemd
/// restarts it, the driver holds, and `r4 swap` recovers), SIGKILL the driver (systemd
/// restarts it; it comes back holding, not auto-activating), refuse another user, stop the
/// target cleanly. Then, with the stack running again, it upgrades to a package of a later
/// version (the edited /etc/r4 kept, the running driver not restarted), removes it (the stack
/// stopped; /etc/r4, the logs and the user kept) and purges it, which leaves nothing of r4: no
/// unit, binary, user, /etc/r4, /var/lib/r4, and no file named r4 or owned by the user that was.
///
/// The driver runs in lockstep here (a runtime drop-in replaces ExecStart's `--mode
/// realtime`): this machine shares two cores with other work and cannot hold 10 kHz deadlines,
/// least of all without SCHED_FIFO, which the container cannot grant (its systemd lacks
/// CAP_SYS_RESOURCE to raise RLIMIT_RTPRIO). A real-time driver here drops into its hold on
/// missed deadlines at random, which says nothing about systemd. Lockstep paces by the
/// commands instead, so what is checked — readiness, the watchdog, restarts, make before
/// break, hold and recovery — is the same and does not depend on timing. The installed
/// robot.toml is edited to wait 500 ms (not 10 s) for a lockstep command, well inside the
/// driver's 2 s watchdog, so that a killed active controller is taken as lost before systemd
/// would take the driver as hung; that edit is also the one the upgrade must keep.
#[test]
fn systemd_in_a_container_installs_the_package_runs_the_stack_upgrades_and_purges() {
    need::root("debootstrap, systemd-nspawn");
    container_tools();
    let (deb, cargo_deb) = (package(), packaging_tools());
    let t0 = Instant::now();
    let version = deb_field(&deb, "Version");
    let later = format!("{version}+upgrade");
    let upgrade = build_package(&cargo_deb, Some(&later));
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
    // In /var/tmp (no tmpfs over it at boot), readable by apt's own user.
    let mut inside = Vec::new();
    for d in [&deb, &upgrade] {
        let name = d.file_name().unwrap().to_string_lossy().into_owned();
        let to = root.join("var/tmp").join(&name);
        std::fs::copy(d, &to).unwrap();
        std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o644)).unwrap();
        inside.push(format!("/var/tmp/{name}"));
    }
    let t_rootfs = t0.elapsed();

    let c = Container::boot(&root, &work.join("console.log"));
    let t_boot = t0.elapsed();
    install_the_package(&c, &inside[0]);
    // The site's edit of a conffile (kept by the upgrade below), and the test's lockstep
    // driver, as a runtime drop-in (/run: gone at the purge's check).
    let robot = root.join("etc/r4/robot.toml");
    let edited = set_lockstep_timeout(&std::fs::read_to_string(&robot).unwrap(), 500);
    std::fs::write(&robot, &edited).unwrap();
    c.sh("mkdir -p /run/systemd/system/r4-driver.service.d && printf '[Service]\\nExecStart=\\nExecStart=/usr/bin/r4-driver --mode lockstep\\n' > /run/systemd/system/r4-driver.service.d/test-lockstep.conf && systemctl daemon-reload");
    let t_installed = t0.elapsed();

    operate_the_stack(&c);
    let t_operated = t0.elapsed();
    upgrade_restarts_nothing_and_keeps_the_configuration(&c, &inside[1], &later, &edited);
    remove_stops_the_stack_and_purge_leaves_nothing(&c);
    println!(
        "container test: root file system ready after {:.0} s, booted after {:.0} s, installed after {:.0} s, operated after {:.0} s, done after {:.0} s",
        t_rootfs.as_secs_f64(),
        t_boot.as_secs_f64(),
        t_installed.as_secs_f64(),
        t_operated.as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
    let _ = std::io::stdout().flush();
}

/// `apt-get install` of a package file inside the container; returns what it said.
fn apt_get(c: &Container, args: &str) -> String {
    c.sh(&format!(
        "DEBIAN_FRONTEND=noninteractive apt-get -y -q {args} 2>&1"
    ))
}

/// The first installation: the user made, the services in r4.target, nothing enabled at boot
/// and nothing started, the units' binaries the package's.
fn install_the_package(c: &Container, deb: &str) {
    let said = apt_get(c, &format!("install {deb}"));
    println!("apt-get install {deb}:\n{said}");
    let user = c.sh("getent passwd r4");
    assert!(
        user.ends_with(":/nonexistent:/usr/sbin/nologin"),
        "the package did not make the system user r4: {user}\n{said}"
    );
    assert_eq!(
        c.sh("ls /etc/systemd/system/r4.target.wants"),
        "r4-controller@adaptive.service\nr4-driver.service\nr4-logger.service\nr4-trajgen.service",
        "the services linked into r4.target"
    );
    assert_eq!(c.sh("systemctl is-enabled r4.target || true"), "disabled");
    assert_eq!(
        c.sh("systemctl list-units --no-legend --state=active 'r4*' | wc -l"),
        "0",
        "installing started something"
    );
    for (unit, binary) in [
        ("r4-driver", "/usr/bin/r4-driver"),
        ("r4-controller@adaptive", "/usr/bin/r4-controller"),
    ] {
        let exec = c.prop(unit, "ExecStart");
        assert!(exec.contains(&format!("path={binary} ")), "{unit}: {exec}");
    }
}

/// Start, swap, kills and restarts, another user refused, stop: as operators run the stack.
/// r4-foxglove is not started with r4.target unless enabled; started by hand, it serves the
/// stack on 127.0.0.1:8765 as the service user, and stops.
fn foxglove_starts_only_when_asked(c: &Container) {
    assert_eq!(
        c.prop("r4-foxglove", "ActiveState"),
        "inactive",
        "{}",
        c.journal()
    );
    c.sh("systemctl start r4-foxglove");
    eventually(Duration::from_secs(20), || {
        c.sh("journalctl -b -u r4-foxglove --no-pager")
            .contains("namespace r4 on ws://127.0.0.1:8765")
            .then_some(())
    })
    .unwrap_or_else(|| panic!("r4-foxglove does not serve:\n{}", c.journal()));
    assert_eq!(c.prop("r4-foxglove", "ActiveState"), "active");
    assert_eq!(c.prop("r4-foxglove", "User"), "r4");
    c.sh("systemctl stop r4-foxglove");
    assert_eq!(c.prop("r4-foxglove", "ActiveState"), "inactive");
}

/// r4-bridge likewise; started with a cell name in r4.env, it publishes the running stack over
/// Zenoh as the service user, and `r4 status --remote` reads it back through the network stack.
fn bridge_starts_only_when_asked(c: &Container) {
    assert_eq!(
        c.prop("r4-bridge", "ActiveState"),
        "inactive",
        "{}",
        c.journal()
    );
    c.sh("printf 'R4_CELL=ctest\\nR4_BRIDGE_LISTEN=tcp/127.0.0.1:7447\\n' >> /etc/r4/r4.env");
    c.sh("systemctl start r4-bridge");
    assert_eq!(
        c.prop("r4-bridge", "ActiveState"),
        "active",
        "{}",
        c.journal()
    );
    assert_eq!(c.prop("r4-bridge", "User"), "r4");
    let status = eventually(Duration::from_secs(20), || {
        let s = c.sh("r4 status --remote ctest --connect tcp/127.0.0.1:7447 2>&1 || true");
        s.contains("bridge   cell ctest").then_some(s)
    })
    .unwrap_or_else(|| panic!("r4 status --remote finds no bridge:\n{}", c.journal()));
    assert!(status.contains("driver   tick"), "{status}");
    c.sh("systemctl stop r4-bridge");
    assert_eq!(c.prop("r4-bridge", "ActiveState"), "inactive");
}

fn operate_the_stack(c: &Container) {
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
    foxglove_starts_only_when_asked(c);
    bridge_starts_only_when_asked(c);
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
}

/// Upgrades with the stack running: nothing is restarted under a moving robot (the driver keeps
/// its process), and the site's edited conffiles stay as they are, without a question (the
/// package's own versions did not change).
fn upgrade_restarts_nothing_and_keeps_the_configuration(
    c: &Container,
    deb: &str,
    version: &str,
    robot: &str,
) {
    c.sh("systemctl start r4.target r4-controller@feedforward");
    let driver = c.prop("r4-driver", "MainPID");
    let said = apt_get(c, &format!("install {deb}"));
    println!("apt-get install {deb}:\n{said}");
    assert_eq!(c.sh("dpkg-query -W -f '${Version}' r4"), version, "{said}");
    assert_eq!(
        c.prop("r4-driver", "MainPID"),
        driver,
        "the upgrade restarted the driver:\n{said}"
    );
    assert_eq!(c.prop("r4-driver", "ActiveState"), "active");
    assert_eq!(
        c.sh("cat /etc/r4/robot.toml"),
        robot.trim_end(),
        "the upgrade replaced the edited /etc/r4/robot.toml"
    );
    assert!(
        c.sh("cat /etc/r4/r4.env")
            .contains("R4_DEFAULT_CONTROLLER=feedforward"),
        "the upgrade replaced the edited /etc/r4/r4.env"
    );
    assert_eq!(
        c.sh("find /etc/r4 -name '*.dpkg-*'"),
        "",
        "dpkg left other versions of the configuration"
    );
    let conffiles = c.sh("dpkg-query -W -f '${Conffiles}' r4");
    assert!(conffiles.contains("/etc/r4/robot.toml "), "{conffiles}");
}

/// `apt-get remove` with the stack running: every service stops (the controller instances
/// too) and the binaries and units go, while the configuration, the logs and the user stay;
/// then `apt-get purge`, after which nothing of r4 is left.
fn remove_stops_the_stack_and_purge_leaves_nothing(c: &Container) {
    c.sh("rm -r /run/systemd/system/r4-driver.service.d && systemctl daemon-reload");
    let running =
        |c: &Container| c.sh("cat /proc/[0-9]*/comm 2>/dev/null | grep '^r4' | sort || true");
    assert!(
        running(c).contains("r4-controller"),
        "the stack is not running before the removal: {}",
        running(c)
    );
    let said = apt_get(c, "remove r4");
    println!("apt-get remove r4:\n{said}");
    assert_eq!(
        running(c),
        "",
        "processes of r4 left after the removal:\n{said}"
    );
    assert_eq!(
        c.sh("systemctl list-units --no-legend --state=active 'r4*' | wc -l"),
        "0"
    );
    assert_eq!(c.sh("ls /usr/bin | grep -c '^r4' || true"), "0", "{said}");
    assert_eq!(
        c.sh("systemctl list-unit-files --no-legend 'r4*' | grep -vc masked || true"),
        "0",
        "units left after the removal"
    );
    let kept =
        c.sh("getent passwd r4 && ls /etc/r4/robot.toml && ls /var/lib/r4/logs | grep -c mcap");
    assert!(
        kept.contains("/etc/r4/robot.toml") && !kept.ends_with("\n0"),
        "the removal took the configuration, the logs or the user: {kept}"
    );

    let said = apt_get(c, "purge r4");
    println!("apt-get purge r4:\n{said}");
    assert_eq!(
        c.sh("systemctl list-unit-files --no-legend 'r4*' | wc -l"),
        "0",
        "units (or deb-systemd-helper's masks) left after the purge"
    );
    assert_eq!(
        c.sh("getent passwd r4 || getent group r4 || true"),
        "",
        "the user or group r4 is left"
    );
    // Every file system a stack writes to: anything named after r4 (binaries, units, their
    // links and deb-systemd-helper's state, /etc/r4, /var/lib/r4, the udev rule, dpkg's
    // records) or owned by a user or group that no longer exists (shared memory, logs).
    let left = c.sh(
        "find / /run /tmp /var/tmp /dev/shm -xdev \\( -name r4 -o -name 'r4-*' -o -name 'r4.*' \
         -o -name '*-r4-*' -o -nouser -o -nogroup \\) -print 2>/dev/null | sort -u",
    );
    assert_eq!(left, "", "left after apt-get purge r4:\n{said}");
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
