//! One reading path for local and remote samples. [`Stream`] is either an iceoryx2
//! subscriber of the local stack or a Zenoh subscriber of a cell's bridge; the logger and the
//! monitor drain it the same way. [`Link`] says whether a cell's bridge is reachable.

use std::time::Instant;

use r4_bus::{DriverStatus, LoggerStatus, ParamEvent, Reference, Subscriber, TickLog, Topic};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::sample::{Sample, SampleKind};

use crate::wire::{self, WireError};
use crate::{Keys, RemoteError};

/// A sample type a bridge publishes: its key and how its messages decode.
pub trait Remote: Topic {
    /// The key under a cell.
    fn key(keys: &Keys) -> String;
    /// The Zenoh encoding's schema.
    fn schema() -> String;
    /// Calls `f` with every sample of one message; how many.
    fn decode(bytes: &[u8], f: &mut dyn FnMut(&Self)) -> Result<usize, WireError>;
}

macro_rules! remote_batch {
    ($ty:ty, $key:ident) => {
        impl Remote for $ty {
            fn key(keys: &Keys) -> String {
                keys.$key()
            }
            fn schema() -> String {
                <$ty as wire::Wire>::type_name().to_string()
            }
            fn decode(bytes: &[u8], f: &mut dyn FnMut(&Self)) -> Result<usize, WireError> {
                wire::decode_batch(bytes, |v| f(v))
            }
        }
    };
}

remote_batch!(Reference, reference);
remote_batch!(DriverStatus, driver_status);
remote_batch!(LoggerStatus, logger_status);
remote_batch!(ParamEvent, events);

impl Remote for TickLog {
    fn key(keys: &Keys) -> String {
        keys.tick_log()
    }
    fn schema() -> String {
        wire::tick_log_schema()
    }
    fn decode(bytes: &[u8], f: &mut dyn FnMut(&Self)) -> Result<usize, WireError> {
        f(&wire::unpack_tick_log(bytes)?);
        Ok(1)
    }
}

/// The Zenoh encoding of a type's messages.
pub fn encoding_of(schema: &str) -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_string())
}

/// A remote subscription: a ring of messages (the oldest go when a slow reader lets it fill:
/// the network never waits for a reader), decoded when drained.
pub struct RemoteSub<T: Remote> {
    sub: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    encoding: String,
    key: String,
    /// Messages refused (wrong schema or length), and the newest reason.
    pub rejected: u64,
    pub last_rejection: Option<WireError>,
    _t: std::marker::PhantomData<T>,
}

/// Samples of the local bus or of a remote cell.
pub enum Stream<T: Remote> {
    Local(Subscriber<T>),
    Remote(RemoteSub<T>),
}

impl<T: Remote> Stream<T> {
    /// Subscribes to `T` of a remote cell, holding up to `messages` undrained messages.
    pub fn remote(
        session: &zenoh::Session,
        keys: &Keys,
        messages: usize,
    ) -> Result<Stream<T>, RemoteError> {
        let key = T::key(keys);
        let sub = session
            .declare_subscriber(&key)
            .with(RingChannel::new(messages.max(1)))
            .wait()
            .map_err(|e| RemoteError::zenoh(format!("subscribing to {key}"), e))?;
        Ok(Stream::Remote(RemoteSub {
            sub,
            encoding: encoding_of(&T::schema()).to_string(),
            key,
            rejected: 0,
            last_rejection: None,
            _t: std::marker::PhantomData,
        }))
    }

    /// Calls `f` with every sample that arrived, oldest first; how many. A remote message that
    /// is not what its key says is counted in `rejected` and skipped.
    pub fn drain(&mut self, mut f: impl FnMut(&T)) -> Result<usize, RemoteError> {
        match self {
            Stream::Local(s) => Ok(s.drain(f)?),
            Stream::Remote(r) => {
                let mut n = 0;
                loop {
                    let sample = match r.sub.try_recv() {
                        Ok(Some(s)) => s,
                        Ok(None) => return Ok(n),
                        Err(e) => return Err(RemoteError::zenoh(format!("reading {}", r.key), e)),
                    };
                    let got = sample.encoding().to_string();
                    let decoded = if got == r.encoding {
                        T::decode(&sample.payload().to_bytes(), &mut f)
                    } else {
                        Err(WireError::Schema {
                            want: r.encoding.clone(),
                            got: Some(got),
                        })
                    };
                    match decoded {
                        Ok(k) => n += k,
                        Err(e) => {
                            r.rejected += 1;
                            r.last_rejection = Some(e);
                        }
                    }
                }
            }
        }
    }

    /// Whether a drain of `n` samples may have found its queue overflowing. A remote stream
    /// always says yes: whatever a tick gap shows was lost on the way (a dropped link, a full
    /// ring), not skipped by the driver.
    pub fn may_have_overflowed(&self, n: usize) -> bool {
        match self {
            Stream::Local(s) => n >= s.buffer_size(),
            Stream::Remote(_) => true,
        }
    }

    pub fn is_remote(&self) -> bool {
        matches!(self, Stream::Remote(_))
    }

    /// Remote messages refused so far (0 for a local stream).
    pub fn rejected(&self) -> u64 {
        match self {
            Stream::Local(_) => 0,
            Stream::Remote(r) => r.rejected,
        }
    }
}

impl<T: Remote> From<Subscriber<T>> for Stream<T> {
    fn from(s: Subscriber<T>) -> Stream<T> {
        Stream::Local(s)
    }
}

/// Whether a cell's bridge is reachable, from its liveliness token.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinkState {
    /// Never seen since the client started.
    Waiting,
    Connected,
    /// Seen, then lost.
    Disconnected,
}

/// The bridge's liveliness, as a client sees it: Zenoh drops the token of a peer whose link
/// lease expired (1 s with r4's defaults) and restores it when the link is back.
pub struct Link {
    sub: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    state: LinkState,
    since: Instant,
    /// Disconnections seen.
    pub drops: u64,
}

/// A change of [`LinkState`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkChange {
    pub to: LinkState,
    /// How long the previous state lasted, s.
    pub after_s: f64,
}

impl Link {
    pub fn new(session: &zenoh::Session, keys: &Keys) -> Result<Link, RemoteError> {
        let key = keys.alive();
        let sub = session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .wait()
            .map_err(|e| RemoteError::zenoh(format!("watching {key}"), e))?;
        Ok(Link {
            sub,
            state: LinkState::Waiting,
            since: Instant::now(),
            drops: 0,
        })
    }

    /// Takes the liveliness changes that arrived; the last one, if any.
    pub fn poll(&mut self) -> Option<LinkChange> {
        let mut change = None;
        while let Ok(Some(s)) = self.sub.try_recv() {
            let to = match s.kind() {
                SampleKind::Put => LinkState::Connected,
                SampleKind::Delete => LinkState::Disconnected,
            };
            if to == self.state {
                continue;
            }
            if to == LinkState::Disconnected {
                self.drops += 1;
            }
            change = Some(LinkChange {
                to,
                after_s: self.since.elapsed().as_secs_f64(),
            });
            self.state = to;
            self.since = Instant::now();
        }
        change
    }

    pub fn state(&self) -> LinkState {
        self.state
    }

    /// Seconds in the current state.
    pub fn for_s(&self) -> f64 {
        self.since.elapsed().as_secs_f64()
    }

    /// Waits up to `timeout` for the bridge to be reachable.
    pub fn wait_connected(&mut self, timeout: std::time::Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            self.poll();
            if self.state == LinkState::Connected {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
}
