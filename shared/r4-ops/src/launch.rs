//! Starting a stack as children of a tool: each daemon a member of a [`ChildGroup`] (it dies
//! with the tool, and the group stops it), the logger first and subscribed before State(0), the
//! controllers and the generator, then the driver (in real time once the others are on the
//! bus); and stopping it, the driver first where it must take drives down.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use r4_bus::Bus;
use r4_child::ChildGroup;

use crate::Error;
use crate::logger::LoggerLink;

/// How long the logger and the nodes may take to come up.
pub const UP_TIMEOUT: Duration = Duration::from_secs(30);

/// The folder of the running executable: the stack's binaries are built and installed beside
/// the tools that start them.
pub fn bin_dir() -> Result<PathBuf, Error> {
    let exe = std::env::current_exe().map_err(Error::io("cannot find the running binary"))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| Error::Refused("the running binary has no folder".into()))
}

/// A daemon's command: `program ARGS`, no standard input or output, and `RUST_LOG=warn` unless
/// the environment says otherwise (the children's progress logs would drown what the tool
/// prints; warnings and errors still show).
pub fn daemon_command(program: &Path, args: &[impl AsRef<std::ffi::OsStr>]) -> Command {
    let mut cmd = Command::new(program);
    cmd.args(args).stdin(Stdio::null()).stdout(Stdio::null());
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn");
    }
    cmd
}

/// Starts `dir/bin ARGS` as a member of `group`, labelled `label`.
pub fn spawn(
    group: &mut ChildGroup,
    dir: &Path,
    bin: &str,
    label: String,
    args: &[String],
) -> Result<(), Error> {
    let path = dir.join(bin);
    let mut cmd = daemon_command(&path, args);
    group
        .spawn(label.clone(), &mut cmd)
        .map_err(Error::io(format!(
            "cannot start {label} ({})",
            path.display()
        )))?;
    Ok(())
}

/// What to start, each daemon with its own arguments (after `common`).
#[derive(Clone, Debug, Default)]
pub struct StackPlan {
    /// Every daemon's: `--namespace NS --scenario S [--config-dir DIR]`.
    pub common: Vec<String>,
    /// The logger's (its `--out`), when the run is logged.
    pub logger: Option<Vec<String>>,
    /// (instance name, its controller's arguments), in order.
    pub controllers: Vec<(String, Vec<String>)>,
    pub trajgen: Vec<String>,
    pub driver: Vec<String>,
    /// Wait for the controllers and the generator on the bus before starting the driver (real
    /// time: the clock does not wait for them).
    pub wait_for_nodes: bool,
}

impl StackPlan {
    /// `--namespace NS --scenario S [--config-dir DIR]`.
    pub fn common_args(namespace: &str, scenario: &str, config_dir: Option<&Path>) -> Vec<String> {
        let mut common = vec![
            "--namespace".to_string(),
            namespace.to_string(),
            "--scenario".into(),
            scenario.to_string(),
        ];
        if let Some(d) = config_dir {
            common.push("--config-dir".into());
            common.push(d.display().to_string());
        }
        common
    }

    fn with_common(&self, own: &[String]) -> Vec<String> {
        let mut args = self.common.clone();
        args.extend_from_slice(own);
        args
    }
}

/// Starts the stack of `plan` from the binaries in `dir` as members of `daemons`: the logger
/// (if planned, and once `link` hears it), the controllers, the generator, then the driver.
pub fn start_stack(
    plan: &StackPlan,
    dir: &Path,
    bus: &Bus,
    daemons: &mut ChildGroup,
    link: Option<&mut LoggerLink>,
) -> Result<(), Error> {
    if let (Some(own), Some(l)) = (&plan.logger, link) {
        spawn(
            daemons,
            dir,
            "r4-logger",
            "r4-logger".into(),
            &plan.with_common(own),
        )?;
        if l.wait_for(UP_TIMEOUT, |_| true)?.is_none() {
            return Err(Error::Refused(format!(
                "the logger did not come up within {} s",
                UP_TIMEOUT.as_secs()
            )));
        }
    }
    for (n, own) in &plan.controllers {
        let label = format!("r4-controller ({n})");
        spawn(daemons, dir, "r4-controller", label, &plan.with_common(own))?;
    }
    let trajgen = plan.with_common(&plan.trajgen);
    spawn(daemons, dir, "r4-trajgen", "r4-trajgen".into(), &trajgen)?;
    if plan.wait_for_nodes {
        let names: Vec<String> = plan.controllers.iter().map(|(n, _)| n.clone()).collect();
        wait_for_nodes(bus, &names, UP_TIMEOUT)?;
    }
    let driver = plan.with_common(&plan.driver);
    spawn(daemons, dir, "r4-driver", "r4-driver".into(), &driver)
}

/// Waits until the controllers `names` and the trajectory generator are nodes of the bus.
pub fn wait_for_nodes(bus: &Bus, names: &[String], timeout: Duration) -> Result<(), Error> {
    let t0 = Instant::now();
    loop {
        let ready = names.iter().all(|n| {
            bus.is_alive(&r4_bus::services::role::controller(n))
                .unwrap_or(false)
        }) && bus
            .is_alive(r4_bus::services::role::TRAJGEN)
            .unwrap_or(false);
        if ready {
            // Nodes exist before their ports: leave them a moment to subscribe.
            std::thread::sleep(Duration::from_millis(200));
            return Ok(());
        }
        if t0.elapsed() > timeout {
            return Err(Error::Refused(
                "the controllers and the trajectory generator did not come up in time".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Stops the stack. On an emulated segment the driver takes its drives down over the bus, so
/// it stops first. The run's own `failure` comes first in the error, the children's after it.
pub fn stop_children(
    daemons: &mut ChildGroup,
    emulated: bool,
    failure: Option<String>,
) -> Result<(), Error> {
    // (a driver that ended early is the failure already)
    let driver_ended = daemons.first_ended().is_some_and(|(l, _)| l == "r4-driver");
    let mut failures: Vec<String> = match emulated {
        true => daemons
            .stop_first("r4-driver")
            .filter(|_| !driver_ended)
            .into_iter()
            .collect(),
        false => Vec::new(),
    };
    failures.extend(daemons.stop_all());
    if let Some(f) = failure {
        let others = if failures.is_empty() {
            String::new()
        } else {
            format!("; also: {}", failures.join("; "))
        };
        return Err(Error::Refused(format!("{f}{others}")));
    }
    if !failures.is_empty() {
        return Err(Error::Refused(failures.join("; ")));
    }
    Ok(())
}

/// Peak resident memory and CPU time of a child, as last read from /proc.
#[derive(Clone, Debug, PartialEq)]
pub struct Usage {
    pub label: String,
    pub peak_rss_kb: Option<u64>,
    pub cpu_s: Option<f64>,
}

impl Usage {
    /// `r4 run --json`'s `processes` entry, the CPU share over `wall_s`.
    pub fn json(&self, wall_s: f64) -> serde_json::Value {
        serde_json::json!({
            "name": self.label,
            "peak_rss_kb": self.peak_rss_kb,
            "cpu_s": self.cpu_s,
            "cpu_share": self.cpu_s.map(|c| c / wall_s.max(1e-9)),
        })
    }
}

/// VmHWM of /proc/PID/status, kB.
fn peak_rss_kb(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// utime + stime of /proc/PID/stat (fields 14 and 15, after the parenthesised name), s.
fn cpu_s(stat: &str, clock_ticks_per_s: f64) -> Option<f64> {
    let (_, rest) = stat.rsplit_once(')')?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / clock_ticks_per_s)
}

/// Reads each child's use into `usage`; a child gone already keeps its last reading.
pub fn sample_usage(daemons: &mut ChildGroup, usage: &mut Vec<Usage>) {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    for d in daemons.children().iter() {
        let pid = d.pid();
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let Some(peak_rss_kb) = peak_rss_kb(&status) else {
            continue; // gone already: keep the last reading
        };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let cpu_s = cpu_s(&stat, hz);
        match usage.iter_mut().find(|u| u.label == d.label()) {
            Some(u) => {
                u.peak_rss_kb = Some(peak_rss_kb);
                u.cpu_s = cpu_s;
            }
            None => usage.push(Usage {
                label: d.label().to_string(),
                peak_rss_kb: Some(peak_rss_kb),
                cpu_s,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The figures of /proc as the kernel writes them, a name with spaces and parentheses in
    /// the stat line included.
    #[test]
    fn proc_figures_are_parsed_from_status_and_stat() {
        let status = "Name:\tr4-driver\nVmPeak:\t  99999 kB\nVmHWM:\t   12345 kB\nVmRSS:\t 1 kB\n";
        assert_eq!(peak_rss_kb(status), Some(12345));
        assert_eq!(peak_rss_kb("Name:\tgone\n"), None);
        let stat = "4242 (r4 (x) y) S 1 4242 4242 0 -1 4194560 100 0 0 0 250 50 0 0 20 0 1 0";
        assert_eq!(cpu_s(stat, 100.0), Some(3.0));
        assert_eq!(cpu_s("4242 (short) S 1", 100.0), None);
    }

    /// Each daemon gets the common arguments before its own.
    #[test]
    fn each_daemon_gets_the_common_arguments_before_its_own() {
        let plan = StackPlan {
            common: StackPlan::common_args("ns", "sc", Some(Path::new("/etc/r4"))),
            ..Default::default()
        };
        assert_eq!(
            plan.with_common(&["--name".into(), "adaptive".into()]),
            [
                "--namespace",
                "ns",
                "--scenario",
                "sc",
                "--config-dir",
                "/etc/r4",
                "--name",
                "adaptive"
            ]
        );
        assert_eq!(StackPlan::common_args("ns", "sc", None).len(), 4);
    }

    /// The run's failure comes first, the children's after; no failure and no child's is Ok.
    #[test]
    fn stopping_says_the_runs_failure_first() {
        let mut none = ChildGroup::new(Duration::from_secs(1));
        assert!(stop_children(&mut none, false, None).is_ok());
        let e = stop_children(&mut none, true, Some("interrupted".into())).unwrap_err();
        assert_eq!(e.to_string(), "interrupted");
    }
}
