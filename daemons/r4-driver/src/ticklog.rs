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
