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

/// Distinct steps a periodic stream keeps count of (the rarest makes room for a new one).
const STEP_KINDS: usize = 8;

/// One stream's gap counter.
#[derive(Clone, Copy, Debug, Default)]
pub struct GapTracker {
    last: Option<u64>,
    /// Ticks between consecutive samples: 1, or learned (0: not yet).
    step: u64,
    learn_step: bool,
    /// The steps seen and how often, for a learned step: the period is the most frequent. A
    /// lockstep driver also publishes its status while it waits for a slow peer, at any tick;
    /// taking the smallest step for the period would count every regular status after such a
    /// one as tens of skipped ones.
    steps: [(u64, u64); STEP_KINDS],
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
        if self.learn_step {
            self.learn(delta);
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

    /// Counts `delta` and makes the most frequent step the period (the larger on a tie: a
    /// stream that began with a short step claims no samples missing for it).
    fn learn(&mut self, delta: u64) {
        let slot = match self.steps.iter().position(|&(d, n)| d == delta && n > 0) {
            Some(i) => i,
            None => {
                // a free slot, or the rarest step's
                let (i, _) = self
                    .steps
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, (_, n))| *n)
                    .unwrap_or((0, &(0, 0)));
                self.steps[i] = (delta, 0);
                i
            }
        };
        self.steps[slot].1 += 1;
        let best = self
            .steps
            .iter()
            .filter(|(_, n)| *n > 0)
            .max_by(|a, b| a.1.cmp(&b.1).then(a.0.cmp(&b.0)));
        if let Some(&(d, _)) = best {
            self.step = d;
        }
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

    /// A lockstep driver's statuses: at tick 0 while it waits for its peers, then every 100
    /// ticks, and also while it waits for a slow peer, at any tick (here 602 and 603, 704). Those short steps are no period: only 401 and 901
    /// are missing.
    #[test]
    fn short_steps_between_the_regular_ones_are_not_taken_for_the_period() {
        let mut g = GapTracker::periodic();
        for k in [
            0, 1, 101, 201, 301, 501, 601, 602, 603, 701, 704, 801, 1001, 1101,
        ] {
            g.see(k, false);
        }
        assert_eq!((g.lost, g.skipped), (0, 2), "{g:?}");
    }
}
