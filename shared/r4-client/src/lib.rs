//! Write an r4 controller as a program of its own.
//!
//! A [`Client`] is one controller instance on a stack's bus: it claims the instance name,
//! receives every State(k) and the trajectory generator's reference window, hands the program
//! one [`Tick`] per State, in order, and sends the program's Command(k). It follows the tick
//! protocol exactly as the built-in `r4-controller` does (which is written with it):
//!
//! - it learns from the State whether the instance is active, about to be, or blending out:
//!   only then is it on the critical path, polls for `poll` before blocking, and wakes the
//!   driver after sending; a standby instance only blocks and may answer late;
//! - in lockstep it waits for Reference(k), so results do not depend on timing; otherwise a
//!   missing reference is held at rest ([`Tick::held`]);
//! - a restarted driver is a new run ([`Tick::new_run`]: reset the law);
//! - States that queued while the program was busy are all handed out (integrators see every
//!   tick), and only the newest one's command is sent.
//!
//! ```no_run
//! let opts = r4_client::Options::from_env()?;
//! let mut client = r4_client::Client::open(&opts)?;
//! while let Some(tick) = client.next_tick()? {
//!     let torque = [0.0; 4]; // the law, from tick.state and tick.reference
//!     client.send(&tick, torque, &[])?;
//! }
//! # Ok::<(), r4_client::ClientError>(())
//! ```
//!
//! The driver stays the judge: it rejects and counts non-finite, stale or unknown commands,
//! saturates over-limit ones, and holds the robot when the active controller falls silent.
//! [`Client::send`] applies the same rules first ([`r4_stack::judge`]), so a bug is reported
//! where it happens.

pub mod env;
pub mod gains;
pub mod params;

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use r4_bus::services::role;
use r4_bus::{
    Bus, BusError, Command, Event, Flow, MAX_ESTIMATES, Name, Notifier, Publisher, Reference,
    RoleClaim, State, Waiter, command_flags, driver_flags,
};
use r4_stack::{Offer, ReferenceHold, ReferenceWindow};

pub use env::{Options, RobotInfo};
pub use gains::UserGains;
pub use r4_bus;
pub use r4_control::Gain;

/// Room for the generator's look-ahead window (it publishes ≤ 2000 ticks ahead).
const REFERENCE_WINDOW: usize = 8192;
/// Lockstep: how long to wait for the first reference of a run (the generator may start late).
const STARTUP_WAIT: Duration = Duration::from_secs(30);
/// States a standby instance may have queued when it wakes (all the State topic allows).
const STATE_BUFFER: usize = r4_bus::services::SHALLOW_BUFFER;
/// Longest single wait, so a stop request ends the loop promptly.
const WAIT_SLICE: Duration = Duration::from_millis(50);

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{var} {problem}")]
    Env { var: &'static str, problem: String },
    #[error("parameter `{key}` {problem}")]
    Param { key: String, problem: String },
    #[error("controller name `{0}` must be 1 to 32 bytes, without NUL")]
    BadName(String),
    #[error(
        "the driver runs at Δt = {driver_dt} s, this controller at {dt} s: start both with the \
         same robot.toml (--config-dir)"
    )]
    PeriodMismatch { driver_dt: f64, dt: f64 },
    #[error("command for tick {tick} refused before sending: {why}")]
    Refused { tick: u64, why: &'static str },
    #[error("cannot start the parameter thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the parameter thread ended at start")]
    ThreadEnded,
    #[error("the program's gain table: {0}")]
    GainTable(&'static str),
}

/// Prints the client's log lines (each live gain change, warnings) as text on stderr, which
/// systemd sends to the instance's journal; `RUST_LOG` filters (default `info`). A program
/// that installs its own `tracing` subscriber does not call it.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// One State(k), with what the program needs to answer it.
#[derive(Clone, Copy, Debug)]
pub struct Tick {
    pub state: State,
    /// Reference(k) as received, or the last reference point held at rest when it did not
    /// come (see [`Tick::held`]).
    pub reference: Reference,
    /// Reference(k) did not come (never in lockstep, unless the generator is gone).
    pub held: bool,
    /// The driver applies this instance's Command(k).
    pub active: bool,
    /// This instance became active at this tick (a law takes over bumplessly here, from
    /// `state.torque_prev`).
    pub activated: bool,
    /// This instance stopped being active at this tick.
    pub deactivated: bool,
    /// A new driver run begins at this tick: reset the law's state.
    pub new_run: bool,
    /// On the critical path: active, about to be, or blended from.
    pub critical: bool,
    /// The driver runs in lockstep.
    pub lockstep: bool,
    /// The newest State received: only its command is sent.
    pub newest: bool,
    /// When this tick was handed out (r4_rt clock, ns), for `compute_ns`.
    handed_ns: u64,
}

/// One controller instance on a stack's bus.
pub struct Client {
    name: Name,
    dt: f64,
    torque_limit: f64,
    poll: Duration,
    lockstep_timeout: Duration,
    bus: Bus,
    _claim: RoleClaim,
    states: Waiter<State>,
    refs: Waiter<Reference>,
    commands: Publisher<Command>,
    ready: Notifier,
    window: ReferenceWindow,
    hold: ReferenceHold,
    /// The driver run seen last, and the one whose period was checked against ours.
    epoch: u64,
    dt_checked: u64,
    active: bool,
    /// Tick at which this instance last stopped being active, while the driver blends.
    deactivated_at: Option<u64>,
    /// States that queued while the program was busy (allocated once), and the next to hand out.
    batch: VecDeque<State>,
    next: usize,
    sent: u64,
    superseded: u64,
    /// The program's own live gains, once it serves them.
    served: Option<Served>,
}

/// A program's live gains and their parameter service ([`Client::serve_gains`]).
struct Served {
    gains: UserGains,
    tuning: r4_stack::tuning::Tuning,
    params: params::ParamLoop,
    _thread: params::ParamThread,
    /// The last tick handed out, whose step is over when the next one is asked for.
    last_tick: Option<u64>,
}

impl Client {
    /// Opens the namespace's bus as instance `opts.name`: claims the name (a second process of
    /// the same instance is refused, naming the first one's pid), and opens every port. Also
    /// installs the SIGTERM/SIGINT handlers that end [`Client::next_tick`].
    pub fn open(opts: &Options) -> Result<Client, ClientError> {
        let name = Name::new(&opts.name).ok_or_else(|| ClientError::BadName(opts.name.clone()))?;
        r4_rt::signals::install().map_err(|e| ClientError::Env {
            var: "signal handlers",
            problem: e.to_string(),
        })?;
        let bus = Bus::open(&opts.namespace, &role::controller(&opts.name))?;
        // One process per instance name: a second one would act as the same controller.
        let claim = bus.claim_role()?;
        let states = bus.waiter::<State>(STATE_BUFFER, Duration::ZERO)?;
        let refs = bus.waiter::<Reference>(r4_bus::services::DEEP_BUFFER, Duration::ZERO)?;
        let commands = bus.publisher::<Command>()?;
        let ready = bus.notifier(Event::COMMAND_READY)?;
        let robot = opts.robot.robot();
        // Under systemd (Type=notify; a no-op elsewhere): the instance's services exist.
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        Ok(Client {
            name,
            dt: opts.robot.dt_s,
            torque_limit: opts.robot.torque_nm,
            poll: opts.poll,
            lockstep_timeout: opts.lockstep_timeout,
            bus,
            _claim: claim,
            states,
            refs,
            commands,
            ready,
            window: ReferenceWindow::new(REFERENCE_WINDOW),
            hold: ReferenceHold::new(robot, opts.robot.dt_s),
            epoch: 0,
            dt_checked: 0,
            active: false,
            deactivated_at: None,
            batch: VecDeque::with_capacity(STATE_BUFFER + 1),
            next: 0,
            sent: 0,
            superseded: 0,
            served: None,
        })
    }

    pub fn name(&self) -> Name {
        self.name
    }

    /// The bus, for anything beyond the tick (status, node listing).
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// Commands sent, and commands not sent because a newer State had come meanwhile.
    pub fn counts(&self) -> (u64, u64) {
        (self.sent, self.superseded)
    }

    /// The next State, in order; `None` once SIGTERM or SIGINT came (and systemd, if it
    /// started the program, is told STOPPING=1). Blocks until a State comes (in slices of
    /// 50 ms, so a stop is seen at once). [`Client::open`] told systemd READY=1.
    pub fn next_tick(&mut self) -> Result<Option<Tick>, ClientError> {
        loop {
            if r4_rt::signals::stop_requested() {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
                return Ok(None);
            }
            if self.next < self.batch.len() {
                if let Some(s) = &mut self.served
                    && let Some(k) = s.last_tick
                {
                    // the program's step of tick k is over: changes go out, requests come in
                    s.params.between_ticks(&mut s.tuning, &s.gains, k);
                }
                let state = self.batch[self.next];
                self.next += 1;
                let newest = self.next == self.batch.len();
                return self.prepare(state, newest).map(Some);
            }
            match self.take_batch() {
                Err(_) if r4_rt::signals::stop_requested() => continue,
                r => r?,
            }
        }
    }

    /// Sends Command(k) = `torque` (N·m) with the program's on-line estimates (at most 12),
    /// after the driver's own rules: finite, for this tick. Over-limit torques are sent, and
    /// the driver saturates and counts them. Only the newest State's command goes out.
    pub fn send(
        &mut self,
        tick: &Tick,
        torque: [f64; 4],
        estimates: &[f64],
    ) -> Result<(), ClientError> {
        let cmd = self.command(tick, torque, estimates);
        match r4_stack::judge(&cmd, tick.state.tick, self.torque_limit) {
            Offer::NotFinite => Err(ClientError::Refused {
                tick: tick.state.tick,
                why: "a torque is NaN or infinite",
            }),
            Offer::Accepted | Offer::Saturated => self.send_command(tick, &cmd),
            _ => Err(ClientError::Refused {
                tick: tick.state.tick,
                why: "the command is not for this tick's State",
            }),
        }
    }

    /// The Command(k) [`Client::send`] would send: flags, the forwarded gripper action (the
    /// driver acts on the active controller's), estimates, compute time.
    pub fn command(&self, tick: &Tick, torque: [f64; 4], estimates: &[f64]) -> Command {
        let mut est = [0.0; MAX_ESTIMATES];
        let n = estimates.len().min(MAX_ESTIMATES);
        est[..n].copy_from_slice(&estimates[..n]);
        let mut flags = 0;
        if tick.active {
            flags |= command_flags::ACTIVE;
        }
        if tick.held {
            flags |= command_flags::REFERENCE_HELD;
        }
        Command {
            tick: tick.state.tick,
            t: tick.state.t,
            torque,
            controller: self.name,
            estimates: est,
            n_estimates: n as u64,
            flags,
            compute_ns: r4_rt::clock::now_ns().saturating_sub(tick.handed_ns),
            gripper: tick.reference.gripper,
        }
    }

    /// Sends a command as it is (no rule applied: the driver judges it). Only the newest
    /// State's command goes out; it wakes the driver when on the critical path or in lockstep.
    pub fn send_command(&mut self, tick: &Tick, cmd: &Command) -> Result<(), ClientError> {
        if !tick.newest {
            self.superseded += 1;
            return Ok(());
        }
        self.commands.send(cmd)?;
        self.sent += 1;
        // Only the critical path wakes the driver; it drains standby commands every tick.
        if tick.critical || tick.lockstep {
            self.ready.notify()?;
        }
        Ok(())
    }

    /// Waits up to 50 ms for a State, then takes every queued one (the newest STATE_BUFFER:
    /// an older backlog is dropped, never grown).
    fn take_batch(&mut self) -> Result<(), ClientError> {
        self.batch.clear();
        self.next = 0;
        let Some(first) = self.states.next(WAIT_SLICE)? else {
            return Ok(());
        };
        let batch = &mut self.batch;
        batch.push_back(first);
        self.states.subscriber().drain(|s| {
            if batch.len() > STATE_BUFFER {
                batch.pop_front();
            }
            batch.push_back(*s);
        })?;
        Ok(())
    }

    /// Serves the program's own live gains: `table` declares them (key, unit, default
    /// bounds), `defaults` are their values where the controller file's `[params]` does not
    /// give them, its `[tunable]` table overrides the bounds. `r4 param` and `r4 foxglove`
    /// then see and change them as a built-in law's; read them with [`Client::gains`] at each
    /// tick. Call once, after [`Client::open`]; it starts the parameter service's thread.
    pub fn serve_gains(
        &mut self,
        table: &'static [Gain],
        defaults: &[f64],
        opts: &Options,
    ) -> Result<(), ClientError> {
        let gains = UserGains::new(table, defaults, opts)?;
        let (params, thread) = params::spawn(&opts.namespace, &opts.name)?;
        self.served = Some(Served {
            tuning: r4_stack::tuning::Tuning::new(self.name, &gains),
            gains,
            params,
            _thread: thread,
            last_tick: None,
        });
        Ok(())
    }

    /// The program's gains for the tick just handed out, in the order of its table (empty
    /// before [`Client::serve_gains`]). A change starts at a tick boundary and, ramped, moves
    /// one step per tick.
    pub fn gains(&self) -> &[f64] {
        self.served.as_ref().map_or(&[], |s| s.gains.values())
    }

    /// Follows the driver, finds Reference(k) (waiting for it in lockstep) and this instance's
    /// role at State(k).
    fn prepare(&mut self, state: State, newest: bool) -> Result<Tick, ClientError> {
        let new_run = self.follow_driver(&state)?;
        if let Some(s) = &mut self.served {
            if new_run {
                s.tuning.reset();
            }
            // gain changes start at a tick boundary, before the program sees State(k)
            s.tuning.advance(state.tick, state.t, &mut s.gains);
            s.last_tick = Some(state.tick);
        }
        let k = state.tick;
        let window = &mut self.window;
        self.refs.subscriber().drain(|r| window.insert(r))?;
        let lockstep = state.driver_flags & driver_flags::LOCKSTEP != 0;
        if lockstep && self.window.get(k).is_none() {
            self.wait_for_reference(k)?;
        }
        let (reference, held) = self.hold.resolve(&state, self.window.get(k));
        let active = state.active == self.name;
        let (activated, deactivated) = (active && !self.active, !active && self.active);
        if activated {
            self.deactivated_at = None;
        } else if deactivated {
            self.deactivated_at = Some(k);
        } else if !active && state.driver_flags & driver_flags::BLENDING == 0 {
            self.deactivated_at = None;
        }
        self.active = active;
        let critical = active
            || state.next_active == self.name
            || (self.deactivated_at.is_some() && state.driver_flags & driver_flags::BLENDING != 0);
        if newest {
            self.states
                .set_poll(if critical { self.poll } else { Duration::ZERO });
        }
        Ok(Tick {
            state,
            reference,
            held,
            active,
            activated,
            deactivated,
            new_run,
            critical,
            lockstep,
            newest,
            handed_ns: r4_rt::clock::now_ns(),
        })
    }

    /// A new driver run starts over; its period must be ours. True at a new run.
    fn follow_driver(&mut self, state: &State) -> Result<bool, ClientError> {
        let mut new_run = false;
        if state.driver_epoch != self.epoch {
            new_run = self.epoch != 0;
            if new_run {
                self.hold.reset();
                self.active = false;
                self.deactivated_at = None;
            }
            self.epoch = state.driver_epoch;
            // iceoryx2 connects a notifier to a new listener at its first notify, and that
            // allocates: a standby controller would otherwise pay it on the control loop at
            // its first activation. One early wake of this driver run's listener (it drains
            // the commands it finds) connects it now.
            self.ready.notify()?;
        }
        if self.dt_checked != self.epoch && state.tick > 0 {
            // State carries t_k = k·Δt of the driver: another Δt (another robot.toml) would
            // make every integral and derivative of this controller wrong.
            let (driver_dt, dt) = (state.t / state.tick as f64, self.dt);
            if ((driver_dt - dt) / dt).abs() > 1e-6 {
                return Err(ClientError::PeriodMismatch { driver_dt, dt });
            }
            self.dt_checked = self.epoch;
        }
        Ok(new_run)
    }

    /// Lockstep: results must not depend on timing, so wait for Reference(k); a generator
    /// gone for longer than the timeout means holding the last point. Slices of 10 ms: a
    /// generator that died (no live node) ends the wait early.
    fn wait_for_reference(&mut self, k: u64) -> Result<(), ClientError> {
        let started = Instant::now();
        let deadline = started + self.lockstep_timeout.max(STARTUP_WAIT);
        while self.window.get(k).is_none()
            && Instant::now() < deadline
            && !r4_rt::signals::stop_requested()
        {
            let slice_end = (Instant::now() + Duration::from_millis(10)).min(deadline);
            let window = &mut self.window;
            let waited = self.refs.wait_until(slice_end, |r| {
                window.insert(r);
                if r.tick >= k {
                    Flow::Done
                } else {
                    Flow::Continue
                }
            });
            match waited {
                Err(_) if r4_rt::signals::stop_requested() => return Ok(()),
                w => w?,
            };
            let gone = started.elapsed() > Duration::from_millis(200)
                && !self.bus.is_alive(role::TRAJGEN).unwrap_or(true);
            let late =
                self.window.last_tick().is_some() && started.elapsed() > self.lockstep_timeout;
            if gone || late {
                break;
            }
        }
        Ok(())
    }
}
