//! Swaps that check themselves: the shadow gate before a switch, the guard after it.
//!
//! Every standby controller computes Command(k) from the same State(k) as the active one, so
//! before a switch the driver can see what the candidate would have done: [`Shadow`] keeps, for
//! the last `window` ticks, the torque applied and each standby controller's largest difference
//! from it, and when a standby command saturated or was rejected. [`Shadow::verdict`] sums that
//! up for the gate. After a switch, [`Guard`] watches the new controller for a while (tracking
//! error, torque steps, missed deadlines); crossing a bound switches back to the previous one.
//!
//! Everything is allocated when the driver is built; recording a tick costs a few comparisons
//! per controller and never allocates.

use r4_bus::{MAX_CONTROLLERS, N_JOINTS};

/// One standby command compared with the torque applied at its tick.
#[derive(Clone, Copy, Debug, Default)]
struct Compared {
    /// The tick + 1 (0: empty).
    tick1: u64,
    diff: f64,
    joint: u8,
}

/// What the gate saw of one candidate over its window.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Verdict {
    /// The largest |candidate − applied| on any joint, N·m, and its joint (1 to 4).
    pub max_diff_nm: f64,
    pub joint: u64,
    /// Ticks compared.
    pub ticks: u64,
    /// Commands of the candidate beyond the torque limit, and rejected, within the window.
    pub saturated: u64,
    pub rejected: u64,
}

/// The applied torque and the standby controllers' differences from it, over a window.
pub struct Shadow {
    window: u64,
    /// By tick % window: (tick + 1, torque applied over it).
    applied: Vec<(u64, [f64; N_JOINTS])>,
    /// By slot × window + tick % window.
    compared: Vec<Compared>,
    /// Per slot, by tick % window: tick + 1 of a saturated or a rejected command.
    saturated: Vec<u64>,
    rejected: Vec<u64>,
}

impl Shadow {
    pub fn new(window: u64) -> Shadow {
        let w = window.max(1) as usize;
        Shadow {
            window: w as u64,
            applied: vec![(0, [0.0; N_JOINTS]); w],
            compared: vec![Compared::default(); w * MAX_CONTROLLERS],
            saturated: vec![0; w * MAX_CONTROLLERS],
            rejected: vec![0; w * MAX_CONTROLLERS],
        }
    }

    pub fn window(&self) -> u64 {
        self.window
    }

    fn at(&self, slot: usize, tick: u64) -> usize {
        slot * self.window as usize + (tick % self.window) as usize
    }

    /// The torque applied over tick `k`.
    pub fn applied(&mut self, k: u64, torque: &[f64; N_JOINTS]) {
        let i = (k % self.window) as usize;
        self.applied[i] = (k + 1, *torque);
    }

    /// Standby controller `slot`'s command for tick `k` (already applied, or being decided):
    /// compared with the applied torque when it is known; saturation noted either way.
    pub fn standby(&mut self, slot: usize, k: u64, torque: &[f64; N_JOINTS], limit: f64) {
        let at = self.at(slot, k);
        if torque.iter().any(|t| t.abs() > limit) {
            self.saturated[at] = k + 1;
        }
        let (t1, applied) = self.applied[(k % self.window) as usize];
        if t1 != k + 1 {
            return;
        }
        let (mut diff, mut joint) = (0.0, 0);
        for j in 0..N_JOINTS {
            let d = (torque[j] - applied[j]).abs();
            if d > diff {
                (diff, joint) = (d, j);
            }
        }
        self.compared[at] = Compared {
            tick1: k + 1,
            diff,
            joint: joint as u8,
        };
    }

    /// A command of `slot` was rejected at driver tick `k`.
    pub fn rejected(&mut self, slot: usize, k: u64) {
        let at = self.at(slot, k);
        self.rejected[at] = k + 1;
    }

    /// Slot `slot` over the ticks before `now` (the last `window`, or all there are).
    pub fn verdict(&self, slot: usize, now: u64) -> Verdict {
        let from = now.saturating_sub(self.window);
        let within = |t1: u64| t1 > from && t1 <= now;
        let base = slot * self.window as usize;
        let range = base..base + self.window as usize;
        let mut v = Verdict::default();
        for c in &self.compared[range.clone()] {
            if within(c.tick1) {
                v.ticks += 1;
                if v.ticks == 1 || c.diff > v.max_diff_nm {
                    (v.max_diff_nm, v.joint) = (c.diff, c.joint as u64 + 1);
                }
            }
        }
        v.saturated = self.saturated[range.clone()]
            .iter()
            .filter(|&&t| within(t))
            .count() as u64;
        v.rejected = self.rejected[range].iter().filter(|&&t| within(t)).count() as u64;
        v
    }
}

/// The references' Cartesian points by tick, for the guard's tracking error.
pub struct RefPoints {
    ring: Vec<(u64, [f64; 3])>,
}

impl RefPoints {
    /// Room for the generator's look-ahead (it publishes up to 2000 ticks ahead).
    pub const CAPACITY: usize = 8192;

    pub fn new() -> RefPoints {
        RefPoints {
            ring: vec![(0, [0.0; 3]); Self::CAPACITY],
        }
    }

    pub fn insert(&mut self, tick: u64, x_d: [f64; 3]) {
        self.ring[tick as usize % Self::CAPACITY] = (tick + 1, x_d);
    }

    pub fn get(&self, tick: u64) -> Option<[f64; 3]> {
        let (t1, x) = self.ring[tick as usize % Self::CAPACITY];
        (t1 == tick + 1).then_some(x)
    }
}

impl Default for RefPoints {
    fn default() -> Self {
        RefPoints::new()
    }
}

/// A controller being watched after it took over.
#[derive(Clone, Copy, Debug)]
pub struct Guard {
    /// The new controller's slot, the previous one's (None: the switch came out of the hold,
    /// and a trip returns to it), and the blend to switch back with.
    pub slot: usize,
    pub previous: Option<usize>,
    pub blend_ticks: u64,
    /// The first tick past the window.
    pub until: u64,
    /// The active controller's count of missed deadlines at the switch (the driver's own
    /// overruns are not the new controller's doing, and not counted).
    pub missed_at_switch: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_verdict_covers_the_window_only_and_names_the_joint() {
        let mut s = Shadow::new(10);
        for k in 0..30 {
            s.applied(k, &[1.0, 2.0, 3.0, 4.0]);
            // a large difference on joint 3 early on, then small ones on joint 2
            let t = if k < 15 {
                [1.0, 2.0, 13.0, 4.0]
            } else {
                [1.0, 2.5, 3.0, 4.0]
            };
            s.standby(1, k, &t, 127.0);
        }
        let v = s.verdict(1, 30);
        assert_eq!((v.ticks, v.joint, v.saturated, v.rejected), (10, 2, 0, 0));
        assert!((v.max_diff_nm - 0.5).abs() < 1e-12, "{v:?}");
        let early = s.verdict(1, 15);
        assert_eq!(early.ticks, 0, "overwritten by later ticks: {early:?}");
        // another slot saw nothing
        assert_eq!(s.verdict(0, 30), Verdict::default());
    }

    #[test]
    fn saturation_and_rejection_count_within_the_window_and_expire() {
        let mut s = Shadow::new(100);
        s.applied(5, &[0.0; 4]);
        s.standby(2, 5, &[200.0, 0.0, 0.0, 0.0], 127.0);
        s.rejected(2, 7);
        let v = s.verdict(2, 50);
        assert_eq!((v.saturated, v.rejected, v.ticks, v.joint), (1, 1, 1, 1));
        assert_eq!(v.max_diff_nm, 200.0);
        let later = s.verdict(2, 200);
        assert_eq!((later.saturated, later.rejected, later.ticks), (0, 0, 0));
    }

    #[test]
    fn a_command_for_a_tick_whose_torque_is_unknown_is_not_compared() {
        let mut s = Shadow::new(10);
        s.standby(0, 3, &[1.0; 4], 127.0);
        assert_eq!(s.verdict(0, 4).ticks, 0);
        let mut r = RefPoints::new();
        r.insert(5, [0.1, 0.2, 0.3]);
        assert_eq!(r.get(5), Some([0.1, 0.2, 0.3]));
        assert_eq!(r.get(5 + RefPoints::CAPACITY as u64), None);
    }
}
