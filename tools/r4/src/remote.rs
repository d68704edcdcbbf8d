//! The r4 tool on a remote cell (`--remote CELL`): the same commands over Zenoh, through the
//! cell's r4-bridge. Watching needs nothing but a route to it; operating needs the bridge's
//! allow-list (its Zenoh access control) to name this client.

use std::time::{Duration, Instant};

use anyhow::bail;
use r4_bus::{ControlResponse, DriverStatus, LoggerStatus, Request};
use r4_remote::control::RemoteControl;
use r4_remote::{Cell, Keys, Link, RemoteArgs, Stream, ZenohArgs};
use zenoh::Wait;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::sample::Sample;

/// How long a tool waits for a cell's bridge to be reachable.
pub const REACH_TIMEOUT: Duration = Duration::from_secs(5);

/// A session with one cell.
pub struct Remote {
    pub session: zenoh::Session,
    pub keys: Keys,
    pub link: Link,
    how: String,
    zenoh: ZenohArgs,
}

impl Remote {
    pub fn open(cell: &Cell, z: &ZenohArgs) -> anyhow::Result<Remote> {
        let session = r4_remote::session::open_client(z)?;
        let keys = Keys::new(cell);
        let link = Link::new(&session, &keys)?;
        let how = if z.connect.is_empty() {
            "Zenoh discovery".to_string()
        } else {
            z.connect.join(", ")
        };
        Ok(Remote {
            session,
            keys,
            link,
            how,
            zenoh: z.clone(),
        })
    }

    /// A new session with the same cell, the same way (a new Zenoh id).
    pub fn reopen(&self) -> anyhow::Result<Remote> {
        Remote::open(self.keys.cell(), &self.zenoh)
    }

    /// Opens the session of `--remote`, if given.
    pub fn of(a: &RemoteArgs) -> anyhow::Result<Option<Remote>> {
        a.remote
            .as_ref()
            .map(|c| Remote::open(c, &a.zenoh))
            .transpose()
    }

    /// Waits for the bridge; a clear error if it cannot be reached.
    pub fn reach(&mut self, timeout: Duration) -> anyhow::Result<()> {
        if !self.link.wait_connected(timeout) {
            bail!(
                "cell {}: no r4-bridge reachable through {} within {} s",
                self.keys.cell(),
                self.how,
                timeout.as_secs_f64()
            );
        }
        Ok(())
    }

    pub fn control(&self) -> RemoteControl<'_> {
        RemoteControl::new(&self.session, &self.keys)
    }

    /// The bridge's status JSON, once a second.
    pub fn bridge_status(&self) -> anyhow::Result<BridgeStatus> {
        let sub = self
            .session
            .declare_subscriber(self.keys.bridge())
            .with(RingChannel::new(4))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", self.keys.bridge()))?;
        Ok(BridgeStatus {
            sub,
            last: None,
            at: None,
        })
    }
}

/// The newest status the bridge published.
pub struct BridgeStatus {
    sub: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    pub last: Option<serde_json::Value>,
    /// When the newest one arrived.
    pub at: Option<Instant>,
}

impl BridgeStatus {
    pub fn poll(&mut self) -> Option<&serde_json::Value> {
        while let Ok(Some(s)) = self.sub.try_recv() {
            if let Ok(v) = serde_json::from_slice(&s.payload().to_bytes()) {
                self.last = Some(v);
                self.at = Some(Instant::now());
            }
        }
        self.last.as_ref()
    }
}

/// What `r4 status` shows, gathered from a cell's bridge: the newest DriverStatus, whether the
/// generator runs (the bridge says), the logger's status if one is attached there.
pub fn status(
    r: &mut Remote,
) -> anyhow::Result<(DriverStatus, bool, Option<LoggerStatus>, serde_json::Value)> {
    r.reach(REACH_TIMEOUT)?;
    let mut driver = Stream::<DriverStatus>::remote(&r.session, &r.keys, 16)?;
    let mut logger = Stream::<LoggerStatus>::remote(&r.session, &r.keys, 16)?;
    let mut bridge = r.bridge_status()?;
    let (mut st, mut lg) = (None, None);
    // The driver's status comes 100 times a second, the bridge's once, the logger's ten times.
    let deadline = Instant::now() + Duration::from_millis(2500);
    while Instant::now() < deadline {
        driver.drain(|s| st = Some(*s))?;
        logger.drain(|s| lg = Some(*s))?;
        if st.is_some() && bridge.poll().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let Some(st) = st else {
        bail!(
            "cell {}: its bridge is up but no driver status came in 2.5 s (is the driver running there?)",
            r.keys.cell()
        );
    };
    let b = bridge.poll().cloned().unwrap_or(serde_json::Value::Null);
    let trajgen = b["trajgen"].as_bool().unwrap_or(false);
    let logger_on = b["logger"].as_bool().unwrap_or(lg.is_some());
    Ok((st, trajgen, lg.filter(|_| logger_on), b))
}

/// A cell's driver, answering through its bridge what its control service answers locally.
pub struct RemoteDriver<'a>(pub RemoteControl<'a>);

impl r4_ops::swap::Ask for RemoteDriver<'_> {
    fn ask(&mut self, req: Request) -> Result<ControlResponse, r4_ops::Error> {
        self.0
            .request(req, r4_ops::swap::ANSWER_TIMEOUT)
            .map_err(|e| r4_ops::Error::Answer(Box::new(e)))
    }
}
