//! `r4 install` and `r4 uninstall`: the stack as systemd services on the control PC.
//!
//! Installs the binaries found next to this `r4` into PREFIX/bin, the unit files of
//! config/systemd (embedded here, ExecStart pointed at PREFIX/bin) into /etc/systemd/system,
//! the configuration into /etc/r4, and creates the system user `r4` that every service runs
//! as. `--root DIR` does the same into another root file system (an image, a container), and
//! `--dry-run` prints the plan without touching anything. Every step is printed.

use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Args;

/// The service user: iceoryx2 gives a stack's shared memory to one user, so all run as it.
pub const SERVICE_USER: &str = "r4";
/// Where the shipped units expect the binaries; replaced by PREFIX/bin.
const SHIPPED_BIN_DIR: &str = "/usr/local/bin/";

/// Binaries of the stack; the logger is optional (installed with its unit when built).
const BINARIES: &[(&str, bool)] = &[
    ("r4", true),
    ("r4-driver", true),
    ("r4-trajgen", true),
    ("r4-controller", true),
    ("r4-logger", false),
];

/// The unit files, the binary each one runs (None: the target), and whether r4.target wants it.
const UNITS: &[(&str, &str, Option<&str>)] = &[
    (
        "r4.target",
        include_str!("../../../config/systemd/r4.target"),
        None,
    ),
    (
        "r4-driver.service",
        include_str!("../../../config/systemd/r4-driver.service"),
        Some("r4-driver"),
    ),
    (
        "r4-trajgen.service",
        include_str!("../../../config/systemd/r4-trajgen.service"),
        Some("r4-trajgen"),
    ),
    (
        "r4-controller@.service",
        include_str!("../../../config/systemd/r4-controller@.service"),
        Some("r4-controller"),
    ),
    (
        "r4-logger.service",
        include_str!("../../../config/systemd/r4-logger.service"),
        Some("r4-logger"),
    ),
];
const CPU_DROPIN_EXAMPLE: &str =
    include_str!("../../../config/systemd/r4-driver.service.d/cpu.conf.example");
const ENV_FILE: &str = include_str!("../../../config/systemd/r4.env");
const DMA_LATENCY_RULE: &str = include_str!("../../../config/systemd/60-r4-cpu-dma-latency.rules");

const UNIT_DIR: &str = "/etc/systemd/system";
const CONFIG_DIR: &str = "/etc/r4";
const UDEV_RULE: &str = "/etc/udev/rules.d/60-r4-cpu-dma-latency.rules";

#[derive(Args)]
pub struct InstallArgs {
    #[command(flatten)]
    pub target: TargetArgs,
    /// Take robot.toml, controllers/ and scenarios/ from this folder instead of the built-in
    /// configuration.
    #[arg(long)]
    pub config_from: Option<PathBuf>,
    /// Replace configuration files already in /etc/r4 (by default they are kept: they are the
    /// site's own).
    #[arg(long)]
    pub overwrite_config: bool,
}

#[derive(Args)]
pub struct UninstallArgs {
    #[command(flatten)]
    pub target: TargetArgs,
}

#[derive(Args)]
pub struct TargetArgs {
    /// Installation prefix: binaries go to PREFIX/bin, and the units' ExecStart point there.
    #[arg(long, default_value = "/usr/local")]
    pub prefix: PathBuf,
    /// Install into this root file system instead of / (an image or a container's root); the
    /// running systemd is then left alone.
    #[arg(long, default_value = "/")]
    pub root: PathBuf,
    /// Print what would be done and change nothing.
    #[arg(long)]
    pub dry_run: bool,
}

impl TargetArgs {
    /// `path` (absolute, as seen from the installed system) under the root.
    fn under_root(&self, path: &Path) -> PathBuf {
        self.root.join(path.strip_prefix("/").unwrap_or(path))
    }

    fn bin_dir(&self) -> PathBuf {
        self.prefix.join("bin")
    }

    fn is_live_system(&self) -> bool {
        self.root == Path::new("/")
    }

    fn check(&self) -> Result<(), String> {
        if !self.prefix.is_absolute() {
            return Err(format!(
                "--prefix must be an absolute path, not {}.",
                self.prefix.display()
            ));
        }
        if !self.root.is_absolute() {
            return Err(format!(
                "--root must be an absolute path, not {}.",
                self.root.display()
            ));
        }
        if !self.dry_run && !self.root.is_dir() {
            return Err(format!(
                "The root {} is not a directory.",
                self.root.display()
            ));
        }
        // SAFETY: geteuid has no preconditions and cannot fail.
        if !self.dry_run && self.is_live_system() && unsafe { libc::geteuid() } != 0 {
            return Err("installing writes to /etc and PREFIX and creates a system user: run it as root (sudo), or try --dry-run".into());
        }
        Ok(())
    }
}

/// One thing the installer does, printed before (dry run) or as it is done.
enum Step {
    /// Copy an executable (atomically, so a running binary may be replaced).
    Binary { from: PathBuf, to: PathBuf },
    /// Write a text file with this mode.
    File {
        to: PathBuf,
        text: String,
        mode: u32,
    },
    /// A file left as it is.
    Keep { path: PathBuf, why: String },
    /// A symbolic link `link` → `target`, as `systemctl enable` makes them.
    Link { link: PathBuf, target: PathBuf },
    /// Remove a file or link, if present.
    Remove { path: PathBuf },
    /// Remove a directory if it is empty.
    RemoveDirIfEmpty { path: PathBuf },
    /// Run a command; `required` makes its failure an error.
    Run { argv: Vec<String>, required: bool },
    /// Something the reader should know.
    Note(String),
}

impl Step {
    fn describe(&self, dry_run: bool) -> String {
        // "would install X" in a dry run, "installed X" otherwise.
        let says = |would: &str, did: &str| {
            if dry_run {
                format!("would {would}")
            } else {
                did.to_string()
            }
        };
        match self {
            Step::Binary { from, to } => format!(
                "{} {} (from {})",
                says("install", "installed"),
                to.display(),
                from.display()
            ),
            Step::File { to, .. } => format!("{} {}", says("write", "wrote"), to.display()),
            Step::Keep { path, why } => {
                format!("{} {} ({why})", says("keep", "kept"), path.display())
            }
            Step::Link { link, target } => format!(
                "{} {} → {}",
                says("link", "linked"),
                link.display(),
                target.display()
            ),
            Step::Remove { path } => format!("{} {}", says("remove", "removed"), path.display()),
            Step::RemoveDirIfEmpty { path } => {
                format!("{} {} if empty", says("remove", "removed"), path.display())
            }
            Step::Run { argv, .. } => format!("{}: {}", says("run", "ran"), shell_words(argv)),
            Step::Note(s) => format!("note: {s}"),
        }
    }

    fn apply(&self) -> Result<(), String> {
        match self {
            Step::Binary { from, to } => {
                if same_file(from, to) {
                    return Ok(());
                }
                let bytes = std::fs::read(from)
                    .map_err(|e| format!("Reading {} failed: {e}.", from.display()))?;
                write_atomically(to, &bytes, 0o755)
            }
            Step::File { to, text, mode } => write_atomically(to, text.as_bytes(), *mode),
            Step::Keep { .. } | Step::Note(_) => Ok(()),
            Step::Link { link, target } => {
                make_parent(link)?;
                match std::fs::symlink_metadata(link) {
                    Ok(_) => std::fs::remove_file(link)
                        .map_err(|e| format!("Replacing {} failed: {e}.", link.display()))?,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(format!("Checking {} failed: {e}.", link.display())),
                }
                std::os::unix::fs::symlink(target, link)
                    .map_err(|e| format!("Linking {} failed: {e}.", link.display()))
            }
            Step::Remove { path } => match std::fs::remove_file(path) {
                Ok(()) => Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
                Err(e) => Err(format!("Removing {} failed: {e}.", path.display())),
            },
            Step::RemoveDirIfEmpty { path } => {
                let empty = std::fs::read_dir(path)
                    .map(|mut d| d.next().is_none())
                    .unwrap_or(false);
                if empty {
                    std::fs::remove_dir(path)
                        .map_err(|e| format!("Removing {} failed: {e}.", path.display()))?;
                }
                Ok(())
            }
            Step::Run { argv, required } => {
                let (cmd, args) = argv.split_first().ok_or("An empty command was planned.")?;
                let out = Command::new(cmd).args(args).output();
                let failure = match out {
                    Ok(o) if o.status.success() => None,
                    Ok(o) => Some(format!(
                        "`{}` failed ({}): {}",
                        argv.join(" "),
                        o.status,
                        String::from_utf8_lossy(&o.stderr).trim()
                    )),
                    Err(e) => Some(format!("`{}` could not run: {e}", argv.join(" "))),
                };
                match failure {
                    Some(f) if *required => Err(format!("{f}.")),
                    Some(f) => {
                        println!("  warning: {f}");
                        Ok(())
                    }
                    None => Ok(()),
                }
            }
        }
    }
}

/// A command as one would type it: arguments with spaces quoted.
fn shell_words(argv: &[String]) -> String {
    argv.iter()
        .map(|a| {
            if a.contains(' ') {
                format!("'{a}'")
            } else {
                a.clone()
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn same_file(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}

fn make_parent(path: &Path) -> Result<(), String> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("Creating {} failed: {e}.", dir.display()))?;
    }
    Ok(())
}

/// Writes next to `to`, then renames over it: readers never see half a file, and a binary in
/// use keeps running from its old inode ("text file busy" otherwise).
fn write_atomically(to: &Path, bytes: &[u8], mode: u32) -> Result<(), String> {
    make_parent(to)?;
    let name = to
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = to.with_file_name(format!(".{name}.r4-install-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.set_permissions(std::fs::Permissions::from_mode(mode))?;
        f.sync_all()?;
        std::fs::rename(&tmp, to)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(format!("Writing {} failed: {e}.", to.display()));
    }
    Ok(())
}

/// The folder of this `r4` binary: the other binaries are taken from there.
fn source_bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe()
        .map_err(|e| format!("Cannot find the r4 binary's own path: {e}."))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| format!("{} has no parent folder.", exe.display()))
}

fn systemd_running() -> bool {
    // What sd_booted(3) checks.
    Path::new("/run/systemd/system").is_dir()
}

/// The value of `key` in an environment file's `KEY=VALUE` lines.
fn env_value(text: &str, key: &str) -> Option<String> {
    text.lines()
        .filter_map(|l| l.trim().strip_prefix(key)?.strip_prefix('='))
        .map(|v| v.trim().trim_matches('"').to_string())
        .next_back()
}

/// The configuration to install: (path under /etc/r4, text).
fn config_files(from: Option<&Path>) -> Result<Vec<(String, String)>, String> {
    let Some(dir) = from else {
        return Ok(r4_config::embedded_files()
            .into_iter()
            .map(|(p, t)| (p, t.to_string()))
            .collect());
    };
    let read = |p: &Path| {
        std::fs::read_to_string(p).map_err(|e| format!("Reading {} failed: {e}.", p.display()))
    };
    let mut files = vec![("robot.toml".to_string(), read(&dir.join("robot.toml"))?)];
    for kind in ["controllers", "scenarios"] {
        let sub = dir.join(kind);
        let entries = std::fs::read_dir(&sub)
            .map_err(|e| format!("Reading the folder {} failed: {e}.", sub.display()))?;
        let mut names: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        names.sort();
        for p in names {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            files.push((format!("{kind}/{name}"), read(&p)?));
        }
    }
    Ok(files)
}

/// The install plan as it is built: where it goes and the steps so far.
struct InstallPlan<'a> {
    t: &'a TargetArgs,
    /// PREFIX/bin, as seen from the installed system.
    bin_dir: PathBuf,
    steps: Vec<Step>,
}

impl InstallPlan<'_> {
    /// Copies the binaries built next to this `r4`; returns those found (a missing required one
    /// is an error, a missing optional one a note).
    fn binaries(&mut self, src: &Path) -> Result<Vec<&'static str>, String> {
        let mut have = Vec::new();
        for &(b, required) in BINARIES {
            let from = src.join(b);
            if from.is_file() {
                self.steps.push(Step::Binary {
                    from,
                    to: self.t.under_root(&self.bin_dir.join(b)),
                });
                have.push(b);
            } else if required {
                return Err(format!(
                    "{} is missing next to this r4: build the workspace first (cargo build --release --workspace).",
                    from.display()
                ));
            } else {
                self.steps.push(Step::Note(format!(
                    "{} is not built: {b} and its unit are not installed",
                    from.display()
                )));
            }
        }
        Ok(have)
    }

    /// Writes the configuration and the environment file that names the namespace and default
    /// controller, keeping files already there unless `overwrite`; returns the r4.env in effect.
    fn config(&mut self, from: Option<&Path>, overwrite: bool) -> Result<String, String> {
        let etc = Path::new(CONFIG_DIR);
        let mut files = config_files(from)?;
        files.push(("r4.env".to_string(), ENV_FILE.to_string()));
        let mut env_text = ENV_FILE.to_string();
        for (rel, text) in files {
            let to = self.t.under_root(&etc.join(&rel));
            if to.exists() && !overwrite {
                if rel == "r4.env" {
                    env_text = std::fs::read_to_string(&to).unwrap_or(env_text);
                }
                self.steps.push(Step::Keep {
                    path: to,
                    why: "already there; --overwrite-config replaces it".into(),
                });
            } else {
                self.steps.push(Step::File {
                    to,
                    text,
                    mode: 0o644,
                });
            }
        }
        Ok(env_text)
    }

    /// Writes the units of the binaries in `have`, with ExecStart pointed at PREFIX/bin, links
    /// r4.target's wants, and adds the CPU drop-in example and the udev rule.
    fn units(&mut self, have: &[&str], env_text: &str) {
        // The wants are what `systemctl enable` would link; done by hand so that it also works
        // in a root where no systemd runs.
        let t = self.t;
        let units = Path::new(UNIT_DIR);
        let bin_prefix = format!("{}/", self.bin_dir.display());
        let default_controller =
            env_value(env_text, "R4_DEFAULT_CONTROLLER").filter(|n| !n.is_empty());
        for &(unit, text, runs) in UNITS {
            if runs.is_some_and(|b| !have.contains(&b)) {
                continue;
            }
            let text = text.replace(
                &format!("ExecStart={SHIPPED_BIN_DIR}"),
                &format!("ExecStart={bin_prefix}"),
            );
            self.steps.push(Step::File {
                to: t.under_root(&units.join(unit)),
                text,
                mode: 0o644,
            });
            let wanted = match unit {
                "r4.target" => None,
                "r4-controller@.service" => default_controller
                    .as_ref()
                    .map(|n| format!("r4-controller@{n}.service")),
                u => Some(u.to_string()),
            };
            if let Some(w) = wanted {
                self.steps.push(Step::Link {
                    link: t.under_root(&units.join("r4.target.wants").join(&w)),
                    target: units.join(unit),
                });
            }
        }
        if default_controller.is_none() {
            self.steps.push(Step::Note(
                "R4_DEFAULT_CONTROLLER is not set in /etc/r4/r4.env: r4.target starts no controller"
                    .into(),
            ));
        }
        self.steps.push(Step::File {
            to: t.under_root(&units.join("r4-driver.service.d/cpu.conf.example")),
            text: CPU_DROPIN_EXAMPLE.to_string(),
            mode: 0o644,
        });
        // Lets the service user hold /dev/cpu_dma_latency at 0 (robot.toml dma_latency_zero).
        self.steps.push(Step::File {
            to: t.under_root(Path::new(UDEV_RULE)),
            text: DMA_LATENCY_RULE.to_string(),
            mode: 0o644,
        });
    }

    /// Creates the service user, unless the root's /etc/passwd has it or the root has none.
    fn service_user(&mut self) {
        let t = self.t;
        let passwd = t.under_root(Path::new("/etc/passwd"));
        let step = match std::fs::read_to_string(&passwd) {
            Ok(p)
                if p.lines()
                    .any(|l| l.starts_with(&format!("{SERVICE_USER}:"))) =>
            {
                Step::Keep {
                    path: passwd,
                    why: format!("the system user {SERVICE_USER} exists"),
                }
            }
            Ok(_) => {
                let mut argv: Vec<String> = [
                    "useradd",
                    "--system",
                    "--user-group",
                    "--no-create-home",
                    "--home-dir",
                    "/nonexistent",
                    "--shell",
                    "/usr/sbin/nologin",
                    "--comment",
                    "r4 control stack",
                ]
                .iter()
                .map(|s| s.to_string())
                .collect();
                if !t.is_live_system() {
                    argv.extend(["--root".to_string(), t.root.display().to_string()]);
                }
                argv.push(SERVICE_USER.to_string());
                Step::Run {
                    argv,
                    required: true,
                }
            }
            Err(_) => Step::Note(format!(
                "{} does not exist: no system user created (not a system's root)",
                passwd.display()
            )),
        };
        self.steps.push(step);
    }

    /// Has a running systemd reload the units, or notes that none runs on this root.
    fn reload(&mut self) {
        let step = if self.t.is_live_system() && systemd_running() {
            Step::Run {
                argv: vec!["systemctl".into(), "daemon-reload".into()],
                required: true,
            }
        } else {
            Step::Note(
                "systemd is not running on this root: it reads the units when it starts".into(),
            )
        };
        self.steps.push(step);
    }
}

/// The steps of `r4 install`: binaries, configuration, units, the service user, the reload.
fn plan_install(a: &InstallArgs) -> Result<Vec<Step>, String> {
    let src = source_bin_dir()?;
    let mut plan = InstallPlan {
        t: &a.target,
        bin_dir: a.target.bin_dir(),
        steps: Vec::new(),
    };
    let have = plan.binaries(&src)?;
    let env_text = plan.config(a.config_from.as_deref(), a.overwrite_config)?;
    plan.units(&have, &env_text);
    plan.service_user();
    plan.reload();
    Ok(plan.steps)
}

fn plan_uninstall(a: &UninstallArgs) -> Vec<Step> {
    let t = &a.target;
    let units = Path::new(UNIT_DIR);
    let mut steps = Vec::new();
    if t.is_live_system() && systemd_running() {
        let argv = [
            "systemctl",
            "stop",
            "r4.target",
            "r4-driver.service",
            "r4-trajgen.service",
            "r4-logger.service",
            "r4-controller@*.service",
        ];
        steps.push(Step::Run {
            argv: argv.iter().map(|s| s.to_string()).collect(),
            required: false,
        });
    }
    let wants = t.under_root(&units.join("r4.target.wants"));
    if let Ok(entries) = std::fs::read_dir(&wants) {
        let mut links: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        links.sort();
        steps.extend(links.into_iter().map(|path| Step::Remove { path }));
    }
    steps.push(Step::RemoveDirIfEmpty { path: wants });
    for &(unit, _, _) in UNITS {
        steps.push(Step::Remove {
            path: t.under_root(&units.join(unit)),
        });
    }
    steps.push(Step::Remove {
        path: t.under_root(&units.join("r4-driver.service.d/cpu.conf.example")),
    });
    steps.push(Step::RemoveDirIfEmpty {
        path: t.under_root(&units.join("r4-driver.service.d")),
    });
    steps.push(Step::Remove {
        path: t.under_root(Path::new(UDEV_RULE)),
    });
    for &(b, _) in BINARIES {
        steps.push(Step::Remove {
            path: t.under_root(&t.bin_dir().join(b)),
        });
    }
    if t.is_live_system() && systemd_running() {
        steps.push(Step::Run {
            argv: vec!["systemctl".into(), "daemon-reload".into()],
            required: false,
        });
    }
    // Only what is there: the printed list is what was removed.
    steps.retain(
        |s| !matches!(s, Step::Remove { path } if std::fs::symlink_metadata(path).is_err()),
    );
    steps.push(Step::Note(format!(
        "kept the configuration {}, the logs /var/lib/r4 and the user {SERVICE_USER}; remove them by hand if wanted (rm -r {} /var/lib/r4; userdel {SERVICE_USER})",
        t.under_root(Path::new(CONFIG_DIR)).display(),
        t.under_root(Path::new(CONFIG_DIR)).display()
    )));
    steps
}

fn execute(steps: &[Step], dry_run: bool) -> Result<(), String> {
    for s in steps {
        println!("{}", s.describe(dry_run));
        if !dry_run {
            s.apply()?;
        }
    }
    Ok(())
}

pub fn install(a: InstallArgs) -> Result<(), String> {
    a.target.check()?;
    let steps = plan_install(&a)?;
    execute(&steps, a.target.dry_run)?;
    if !a.target.dry_run {
        println!(
            "\ninstalled. Start the stack: systemctl start r4.target (at boot: systemctl enable r4.target); \
             watch it: journalctl -u r4-driver -f; operate it as {SERVICE_USER}: sudo -u {SERVICE_USER} r4 status"
        );
    }
    Ok(())
}

pub fn uninstall(a: UninstallArgs) -> Result<(), String> {
    a.target.check()?;
    let steps = plan_uninstall(&a);
    execute(&steps, a.target.dry_run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_value_takes_the_last_assignment_and_ignores_comments() {
        let text = "# R4_DEFAULT_CONTROLLER=x\nR4_DEFAULT_CONTROLLER=adaptive\nR4_NAMESPACE=r4\nR4_DEFAULT_CONTROLLER=\"feedforward\"\n";
        assert_eq!(
            env_value(text, "R4_DEFAULT_CONTROLLER").as_deref(),
            Some("feedforward")
        );
        assert_eq!(env_value(text, "R4_NAMESPACE").as_deref(), Some("r4"));
        assert_eq!(env_value(text, "MISSING"), None);
    }

    #[test]
    fn every_shipped_unit_runs_a_binary_from_the_shipped_bin_dir() {
        for &(unit, text, runs) in UNITS {
            if let Some(b) = runs {
                assert!(
                    text.contains(&format!("ExecStart={SHIPPED_BIN_DIR}{b}")),
                    "{unit} must start {SHIPPED_BIN_DIR}{b}"
                );
            }
        }
    }
}
