//! Poll, then block: how a process on the critical path waits for its next sample.
//!
//! Blocking on an iceoryx2 event costs a system call and a wake-up per hop (tens of µs on a
//! loaded machine); spinning on the subscriber turns the hop into a shared-memory read. A
//! [`Waiter`] spins for a bounded window ([`Waiter::poll`], zero: never), then blocks on the
//! topic's ready event with a timeout, and re-checks the subscriber after every wake-up.
//!
//! # Why it never misses a sample
//!
//! Publishers send, then notify. Before blocking, the waiter consumes every pending
//! notification and then checks the subscriber once more. A sample that arrived before that
//! check is found by it; one that arrives after it comes with a notification the waiter has not
//! consumed, so the block returns at once. A stale notification (its sample was already taken
//! by polling) only costs one extra turn of the loop. Every sleep is finite (at most
//! [`crate::ipc::WAIT_SLICE`], then drain and look again), so a lost notification (a notifier
//! that died between send and notify, or iceoryx2's rare skipped wake-up described there)
//! delays by at most one slice, never hangs.
//!
//! A sleep ends within the thread's timer slack after its deadline (50 µs by default, 0 under
//! SCHED_FIFO) plus the wake-up latency. A process that must act at a tighter deadline sets
//! [`Waiter::set_spin_tail`] so the last stretch before the deadline is spun, not slept.

use std::time::{Duration, Instant};

use crate::error::BusError;
use crate::ipc::{Listener, Subscriber};
use crate::services::Topic;

/// What the sample callback of [`Waiter::wait_until`] wants next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Keep waiting for more samples.
    Continue,
    /// Stop: the awaited sample has come (later samples stay queued).
    Done,
}

/// How a wait ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Waited {
    Done,
    TimedOut,
}

/// How waits ended so far; for tuning the poll window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WaitStats {
    /// Done with a sample already queued on entry.
    pub immediate: u64,
    /// Done while spinning.
    pub by_poll: u64,
    /// Done after blocking on the event.
    pub by_block: u64,
    /// Wake-ups that found nothing new (stale notification, another publisher's sample).
    pub empty_wakeups: u64,
    pub timeouts: u64,
}

/// A subscriber and the listener of its ready event, waited on by poll-then-block.
pub struct Waiter<T: Topic> {
    subscriber: Subscriber<T>,
    listener: Listener,
    poll: Duration,
    spin_tail: Duration,
    stats: WaitStats,
}

impl<T: Topic> Waiter<T> {
    /// `poll`: how long to spin before blocking (zero: block only).
    pub fn new(subscriber: Subscriber<T>, listener: Listener, poll: Duration) -> Self {
        Waiter {
            subscriber,
            listener,
            poll,
            spin_tail: Duration::ZERO,
            stats: WaitStats::default(),
        }
    }

    pub fn poll(&self) -> Duration {
        self.poll
    }

    pub fn set_poll(&mut self, poll: Duration) {
        self.poll = poll;
    }

    /// Spin instead of blocking once the deadline is this close (default zero). Use about a
    /// scheduler tick when a deadline must be met within less than that.
    pub fn set_spin_tail(&mut self, tail: Duration) {
        self.spin_tail = tail;
    }

    pub fn stats(&self) -> WaitStats {
        self.stats
    }

    pub fn subscriber(&mut self) -> &mut Subscriber<T> {
        &mut self.subscriber
    }

    pub fn listener(&self) -> &Listener {
        &self.listener
    }

    /// The next sample, waiting up to `timeout`; `None` when none came.
    pub fn next(&mut self, timeout: Duration) -> Result<Option<T>, BusError> {
        let mut got = None;
        self.wait_until(Instant::now() + timeout, |s| {
            got = Some(*s);
            Flow::Done
        })?;
        Ok(got)
    }

    /// Hands each sample, oldest first, to `on_sample` until it returns [`Flow::Done`] or
    /// `deadline` passes. Allocates nothing.
    pub fn wait_until(
        &mut self,
        deadline: Instant,
        mut on_sample: impl FnMut(&T) -> Flow,
    ) -> Result<Waited, BusError> {
        if self.take(&mut on_sample)? {
            self.stats.immediate += 1;
            return Ok(Waited::Done);
        }

        // Poll window: a sample due within microseconds costs a shared-memory read, no syscall.
        if !self.poll.is_zero() {
            let poll_end = (Instant::now() + self.poll).min(deadline);
            loop {
                std::hint::spin_loop();
                if self.take(&mut on_sample)? {
                    self.stats.by_poll += 1;
                    return Ok(Waited::Done);
                }
                if Instant::now() >= poll_end {
                    break;
                }
            }
        }

        // Block. Drop notifications of samples already taken, then look once more: whatever
        // arrives after this look comes with a notification that wakes the sleep below. Each
        // pass drains again (see `ipc::WAIT_SLICE` on why sleeps are sliced).
        let mut woken = false;
        loop {
            self.listener.try_wait_all()?;
            if self.take(&mut on_sample)? {
                self.stats.by_block += 1;
                return Ok(Waited::Done);
            }
            if woken {
                self.stats.empty_wakeups += 1;
            }
            let now = Instant::now();
            if now >= deadline {
                self.stats.timeouts += 1;
                return Ok(Waited::TimedOut);
            }
            let remaining = deadline - now;
            if remaining <= self.spin_tail {
                return self.spin_until(deadline, &mut on_sample);
            }
            // Sleep no closer to the deadline than the spin tail, so the tail is spun.
            woken = self.listener.wait_readable(remaining - self.spin_tail)?;
        }
    }

    fn spin_until(
        &mut self,
        deadline: Instant,
        on_sample: &mut impl FnMut(&T) -> Flow,
    ) -> Result<Waited, BusError> {
        loop {
            if self.take(on_sample)? {
                self.stats.by_poll += 1;
                return Ok(Waited::Done);
            }
            if Instant::now() >= deadline {
                self.stats.timeouts += 1;
                return Ok(Waited::TimedOut);
            }
            std::hint::spin_loop();
        }
    }

    /// Feeds queued samples to `on_sample`; true once it says Done.
    fn take(&mut self, on_sample: &mut impl FnMut(&T) -> Flow) -> Result<bool, BusError> {
        while let Some(s) = self.subscriber.receive()? {
            if on_sample(&s) == Flow::Done {
                return Ok(true);
            }
        }
        Ok(false)
    }
}
