//! Child processes that `r4 run`, `r4 bench` and the tests start: one type for all of them.
//!
//! - A child dies with its parent: `PR_SET_PDEATHSIG` sends it SIGTERM when the thread that
//!   started it exits, so a `kill -9` of `r4 run` leaves no controller, generator or logger
//!   behind (each daemon finishes cleanly on SIGTERM, the logger its file).
//! - [`Child::stop`] is SIGTERM, a grace period, then SIGKILL; it reports how the child ended.
//! - Dropping a [`Child`] that still runs kills and reaps it; dropping a [`ChildGroup`] stops
//!   its children in reverse start order (the driver, started last, first).

use std::io;
use std::os::unix::process::CommandExt;
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

/// How a child ended when it was stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ended {
    /// It exited (by itself or on SIGTERM) with this status.
    Exited(ExitStatus),
    /// It ignored SIGTERM for the whole grace period and was killed.
    Killed,
}

impl Ended {
    pub fn success(&self) -> bool {
        matches!(self, Ended::Exited(s) if s.success())
    }
}

/// One child process, named for messages.
#[derive(Debug)]
pub struct Child {
    label: String,
    inner: std::process::Child,
    ended: Option<ExitStatus>,
    /// Stopped on its own (`ChildGroup::stop_first`): `stop_all` does not report it again.
    stopped_alone: bool,
    /// Its end is already told (the run's failure): [`ChildGroup::stop_all`] does not repeat it.
    told: bool,
}

impl Child {
    /// Starts `cmd` so that it receives SIGTERM when the calling thread exits.
    pub fn spawn(label: impl Into<String>, cmd: &mut Command) -> io::Result<Child> {
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: the closure runs in the forked child before exec and calls only
        // async-signal-safe functions (prctl, getppid, raise), allocating nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // The parent may have died between fork and prctl: then no signal would come.
                if libc::getppid() != parent {
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
        let inner = cmd.spawn()?;
        Ok(Child {
            label: label.into(),
            inner,
            ended: None,
            stopped_alone: false,
            told: false,
        })
    }

    pub fn label(&self) -> &str {
        &self.label
    }

    pub fn pid(&self) -> i32 {
        self.inner.id() as i32
    }

    /// The child's standard output, when it was started with `Stdio::piped()` (once).
    pub fn take_stdout(&mut self) -> Option<std::process::ChildStdout> {
        self.inner.stdout.take()
    }

    /// The child's standard error, when it was started with `Stdio::piped()` (once).
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.inner.stderr.take()
    }

    /// Sends `signal` unless the child has been reaped (its pid may then be another's).
    pub fn signal(&self, signal: libc::c_int) {
        if self.ended.is_none() {
            // SAFETY: kill(2) on our own child's pid, which cannot be reused before we reap it.
            unsafe { libc::kill(self.pid(), signal) };
        }
    }

    /// The exit status if the child has ended (reaping it), `None` while it runs.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        if self.ended.is_none() {
            self.ended = self.inner.try_wait().ok().flatten();
        }
        self.ended
    }

    pub fn is_running(&mut self) -> bool {
        self.try_wait().is_none()
    }

    /// Waits up to `timeout` for the child to end by itself.
    pub fn wait_for(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_wait() {
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGTERM, up to `grace` to exit, then SIGKILL.
    pub fn stop(&mut self, grace: Duration) -> Ended {
        if let Some(s) = self.try_wait() {
            return Ended::Exited(s);
        }
        self.signal(libc::SIGTERM);
        match self.wait_for(grace) {
            Some(s) => Ended::Exited(s),
            None => {
                self.kill();
                Ended::Killed
            }
        }
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        if self.ended.is_none() {
            let _ = self.inner.kill();
            self.ended = self.inner.wait().ok();
        }
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Children started together and stopped together.
#[derive(Debug)]
pub struct ChildGroup {
    children: Vec<Child>,
    grace: Duration,
}

impl ChildGroup {
    /// `grace`: how long each child has to exit on SIGTERM before it is killed.
    pub fn new(grace: Duration) -> ChildGroup {
        ChildGroup {
            children: Vec::new(),
            grace,
        }
    }

    /// Starts `cmd` as a member of the group.
    pub fn spawn(&mut self, label: impl Into<String>, cmd: &mut Command) -> io::Result<&mut Child> {
        self.children.push(Child::spawn(label, cmd)?);
        Ok(self.children.last_mut().expect("just pushed"))
    }

    pub fn children(&mut self) -> &mut [Child] {
        &mut self.children
    }

    /// The first child (in start order) that has ended, with its status.
    pub fn first_ended(&mut self) -> Option<(String, ExitStatus)> {
        self.children
            .iter_mut()
            .find_map(|c| c.try_wait().map(|s| (c.label.clone(), s)))
    }

    /// The end of the child labelled `label` has been told (as the run's failure, say):
    /// [`ChildGroup::stop_all`] leaves it out of its sentences, so it is said once.
    pub fn told(&mut self, label: &str) {
        if let Some(c) = self.children.iter_mut().find(|c| c.label == label) {
            c.told = true;
        }
    }

    /// Stops the child labelled `label` alone (SIGTERM, the grace period, SIGKILL), before the
    /// others: one that still needs them to finish (a driver bringing its drives down over a
    /// bus that an emulator serves). A sentence if it did not exit 0; nothing if no such child.
    pub fn stop_first(&mut self, label: &str) -> Option<String> {
        let c = self.children.iter_mut().find(|c| c.label == label)?;
        c.stopped_alone = true;
        match c.stop(self.grace) {
            Ended::Exited(s) if s.success() => None,
            Ended::Exited(s) => Some(format!("{label} exited with {s}")),
            Ended::Killed => Some(format!("{label} did not stop on SIGTERM and was killed")),
        }
    }

    /// SIGTERM to every child at once, then each gets the rest of the grace period before
    /// SIGKILL. Returns a sentence per child that did not exit 0.
    pub fn stop_all(&mut self) -> Vec<String> {
        for c in self.children.iter() {
            if c.ended.is_none() {
                c.signal(libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + self.grace;
        let mut failures = Vec::new();
        for c in self.children.iter_mut().rev().filter(|c| !c.stopped_alone) {
            let left = deadline.saturating_duration_since(Instant::now());
            match c.wait_for(left) {
                Some(s) if s.success() || c.told => {}
                Some(s) => failures.push(format!("{} exited with {s}", c.label)),
                None => {
                    c.kill();
                    failures.push(format!(
                        "{} did not stop on SIGTERM and was killed",
                        c.label
                    ));
                }
            }
        }
        failures.reverse();
        failures
    }
}

impl Drop for ChildGroup {
    fn drop(&mut self) {
        if self.children.iter().any(|c| c.ended.is_none()) {
            self.stop_all();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_ends_a_child_that_exits_on_sigterm() {
        let mut c = Child::spawn("sleep", Command::new("sleep").arg("30")).unwrap();
        assert!(c.is_running());
        let ended = c.stop(Duration::from_secs(5));
        // sleep dies of the signal: not a success, but not killed either
        assert!(matches!(ended, Ended::Exited(_)), "{ended:?}");
        assert!(!c.is_running());
    }

    #[test]
    fn stop_kills_a_child_that_ignores_sigterm_after_the_grace_period() {
        let mut cmd = Command::new("sh");
        cmd.args(["-c", "trap '' TERM; echo ready; sleep 30"])
            .stdout(std::process::Stdio::piped());
        let mut c = Child::spawn("stubborn", &mut cmd).unwrap();
        // wait until the trap is set
        let mut out = c.inner.stdout.take().unwrap();
        let mut buf = [0u8; 6];
        std::io::Read::read_exact(&mut out, &mut buf).unwrap();
        assert_eq!(c.stop(Duration::from_millis(200)), Ended::Killed);
    }

    #[test]
    fn a_child_dies_with_the_thread_that_started_it() {
        let pid = std::thread::spawn(|| {
            let c = Child::spawn("sleep", Command::new("sleep").arg("30")).unwrap();
            let pid = c.pid();
            std::mem::forget(c); // no Drop: only the parent's death may end it
            pid
        })
        .join()
        .unwrap();
        let mut status = 0;
        // SAFETY: waitpid on our own child.
        let reaped = unsafe { libc::waitpid(pid, &mut status, 0) };
        assert_eq!(reaped, pid);
        assert!(libc::WIFSIGNALED(status) && libc::WTERMSIG(status) == libc::SIGTERM);
    }

    #[test]
    fn a_group_stops_everyone_and_names_the_failures() {
        let mut g = ChildGroup::new(Duration::from_secs(5));
        g.spawn(
            "ok",
            Command::new("sh").args(["-c", "trap 'exit 0' TERM; sleep 30 & wait"]),
        )
        .unwrap();
        g.spawn("bad", Command::new("sh").args(["-c", "exit 3"]))
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(g.first_ended().map(|e| e.0), Some("bad".to_string()));
        let failures = g.stop_all();
        assert_eq!(failures.len(), 1, "{failures:?}");
        assert!(failures[0].starts_with("bad exited with"), "{failures:?}");
    }
}
