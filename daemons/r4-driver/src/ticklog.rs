//! The driver's side of the batched path for readers that want every tick ([`TickLog`]): the
//! record of tick k is filled while the tick runs (State and Truth when published, each
//! command as it reaches the driver) and closed at its end; every [`TICKS_PER_LOG`] ticks the
//! batch is sent, at the end of a tick, off its critical stretch. Nothing is recorded while no
//! reader is attached (checked at each batch start), and nothing here allocates.

use r4_bus::{Command, Publisher, State, TickLog, Truth, LOG_COMMANDS, TICKS_PER_LOG};

pub struct TickLogOut {
    publisher: Publisher<TickLog>,
    batch: Box<TickLog>,
    /// Recording the current batch (a reader was attached when it began).
    on: bool,
}

impl TickLogOut {
    pub fn new(publisher: Publisher<TickLog>) -> TickLogOut {
        TickLogOut { publisher, batch: Box::default(), on: false }
    }

    fn open(&mut self) -> Option<&mut r4_bus::TickRecord> {
        let i = self.batch.n as usize;
        (self.on && i < TICKS_PER_LOG).then(|| &mut self.batch.records[i])
    }

    /// Tick k begins: State(k) and Truth(k) as published.
    pub fn begin(&mut self, state: &State, truth: Option<&Truth>) {
        if self.batch.n == 0 {
            self.on = self.publisher.has_subscribers();
        }
        if let Some(r) = self.open() {
            r.state = *state;
            r.has_truth = u64::from(truth.is_some());
            r.truth = truth.copied().unwrap_or_default();
            r.n_commands = 0;
            r.commands_dropped = 0;
        }
    }

    /// A command reached the driver during the current tick.
    #[inline]
    pub fn command(&mut self, c: &Command) {
        if let Some(r) = self.open() {
            let n = r.n_commands as usize;
            if n < LOG_COMMANDS {
                r.commands[n] = *c;
                r.n_commands += 1;
            } else {
                r.commands_dropped += 1;
            }
        }
    }

    /// The current tick ended: its record is complete; a full batch is sent.
    pub fn end(&mut self) -> Result<(), r4_bus::BusError> {
        if !self.on {
            return Ok(());
        }
        self.batch.n += 1;
        if self.batch.n as usize == TICKS_PER_LOG {
            self.send()?;
        }
        Ok(())
    }

    /// Sends the complete records now (the driver waits, or stops); the tick in progress
    /// continues as the first record of the next batch.
    pub fn flush(&mut self) -> Result<(), r4_bus::BusError> {
        if !self.on || self.batch.n == 0 {
            return Ok(());
        }
        let open = self.batch.n as usize;
        self.send()?;
        if open < TICKS_PER_LOG {
            self.batch.records[0] = self.batch.records[open];
        }
        Ok(())
    }

    fn send(&mut self) -> Result<(), r4_bus::BusError> {
        self.publisher.send(&*self.batch)?;
        self.batch.n = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_bus::{Bus, Name, TickRecord};

    fn bus(tag: &str) -> (Bus, Bus) {
        let ns = format!("tl{tag}{}", std::process::id());
        (Bus::open(&ns, "driver").unwrap(), Bus::open(&ns, "reader").unwrap())
    }

    fn tick(out: &mut TickLogOut, k: u64, commands: usize) {
        let s = State { tick: k, ..Default::default() };
        let t = Truth { tick: k, ..Default::default() };
        out.begin(&s, Some(&t));
        for i in 0..commands {
            let name = Name::new(&format!("c{i}")).unwrap();
            out.command(&Command { tick: k, controller: name, ..Default::default() });
        }
        out.end().unwrap();
    }

    fn received(sub: &mut r4_bus::Subscriber<TickLog>) -> Vec<TickRecord> {
        let mut got = Vec::new();
        sub.drain(|b| got.extend_from_slice(b.records())).unwrap();
        got
    }

    #[test]
    fn every_tick_reaches_a_reader_in_order_with_its_truth_and_commands() {
        let (drv, rd) = bus("a");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        for k in 0..40 {
            tick(&mut out, k, (k % 3) as usize);
        }
        // Two full batches so far; the rest once flushed.
        assert_eq!(received(&mut sub).len(), 2 * TICKS_PER_LOG);
        out.flush().unwrap();
        let rest = received(&mut sub);
        assert_eq!(rest.iter().map(|r| r.state.tick).collect::<Vec<_>>(), (32..40).collect::<Vec<_>>());
        for r in &rest {
            assert_eq!(r.truth().map(|t| t.tick), Some(r.state.tick));
            assert_eq!(r.commands().len() as u64, r.state.tick % 3);
            assert!(r.commands().iter().all(|c| c.tick == r.state.tick));
        }
    }

    #[test]
    fn a_flush_while_the_driver_waits_keeps_the_tick_in_progress() {
        let (drv, rd) = bus("b");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        tick(&mut out, 0, 1);
        // Tick 1 begins, one command arrives, the driver waits and flushes, a second arrives.
        out.begin(&State { tick: 1, ..Default::default() }, None);
        out.command(&Command { tick: 1, ..Default::default() });
        out.flush().unwrap();
        assert_eq!(received(&mut sub).iter().map(|r| r.state.tick).collect::<Vec<_>>(), vec![0]);
        out.command(&Command { tick: 1, ..Default::default() });
        out.end().unwrap();
        out.flush().unwrap();
        let got = received(&mut sub);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].state.tick, got[0].commands().len(), got[0].truth().is_none()), (1, 2, true));
    }

    #[test]
    fn commands_beyond_a_record_are_counted_and_nothing_is_recorded_without_a_reader() {
        let (drv, rd) = bus("c");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        // No reader: nothing is recorded (and nothing sent).
        for k in 0..TICKS_PER_LOG as u64 {
            tick(&mut out, k, 2);
        }
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        out.flush().unwrap();
        assert!(received(&mut sub).is_empty());
        // A reader from the next batch on: a flood of commands in one tick is cut and counted.
        tick(&mut out, 16, LOG_COMMANDS + 3);
        out.flush().unwrap();
        let got = received(&mut sub);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].commands().len(), got[0].commands_dropped), (LOG_COMMANDS, 3));
    }
}
