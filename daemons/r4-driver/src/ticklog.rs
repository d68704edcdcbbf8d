//! The driver's side of the batched path for readers that want every tick ([`TickLog`]): the
//! record of tick k is filled when State(k) is published, each command is added as it reaches
//! the driver, and the record is closed at the tick's end; every [`TICKS_PER_LOG`] ticks the
//! batch is sent, at the end of a tick, off its critical stretch. A batch whose command room
//! fills (many controllers, or a queue drained after a stall) goes out early, the tick in
//! progress carried over. Nothing is recorded while no reader is attached (checked at each
//! batch start), and nothing here allocates.

use r4_bus::{BusError, Command, LOG_COMMANDS, Publisher, State, TICKS_PER_LOG, TickLog, Truth};

pub struct TickLogOut {
    publisher: Publisher<TickLog>,
    batch: Box<TickLog>,
    /// Recording the current batch (a reader was attached when it began).
    on: bool,
    /// A failed early send inside [`TickLogOut::command`], reported by the next `end`.
    error: Option<BusError>,
}

impl TickLogOut {
    pub fn new(publisher: Publisher<TickLog>) -> TickLogOut {
        TickLogOut {
            publisher,
            batch: Box::default(),
            on: false,
            error: None,
        }
    }

    /// Tick k begins: State(k) and Truth(k) as published.
    pub fn begin(&mut self, state: &State, truth: Option<&Truth>) {
        if self.batch.n == 0 && self.batch.n_commands == 0 {
            self.on = self.publisher.has_subscribers();
        }
        if !self.on {
            return;
        }
        let r = &mut self.batch.records[self.batch.n as usize];
        r.state = *state;
        r.has_truth = u64::from(truth.is_some());
        r.truth = truth.copied().unwrap_or_default();
    }

    /// A command reached the driver during the current tick.
    #[inline]
    pub fn command(&mut self, c: &Command) {
        if !self.on {
            return;
        }
        if self.batch.n_commands as usize == LOG_COMMANDS
            && let Err(e) = self.flush()
        {
            self.error.get_or_insert(e);
        }
        let b = &mut self.batch;
        b.commands[b.n_commands as usize] = *c;
        b.n_commands += 1;
    }

    /// The current tick ended: its record is complete; a full batch is sent.
    pub fn end(&mut self) -> Result<(), BusError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        if !self.on {
            return Ok(());
        }
        self.batch.n += 1;
        if self.batch.n as usize == TICKS_PER_LOG {
            self.send()?;
        }
        Ok(())
    }

    /// Sends the complete records and the commands now (the driver waits or stops, or the
    /// command room is full); the tick in progress continues as the first record of the next
    /// batch.
    pub fn flush(&mut self) -> Result<(), BusError> {
        if !self.on || (self.batch.n == 0 && self.batch.n_commands == 0) {
            return Ok(());
        }
        let open = self.batch.n as usize;
        self.send()?;
        if open < TICKS_PER_LOG {
            self.batch.records[0] = self.batch.records[open];
        }
        Ok(())
    }

    fn send(&mut self) -> Result<(), BusError> {
        self.publisher.send(&*self.batch)?;
        self.batch.n = 0;
        self.batch.n_commands = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_bus::{Bus, Name};

    fn bus(tag: &str) -> (Bus, Bus) {
        let ns = format!("tl{tag}{}", std::process::id());
        (
            Bus::open(&ns, "driver").unwrap(),
            Bus::open(&ns, "reader").unwrap(),
        )
    }

    fn tick(out: &mut TickLogOut, k: u64, commands: usize) {
        let s = State {
            tick: k,
            ..Default::default()
        };
        let t = Truth {
            tick: k,
            ..Default::default()
        };
        out.begin(&s, Some(&t));
        for i in 0..commands {
            let name = Name::new(&format!("c{i}")).unwrap();
            out.command(&Command {
                tick: k,
                controller: name,
                ..Default::default()
            });
        }
        out.end().unwrap();
    }

    /// (State ticks, Command ticks) of every sample received, in order.
    fn received(sub: &mut r4_bus::Subscriber<TickLog>) -> (Vec<u64>, Vec<u64>) {
        let (mut states, mut commands) = (Vec::new(), Vec::new());
        sub.drain(|b| {
            states.extend(b.records().iter().map(|r| r.state.tick));
            commands.extend(b.commands().iter().map(|c| c.tick));
            assert!(
                b.records()
                    .iter()
                    .all(|r| r.truth().map(|t| t.tick) == Some(r.state.tick))
            );
        })
        .unwrap();
        (states, commands)
    }

    fn expected_commands(ticks: std::ops::Range<u64>, per_tick: impl Fn(u64) -> usize) -> Vec<u64> {
        ticks
            .flat_map(|k| std::iter::repeat_n(k, per_tick(k)))
            .collect()
    }

    #[test]
    fn every_tick_and_command_reaches_a_reader_in_order() {
        let (drv, rd) = bus("a");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        for k in 0..40 {
            tick(&mut out, k, (k % 3) as usize);
        }
        // Two full batches so far; the rest once flushed.
        let (states, commands) = received(&mut sub);
        assert_eq!(states, (0..32).collect::<Vec<_>>());
        assert_eq!(commands, expected_commands(0..32, |k| (k % 3) as usize));
        out.flush().unwrap();
        let (states, commands) = received(&mut sub);
        assert_eq!(states, (32..40).collect::<Vec<_>>());
        assert_eq!(commands, expected_commands(32..40, |k| (k % 3) as usize));
    }

    #[test]
    fn a_flush_while_the_driver_waits_keeps_the_tick_in_progress() {
        let (drv, rd) = bus("b");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        tick(&mut out, 0, 1);
        // Tick 1 begins, one command arrives, the driver waits and flushes, a second arrives.
        out.begin(
            &State {
                tick: 1,
                ..Default::default()
            },
            None,
        );
        out.command(&Command {
            tick: 1,
            ..Default::default()
        });
        out.flush().unwrap();
        assert_eq!(received(&mut sub), (vec![0], vec![0, 1]));
        out.command(&Command {
            tick: 1,
            ..Default::default()
        });
        out.end().unwrap();
        out.flush().unwrap();
        let mut got = Vec::new();
        sub.drain(|b| got.push(*b)).unwrap();
        assert_eq!(got.len(), 1);
        assert_eq!(
            (
                got[0].records()[0].state.tick,
                got[0].records()[0].truth(),
                got[0].commands().len()
            ),
            (1, None, 1)
        );
    }

    #[test]
    fn a_flood_of_commands_goes_out_early_and_nothing_is_recorded_without_a_reader() {
        let (drv, rd) = bus("c");
        let mut out = TickLogOut::new(drv.publisher::<TickLog>().unwrap());
        // No reader: nothing is recorded (and nothing sent).
        for k in 0..TICKS_PER_LOG as u64 {
            tick(&mut out, k, 2);
        }
        let mut sub = rd.subscriber::<TickLog>(64).unwrap();
        out.flush().unwrap();
        assert_eq!(received(&mut sub), (vec![], vec![]));
        // A reader from the next batch on. Tick 17 brings five times the command room at once
        // (a queue drained after a stall): every command arrives, in order, none is lost.
        tick(&mut out, 16, 2);
        tick(&mut out, 17, 5 * LOG_COMMANDS);
        tick(&mut out, 18, 1);
        out.flush().unwrap();
        let (states, commands) = received(&mut sub);
        assert_eq!(states, vec![16, 17, 18]);
        assert_eq!(
            commands,
            expected_commands(16..19, |k| [2, 5 * LOG_COMMANDS, 1][(k - 16) as usize])
        );
    }
}
