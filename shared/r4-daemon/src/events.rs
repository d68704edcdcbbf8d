//! Log lines from a control loop, without logging on the control loop.
//!
//! A loop hands each noteworthy event (a hold, a resume, "now active") to an [`EventSender`]:
//! a wait-free push of a small `Copy` value into a ring allocated at start-up (rtrb), which
//! neither allocates, locks nor makes a system call, and counts the events it had to drop when
//! the ring is full. A logging thread drains the ring every 100 ms and writes the lines, at
//! most one per kind of event per second: repeats within the second are folded into the next
//! line with their count ("… (and 36 more like it in the last 1.0 s)"), so a stack that holds
//! and resumes a hundred times a second writes two lines a second, not two hundred.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How loud an event is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
}

/// An event a control loop reports. Fixed size and `Copy`: it travels through the ring as is.
pub trait LoopEvent: Copy + Send + 'static {
    /// Events of one kind are folded together (at most one line per kind per second).
    fn kind(&self) -> &'static str;
    fn level(&self) -> Level;
    /// The line, formatted on the logging thread.
    fn describe(&self) -> String;
}

/// The loop's end of the ring.
pub struct EventSender<E: LoopEvent> {
    ring: rtrb::Producer<E>,
    dropped: Arc<AtomicU64>,
}

impl<E: LoopEvent> EventSender<E> {
    /// Hands `e` to the logging thread: wait-free, no allocation. A full ring drops it and
    /// counts it (the next line says how many were dropped).
    #[inline]
    pub fn send(&mut self, e: E) {
        if self.ring.push(e).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The logging thread; dropping it drains what is left and stops the thread.
pub struct EventLog {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for EventLog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Room for 4096 events between two drains (100 ms): far more than a loop produces.
pub const RING: usize = 4096;
/// A kind of event gets at most one line per this long.
pub const LINE_EVERY: Duration = Duration::from_secs(1);

/// Starts the logging thread of `daemon`'s loop events.
pub fn spawn<E: LoopEvent>(daemon: &str) -> std::io::Result<(EventSender<E>, EventLog)> {
    let (tx, rx) = rtrb::RingBuffer::new(RING);
    let dropped = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let (dropped, stop) = (dropped.clone(), stop.clone());
        std::thread::Builder::new()
            .name(format!("{daemon}-events"))
            .spawn(move || drain_loop(rx, &dropped, &stop))?
    };
    Ok((
        EventSender { ring: tx, dropped },
        EventLog {
            stop,
            thread: Some(thread),
        },
    ))
}

fn drain_loop<E: LoopEvent>(mut rx: rtrb::Consumer<E>, dropped: &AtomicU64, stop: &AtomicBool) {
    let mut folder = Folder::new(LINE_EVERY);
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        let now = Instant::now();
        while let Ok(e) = rx.pop() {
            folder.event(now, e, &mut emit);
        }
        let lost = dropped.swap(0, Ordering::Relaxed);
        if lost > 0 {
            tracing::warn!("{lost} loop events were dropped: the event ring was full");
        }
        if stopping {
            folder.flush_all(&mut emit);
            return;
        }
        folder.flush_due(now, &mut emit);
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn emit<E: LoopEvent>(e: &E, folded: u64, span: Duration) {
    let line = if folded == 0 {
        e.describe()
    } else {
        format!(
            "{} (and {folded} more like it in the last {:.1} s)",
            e.describe(),
            span.as_secs_f64()
        )
    };
    match e.level() {
        Level::Info => tracing::info!("{line}"),
        Level::Warn => tracing::warn!("{line}"),
    }
}

/// Folds repeated events: the pure part of the logging thread (unit-tested).
struct Folder<E> {
    every: Duration,
    kinds: HashMap<&'static str, Kind<E>>,
}

struct Kind<E> {
    last_line: Instant,
    /// Events since the last line, and the newest of them.
    folded: u64,
    newest: Option<E>,
}

impl<E: LoopEvent> Folder<E> {
    fn new(every: Duration) -> Folder<E> {
        Folder {
            every,
            kinds: HashMap::new(),
        }
    }

    fn event(&mut self, now: Instant, e: E, out: &mut impl FnMut(&E, u64, Duration)) {
        match self.kinds.get_mut(e.kind()) {
            Some(k) if now.duration_since(k.last_line) < self.every || k.folded > 0 => {
                k.folded += 1;
                k.newest = Some(e);
            }
            Some(k) => {
                out(&e, 0, Duration::ZERO);
                k.last_line = now;
            }
            None => {
                out(&e, 0, Duration::ZERO);
                self.kinds.insert(
                    e.kind(),
                    Kind {
                        last_line: now,
                        folded: 0,
                        newest: None,
                    },
                );
            }
        }
    }

    /// Writes the folded line of every kind whose second is over.
    fn flush_due(&mut self, now: Instant, out: &mut impl FnMut(&E, u64, Duration)) {
        for k in self.kinds.values_mut() {
            let span = now.duration_since(k.last_line);
            if k.folded > 0 && span >= self.every {
                if let Some(e) = k.newest.take() {
                    // the newest event is the line; the others are its count
                    out(&e, k.folded - 1, span);
                }
                k.folded = 0;
                k.last_line = now;
            }
        }
    }

    /// Writes every folded line, whatever its second (the loop is stopping).
    fn flush_all(&mut self, out: &mut impl FnMut(&E, u64, Duration)) {
        let now = Instant::now();
        for k in self.kinds.values_mut() {
            if let Some(e) = k.newest.take() {
                out(&e, k.folded - 1, now.saturating_duration_since(k.last_line));
            }
            k.folded = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Copy, Debug, PartialEq)]
    struct Ev(&'static str, u64);

    impl LoopEvent for Ev {
        fn kind(&self) -> &'static str {
            self.0
        }
        fn level(&self) -> Level {
            Level::Info
        }
        fn describe(&self) -> String {
            format!("{} at tick {}", self.0, self.1)
        }
    }

    #[test]
    fn a_storm_of_one_kind_gives_one_line_a_second_with_its_count() {
        let t0 = Instant::now();
        let mut f = Folder::new(Duration::from_secs(1));
        let mut lines: Vec<(Ev, u64)> = Vec::new();
        let mut out = |e: &Ev, n: u64, _: Duration| lines.push((*e, n));
        // 300 holds in 3 s, 100 a second, with a drain every 100 ms
        for i in 0..300u64 {
            let now = t0 + Duration::from_millis(10 * i);
            f.event(now, Ev("hold", i), &mut out);
            if i % 10 == 9 {
                f.flush_due(now, &mut out);
            }
        }
        f.flush_all(&mut out);
        let total: u64 = lines.iter().map(|(_, n)| n + 1).sum();
        assert_eq!(total, 300, "every event is accounted for: {lines:?}");
        assert!(lines.len() <= 4, "{} lines for 3 s: {lines:?}", lines.len());
        assert_eq!(
            lines[0],
            (Ev("hold", 0), 0),
            "the first one is told at once"
        );
        assert_eq!(
            lines.last().unwrap().0,
            Ev("hold", 299),
            "the newest closes the storm"
        );
    }

    #[test]
    fn kinds_are_folded_apart_and_a_lone_event_is_told_at_once() {
        let t0 = Instant::now();
        let mut f = Folder::new(Duration::from_secs(1));
        let mut lines: Vec<(Ev, u64)> = Vec::new();
        let mut out = |e: &Ev, n: u64, _: Duration| lines.push((*e, n));
        f.event(t0, Ev("hold", 1), &mut out);
        f.event(t0, Ev("resume", 2), &mut out);
        f.event(t0 + Duration::from_secs(5), Ev("hold", 3), &mut out);
        assert_eq!(
            lines,
            vec![(Ev("hold", 1), 0), (Ev("resume", 2), 0), (Ev("hold", 3), 0)]
        );
    }

    #[test]
    fn sending_neither_allocates_nor_blocks_and_a_full_ring_counts_its_drops() {
        assert!(
            r4_rt::alloc_counter::installed(),
            "the counting allocator is not installed"
        );
        let (mut tx, log) = spawn::<Ev>("test").unwrap();
        // stop the thread first so nothing drains, then overfill the ring
        drop(log);
        let before = r4_rt::alloc_counter::allocations_on_this_thread();
        for i in 0..(RING as u64 + 10) {
            tx.send(Ev("x", i));
        }
        let after = r4_rt::alloc_counter::allocations_on_this_thread();
        assert_eq!(after, before, "send allocated");
        assert_eq!(tx.dropped.load(Ordering::Relaxed), 10);
    }
}
