//! Live gain changes of one controller, applied at tick boundaries.
//!
//! A change comes from an operator (`r4 param set`, Foxglove) through [`Tuning::request`], or
//! from the scenario, scheduled at a tick ([`Tuning::schedule`]). Either way it starts at the
//! next State the host computes (a scheduled one at its tick exactly, so a lockstep run is the
//! same every time), and moves the gain linearly from its value to the target over
//! `ramp_ticks` ticks (0: at once). A new change of a gain that is still ramping starts from
//! where the ramp is. Each start is recorded as a [`Change`] for the caller to publish and log.
//!
//! Everything is fixed size and allocated when the host is built: requests, ramps and changes
//! on the 10 kHz path neither allocate nor block.

use r4_bus::param::{MAX_RAMP_TICKS, param_refusal};
use r4_bus::{Name, ParamEvent};
use r4_control::{Gain, GainBounds, MAX_GAINS, Tunable};

/// Requests waiting for the next tick; more are refused as busy.
const PENDING: usize = 8;
/// Changes started but not yet taken by the caller.
const CHANGES: usize = 32;

/// A change as it started: the event to publish, and the request it answers (if any).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Change {
    pub event: ParamEvent,
    /// The caller's token of the request ([`Tuning::request`]); `None` for a scheduled one.
    pub token: Option<u64>,
}

/// Why a change is refused: a [`param_refusal`] code and a sentence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refused {
    pub code: u64,
    pub why: &'static str,
}

/// A scenario's gain change this controller cannot make.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("scenario {scenario}: the change of {change}: {why}")]
pub struct ScheduleError {
    pub scenario: String,
    /// `NAME.KEY to VALUE at tick K`.
    pub change: String,
    pub why: &'static str,
}

/// A change waiting for its tick.
#[derive(Clone, Copy, Debug)]
struct Pending {
    gain: usize,
    target: f64,
    ramp: u64,
    origin: Name,
    token: Option<u64>,
}

#[derive(Clone, Copy, Debug, Default)]
struct Ramp {
    from: f64,
    to: f64,
    /// Ticks of the ramp, and ticks done.
    len: u64,
    done: u64,
}

/// A scenario's change: at `tick`, gain `gain` to `value` over `ramp` ticks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scheduled {
    pub tick: u64,
    pub gain: usize,
    pub value: f64,
    pub ramp: u64,
}

/// The live gains of one law: bounds, what the file said, ramps in progress.
pub struct Tuning {
    controller: Name,
    gains: &'static [Gain],
    bounds: [(f64, f64); MAX_GAINS],
    configured: [f64; MAX_GAINS],
    ramps: [Option<Ramp>; MAX_GAINS],
    pending: [Option<Pending>; PENDING],
    /// The scenario's changes in tick order, and the next one due.
    scheduled: Vec<Scheduled>,
    next_scheduled: usize,
    changes: [Option<Change>; CHANGES],
    seq: u64,
}

/// The origin recorded for a scenario's change.
pub const SCENARIO_ORIGIN: &str = "scenario";

impl Tuning {
    /// The live gains of `law` (a law's parameters, or a program's own gains), as they are.
    pub fn new(controller: Name, law: &dyn Tunable) -> Tuning {
        let gains = law.gains();
        let file: GainBounds = law.bounds();
        let mut bounds = [(0.0, 0.0); MAX_GAINS];
        let mut configured = [0.0; MAX_GAINS];
        for (i, g) in gains.iter().enumerate().take(MAX_GAINS) {
            bounds[i] = file.of(g);
            configured[i] = law.gain(i);
        }
        Tuning {
            controller,
            gains,
            bounds,
            configured,
            ramps: [None; MAX_GAINS],
            pending: [None; PENDING],
            scheduled: Vec::new(),
            next_scheduled: 0,
            changes: [None; CHANGES],
            seq: 0,
        }
    }

    pub fn gains(&self) -> &'static [Gain] {
        self.gains
    }

    pub fn index_of(&self, key: &str) -> Option<usize> {
        r4_control::index_of(self.gains, key)
    }

    /// Bounds of gain `i`, and its value in the controller's file.
    pub fn bounds(&self, i: usize) -> (f64, f64) {
        self.bounds[i]
    }

    pub fn configured(&self, i: usize) -> f64 {
        self.configured[i]
    }

    /// Where gain `i` is heading: the end of its ramp, or `now` without one.
    pub fn target(&self, i: usize, now: f64) -> f64 {
        self.pending
            .iter()
            .flatten()
            .rfind(|p| p.gain == i)
            .map(|p| p.target)
            .or_else(|| self.ramps[i].map(|r| r.to))
            .unwrap_or(now)
    }

    /// The scenario's changes of this controller (allocated once, at start-up).
    pub fn set_schedule(&mut self, mut changes: Vec<Scheduled>) {
        changes.sort_by_key(|c| c.tick);
        self.scheduled = changes;
        self.next_scheduled = 0;
    }

    /// Schedules the scenario's gain changes aimed at this controller; refuses (naming the
    /// event) a key the law lacks or a value out of its bounds.
    pub fn schedule_scenario(
        &mut self,
        scenario: &r4_config::Scenario,
    ) -> Result<(), ScheduleError> {
        let me = self.controller.as_str();
        let mut out = Vec::new();
        for e in scenario
            .gain_events()
            .into_iter()
            .filter(|e| e.controller == me)
        {
            let gain = self
                .check(&e.key, e.value, e.ramp_ticks)
                .map_err(|r| ScheduleError {
                    scenario: scenario.name.clone(),
                    change: format!("{me}.{} to {} at tick {}", e.key, e.value, e.tick),
                    why: r.why,
                })?;
            out.push(Scheduled {
                tick: e.tick,
                gain,
                value: e.value,
                ramp: e.ramp_ticks,
            });
        }
        self.set_schedule(out);
        Ok(())
    }

    /// Checks a change of `key` to `value` over `ramp` ticks; `Ok(gain index)`.
    pub fn check(&self, key: &str, value: f64, ramp: u64) -> Result<usize, Refused> {
        let i = self.index_of(key).ok_or(Refused {
            code: param_refusal::UNKNOWN_KEY,
            why: "no such gain",
        })?;
        let (lo, hi) = self.bounds[i];
        if !value.is_finite() {
            return Err(Refused {
                code: param_refusal::OUT_OF_BOUNDS,
                why: "the value is not a finite number",
            });
        }
        if !(lo..=hi).contains(&value) {
            return Err(Refused {
                code: param_refusal::OUT_OF_BOUNDS,
                why: "the value is out of the gain's bounds",
            });
        }
        if ramp > MAX_RAMP_TICKS {
            return Err(Refused {
                code: param_refusal::BAD_REQUEST,
                why: "the ramp is too long: at most 100000 ticks (10 s)",
            });
        }
        Ok(i)
    }

    /// Queues a change for the next tick. `token` comes back with its [`Change`].
    pub fn request(
        &mut self,
        key: &str,
        value: f64,
        ramp: u64,
        origin: Name,
        token: u64,
    ) -> Result<usize, Refused> {
        let gain = self.check(key, value, ramp)?;
        let slot = self
            .pending
            .iter_mut()
            .find(|p| p.is_none())
            .ok_or(Refused {
                code: param_refusal::BUSY,
                why: "too many changes are waiting for the next tick",
            })?;
        *slot = Some(Pending {
            gain,
            target: value,
            ramp,
            origin,
            token: Some(token),
        });
        Ok(gain)
    }

    /// At State(k), before the law computes: starts the changes due (the scenario's for tick
    /// k, then the requests, in order) and moves every ramp one tick.
    pub fn advance(&mut self, tick: u64, t: f64, law: &mut dyn Tunable) {
        while let Some(s) = self.scheduled.get(self.next_scheduled).copied() {
            if s.tick > tick {
                break;
            }
            self.next_scheduled += 1;
            let origin = Name::new(SCENARIO_ORIGIN).unwrap_or(Name::NONE);
            self.start(tick, t, law, s.gain, s.value, s.ramp, origin, None);
        }
        for i in 0..PENDING {
            if let Some(p) = self.pending[i].take() {
                self.start(tick, t, law, p.gain, p.target, p.ramp, p.origin, p.token);
            }
        }
        for (i, slot) in self.ramps.iter_mut().enumerate() {
            if let Some(r) = slot {
                r.done += 1;
                let v = if r.done >= r.len {
                    r.to
                } else {
                    r.from + (r.to - r.from) * (r.done as f64 / r.len as f64)
                };
                law.set_gain(i, v);
                if r.done >= r.len {
                    *slot = None;
                }
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn start(
        &mut self,
        tick: u64,
        t: f64,
        law: &mut dyn Tunable,
        gain: usize,
        target: f64,
        ramp: u64,
        origin: Name,
        token: Option<u64>,
    ) {
        let old = law.gain(gain);
        // a ramp of 0 or 1 tick reaches the target at this tick
        self.ramps[gain] = Some(Ramp {
            from: old,
            to: target,
            len: ramp.max(1),
            done: 0,
        });
        self.seq += 1;
        let event = ParamEvent {
            tick,
            t,
            controller: self.controller,
            key: Name::new(self.gains[gain].key).unwrap_or(Name::NONE),
            old,
            new: target,
            ramp_ticks: ramp,
            origin,
            seq: self.seq,
        };
        if let Some(slot) = self.changes.iter_mut().find(|c| c.is_none()) {
            *slot = Some(Change { event, token });
        }
    }

    /// Hands every change started since the last call to `f`, in order.
    pub fn take_changes(&mut self, mut f: impl FnMut(Change)) {
        for c in self.changes.iter_mut() {
            if let Some(change) = c.take() {
                f(change);
            }
        }
    }

    /// A new driver run: the scenario's changes will be applied again at their ticks; the
    /// gains keep their values, and waiting requests and ramps go on.
    pub fn reset(&mut self) {
        self.next_scheduled = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_control::FeedforwardParams;

    /// The feedforward law's gains, as feedforward.toml gives them.
    fn law() -> FeedforwardParams {
        let src = r4_config::ConfigSource::builtin();
        let (_, c) = src.controller("feedforward").unwrap();
        *c.params::<FeedforwardParams>()
            .expect("feedforward.toml is a feedforward law")
    }

    fn name(s: &str) -> Name {
        Name::new(s).unwrap()
    }

    #[test]
    fn a_ramp_moves_linearly_from_the_value_to_the_target_and_stops_there() {
        let mut law = law();
        let mut t = Tuning::new(name("ff"), &law);
        let kp = t.index_of("kp").unwrap();
        assert_eq!(t.configured(kp), 8000.0);
        t.request("kp", 9000.0, 4, name("test"), 7).unwrap();
        let mut seen = Vec::new();
        for k in 10..16 {
            t.advance(k, k as f64 * 1e-4, &mut law);
            seen.push(law.gain(kp));
        }
        assert_eq!(seen, [8250.0, 8500.0, 8750.0, 9000.0, 9000.0, 9000.0]);
        let mut changes = Vec::new();
        t.take_changes(|c| changes.push(c));
        assert_eq!(changes.len(), 1);
        let e = changes[0].event;
        assert_eq!(
            (e.tick, e.old, e.new, e.ramp_ticks),
            (10, 8000.0, 9000.0, 4)
        );
        assert_eq!(
            (e.key.as_str(), e.origin.as_str(), changes[0].token),
            ("kp", "test", Some(7))
        );
    }

    #[test]
    fn a_new_change_mid_ramp_starts_from_where_the_ramp_is() {
        let mut law = law();
        let mut t = Tuning::new(name("ff"), &law);
        t.request("kd", 80.0, 4, name("a"), 1).unwrap();
        t.advance(0, 0.0, &mut law);
        t.advance(1, 1e-4, &mut law);
        assert_eq!(law.gain(2), 60.0);
        assert_eq!(t.target(2, 60.0), 80.0);
        t.request("kd", 0.0, 0, name("b"), 2).unwrap();
        t.advance(2, 2e-4, &mut law);
        assert_eq!(law.gain(2), 0.0);
        let mut olds = Vec::new();
        t.take_changes(|c| olds.push(c.event.old));
        assert_eq!(olds, [40.0, 60.0]);
    }

    #[test]
    fn scheduled_changes_apply_at_their_tick_and_again_after_a_new_run() {
        let mut law = law();
        let mut t = Tuning::new(name("ff"), &law);
        t.set_schedule(vec![Scheduled {
            tick: 3,
            gain: 0,
            value: 100.0,
            ramp: 0,
        }]);
        for k in 0..3 {
            t.advance(k, 0.0, &mut law);
            assert_eq!(law.gain(0), 8000.0, "tick {k}");
        }
        t.advance(3, 0.0, &mut law);
        assert_eq!(law.gain(0), 100.0);
        law.set_gain(0, 8000.0);
        t.reset();
        t.advance(5, 0.0, &mut law); // a new run that starts past the event applies it at once
        assert_eq!(law.gain(0), 100.0);
        let mut origins = Vec::new();
        t.take_changes(|c| origins.push((c.event.tick, c.event.origin.as_str().to_string())));
        assert_eq!(origins, [(3, "scenario".into()), (5, "scenario".into())]);
    }

    #[test]
    fn refusals_name_the_reason_and_change_nothing() {
        let mut law = law();
        let mut t = Tuning::new(name("ff"), &law);
        let refuse =
            |t: &mut Tuning, key, v, ramp| t.request(key, v, ramp, name("x"), 0).unwrap_err();
        assert_eq!(
            refuse(&mut t, "kq", 1.0, 0).code,
            param_refusal::UNKNOWN_KEY
        );
        assert_eq!(
            refuse(&mut t, "kp", f64::NAN, 0).code,
            param_refusal::OUT_OF_BOUNDS
        );
        assert_eq!(
            refuse(&mut t, "kp", 40_000.5, 0).code,
            param_refusal::OUT_OF_BOUNDS
        );
        assert_eq!(
            refuse(&mut t, "kp", -1.0, 0).code,
            param_refusal::OUT_OF_BOUNDS
        );
        assert_eq!(
            refuse(&mut t, "kp", 1.0, MAX_RAMP_TICKS + 1).code,
            param_refusal::BAD_REQUEST
        );
        for _ in 0..PENDING {
            t.request("kp", 1.0, 0, name("x"), 0).unwrap();
        }
        assert_eq!(refuse(&mut t, "kp", 1.0, 0).code, param_refusal::BUSY);
        let before = FeedforwardParams::GAINS.len();
        assert_eq!(t.gains().len(), before);
        t.advance(0, 0.0, &mut law);
        assert_eq!(law.gain(0), 1.0, "the accepted ones applied");
    }
}
