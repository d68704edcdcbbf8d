//! `r4-logger --remote CELL`: recording a cell from another machine, through its r4-bridge
//! over Zenoh. The samples are the ones a local logger reads (the bridge forwards the tick
//! log, the references, the driver's status and the gain events in their bus layouts), and
//! they go through the same reordering and writer, so the file is the one a local logger
//! would have written of the same run: same messages, same log times (tick × the cell's Δt),
//! same topic names (the cell's namespace). What differs is the link: the logger says when
//! it drops and comes back, and every tick it did not receive is counted as lost, by range.

use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use r4_bus::{DriverStatus, ParamEvent, Reference, TickLog};
use r4_daemon::stop_requested;
use r4_remote::{Cell, Keys, Link, LinkState, Stream, ZenohArgs};
use tracing::{info, warn};
use zenoh::Wait;

use crate::Subs;

/// Undrained messages a remote stream holds (the logger drains every 2 ms): the tick log's
/// 1024 are 16 384 ticks, as the local queue; references come about 20 to a message.
const TICK_LOG_MESSAGES: usize = 1024;
const REFERENCE_MESSAGES: usize = 4096;
const STATUS_MESSAGES: usize = 256;

/// A remote cell being recorded.
pub struct RemoteCell {
    pub session: zenoh::Session,
    pub keys: Keys,
    pub link: Link,
    /// From the bridge: the cell's namespace, Δt and scenario.
    pub namespace: String,
    pub dt_ns: u64,
    pub scenario: String,
}

/// Tick ranges that never arrived, for the log and the file's metadata.
#[derive(Default)]
pub struct Gaps {
    pub ranges: Vec<(u64, u64)>,
}

impl Gaps {
    /// At most this many ranges are kept (their count and sum are always exact).
    const KEEP: usize = 1000;

    pub fn see(&mut self, cell: &Cell, last: u64, tick: u64) {
        if tick <= last + 1 {
            return;
        }
        let (a, b) = (last + 1, tick - 1);
        warn!(cell = %cell, "gap in the remote tick log: ticks {a} to {b} ({} ticks) lost", b - a + 1);
        if self.ranges.len() < Self::KEEP {
            self.ranges.push((a, b));
        }
    }

    pub fn meta(&self) -> String {
        let r: Vec<String> = self
            .ranges
            .iter()
            .map(|(a, b)| format!("{a}-{b}"))
            .collect();
        r.join(",")
    }
}

impl RemoteCell {
    /// Opens the session, waits for the bridge (until stopped) and asks it what the cell is.
    pub fn open(cell: &Cell, z: &ZenohArgs) -> anyhow::Result<RemoteCell> {
        let session = r4_remote::session::open_client(z)?;
        let keys = Keys::new(cell);
        let mut link = Link::new(&session, &keys)?;
        let mut waited = 0;
        while !link.wait_connected(Duration::from_secs(5)) {
            if stop_requested() {
                bail!("stopped while waiting for cell {cell}'s bridge");
            }
            waited += 5;
            info!(cell = %cell, "waiting for the cell's r4-bridge ({waited} s so far)");
        }
        // The bridge declares its token last, but a bridge restarting at this moment may not
        // answer yet: ask again until it does (or the logger is stopped).
        let schema = loop {
            match ask_schema(&session, &keys) {
                Ok(s) => break s,
                Err(e) if stop_requested() => return Err(e),
                Err(e) => {
                    warn!(cell = %cell, "asking the cell what it is: {e:#}; again in 1 s");
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        };
        let r = &schema["remote"];
        let field = |k: &str| {
            r.get(k)
                .cloned()
                .ok_or_else(|| anyhow!("cell {cell}'s bridge does not say its {k}"))
        };
        let namespace = field("namespace")?.as_str().unwrap_or_default().to_string();
        let dt_ns = field("dt_ns")?.as_u64().unwrap_or(0);
        let scenario = field("scenario")?.as_str().unwrap_or_default().to_string();
        if dt_ns == 0 || namespace.is_empty() {
            bail!("cell {cell}'s bridge gives no usable namespace or Δt: {r}");
        }
        Ok(RemoteCell {
            session,
            keys,
            link,
            namespace,
            dt_ns,
            scenario,
        })
    }

    pub fn subscribe(&self) -> anyhow::Result<Subs> {
        let (s, k) = (&self.session, &self.keys);
        Ok(Subs {
            log: Stream::<TickLog>::remote(s, k, TICK_LOG_MESSAGES)?,
            reference: Stream::<Reference>::remote(s, k, REFERENCE_MESSAGES)?,
            status: Stream::<DriverStatus>::remote(s, k, STATUS_MESSAGES)?,
            events: Stream::<ParamEvent>::remote(s, k, STATUS_MESSAGES)?,
        })
    }

    /// Logs a change of the link; `true` when it just dropped.
    pub fn watch_link(&mut self, tick: Option<u64>) -> bool {
        let Some(c) = self.link.poll() else {
            return false;
        };
        let cell = self.keys.cell();
        match c.to {
            LinkState::Disconnected => {
                warn!(cell = %cell, last_tick = ?tick, "link to the cell lost (after {:.1} s connected)", c.after_s);
                true
            }
            LinkState::Connected => {
                info!(cell = %cell, "link to the cell back after {:.1} s", c.after_s);
                false
            }
            LinkState::Waiting => false,
        }
    }
}

fn ask_schema(session: &zenoh::Session, keys: &Keys) -> anyhow::Result<serde_json::Value> {
    let key = keys.schema();
    let replies = session
        .get(&key)
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(|e| anyhow!("asking {key}: {e}"))?;
    let reply = replies
        .recv()
        .map_err(|_| anyhow!("no answer at {key} within 5 s"))?;
    let sample = reply.result().map_err(|e| {
        anyhow!(
            "{key}: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        )
    })?;
    serde_json::from_slice(&sample.payload().to_bytes())
        .with_context(|| format!("{key} is not JSON"))
}
