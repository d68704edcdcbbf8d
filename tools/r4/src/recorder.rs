//! Assembles ticks the way the in-process simulation sees them, for `r4 run`'s metrics and
//! trace hash and for `r4 report` and `r4 plot` on logs: tick k is complete when State(k+1) has
//! arrived (its `torque_prev` is the torque applied over tick k). Samples of tick k are all
//! published before State(k+1), so feeding the other topics first and the States after never
//! misses one — [`Recorder`] drains the bus that way, and a log holds each tick's samples
//! before the next tick's State (see `r4_log::read`).

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use r4_bus::{
    Bus, Command, DriverStatus, Name, Reference, State, Subscriber, TickLog, Topic, Truth, segment,
};
use r4_metrics::Report;
use r4_stack::ReferenceWindow;
use r4_stack::sim::RunRecorder;

const DEEP: usize = r4_bus::services::DEEP_BUFFER;
/// Sleep between two drains: the queues (DEEP samples each) absorb far more.
pub const PUMP_SLEEP: Duration = Duration::from_millis(2);

/// One complete tick.
pub struct Tick<'a> {
    pub state: &'a State,
    /// Reference(k), or a HOLD placeholder when none was received.
    pub reference: &'a Reference,
    /// The torque applied over [t_k, t_k+1): State(k+1).torque_prev.
    pub applied: &'a [f64; 4],
    /// Who made `applied`, as State(k+1) tells.
    pub applied_by: AppliedBy,
    /// The command of the controller active at k.
    pub active: Option<&'a Command>,
    pub truth: Option<&'a Truth>,
}

/// The maker of the torque applied over a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AppliedBy {
    /// The controllers' command (the active one's, or blended with the outgoing one's).
    Controllers,
    /// The driver's: a repeat of the torque before (the command missed) or its hold.
    Driver,
    /// Not known: State(k+1) is missing, and `applied` is the torque of a later tick.
    Unknown,
}

impl AppliedBy {
    fn of(s: &State, next: &State) -> AppliedBy {
        if next.tick != s.tick + 1 || next.driver_epoch != s.driver_epoch {
            AppliedBy::Unknown
        } else if next.driver_flags & r4_bus::driver_flags::DRIVER_TORQUE_PREV != 0 {
            AppliedBy::Driver
        } else {
            AppliedBy::Controllers
        }
    }
}

/// Ticks from samples of any origin: feed references, commands and truths as they come, and
/// States in order; each State completes the tick before it.
pub struct TickAssembler {
    pending: VecDeque<State>,
    window: ReferenceWindow,
    cmds: HashMap<(u64, Name), Command>,
    truth: HashMap<u64, Truth>,
    next_tick: u64,
    /// State ticks missing between consecutive States.
    pub gaps: u64,
    /// Ticks completed without their Reference.
    pub missing_references: u64,
}

impl Default for TickAssembler {
    fn default() -> Self {
        TickAssembler::new()
    }
}

impl TickAssembler {
    pub fn new() -> TickAssembler {
        TickAssembler {
            pending: VecDeque::new(),
            window: ReferenceWindow::new(DEEP),
            cmds: HashMap::new(),
            truth: HashMap::new(),
            next_tick: 0,
            gaps: 0,
            missing_references: 0,
        }
    }

    /// Ticks completed so far (the next tick expected).
    pub fn ticks(&self) -> u64 {
        self.next_tick
    }

    pub fn reference(&mut self, r: &Reference) {
        self.window.insert(r);
    }

    pub fn command(&mut self, c: &Command) {
        self.cmds.insert((c.tick, c.controller), *c);
    }

    pub fn truth(&mut self, t: &Truth) {
        self.truth.insert(t.tick, *t);
    }

    /// State(k): completes the tick before it (if its State is here) and hands it to `on_tick`.
    pub fn state(&mut self, s: &State, mut on_tick: impl FnMut(&Tick<'_>)) {
        if let Some(prev) = self.pending.back()
            && s.tick != prev.tick + 1
        {
            self.gaps += s.tick.saturating_sub(prev.tick + 1).max(1);
        }
        self.pending.push_back(*s);
        while self.pending.len() >= 2 {
            let s = self.pending.pop_front().unwrap_or_default();
            let next = self.pending.front().copied().unwrap_or_default();
            let by = AppliedBy::of(&s, &next);
            self.complete(&s, (&next.torque_prev, by), &mut on_tick);
        }
    }

    fn complete(
        &mut self,
        s: &State,
        (applied, applied_by): (&[f64; 4], AppliedBy),
        on_tick: &mut impl FnMut(&Tick<'_>),
    ) {
        let k = s.tick;
        if k != self.next_tick {
            // Only lost samples (or a log that starts late) make this happen; gaps are
            // counted in `state`.
            self.next_tick = k;
        }
        let reference = match self.window.get(k) {
            Some(r) => *r,
            None => {
                self.missing_references += 1;
                Reference {
                    tick: k,
                    segment: segment::HOLD,
                    ..Default::default()
                }
            }
        };
        let active = self.cmds.remove(&(k, s.active));
        self.cmds.retain(|(t, _), _| *t > k);
        let truth = self.truth.remove(&k);
        on_tick(&Tick {
            state: s,
            reference: &reference,
            applied,
            applied_by,
            active: active.as_ref(),
            truth: truth.as_ref(),
        });
        self.next_tick = k + 1;
    }
}

/// Records a run from the bus into a [`RunRecorder`]: States, Truths and Commands from the
/// driver's tick log (what reached the driver, tick by tick), References from the generator.
pub struct Recorder {
    log: Subscriber<TickLog>,
    refs: Subscriber<Reference>,
    statuses: Subscriber<DriverStatus>,
    asm: TickAssembler,
    rec: Option<RunRecorder>,
    pub gaps: u64,
    pub missing_references: u64,
    pub last_status: Option<DriverStatus>,
}

impl Recorder {
    pub fn new(bus: &Bus, rec: RunRecorder) -> anyhow::Result<Recorder> {
        Ok(Recorder {
            log: bus.subscriber::<TickLog>(TickLog::QOS.subscriber_max_buffer_size)?,
            refs: bus.subscriber::<Reference>(DEEP)?,
            statuses: bus
                .subscriber::<DriverStatus>(DriverStatus::QOS.subscriber_max_buffer_size)?,
            asm: TickAssembler::new(),
            rec: Some(rec),
            gaps: 0,
            missing_references: 0,
            last_status: None,
        })
    }

    /// Ticks fully recorded so far.
    pub fn ticks(&self) -> u64 {
        self.asm.ticks()
    }

    /// Sleeps [`PUMP_SLEEP`], then takes everything queued.
    ///
    /// No listener on the driver's State event: a listener that wakes every tick preempts the
    /// polling controller on a shared core (measured here in real time: state→command p50
    /// 15.9 µs with it, 2.5 µs without) and costs the driver one more notification per tick.
    /// The deep subscriber queues hold what arrives meanwhile.
    pub fn pump(&mut self) -> anyhow::Result<()> {
        std::thread::sleep(PUMP_SLEEP);
        let mut new_states = Vec::new();
        let asm = &mut self.asm;
        self.log.drain(|b| {
            for r in b.records() {
                new_states.push(r.state);
                if let Some(t) = r.truth() {
                    asm.truth(t);
                }
            }
            b.commands().iter().for_each(|c| asm.command(c));
        })?;
        self.refs.drain(|r| asm.reference(r))?;
        let last = &mut self.last_status;
        self.statuses.drain(|s| *last = Some(*s))?;
        for s in new_states {
            let rec = &mut self.rec;
            self.asm.state(&s, |t| {
                if let Some(rec) = rec {
                    rec.record(t.state, t.reference, t.applied, t.active, t.truth);
                }
            });
        }
        self.gaps = self.asm.gaps;
        self.missing_references = self.asm.missing_references;
        Ok(())
    }

    /// Pumps until `done` holds or `limit` has passed; returns whether it holds.
    pub fn pump_until(
        &mut self,
        limit: Duration,
        mut done: impl FnMut(&Recorder) -> bool,
    ) -> anyhow::Result<bool> {
        let t0 = std::time::Instant::now();
        while !done(self) {
            if t0.elapsed() >= limit {
                return Ok(false);
            }
            self.pump()?;
        }
        Ok(true)
    }

    pub fn finish(&mut self, scenario: &str, controller: &str, peak_accel: f64) -> Option<Report> {
        self.rec
            .take()
            .map(|r| r.finish(scenario, controller, peak_accel))
    }
}
