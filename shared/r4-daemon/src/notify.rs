//! systemd's notification protocol (sd_notify): READY=1 once a daemon's services exist,
//! STOPPING=1 when it shuts down, STATUS= for `systemctl status`, and the watchdog.
//!
//! Every message opens a Unix datagram socket (the `sd-notify` crate), so nothing here is
//! called from the control thread. The driver's loop only calls [`ready_from_loop`], which
//! flips an atomic and unparks the notify thread that [`spawn_watchdog`] started: no socket,
//! no allocation, no lock on the 10 kHz path.
//!
//! Without systemd (no `NOTIFY_SOCKET`) every function is a no-op and no thread is started,
//! so the daemons behave the same from a shell, a test, or `r4 run`.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::Thread;
use std::time::{Duration, Instant};

use r4_rt::{Heartbeat, HeartbeatWatcher};
use sd_notify::NotifyState;
use tracing::{info, warn};

/// Set by [`ready_from_loop`], consumed by the notify thread.
static READY_REQUESTED: AtomicBool = AtomicBool::new(false);
/// The notify thread, for [`ready_from_loop`] to wake it at once.
static NOTIFY_THREAD: OnceLock<Thread> = OnceLock::new();
/// Only the first failure to reach systemd is logged: the next ones say nothing new.
static SEND_FAILED: AtomicBool = AtomicBool::new(false);

/// True when a service manager listens (`NOTIFY_SOCKET` is set).
pub fn enabled() -> bool {
    std::env::var_os("NOTIFY_SOCKET").is_some()
}

fn send(states: &[NotifyState]) {
    if let Err(e) = sd_notify::notify(states)
        && !SEND_FAILED.swap(true, Ordering::Relaxed)
    {
        // The daemon works without its service manager hearing from it; systemd will act on
        // the missing message (start timeout, watchdog) and say so in its own log.
        warn!("could not notify systemd ({e}); going on");
    }
}

/// READY=1: this daemon's services exist and it does its job. Sends from the calling thread:
/// call it from setup code, never from the control loop (see [`ready_from_loop`]).
pub fn ready() {
    send(&[NotifyState::Ready]);
}

/// STOPPING=1: the daemon is shutting down (its loop ended on SIGTERM or a failure).
pub fn stopping() {
    send(&[NotifyState::Stopping]);
}

/// STATUS=...: one line shown by `systemctl status`.
pub fn status(line: &str) {
    send(&[NotifyState::Status(line)]);
}

/// Asks the notify thread to send READY=1. For the control loop: lock-free, allocation-free,
/// no system call except waking the notify thread (a futex wake). A no-op when no notify
/// thread runs (no systemd).
pub fn ready_from_loop() {
    if let Some(t) = NOTIFY_THREAD.get() {
        READY_REQUESTED.store(true, Ordering::Release);
        t.unpark();
    }
}

/// Why the systemd notify thread did not start.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    #[error("The systemd notify thread was started twice.")]
    StartedTwice,
    #[error("Starting the systemd notify thread failed: {0}.")]
    Spawn(#[source] std::io::Error),
}

/// Starts the notify thread (normal priority) when systemd listens, and returns whether it did.
///
/// It sends READY=1 as soon as the loop calls [`ready_from_loop`], and, when the unit sets
/// `WatchdogSec=`, wakes every third of it and sends WATCHDOG=1 only if `heartbeat` advanced
/// since its last look. A loop that hangs (blocked in a wait, spinning elsewhere, deadlocked)
/// therefore starves the watchdog even though this thread is alive, and systemd kills and
/// restarts the service.
pub fn spawn_watchdog(heartbeat: &'static Heartbeat) -> Result<bool, NotifyError> {
    if !enabled() {
        return Ok(false);
    }
    let period = sd_notify::watchdog_enabled().map(|w| (w / 3).max(Duration::from_millis(1)));
    if NOTIFY_THREAD.get().is_some() {
        return Err(NotifyError::StartedTwice);
    }
    let handle = std::thread::Builder::new()
        .name("sd-notify".into())
        .spawn(move || notify_thread(heartbeat, period))
        .map_err(NotifyError::Spawn)?;
    // Registered before the control loop starts, so its `ready_from_loop` always finds the
    // thread; an unpark that comes before the thread parks is kept (park returns at once).
    let _ = NOTIFY_THREAD.set(handle.thread().clone());
    match period {
        Some(p) => info!("systemd watchdog fed every {p:?} while the control loop advances"),
        None => info!("systemd notify socket present, no watchdog requested"),
    }
    Ok(true)
}

fn notify_thread(heartbeat: &'static Heartbeat, period: Option<Duration>) {
    let mut watcher = HeartbeatWatcher::new(heartbeat);
    let mut ready_sent = false;
    let mut next_check = period.map(|p| Instant::now() + p);
    loop {
        match next_check {
            Some(at) => std::thread::park_timeout(at.saturating_duration_since(Instant::now())),
            None => std::thread::park(),
        }
        if !ready_sent && READY_REQUESTED.load(Ordering::Acquire) {
            send(&[NotifyState::Ready]);
            ready_sent = true;
        }
        if let (Some(at), Some(p)) = (next_check, period)
            && Instant::now() >= at
        {
            // Before READY the start timeout (TimeoutStartSec=) is in charge, not the watchdog.
            if ready_sent && watcher.advanced(heartbeat) {
                send(&[NotifyState::Watchdog]);
            }
            next_check = Some(Instant::now() + p);
        }
        if period.is_none() && ready_sent {
            // Nothing left to do for this thread.
            return;
        }
    }
}

/// True when this process is a restart of its service: systemd restarted it (Restart=, or
/// `systemctl restart`) without stopping it in between. Detected by a marker that the first run
/// leaves in `$RUNTIME_DIRECTORY` (kept across restarts with `RuntimeDirectoryPreserve=restart`,
/// removed when the service stops). Call it once, at start. False without a runtime directory
/// (not under systemd), and when the marker cannot be written (then every start is a first).
pub fn service_restarted() -> bool {
    let Some(dirs) = std::env::var_os("RUNTIME_DIRECTORY") else {
        return false;
    };
    let Some(dir) = std::env::split_paths(&dirs).next() else {
        return false;
    };
    let marker = dir.join("started");
    if marker.exists() {
        return true;
    }
    if let Err(e) = std::fs::write(&marker, format!("{}\n", std::process::id())) {
        warn!(
            "cannot write {} ({e}): a restart will look like a first start",
            marker.display()
        );
    }
    false
}
