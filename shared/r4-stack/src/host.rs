//! The controller side of the tick: a [`ControllerHost`] runs one law on State(k) and
//! Reference(k); a [`ReferenceWindow`] keeps the references published ahead of time.

use r4_bus::{Command, MAX_ESTIMATES, Name, Reference, State, command_flags};
use r4_control::{ControlInput, Controller};
use r4_model::{Robot, Vector3, Vector4};
use r4_trajectory::{fill_joint_space, held};

use crate::tuning::Tuning;

/// Runs one controller instance. Knows from State(k) whether its output is applied and calls
/// the law's `activate`/`deactivate` at the transitions, so a law takes over bumplessly.
pub struct ControllerHost {
    name: Name,
    law: Box<dyn Controller>,
    hold: ReferenceHold,
    active: bool,
    /// Tick at which this controller last stopped being active.
    deactivated_at: Option<u64>,
    tuning: Tuning,
}

/// Reference(k) when it came; without it, the last reference point held at rest (before any
/// reference, the measured position). Shared by [`ControllerHost`] and `r4-client`.
#[derive(Clone, Debug)]
pub struct ReferenceHold {
    robot: Robot,
    dt: f64,
    last: Option<Reference>,
    held_ticks: u64,
}

impl ReferenceHold {
    pub fn new(robot: Robot, dt: f64) -> ReferenceHold {
        ReferenceHold {
            robot,
            dt,
            last: None,
            held_ticks: 0,
        }
    }

    /// The reference to use at State(k), and whether it is held (Reference(k) did not come).
    pub fn resolve(&mut self, state: &State, received: Option<&Reference>) -> (Reference, bool) {
        if let Some(r) = received.filter(|r| r.tick == state.tick) {
            self.last = Some(*r);
            return (*r, false);
        }
        self.held_ticks += 1;
        let base = *self.last.get_or_insert_with(|| {
            let mut r = Reference {
                x_d: state.x,
                ..Default::default()
            };
            fill_joint_space(&self.robot, &mut r);
            r
        });
        let h = held(&self.robot, &base, state.tick, self.dt);
        self.last = Some(h);
        (h, true)
    }

    /// Forgets the last reference (a new driver run).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Ticks so far for which no reference was available.
    pub fn held_ticks(&self) -> u64 {
        self.held_ticks
    }

    pub fn last(&self) -> Option<Reference> {
        self.last
    }
}

impl ControllerHost {
    pub fn new(name: Name, law: Box<dyn Controller>, robot: Robot, dt: f64) -> ControllerHost {
        ControllerHost {
            name,
            tuning: Tuning::new(name, law.tunable().unwrap_or(&r4_control::NoGains)),
            law,
            hold: ReferenceHold::new(robot, dt),
            active: false,
            deactivated_at: None,
        }
    }

    pub fn name(&self) -> Name {
        self.name
    }

    pub fn law(&self) -> &dyn Controller {
        self.law.as_ref()
    }

    /// The law's live gains: requests, the scenario's schedule, the changes made.
    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    pub fn tuning_mut(&mut self) -> &mut Tuning {
        &mut self.tuning
    }

    /// The live gains' bookkeeping beside the gains themselves, for a parameter service.
    pub fn tuning_and_gains(&mut self) -> (&mut Tuning, &dyn r4_control::Tunable) {
        let gains = self.law.tunable().unwrap_or(&r4_control::NoGains);
        (&mut self.tuning, gains)
    }

    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Was this controller active until a recent swap (it is then blended from)?
    pub fn was_active_recently(&self) -> bool {
        self.active || self.deactivated_at.is_some()
    }

    /// Back to the law's initial state (a restarted driver is a new run).
    pub fn reset(&mut self) {
        self.law.reset();
        self.active = false;
        self.hold.reset();
        self.deactivated_at = None;
        self.tuning.reset();
    }

    /// Ticks so far for which no reference was available (the last point was held).
    pub fn held_ticks(&self) -> u64 {
        self.hold.held_ticks()
    }

    /// Computes Command(k). `reference` is Reference(k) if it arrived; without it the host holds
    /// the last reference point at rest (or the measured position, before any reference).
    /// `None` when the law has no answer (the measured pose is singular): send nothing.
    pub fn step(&mut self, state: &State, reference: Option<&Reference>) -> Option<Command> {
        let (r, was_held) = self.hold.resolve(state, reference);
        // gain changes start at a tick boundary, before the law sees State(k)
        if let Some(gains) = self.law.tunable_mut() {
            self.tuning.advance(state.tick, state.t, gains);
        }
        let mut flags = if was_held {
            command_flags::REFERENCE_HELD
        } else {
            0
        };
        let input = ControlInput {
            state,
            reference: &r,
        };
        let now_active = state.active == self.name;
        if now_active && !self.active {
            self.law.activate(&input, &Vector4::from(state.torque_prev));
            self.deactivated_at = None;
        } else if !now_active && self.active {
            self.law.deactivate();
            self.deactivated_at = Some(state.tick);
        } else if !now_active && state.driver_flags & r4_bus::driver_flags::BLENDING == 0 {
            self.deactivated_at = None;
        }
        self.active = now_active;
        if now_active {
            flags |= command_flags::ACTIVE;
        }
        let torque = self.law.update(&input).ok()?;
        let est = self.law.estimates();
        let mut estimates = [0.0; MAX_ESTIMATES];
        let n = est.len().min(MAX_ESTIMATES);
        estimates[..n].copy_from_slice(&est[..n]);
        Some(Command {
            tick: state.tick,
            t: state.t,
            torque: torque.into(),
            controller: self.name,
            estimates,
            n_estimates: n as u64,
            flags,
            compute_ns: 0,
            gripper: r.gripper,
        })
    }

    /// The held reference a host would use now (for tests and diagnostics).
    pub fn last_reference(&self) -> Option<Reference> {
        self.hold.last()
    }
}

/// The references a controller has received, by tick, in a fixed ring: the trajectory
/// generator publishes ahead of the driver, so a controller looks Reference(k) up when State(k)
/// arrives. A newer plan (restarted generator) replaces an older one tick by tick.
pub struct ReferenceWindow {
    ring: Box<[Reference]>,
    valid: Box<[bool]>,
    newest: Option<u64>,
}

impl ReferenceWindow {
    /// `capacity` must exceed the generator's look-ahead window.
    pub fn new(capacity: usize) -> ReferenceWindow {
        ReferenceWindow {
            ring: vec![Reference::default(); capacity.max(1)].into_boxed_slice(),
            valid: vec![false; capacity.max(1)].into_boxed_slice(),
            newest: None,
        }
    }

    #[inline]
    pub fn insert(&mut self, r: &Reference) {
        let i = (r.tick % self.ring.len() as u64) as usize;
        let old = &self.ring[i];
        // Keep a newer plan's reference over an older plan's for the same tick.
        if self.valid[i] && old.tick == r.tick && old.plan_epoch > r.plan_epoch {
            return;
        }
        self.ring[i] = *r;
        self.valid[i] = true;
        self.newest = Some(self.newest.map_or(r.tick, |n| n.max(r.tick)));
    }

    /// The newest tick received so far (None before the first reference).
    pub fn last_tick(&self) -> Option<u64> {
        self.newest
    }

    #[inline]
    pub fn get(&self, tick: u64) -> Option<&Reference> {
        let i = (tick % self.ring.len() as u64) as usize;
        (self.valid[i] && self.ring[i].tick == tick).then(|| &self.ring[i])
    }
}

/// Where the reference would hold: x_d of the reference, as a vector.
pub fn reference_point(r: &Reference) -> Vector3<f64> {
    Vector3::from(r.x_d)
}
