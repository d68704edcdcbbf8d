//! The driver's control server (`r4 status`, `r4 swap`, ...) on a thread of its own.
//!
//! iceoryx2 0.10 allocates whenever a server updates its connections, which it does when a
//! client comes or goes, and every `r4 status` is a new client. So the server does not live on
//! the control loop: this thread receives each request and hands it to the loop through a
//! wait-free ring (rtrb, allocated at start-up); the loop answers between ticks, as it always
//! did, through a second ring, and this thread sends the answer. Each request carries a
//! sequence number, so an answer that comes after its request was given up on is dropped, not
//! sent to the next client, and a deadline (its client's, cut to [`ANSWER_WITHIN`] from when
//! this thread took it), which the loop honours: a request it takes later is answered
//! "expired" and not carried out (`DriverCore::answer`), so a swap this thread reported as
//! busy never happens afterwards. This thread waits [`GRACE`] beyond the deadline for the
//! loop's answer, so that an answer to a request carried out just in time is not lost.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use r4_bus::control::{ControlResponse, Request, refusal};
use r4_bus::{Bus, DriverStatus};

/// Requests waiting for the loop; more than a handful means clients are hammering it.
const RING: usize = 64;
/// How often the thread looks for requests.
const POLL: Duration = Duration::from_millis(1);
/// How long a request waits for the loop at most (a lockstep driver answers while it waits,
/// too); a client with less patience gives its own, shorter deadline.
const ANSWER_WITHIN: Duration = Duration::from_secs(2);
/// How long past a request's deadline this thread still waits for the loop's answer: the loop
/// checks the deadline and answers in the same few microseconds, so this only covers the
/// thread being descheduled between the two.
const GRACE: Duration = Duration::from_millis(20);

/// The loop's end: requests to answer (with their deadlines), answers to hand back.
pub struct Relay {
    requests: rtrb::Consumer<(u64, u64, Request)>,
    answers: rtrb::Producer<(u64, ControlResponse)>,
}

impl Relay {
    /// Answers every waiting request with `handle`, given the request and its deadline
    /// (`CLOCK_MONOTONIC` ns), which `handle` must honour (wait-free, allocation-free).
    pub fn serve(&mut self, mut handle: impl FnMut(Request, u64) -> ControlResponse) {
        while let Ok((seq, deadline, req)) = self.requests.pop() {
            // the ring has room for every request in flight: a full one means a dropped
            // answer, which the control thread reports as a timeout
            let _ = self.answers.push((seq, handle(req, deadline)));
        }
    }
}

/// The control thread; dropping it stops the thread (and frees its iceoryx2 node).
pub struct ControlThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for ControlThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts the control server of `namespace` on its own thread; returns once it serves.
pub fn spawn(namespace: String) -> anyhow::Result<(Relay, ControlThread)> {
    let (req_tx, req_rx) = rtrb::RingBuffer::new(RING);
    let (ans_tx, ans_rx) = rtrb::RingBuffer::new(RING);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<anyhow::Result<()>>();
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("r4-driver-ctl".into())
            // iceoryx2 ports and nodes stay on the thread that made them: the server is made here.
            .spawn(move || {
                let server = Bus::open(&namespace, r4_bus::services::role::DRIVER_CONTROL)
                    .and_then(|bus| Ok((bus.control_server()?, bus)));
                let (mut server, _bus) = match server {
                    Ok(s) => {
                        let _ = ready_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.into()));
                        return;
                    }
                };
                let mut relay = Remote {
                    requests: req_tx,
                    answers: ans_rx,
                    seq: 0,
                    last_status: DriverStatus::default(),
                };
                while !stop.load(Ordering::Relaxed) && !r4_daemon::stop_requested() {
                    if let Err(e) = server.poll(|req, deadline| relay.ask(req, deadline)) {
                        tracing::warn!("control server: {e}");
                    }
                    std::thread::sleep(POLL);
                }
            })
            .context("cannot start the control thread")?
    };
    let guard = ControlThread {
        stop,
        thread: Some(thread),
    };
    match ready_rx.recv() {
        Ok(Ok(())) => Ok((
            Relay {
                requests: req_rx,
                answers: ans_tx,
            },
            guard,
        )),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(anyhow!("the control thread ended at start")),
    }
}

/// The control thread's end.
struct Remote {
    requests: rtrb::Producer<(u64, u64, Request)>,
    answers: rtrb::Consumer<(u64, ControlResponse)>,
    seq: u64,
    last_status: DriverStatus,
}

impl Remote {
    /// Hands `req` to the loop with its deadline (the client's `deadline_ns`, at most
    /// [`ANSWER_WITHIN`] from now) and waits for its answer until the deadline (plus
    /// [`GRACE`]); the loop refuses the request as expired if it takes it later.
    fn ask(&mut self, req: Request, deadline_ns: u64) -> ControlResponse {
        self.seq += 1;
        let seq = self.seq;
        let now = r4_bus::monotonic_ns();
        let deadline_ns = deadline_ns.min(now.saturating_add(ANSWER_WITHIN.as_nanos() as u64));
        if self.requests.push((seq, deadline_ns, req)).is_err() {
            return self.busy(req, "too many requests are waiting for the driver's loop");
        }
        let give_up =
            Instant::now() + Duration::from_nanos(deadline_ns.saturating_sub(now)) + GRACE;
        loop {
            let late = Instant::now() >= give_up;
            // look once more after giving up: the process may have been stopped meanwhile
            while let Ok((s, answer)) = self.answers.pop() {
                if s == seq {
                    self.last_status = answer.status;
                    return answer;
                }
                // an answer to a request given up on earlier: its client is gone
            }
            if late {
                break;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        self.busy(
            req,
            "the driver's loop did not take the request before its deadline (within 2 s at \
             most): it will not be carried out",
        )
    }

    fn busy(&self, req: Request, why: &str) -> ControlResponse {
        let kind = r4_bus::control::ControlRequest::from(req).kind;
        ControlResponse::refused(kind, refusal::BUSY, &self.last_status, why)
    }
}
