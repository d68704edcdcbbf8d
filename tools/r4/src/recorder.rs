//! Assembles ticks from the bus the way the in-process simulation sees them, for `r4 run`'s
//! metrics and trace hash: tick k is complete when State(k+1) has arrived (its `torque_prev`
//! is the torque applied over tick k). Samples of tick k are all published before State(k+1),
//! so draining States first and the other topics after never misses one.

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use r4_bus::{segment, Bus, Command, DriverStatus, Name, Reference, State, Subscriber, Truth};
use r4_metrics::Report;
use r4_stack::sim::RunRecorder;
use r4_stack::ReferenceWindow;

pub struct Recorder {
    states: Subscriber<State>,
    refs: Subscriber<Reference>,
    commands: Subscriber<Command>,
    truths: Subscriber<Truth>,
    statuses: Subscriber<DriverStatus>,
    listener: r4_bus::Listener,
    pending: VecDeque<State>,
    window: ReferenceWindow,
    cmds: HashMap<(u64, Name), Command>,
    truth: HashMap<u64, Truth>,
    rec: Option<RunRecorder>,
    next_tick: u64,
    pub gaps: u64,
    pub missing_references: u64,
    pub last_status: Option<DriverStatus>,
    /// When the first and the newest State arrived: the stack's steady rate, start-up excluded.
    pub first_state_at: Option<std::time::Instant>,
    pub last_state_at: Option<std::time::Instant>,
    pub states_seen: u64,
}

const DEEP: usize = r4_bus::services::DEEP_BUFFER;

impl Recorder {
    pub fn new(bus: &Bus, rec: RunRecorder) -> Result<Recorder, String> {
        let e = |e: r4_bus::BusError| e.to_string();
        Ok(Recorder {
            states: bus.subscriber::<State>(DEEP).map_err(e)?,
            refs: bus.subscriber::<Reference>(DEEP).map_err(e)?,
            commands: bus.subscriber::<Command>(DEEP).map_err(e)?,
            truths: bus.subscriber::<Truth>(DEEP).map_err(e)?,
            statuses: bus.subscriber::<DriverStatus>(64).map_err(e)?,
            listener: bus.listener(r4_bus::Event::STATE_READY).map_err(e)?,
            pending: VecDeque::new(),
            window: ReferenceWindow::new(DEEP),
            cmds: HashMap::new(),
            truth: HashMap::new(),
            rec: Some(rec),
            next_tick: 0,
            gaps: 0,
            missing_references: 0,
            last_status: None,
            first_state_at: None,
            last_state_at: None,
            states_seen: 0,
        })
    }

    /// Ticks fully recorded so far.
    pub fn ticks(&self) -> u64 {
        self.next_tick
    }

    /// Waits up to `timeout` for news, then takes everything queued.
    pub fn pump(&mut self, timeout: Duration) -> Result<(), String> {
        let _ = self.listener.timed_wait(timeout);
        let mut new_states = Vec::new();
        self.states.drain(|s| new_states.push(*s)).map_err(|e| e.to_string())?;
        self.refs.drain(|r| self.window.insert(r)).map_err(|e| e.to_string())?;
        let cmds = &mut self.cmds;
        self.commands.drain(|c| {
            cmds.insert((c.tick, c.controller), *c);
        })
        .map_err(|e| e.to_string())?;
        let truth = &mut self.truth;
        self.truths.drain(|t| {
            truth.insert(t.tick, *t);
        })
        .map_err(|e| e.to_string())?;
        let last = &mut self.last_status;
        self.statuses.drain(|s| *last = Some(*s)).map_err(|e| e.to_string())?;
        if !new_states.is_empty() {
            let now = std::time::Instant::now();
            self.first_state_at.get_or_insert(now);
            self.last_state_at = Some(now);
            self.states_seen += new_states.len() as u64;
        }
        for s in new_states {
            if let Some(prev) = self.pending.back() {
                if s.tick != prev.tick + 1 {
                    self.gaps += s.tick.saturating_sub(prev.tick + 1).max(1);
                }
            }
            self.pending.push_back(s);
        }
        while self.pending.len() >= 2 {
            let s = self.pending.pop_front().unwrap_or_default();
            let applied = self.pending.front().map(|n| n.torque_prev).unwrap_or_default();
            self.record(&s, &applied);
        }
        Ok(())
    }

    fn record(&mut self, s: &State, applied: &[f64; 4]) {
        let k = s.tick;
        if k != self.next_tick {
            // Only lost samples make this happen; the gap is counted above.
            self.next_tick = k;
        }
        let reference = match self.window.get(k) {
            Some(r) => *r,
            None => {
                self.missing_references += 1;
                Reference { tick: k, segment: segment::HOLD, ..Default::default() }
            }
        };
        let active = self.cmds.remove(&(k, s.active));
        self.cmds.retain(|(t, _), _| *t > k);
        let truth = self.truth.remove(&k);
        if let Some(rec) = &mut self.rec {
            rec.record(s, &reference, applied, active.as_ref(), truth.as_ref());
        }
        self.next_tick = k + 1;
    }

    pub fn finish(&mut self, scenario: &str, controller: &str, peak_accel: f64) -> Option<Report> {
        self.rec.take().map(|r| r.finish(scenario, controller, peak_accel))
    }
}

impl Recorder {
    /// Ticks per second between the first and the newest State seen.
    pub fn steady_ticks_per_s(&self) -> Option<f64> {
        let (a, b) = (self.first_state_at?, self.last_state_at?);
        let dt = b.duration_since(a).as_secs_f64();
        (dt > 0.0 && self.states_seen > 1).then(|| (self.states_seen - 1) as f64 / dt)
    }
}
