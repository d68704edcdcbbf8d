//! A run recorded from the bus (`r4 run`'s metrics and trace hash): its samples drained into
//! the tick assembler of `r4_analysis::ticks`, the other topics first and the States after, so
//! that no sample of a tick is missed (they are all published before the next tick's State).

use std::time::Duration;

use r4_analysis::ticks::TickAssembler;
use r4_bus::{Bus, DriverStatus, Reference, Subscriber, TickLog, Topic};
use r4_metrics::Report;
use r4_stack::sim::RunRecorder;

use crate::Error;

const DEEP: usize = r4_bus::services::DEEP_BUFFER;
/// Sleep between two drains: the queues (DEEP samples each) absorb far more.
pub const PUMP_SLEEP: Duration = Duration::from_millis(2);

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
    pub fn new(bus: &Bus, rec: RunRecorder) -> Result<Recorder, Error> {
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
    pub fn pump(&mut self) -> Result<(), Error> {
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
    ) -> Result<bool, Error> {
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
