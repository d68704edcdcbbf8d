//! Monotonic time and an absolute-deadline pacer.
//!
//! Deadlines are computed as `t0 + k·period` from the tick number, never by adding a period to
//! the previous wake-up: a late wake-up therefore never shifts later deadlines (no drift).

use std::hint::spin_loop;

const NS_PER_S: u64 = 1_000_000_000;

/// `CLOCK_MONOTONIC` now, in nanoseconds.
///
/// Monotonic time is unaffected by NTP steps or `date -s`; it is the only clock the loop uses.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec. CLOCK_MONOTONIC always exists on Linux and
    // the pointer is valid, so the call cannot fail; were it to, `ts` would stay 0.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(NS_PER_S)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute), retrying after signals.
///
/// With `TIMER_ABSTIME` a retry after `EINTR` simply asks for the same instant again, so an
/// interrupted sleep neither drifts nor returns early. Returns immediately if the instant is past.
pub fn sleep_until_ns(deadline_ns: u64) -> std::io::Result<()> {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number itself rather than setting errno.
        match rc {
            0 => return Ok(()),
            libc::EINTR => continue,
            code => return Err(std::io::Error::from_raw_os_error(code)),
        }
    }
}

/// What [`Pacer::wait_next`] does when the next deadline has already passed on entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Overrun {
    /// Drop every deadline that is already past and wait for the next one still in the future;
    /// the dropped periods are counted in [`Wake::skipped`]. Tick numbers stay time-indexed
    /// (tick k always means `t0 + k·period`), so they jump by the number skipped. This is the
    /// right policy for a loop that drives hardware: a burst of late ticks would act on stale
    /// time stamps.
    #[default]
    Skip,
    /// Serve every deadline, in order: past ones return at once, late. After a stall this bursts
    /// until the loop has caught up; for replay or simulation where every tick must exist.
    Catchup,
}

/// One wake-up of a [`Pacer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// The tick number k; its deadline is `t0 + k·period`.
    pub tick: u64,
    /// The absolute deadline of this tick (`CLOCK_MONOTONIC` ns).
    pub deadline_ns: u64,
    /// When the pacer returned (`CLOCK_MONOTONIC` ns); never before `deadline_ns`.
    pub woke_ns: u64,
    /// `woke_ns - deadline_ns`: the wake-up latency (jitter) of this tick.
    pub late_ns: u64,
    /// Deadlines dropped just before this tick under [`Overrun::Skip`] (always 0 with Catchup).
    pub skipped: u64,
    /// How far past the next due deadline the call was entered (0 when entered in time): the
    /// loop body's overrun. Under Skip this is how late the first dropped deadline was.
    pub overrun_ns: u64,
}

/// Absolute-deadline pacer: sleeps with `clock_nanosleep(TIMER_ABSTIME)` until
/// `deadline − spin_ns`, then busy-waits until the deadline.
///
/// The spin trades CPU for a tighter wake-up: the kernel's timer slack and scheduling latency
/// land inside the spin window instead of after the deadline. `spin_ns = 0` never spins.
#[derive(Debug, Clone)]
pub struct Pacer {
    t0_ns: u64,
    period_ns: u64,
    spin_ns: u64,
    next_tick: u64,
    overrun: Overrun,
    skipped_total: u64,
}

impl Pacer {
    /// A pacer whose tick 0 falls one period from now, with the [`Overrun::Skip`] policy.
    ///
    /// # Panics
    /// If `period_ns` is 0: a zero period is a configuration error caught before the loop runs.
    pub fn new(period_ns: u64, spin_ns: u64) -> Self {
        Self::starting_at(now_ns().saturating_add(period_ns), period_ns, spin_ns)
    }

    /// A pacer whose tick 0 falls at `t0_ns` (`CLOCK_MONOTONIC` ns), e.g. to align two loops.
    ///
    /// `spin_ns` is capped at `period_ns` (spinning longer than a period would never sleep).
    ///
    /// # Panics
    /// If `period_ns` is 0.
    pub fn starting_at(t0_ns: u64, period_ns: u64, spin_ns: u64) -> Self {
        assert!(period_ns > 0, "the pacer's period must be at least 1 ns");
        Self {
            t0_ns,
            period_ns,
            spin_ns: spin_ns.min(period_ns),
            next_tick: 0,
            overrun: Overrun::default(),
            skipped_total: 0,
        }
    }

    /// The same pacer with another overrun policy.
    pub fn with_overrun(mut self, overrun: Overrun) -> Self {
        self.overrun = overrun;
        self
    }

    /// The deadline of tick `tick`: exactly `t0 + tick·period` (saturating, never wrapping).
    #[inline]
    pub fn deadline_of(&self, tick: u64) -> u64 {
        self.t0_ns
            .saturating_add(tick.saturating_mul(self.period_ns))
    }

    /// Deadline of tick 0.
    pub fn t0_ns(&self) -> u64 {
        self.t0_ns
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn spin_ns(&self) -> u64 {
        self.spin_ns
    }

    pub fn overrun(&self) -> Overrun {
        self.overrun
    }

    /// The tick the next [`wait_next`](Self::wait_next) will serve unless it has to skip.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    /// All deadlines dropped so far under [`Overrun::Skip`].
    pub fn skipped_total(&self) -> u64 {
        self.skipped_total
    }

    /// Waits for the next tick's deadline and returns when it is reached.
    ///
    /// Allocation-free and lock-free: one `clock_gettime` on entry, at most one (restarted)
    /// `clock_nanosleep`, then `clock_gettime` while spinning.
    pub fn wait_next(&mut self) -> Wake {
        let mut tick = self.next_tick;
        let mut deadline = self.deadline_of(tick);
        let entered = now_ns();
        let overrun_ns = entered.saturating_sub(deadline);
        let mut skipped = 0;

        if entered > deadline && self.overrun == Overrun::Skip {
            // The first deadline at or after `entered`: never a burst, never a lost future tick.
            skipped = (entered - deadline).div_ceil(self.period_ns);
            tick += skipped;
            deadline = self.deadline_of(tick);
        }

        let wake_at = deadline.saturating_sub(self.spin_ns);
        if wake_at > entered {
            // An error here (only EINVAL is possible, for an impossible timespec) degrades to
            // spinning until the deadline: the pacer may burn CPU but never returns early.
            let _ = sleep_until_ns(wake_at);
        }
        let woke_ns = loop {
            let t = now_ns();
            if t >= deadline {
                break t;
            }
            spin_loop();
        };

        self.next_tick = tick + 1;
        self.skipped_total += skipped;
        Wake {
            tick,
            deadline_ns: deadline,
            woke_ns,
            late_ns: woke_ns - deadline,
            skipped,
            overrun_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn now_is_monotonic() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a);
        assert!(a > 0);
    }

    #[test]
    fn deadlines_are_exact_multiples() {
        let p = Pacer::starting_at(1_000, 100_000, 10_000);
        assert_eq!(p.deadline_of(0), 1_000);
        assert_eq!(p.deadline_of(7), 1_000 + 7 * 100_000);
        assert_eq!(p.deadline_of(u64::MAX), u64::MAX);
    }

    #[test]
    fn spin_is_capped_at_the_period() {
        assert_eq!(Pacer::new(1_000, 5_000).spin_ns(), 1_000);
    }

    #[test]
    fn sleep_until_a_past_instant_returns_at_once() {
        assert!(sleep_until_ns(0).is_ok());
        let target = now_ns() + 200_000;
        assert!(sleep_until_ns(target).is_ok());
        assert!(now_ns() >= target);
    }

    #[test]
    #[should_panic(expected = "period")]
    fn zero_period_is_refused() {
        let _ = Pacer::new(0, 0);
    }
}
