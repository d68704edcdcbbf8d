//! Lost samples from tick gaps.
//!
//! Every stream the logger reads numbers its samples by tick: State, Truth and Reference (per
//! plan) advance by one per tick, a controller's commands too, DriverStatus by the driver's
//! status period. A gap in a stream is either a loss on the way to the logger (its queue
//! overflowed: iceoryx2's safe overflow dropped the oldest samples) or ticks the publisher never
//! sent (a standby controller that only sends its newest command; a restarted peer).
//!
//! The two are told apart by the queue: a subscriber's queue holds at most `buffer` samples per
//! publisher, and only the logger takes from it, so it can only have overflowed if a drain found
//! at least `buffer` samples waiting. A gap seen in such a drain counts as lost (the loss could
//! also have been a skip, so this errs towards reporting a loss); any other gap is a skip.

/// One stream's gap counter.
#[derive(Clone, Copy, Debug, Default)]
pub struct GapTracker {
    last: Option<u64>,
    /// Ticks between consecutive samples: 1, or learned as the smallest step seen (0: not yet).
    step: u64,
    learn_step: bool,
    pub lost: u64,
    pub skipped: u64,
    pub seen: u64,
}

impl GapTracker {
    /// A stream with one sample per tick.
    pub fn per_tick() -> GapTracker {
        GapTracker {
            step: 1,
            ..Default::default()
        }
    }

    /// A stream published every N ticks, N learned from the samples (DriverStatus).
    pub fn periodic() -> GapTracker {
        GapTracker {
            step: 0,
            learn_step: true,
            ..Default::default()
        }
    }

    /// Sees the sample of `tick`. `may_have_overflowed`: the drain that delivered it found a
    /// full queue. A tick at or before the last one (a restarted publisher, a repeated final
    /// status) starts the stream afresh without counting.
    pub fn see(&mut self, tick: u64, may_have_overflowed: bool) {
        self.seen += 1;
        let Some(last) = self.last else {
            self.last = Some(tick);
            return;
        };
        if tick <= last {
            if tick < last {
                self.last = Some(tick);
            }
            return;
        }
        let delta = tick - last;
        if self.learn_step && (self.step == 0 || delta < self.step) {
            self.step = delta;
        }
        let step = self.step.max(1);
        let missing = (delta / step).saturating_sub(1);
        if missing > 0 {
            if may_have_overflowed {
                self.lost += missing;
            } else {
                self.skipped += missing;
            }
        }
        self.last = Some(tick);
    }

    pub fn last(&self) -> Option<u64> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_as_lost_only_when_the_queue_could_have_overflowed() {
        let mut g = GapTracker::per_tick();
        for k in [5, 6, 7] {
            g.see(k, false);
        }
        assert_eq!((g.lost, g.skipped), (0, 0));
        g.see(10, true); // 8 and 9 missing after a full drain
        assert_eq!((g.lost, g.skipped), (2, 0));
        g.see(12, false); // 11 never sent
        assert_eq!((g.lost, g.skipped), (2, 1));
        g.see(3, false); // a restarted publisher
        g.see(4, false);
        assert_eq!((g.lost, g.skipped), (2, 1));
        assert_eq!(g.seen, 7);
    }

    #[test]
    fn a_periodic_stream_learns_its_period() {
        let mut g = GapTracker::periodic();
        for k in [1, 101, 201, 401, 401, 501] {
            g.see(k, true);
        }
        assert_eq!(g.lost, 1, "301 is missing");
    }
}
