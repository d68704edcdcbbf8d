//! SIGTERM/SIGINT → a stop flag the control loop polls once per tick.
//!
//! The handler only stores into static atomics: lock-free atomic stores are async-signal-safe,
//! and it touches no allocator, lock or I/O. `SA_RESTART` keeps ordinary blocking calls elsewhere
//! in the process from failing with EINTR; the pacer's `clock_nanosleep` is never restarted by
//! the kernel and retries by itself.
//!
//! Plain `sigaction` rather than `signal-hook`: two signals and one flag do not justify a
//! dependency, and the handler stays auditable in ten lines.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(signal: libc::c_int) {
    LAST_SIGNAL.store(signal, Ordering::Relaxed);
    STOP.store(true, Ordering::Release);
}

/// `sigaction` refused the stop handler.
#[derive(Debug, thiserror::Error)]
#[error("Installing the {signal} handler failed: {source}.")]
pub struct SignalError {
    /// "SIGTERM" or "SIGINT".
    pub signal: &'static str,
    pub source: std::io::Error,
}

/// Installs the handler for SIGTERM and SIGINT (process-wide, as signal dispositions are).
/// Calling it again is harmless.
pub fn install() -> Result<(), SignalError> {
    for (signal, name) in [(libc::SIGTERM, "SIGTERM"), (libc::SIGINT, "SIGINT")] {
        // SAFETY: a zeroed sigaction is a valid "no flags, empty mask" value; we then set the
        // handler to an `extern "C" fn(c_int)` that only performs atomic stores.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(SignalError {
                signal: name,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// True once SIGTERM or SIGINT arrived (or [`request_stop`] was called). Lock-free.
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Acquire)
}

/// Sets the stop flag from code, as a signal would (e.g. a fatal condition, or a test).
pub fn request_stop() {
    STOP.store(true, Ordering::Release);
}

/// The number of the last stop signal received, if any (0 when stopped by [`request_stop`]).
pub fn last_signal() -> Option<i32> {
    match LAST_SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        s => Some(s),
    }
}
