//! Talking to a running logger through its LoggerStatus: `r4 run --log` waits for it to have
//! subscribed before starting the driver, and for it to have received the final State before
//! stopping it; `r4 status` and `r4 monitor` show its counters.

use std::path::Path;
use std::time::{Duration, Instant};

use r4_bus::{Bus, LoggerStatus, Subscriber};

use crate::Error;

/// The role a logger's node has on the bus (`{namespace}/logger`).
pub const LOGGER_ROLE: &str = r4_bus::services::role::LOGGER;

pub struct LoggerLink {
    sub: Subscriber<LoggerStatus>,
    pub last: Option<LoggerStatus>,
}

impl LoggerLink {
    pub fn new(bus: &Bus) -> Result<LoggerLink, Error> {
        Ok(LoggerLink {
            sub: bus.subscriber::<LoggerStatus>(16)?,
            last: None,
        })
    }

    /// The arguments of `r4-logger` besides the common ones.
    pub fn logger_args(file: &Path) -> Vec<String> {
        vec!["--out".into(), file.display().to_string()]
    }

    /// Takes the newest status, if any came.
    pub fn poll(&mut self) -> Result<Option<LoggerStatus>, Error> {
        let last = &mut self.last;
        self.sub.drain(|s| *last = Some(*s))?;
        Ok(self.last)
    }

    /// Waits for a status that satisfies `done`; `None` after `timeout`.
    pub fn wait_for(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&LoggerStatus) -> bool,
    ) -> Result<Option<LoggerStatus>, Error> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.poll()?.filter(|s| done(s)) {
                return Ok(Some(s));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// The newest status of the namespace's logger, or `None` when no logger is attached; waits
/// at most `timeout` (the logger publishes about every 100 ms).
pub fn logger_status(bus: &Bus, timeout: Duration) -> Result<Option<LoggerStatus>, Error> {
    if !bus.is_alive(LOGGER_ROLE)? {
        return Ok(None);
    }
    LoggerLink::new(bus)?.wait_for(timeout, |_| true)
}

/// `r4 status --json`'s `logger`.
pub fn status_json(s: &LoggerStatus) -> serde_json::Value {
    serde_json::json!({
        "tick": s.tick,
        "started_tick": s.started_tick,
        "samples_written": s.samples_written,
        "lost_total": s.lost_total,
        "lost": {
            "state": s.lost_state,
            "reference": s.lost_reference,
            "command": s.lost_command,
            "truth": s.lost_truth,
            "driver_status": s.lost_driver_status,
        },
        "skipped_by_publishers": s.skipped,
        "bytes_written": s.bytes_written,
        "file_index": s.file_index,
        "file_name_hash": format!("{:016x}", s.file_name_hash),
        "writer_backlog": s.writer_backlog,
    })
}
