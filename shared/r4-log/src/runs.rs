//! Log time across driver runs. A message's log time is its tick × Δt, so that a lockstep log
//! is the same bytes on every run. A driver that starts again under a logger that keeps
//! recording (systemd restarting it after a crash, an operator's restart) counts its ticks
//! from 0 again: without a shift its run would lie on top of the last one in time, and Foxglove
//! would plot the two runs over each other. [`RunClock`] gives each run after the first an
//! offset: it begins one tick after the previous run's last State, or later, as far after the
//! first driver's start as it really started (drivers' epochs are their start times, Unix ns).
//! The first run's offset is 0, so a log of one run keeps tick × Δt exactly.

/// One driver run seen in a log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Run {
    /// The driver's `driver_epoch` (its start, Unix ns).
    pub driver_epoch: u64,
    /// Added to tick × Δt for this run's log times.
    pub offset_ns: u64,
    pub first_tick: u64,
    pub last_tick: u64,
}

/// The driver runs of a log and their log-time offsets.
#[derive(Clone, Debug)]
pub struct RunClock {
    dt_ns: u64,
    runs: Vec<Run>,
}

impl RunClock {
    pub fn new(dt_ns: u64) -> Self {
        Self {
            dt_ns,
            runs: Vec::new(),
        }
    }

    /// A State of `tick` from the driver run `epoch`. Returns true when it begins a new run
    /// (after the first): the driver restarted.
    pub fn see(&mut self, epoch: u64, tick: u64) -> bool {
        let Some(last) = self.runs.last_mut() else {
            self.runs.push(Run {
                driver_epoch: epoch,
                offset_ns: 0,
                first_tick: tick,
                last_tick: tick,
            });
            return false;
        };
        if last.driver_epoch == epoch {
            last.last_tick = last.last_tick.max(tick);
            return false;
        }
        let end = last.offset_ns + last.last_tick.saturating_mul(self.dt_ns);
        let contiguous = (end + self.dt_ns).saturating_sub(tick.saturating_mul(self.dt_ns));
        let wall = epoch.saturating_sub(self.runs[0].driver_epoch);
        self.runs.push(Run {
            driver_epoch: epoch,
            offset_ns: contiguous.max(wall),
            first_tick: tick,
            last_tick: tick,
        });
        true
    }

    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// The index of the current run (0 before any State).
    pub fn current(&self) -> usize {
        self.runs.len().saturating_sub(1)
    }

    /// The log time of `tick` in run `run` (an index as [`current`](Self::current) gave).
    pub fn time_ns(&self, run: usize, tick: u64) -> u64 {
        let offset = self.runs.get(run).map_or(0, |r| r.offset_ns);
        offset + tick.saturating_mul(self.dt_ns)
    }

    pub fn runs(&self) -> &[Run] {
        &self.runs
    }
}

/// A Reference this many ticks behind the newest one of the current driver run is for a
/// restarted driver's run (see [`ReferenceRuns`]): more than a generator ever steps back
/// within a run, which is its window (1000 ticks by default, `r4-trajgen --window` at most
/// 2000).
pub const REFERENCE_JUMP_TICKS: u64 = 3000;

/// Which driver run a Reference belongs to. A Reference carries no driver run. One generator's
/// References come in the order it published them, ahead of the driver by at most its window,
/// and a re-plan only overwrites ticks after the robot's; but a generator following a restarted
/// driver starts again at that driver's first ticks, often before a reader of the tick log sees
/// its first States. So a Reference far behind the newest of the current run
/// ([`REFERENCE_JUMP_TICKS`]) is the next run's. (Runs shorter than that jump cannot be told
/// apart: their References stay in the run before.)
#[derive(Clone, Copy, Debug, Default)]
pub struct ReferenceRuns {
    /// The newest Reference tick of the current run, and of the next one.
    newest: [u64; 2],
}

impl ReferenceRuns {
    /// Is the Reference of `tick` for the driver run that has not begun yet?
    pub fn next_run(&mut self, tick: u64) -> bool {
        let next = tick.saturating_add(REFERENCE_JUMP_TICKS) < self.newest[0];
        let newest = &mut self.newest[usize::from(next)];
        *newest = (*newest).max(tick);
        next
    }

    /// The next run has begun (its first State came).
    pub fn new_run(&mut self) {
        self.newest = [self.newest[1], 0];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: u64 = 100_000;

    #[test]
    fn one_run_keeps_tick_times_dt_and_a_restart_begins_after_the_last_state() {
        let mut c = RunClock::new(DT);
        assert!(!c.see(1_000, 5));
        for k in 6..=900 {
            assert!(!c.see(1_000, k));
        }
        assert_eq!(c.time_ns(0, 900), 900 * DT);
        // A lockstep driver restarted at once: its wall-clock start is no later than run 0's
        // end in tick time, so it begins one tick after that end.
        assert!(c.see(1_000 + 10 * DT, 0));
        assert_eq!(c.current(), 1);
        assert_eq!(c.time_ns(1, 0), 901 * DT);
        assert_eq!(c.time_ns(1, 3), 904 * DT);
        // the old run's times stay where they were
        assert_eq!(c.time_ns(0, 900), 900 * DT);
        assert_eq!(c.runs()[1].first_tick, 0);
    }

    #[test]
    fn a_restart_long_after_begins_as_far_after_the_first_start_as_it_really_did() {
        let mut c = RunClock::new(DT);
        c.see(1_000, 0);
        c.see(1_000, 10);
        // started 5 s after the first driver, its first State seen at tick 2
        assert!(c.see(1_000 + 5_000_000_000, 2));
        assert_eq!(c.runs()[1].offset_ns, 5_000_000_000);
        assert_eq!(c.time_ns(1, 2), 5_000_000_000 + 2 * DT);
        // a third run whose clock is behind (an epoch earlier than the first) still follows
        c.see(1_000 + 5_000_000_000, 50);
        assert!(c.see(10, 0));
        assert_eq!(c.time_ns(2, 0), c.time_ns(1, 50) + DT);
    }

    #[test]
    fn a_reference_far_behind_the_newest_is_the_next_runs_until_that_run_begins() {
        let mut r = ReferenceRuns::default();
        for k in 0..6000 {
            assert!(!r.next_run(k));
        }
        // a re-plan overwriting ticks just ahead of the robot stays in the run
        assert!(!r.next_run(5200));
        // the restarted generator's first References
        assert!(r.next_run(0));
        assert!(r.next_run(900));
        r.new_run();
        // in the new run now: its ticks go on from where its References were
        assert!(!r.next_run(901));
        assert!(!r.next_run(2));
    }
}
