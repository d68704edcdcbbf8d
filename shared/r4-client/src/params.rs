//! A controller's live parameters on the bus: `{ns}/params/{name}` answered, every change
//! published on `{ns}/events` and written to the journal.
//!
//! iceoryx2 0.10 allocates when a server answers or updates its connections, and every
//! `r4 param` is a new client, so the server lives on a thread of its own ([`ParamThread`]).
//! It hands each request to the control loop through a wait-free ring allocated at start-up;
//! the loop ([`ParamLoop::between_ticks`], once per tick) answers from its [`Tuning`], queues a
//! change for the next tick, and hands back the changes it made, which the thread publishes
//! and logs. Nothing on the loop allocates, locks or makes a system call for this.
//!
//! A request the loop has not taken within [`ACCEPT_WITHIN`] (no driver ticks the controller)
//! is refused as "not ticking", and the loop, finding it late, drops it: nothing changed.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use r4_bus::param::{op, param_refusal};
use r4_bus::{Bus, BusError, Name, ParamEvent, ParamRequest, ParamResponse, Publisher};

use crate::ClientError;
use r4_control::Tunable;
use r4_stack::tuning::{Change, Tuning};

/// Requests waiting for the loop.
const RING: usize = 16;
/// Changes waiting for the thread (a scenario may start several at one tick).
const EVENT_RING: usize = 256;
/// How often the thread looks for requests and events.
const POLL: Duration = Duration::from_millis(1);
/// The loop takes a request only this long after it was handed over.
pub const ACCEPT_WITHIN: Duration = Duration::from_millis(1500);
/// How long the thread waits for the loop's answer and, for a change, for its first tick.
const ANSWER_WITHIN: Duration = Duration::from_secs(2);

/// A request as the loop sees it: the thread's sequence number and the monotonic time
/// (r4_rt clock, ns) after which the loop must not act on it.
type Asked = (u64, u64, ParamRequest);

/// The loop's end.
pub struct ParamLoop {
    requests: rtrb::Consumer<Asked>,
    answers: rtrb::Producer<(u64, ParamResponse)>,
    changes: rtrb::Producer<Change>,
}

/// The gain `i` of `law` as an answer.
fn describe(t: &Tuning, law: &dyn Tunable, op: u64, i: usize) -> ParamResponse {
    let g = &t.gains()[i];
    let value = law.gain(i);
    let (min, max) = t.bounds(i);
    ParamResponse {
        ok: 1,
        op,
        count: t.gains().len() as u64,
        index: i as u64,
        key: Name::new(g.key).unwrap_or(Name::NONE),
        unit: Name::new(g.unit).unwrap_or(Name::NONE),
        value,
        target: t.target(i, value),
        min,
        max,
        configured: t.configured(i),
        ..Default::default()
    }
}

/// `applied_tick` of an accepted change that has not started yet.
const PENDING: u64 = u64::MAX;

/// The answer to one request (an accepted change: with `applied_tick` [`PENDING`]).
fn answer(
    t: &mut Tuning,
    law: &dyn Tunable,
    seq: u64,
    req: &ParamRequest,
    tick: u64,
) -> ParamResponse {
    let count = t.gains().len();
    let refused = |code, why: &str| {
        let mut r = ParamResponse::refused(req.op, code, why);
        r.count = count as u64;
        r
    };
    let by_key = |t: &Tuning| t.index_of(req.key.as_str());
    match req.op {
        op::LIST if (req.index as usize) < count => describe(t, law, op::LIST, req.index as usize),
        op::LIST => refused(param_refusal::UNKNOWN_KEY, "no gain of that index"),
        op::GET => match by_key(t) {
            Some(i) => describe(t, law, op::GET, i),
            None => refused(param_refusal::UNKNOWN_KEY, "no such gain"),
        },
        op::SET => {
            let key = req.key.as_str();
            match t.request(key, req.value, req.ramp_ticks, req.origin, seq) {
                Ok(i) => {
                    // accepted: it starts at the next tick, whose number the thread adds
                    let mut r = describe(t, law, op::SET, i);
                    r.applied_tick = PENDING;
                    r.taken_tick = tick;
                    r.set_message("accepted: applies from the next tick the controller computes");
                    r
                }
                Err(r) => {
                    let mut resp = refused(r.code, r.why);
                    if let Some(i) = by_key(t) {
                        let d = describe(t, law, op::SET, i);
                        resp = ParamResponse {
                            ok: 0,
                            refusal: r.code,
                            message: resp.message,
                            ..d
                        };
                    }
                    resp
                }
            }
        }
        _ => refused(param_refusal::BAD_REQUEST, "unknown operation"),
    }
}

impl ParamLoop {
    /// Between two ticks (after tick `tick`): hands the changes the last step made to the
    /// thread, then answers the waiting requests about `law`'s gains, whose bookkeeping
    /// `tuning` keeps (a change is queued for the next tick). Wait-free, allocation-free.
    pub fn between_ticks(&mut self, tuning: &mut Tuning, law: &dyn Tunable, tick: u64) {
        let changes = &mut self.changes;
        tuning.take_changes(|c| {
            // a full ring loses the event (the thread reports the gap by seq)
            let _ = changes.push(c);
        });
        while let Ok((seq, deadline, req)) = self.requests.pop() {
            if r4_rt::clock::now_ns() > deadline {
                continue; // the thread has refused it meanwhile: nothing changes
            }
            let _ = self
                .answers
                .push((seq, answer(tuning, law, seq, &req, tick)));
        }
    }
}

/// The parameter thread; dropping it stops the thread (and frees its iceoryx2 node).
pub struct ParamThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for ParamThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts controller `name`'s parameter service on its own thread; returns once it serves.
pub fn spawn(namespace: &str, name: &str) -> Result<(ParamLoop, ParamThread), ClientError> {
    let (req_tx, req_rx) = rtrb::RingBuffer::new(RING);
    let (ans_tx, ans_rx) = rtrb::RingBuffer::new(RING);
    let (ch_tx, ch_rx) = rtrb::RingBuffer::new(EVENT_RING);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), BusError>>();
    let stop = Arc::new(AtomicBool::new(false));
    let (ns, me) = (namespace.to_string(), name.to_string());
    let thread = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("r4-ctl-params".into())
            // iceoryx2 ports stay on the thread that made them
            .spawn(move || {
                let role = r4_bus::services::role::controller_params(&me);
                let opened = Bus::open(&ns, &role).and_then(|bus| {
                    let server = bus.param_server(&me)?;
                    let events = bus.publisher::<ParamEvent>()?;
                    Ok((bus, server, events))
                });
                let (_bus, mut server, events) = match opened {
                    Ok(s) => {
                        let _ = ready_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let mut remote = Remote {
                    requests: req_tx,
                    answers: ans_rx,
                    changes: ch_rx,
                    events,
                    seq: 0,
                    published: 0,
                };
                while !stop.load(Ordering::Relaxed) && !r4_rt::signals::stop_requested() {
                    if let Err(e) = server.poll(|req| remote.ask(req)) {
                        tracing::warn!("parameter server: {e}");
                    }
                    remote.publish(None);
                    std::thread::sleep(POLL);
                }
                remote.publish(None);
            })
            .map_err(ClientError::Thread)?
    };
    let guard = ParamThread {
        stop,
        thread: Some(thread),
    };
    match ready_rx.recv() {
        Ok(Ok(())) => Ok((
            ParamLoop {
                requests: req_rx,
                answers: ans_tx,
                changes: ch_tx,
            },
            guard,
        )),
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Err(ClientError::ThreadEnded),
    }
}

/// The thread's end.
struct Remote {
    requests: rtrb::Producer<Asked>,
    answers: rtrb::Consumer<(u64, ParamResponse)>,
    changes: rtrb::Consumer<Change>,
    events: Publisher<ParamEvent>,
    seq: u64,
    published: u64,
}

impl Remote {
    /// Hands `req` to the loop and waits for its answer; for a change, until it started.
    fn ask(&mut self, req: &ParamRequest) -> ParamResponse {
        self.seq += 1;
        let seq = self.seq;
        let accept_until = r4_rt::clock::now_ns() + ACCEPT_WITHIN.as_nanos() as u64;
        if self.requests.push((seq, accept_until, *req)).is_err() {
            return ParamResponse::refused(
                req.op,
                param_refusal::BUSY,
                "too many requests are waiting for the controller's loop",
            );
        }
        let deadline = Instant::now() + ANSWER_WITHIN;
        let mut accepted = None;
        while Instant::now() < deadline {
            while let Ok((s, a)) = self.answers.pop() {
                if s != seq {
                    continue; // the answer to a request given up on: its client is gone
                }
                if a.ok == 0 || a.applied_tick != PENDING {
                    return a;
                }
                accepted = Some(a);
            }
            if let Some(c) = self.publish(Some(seq)) {
                let mut r = started(req, &c);
                r.taken_tick = accepted.map_or(0, |a| a.taken_tick);
                return r;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        match accepted {
            // taken, but the next tick has not come: it will apply then
            Some(mut a) => {
                a.applied_tick = 0;
                a.set_message(
                    "accepted, not applied yet: no tick came within 2 s; it applies from the \
                     next tick the controller computes",
                );
                a
            }
            None => ParamResponse::refused(
                req.op,
                param_refusal::NOT_TICKING,
                "the controller's loop did not take the request within 1.5 s (is a driver \
                 ticking it?): nothing changed",
            ),
        }
    }

    /// Publishes and logs every change the loop handed over; returns the one that answers
    /// request `seq`, if it came.
    fn publish(&mut self, seq: Option<u64>) -> Option<Change> {
        let mut found = None;
        while let Ok(c) = self.changes.pop() {
            let e = &c.event;
            if e.seq != self.published + 1 && self.published != 0 {
                tracing::warn!(
                    "{} gain changes were not logged (their ring was full)",
                    e.seq - self.published - 1
                );
            }
            self.published = e.seq;
            tracing::info!(
                "tick {}: controller {} gain {}: {} -> {}{} (from {})",
                e.tick,
                e.controller,
                e.key,
                e.old,
                e.new,
                r4_bus::param::ramp_text(e.ramp_ticks),
                e.origin
            );
            if let Err(err) = self.events.send(e) {
                tracing::warn!("cannot publish a gain change: {err}");
            }
            if c.token.is_some() && c.token == seq {
                found = Some(c);
            }
        }
        found
    }
}

/// The answer to an accepted change, once it started.
fn started(req: &ParamRequest, c: &Change) -> ParamResponse {
    let e = &c.event;
    let mut r = ParamResponse {
        ok: 1,
        op: req.op,
        key: e.key,
        value: e.old,
        target: e.new,
        old: e.old,
        applied_tick: e.tick,
        ramp_ticks: e.ramp_ticks,
        ..Default::default()
    };
    if e.ramp_ticks <= 1 {
        r.value = e.new;
    }
    r.set_message(&format!("{} -> {} from tick {}", e.old, e.new, e.tick));
    r
}
