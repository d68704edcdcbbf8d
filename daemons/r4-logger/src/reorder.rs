//! The logger's reorder buffer. Samples arrive per topic, each topic in its own order (the
//! generator publishes References ahead of their ticks; the driver's tick log brings a tick's
//! State, Truth and Commands together), but a log is read in tick order. Each sample waits
//! here, keyed by (driver run, tick, topic, arrival), until its tick is complete, i.e. a State
//! of a later tick has been seen; then it goes to the writer in key order. A new driver run
//! (another driver epoch) sorts after the old run, even though its ticks start again at 0.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use r4_log::writer::TopicId;

/// A sample waiting for its tick to be complete.
struct Held {
    key: (u64, u64, TopicId, u64),
    data: Vec<u8>,
}

impl PartialEq for Held {
    fn eq(&self, o: &Self) -> bool {
        self.key == o.key
    }
}
impl Eq for Held {}
impl PartialOrd for Held {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Held {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.key.cmp(&o.key)
    }
}

#[derive(Default)]
pub struct Reorder {
    held: BinaryHeap<Reverse<Held>>,
    /// The buffers of samples already released, emptied, for the next ones to be held
    /// ([`Reorder::buffer`]): in steady state no sample allocates.
    spare: Vec<Vec<u8>>,
    arrival: u64,
    /// Driver runs seen (a new driver epoch starts a new run at tick 0).
    run: u64,
    /// Ticks of the current run below this are complete.
    complete_below: u64,
}

impl Reorder {
    /// A new driver run starts: its ticks sort after everything held of the old one.
    pub fn new_run(&mut self) {
        self.run += 1;
        self.complete_below = 0;
    }

    /// Holds `data`, a sample of `tick` on `topic`. Returns whether it came late: its tick
    /// was already complete (and perhaps written), so it goes out after later ticks.
    #[cfg(test)]
    pub fn hold(&mut self, topic: TopicId, tick: u64, data: Vec<u8>) -> bool {
        self.hold_in(false, topic, tick, data)
    }

    /// [`hold`](Self::hold) in the current run, or (`next_run`) in the driver run that has
    /// not begun yet: a sample published for a restarted driver before its first State came.
    pub fn hold_in(&mut self, next_run: bool, topic: TopicId, tick: u64, data: Vec<u8>) -> bool {
        self.arrival += 1;
        self.held.push(Reverse(Held {
            key: (self.run + u64::from(next_run), tick, topic, self.arrival),
            data,
        }));
        !next_run && tick < self.complete_below
    }

    /// An empty buffer for the next sample to hold, one a released sample left if there is one.
    pub fn buffer(&mut self) -> Vec<u8> {
        self.spare.pop().unwrap_or_default()
    }

    /// A State of `tick` arrived: every tick before it is complete.
    pub fn complete_below(&mut self, tick: u64) {
        self.complete_below = self.complete_below.max(tick);
    }

    /// Hands every sample of a complete tick (with `all`: every sample) to `out` as (topic,
    /// run, tick, data), in (run, tick, topic, arrival) order; runs count from 0.
    pub fn release(&mut self, all: bool, mut out: impl FnMut(TopicId, u64, u64, &[u8])) {
        let bound = (self.run, self.complete_below);
        while let Some(Reverse(h)) = self.held.peek() {
            if !all && (h.key.0, h.key.1) >= bound {
                break;
            }
            let Some(Reverse(mut h)) = self.held.pop() else {
                break;
            };
            out(h.key.2, h.key.0, h.key.1, &h.data);
            h.data.clear();
            self.spare.push(h.data);
        }
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.held.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(r: &mut Reorder, all: bool) -> Vec<(TopicId, u64, u8)> {
        let mut v = Vec::new();
        r.release(all, |t, _, k, d| v.push((t, k, d[0])));
        v
    }

    #[test]
    fn samples_go_out_in_tick_order_once_their_tick_is_complete() {
        let mut r = Reorder::default();
        // References run ahead; the tick log brings State and Command of a tick together.
        for k in 0..5 {
            assert!(!r.hold(TopicId::Reference, k, vec![k as u8]));
        }
        r.hold(TopicId::State, 0, vec![10]);
        r.hold(TopicId::Command, 0, vec![20]);
        assert!(
            drain(&mut r, false).is_empty(),
            "tick 0 is not complete before State(1)"
        );
        r.hold(TopicId::State, 1, vec![11]);
        r.complete_below(1);
        let out = drain(&mut r, false);
        let ticks: Vec<u64> = out.iter().map(|o| o.1).collect();
        assert_eq!(ticks, vec![0, 0, 0], "only tick 0: {out:?}");
        // within a tick: the topics in their order (State before Reference before Command)
        let mut topics: Vec<TopicId> = out.iter().map(|o| o.0).collect();
        let sorted = {
            let mut t = topics.clone();
            t.sort();
            t
        };
        assert_eq!(topics, sorted);
        topics.dedup();
        assert_eq!(topics.len(), 3);
        assert_eq!(r.len(), 5, "tick 1's State and References 1..4 wait");
    }

    #[test]
    fn a_sample_of_a_complete_tick_is_late_and_a_new_driver_run_sorts_after_the_old() {
        let mut r = Reorder::default();
        r.hold(TopicId::State, 100, vec![1]);
        r.complete_below(101);
        assert!(
            r.hold(TopicId::Command, 50, vec![2]),
            "tick 50 was complete: late"
        );
        r.hold(TopicId::State, 200, vec![3]); // not complete yet
        r.new_run();
        r.hold(TopicId::State, 0, vec![4]); // the new driver's tick 0
        r.complete_below(5);
        let out: Vec<u8> = drain(&mut r, false).iter().map(|o| o.2).collect();
        // the old run's ticks first (even 200, whose run is over), then the new run's
        assert_eq!(out, vec![2, 1, 3, 4]);
    }

    #[test]
    fn a_sample_of_the_next_run_waits_for_that_run_and_goes_out_in_it() {
        let mut r = Reorder::default();
        r.hold(TopicId::State, 500, vec![1]);
        r.complete_below(501);
        // the restarted driver's tick 3, before its first State
        assert!(!r.hold_in(true, TopicId::Reference, 3, vec![2]));
        r.hold(TopicId::State, 501, vec![3]);
        r.complete_below(502);
        let out: Vec<(u64, u64, u8)> = {
            let mut v = Vec::new();
            r.release(false, |_, run, k, d| v.push((run, k, d[0])));
            v
        };
        assert_eq!(
            out,
            vec![(0, 500, 1), (0, 501, 3)],
            "the next run's sample waits"
        );
        r.new_run();
        r.hold(TopicId::State, 0, vec![4]);
        r.complete_below(10);
        let mut v = Vec::new();
        r.release(false, |_, run, k, d| v.push((run, k, d[0])));
        assert_eq!(v, vec![(1, 0, 4), (1, 3, 2)]);
    }

    #[test]
    fn released_samples_leave_their_buffers_for_the_next() {
        let mut r = Reorder::default();
        let mut b = r.buffer();
        b.extend_from_slice(&[7; 200]);
        let at = b.as_ptr();
        r.hold(TopicId::State, 0, b);
        r.complete_below(1);
        assert_eq!(drain(&mut r, false), vec![(TopicId::State, 0, 7)]);
        let again = r.buffer();
        assert!(again.is_empty() && again.capacity() >= 200);
        assert_eq!(
            again.as_ptr(),
            at,
            "the released sample's buffer, not a new one"
        );
    }

    #[test]
    fn all_releases_everything_in_order() {
        let mut r = Reorder::default();
        for (k, d) in [(3, 3u8), (1, 1), (2, 2)] {
            r.hold(TopicId::Reference, k, vec![d]);
        }
        let out: Vec<u8> = drain(&mut r, true).iter().map(|o| o.2).collect();
        assert_eq!(out, vec![1, 2, 3]);
        assert_eq!(r.len(), 0);
    }
}
