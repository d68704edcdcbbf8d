//! The control loop's liveness counter, read by a normal thread that feeds the systemd watchdog.
//!
//! The watchdog must be fed only while the loop makes progress: a thread that merely exists
//! (e.g. a feeder on a timer) would keep a hung loop alive. So the loop bumps a counter every
//! tick and the feeder pings systemd only when the counter has moved since its last look.

use std::sync::atomic::{AtomicU64, Ordering};

/// A counter bumped once per tick; share it by `&'static`, `Arc` or a field.
#[derive(Debug, Default)]
pub struct Heartbeat {
    beats: AtomicU64,
}

impl Heartbeat {
    pub const fn new() -> Self {
        Self {
            beats: AtomicU64::new(0),
        }
    }

    /// Called by the control loop every tick. Lock-free, allocation-free.
    #[inline]
    pub fn beat(&self) {
        // Relaxed: the count publishes no other data, only its own progress, and an atomic
        // read-modify-write is never lost or reordered against itself.
        self.beats.fetch_add(1, Ordering::Relaxed);
    }

    /// The number of beats so far.
    #[inline]
    pub fn count(&self) -> u64 {
        self.beats.load(Ordering::Relaxed)
    }

    /// True when the loop has beaten since a reading of [`count`](Self::count) equal to `last`.
    pub fn has_advanced_since(&self, last: u64) -> bool {
        self.count() != last
    }
}

/// Remembers the last reading for a watcher thread; one per watcher.
#[derive(Debug, Clone)]
pub struct HeartbeatWatcher {
    last: u64,
}

impl HeartbeatWatcher {
    /// Starts from the current count, so the first [`advanced`](Self::advanced) needs a new beat.
    pub fn new(heartbeat: &Heartbeat) -> Self {
        Self {
            last: heartbeat.count(),
        }
    }

    /// True if `heartbeat` beat since the previous call (or since `new`); remembers the count.
    pub fn advanced(&mut self, heartbeat: &Heartbeat) -> bool {
        let now = heartbeat.count();
        let moved = now != self.last;
        self.last = now;
        moved
    }

    /// The count seen at the last check.
    pub fn last(&self) -> u64 {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn watcher_sees_beats_only_when_they_happen() {
        static HB: Heartbeat = Heartbeat::new();
        let mut w = HeartbeatWatcher::new(&HB);
        assert!(!w.advanced(&HB));
        HB.beat();
        assert!(w.advanced(&HB));
        assert!(!w.advanced(&HB), "no beat since the last check");
        let last = HB.count();
        assert!(!HB.has_advanced_since(last));
        HB.beat();
        assert!(HB.has_advanced_since(last));
    }

    #[test]
    fn beats_from_another_thread_are_seen() {
        let hb = Arc::new(Heartbeat::new());
        let mut w = HeartbeatWatcher::new(&hb);
        let loop_hb = Arc::clone(&hb);
        let handle = std::thread::spawn(move || {
            for _ in 0..1000 {
                loop_hb.beat();
            }
        });
        assert!(handle.join().is_ok());
        assert!(w.advanced(&hb));
        assert_eq!(w.last(), 1000);
        assert!(
            !w.advanced(&hb),
            "the loop stopped: the watchdog must starve"
        );
    }
}
