//! The safety supervisor's judgement (issue 29, the pure part): every tick, after the active
//! controller's command is checked and before the robot's write, it compares the measured
//! state (and the reference the controllers follow) with the limits and latches a stop when a
//! limit is crossed *or will be* before the robot can brake.
//!
//! Why predictive: a joint at q̇ stops within q̇²/(2·a) at deceleration a, so the position that
//! matters is q + sign(q̇)·q̇²/(2·a), not q. A stop decided when q itself reaches the limit
//! (what the simulator's "plate left its workspace" fault does today) comes a braking distance
//! too late. The same holds for the plate: it stops at x + ẋ·|ẋ|/(2·a_x).
//!
//! Pure: a function of (state, reference, limits) plus a latched state machine
//! (`Ok → Stopping → Stopped → Ok on reset`), fixed size, no allocation, no clock. What a stop
//! does to the torque (category 0, 1, 2) is the driver's; [`Supervisor::action`] says which.
//! `DriverCore` runs it every tick between the command checks and the robot's write
//! (docs/safety.md); its limits are robot.toml's `[safety]`.
//!
//! Every comparison is written `!(value <= limit)`: a NaN figure is then a violation, never
//! within a limit (hence clippy's `neg_cmp_op_on_partial_ord` allowed in this module).
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use r4_bus::{N_DOF, N_JOINTS, State, safety_kind};
use r4_config::SafetySettings;

/// The limits the supervisor holds the robot to (robot.toml `[safety]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub joint_min_rad: [f64; N_JOINTS],
    pub joint_max_rad: [f64; N_JOINTS],
    pub joint_speed_max_rad_s: [f64; N_JOINTS],
    /// The deceleration a stop can count on at each joint, rad/s² (the braking distance).
    pub joint_decel_rad_s2: [f64; N_JOINTS],
    /// The workspace of the measured plate: a cylinder about the z axis.
    pub workspace_radius_m: f64,
    pub workspace_z_min_m: f64,
    pub workspace_z_max_m: f64,
    /// The deceleration a stop can count on at the plate, m/s².
    pub plate_decel_m_s2: f64,
    /// The stop's hold: its damping, N·s/m (it brakes with the motors' full torque).
    pub stop_damping_n_s_m: f64,
    /// |x_d − x| beyond this stops the robot, always (not only after a swap).
    pub tracking_error_max_m: f64,
    /// The tracking error is judged from this many ticks after a transition (a switch, a
    /// blend, a resume out of the hold) on, when the reference and the robot have met again.
    pub tracking_settle_ticks: u64,
    pub stop_category: StopCategory,
    /// How long a category 1 stop holds before the torque goes off, ticks.
    pub controlled_stop_ticks: u64,
}

impl Limits {
    /// The limits of robot.toml's `[safety]` (validated by the loader).
    pub fn from_settings(s: &SafetySettings) -> Limits {
        Limits {
            joint_min_rad: s.joint_min_rad,
            joint_max_rad: s.joint_max_rad,
            joint_speed_max_rad_s: s.joint_speed_max_rad_s,
            joint_decel_rad_s2: s.joint_decel_rad_s2,
            workspace_radius_m: s.workspace_radius_m,
            workspace_z_min_m: s.workspace_z_min_m,
            workspace_z_max_m: s.workspace_z_max_m,
            plate_decel_m_s2: s.plate_decel_m_s2,
            stop_damping_n_s_m: s.stop_damping_n_s_m,
            tracking_error_max_m: s.tracking_error_max_m,
            tracking_settle_ticks: s.tracking_settle_ticks,
            stop_category: StopCategory::from_code(s.stop_category as u64)
                .unwrap_or(StopCategory::Zero),
            controlled_stop_ticks: s.controlled_stop_ticks,
        }
    }
}

/// IEC 60204-1's stop categories.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum StopCategory {
    /// Torque off at once.
    Zero,
    /// A controlled stop (the damped hold), then torque off.
    One,
    /// A controlled stop, torque kept: the damped hold.
    Two,
}

impl StopCategory {
    /// 0, 1 or 2 (anything else: None).
    pub fn from_code(code: u64) -> Option<StopCategory> {
        match code {
            0 => Some(StopCategory::Zero),
            1 => Some(StopCategory::One),
            2 => Some(StopCategory::Two),
            _ => None,
        }
    }

    pub fn code(self) -> u64 {
        self as u64
    }
}

/// What crossed a limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    JointPosition,
    JointSpeed,
    Workspace,
    Tracking,
    Reference,
    Operator,
    Estop,
}

impl Kind {
    /// Its [`safety_kind`] code on the bus.
    pub fn code(self) -> u64 {
        match self {
            Kind::JointPosition => safety_kind::JOINT_POSITION,
            Kind::JointSpeed => safety_kind::JOINT_SPEED,
            Kind::Workspace => safety_kind::WORKSPACE,
            Kind::Tracking => safety_kind::TRACKING,
            Kind::Reference => safety_kind::REFERENCE,
            Kind::Operator => safety_kind::OPERATOR,
            Kind::Estop => safety_kind::ESTOP,
        }
    }

    /// The name `r4 status --json` and `r4 run --json` give it.
    pub fn label(self) -> &'static str {
        safety_kind::label(self.code())
    }
}

/// One crossed limit: what, where, the figure and its bound, at which tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Violation {
    pub kind: Kind,
    /// The joint, for a joint limit.
    pub joint: Option<usize>,
    pub value: f64,
    pub limit: f64,
    pub tick: u64,
}

/// The supervisor's latched state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SafetyState {
    Ok,
    /// A category 1 stop in its controlled phase, since `since`.
    Stopping {
        cause: Violation,
        since: u64,
    },
    Stopped {
        cause: Violation,
    },
}

/// What the driver applies this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// The active controller's (checked) command.
    Pass,
    /// The damped hold.
    Hold,
    /// No torque (EtherCAT: quick stop or disable voltage).
    TorqueOff,
}

/// Where a joint stops when it brakes at `decel` from `q` at `q_dot`.
pub fn stopping_position(q: f64, q_dot: f64, decel: f64) -> f64 {
    q + q_dot * q_dot.abs() / (2.0 * decel)
}

impl Limits {
    /// The first limit the measured `state` crosses or will cross while braking, in a fixed
    /// order (joint positions, joint speeds, the workspace), so one state always gives one
    /// answer. A joint's speed is judged where it will be at the next tick (extrapolated from
    /// `q_dot_prev`, the previous tick's): the stop takes effect a tick after the state it
    /// judges.
    pub fn check_state(&self, state: &State, q_dot_prev: &[f64; N_JOINTS]) -> Option<Violation> {
        let v = |kind, joint, value, limit| Violation {
            kind,
            joint,
            value,
            limit,
            tick: state.tick,
        };
        for j in 0..N_JOINTS {
            let stop = stopping_position(state.q[j], state.q_dot[j], self.joint_decel_rad_s2[j]);
            if !(stop <= self.joint_max_rad[j]) {
                return Some(v(Kind::JointPosition, Some(j), stop, self.joint_max_rad[j]));
            }
            if !(stop >= self.joint_min_rad[j]) {
                return Some(v(Kind::JointPosition, Some(j), stop, self.joint_min_rad[j]));
            }
        }
        for (j, (&q_dot, &prev)) in state.q_dot.iter().zip(q_dot_prev).enumerate() {
            let max = self.joint_speed_max_rad_s[j];
            let next = 2.0 * q_dot - prev;
            let worst = if next.abs() > q_dot.abs() {
                next
            } else {
                q_dot
            };
            if !(worst.abs() <= max) {
                return Some(v(Kind::JointSpeed, Some(j), worst, max));
            }
        }
        let stop: [f64; N_DOF] = std::array::from_fn(|i| {
            stopping_position(state.x[i], state.x_dot[i], self.plate_decel_m_s2)
        });
        self.outside_workspace(&stop, Kind::Workspace, state.tick)
    }

    /// A reference point beyond the workspace (checked before a controller follows it).
    pub fn check_reference(&self, x_d: &[f64; N_DOF], tick: u64) -> Option<Violation> {
        self.outside_workspace(x_d, Kind::Reference, tick)
    }

    /// The tracking error |x_d − x| of `state` beyond its bound.
    pub fn check_tracking(&self, state: &State, x_d: &[f64; N_DOF]) -> Option<Violation> {
        let e = (0..N_DOF)
            .map(|i| (x_d[i] - state.x[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        (!(e <= self.tracking_error_max_m)).then_some(Violation {
            kind: Kind::Tracking,
            joint: None,
            value: e,
            limit: self.tracking_error_max_m,
            tick: state.tick,
        })
    }

    /// The workspace's verdict on `p`: its `joint` names the coordinate (0 the radius, 2 the
    /// height, as [`safety_kind::AXIS_RADIUS`] and [`safety_kind::AXIS_HEIGHT`]).
    fn outside_workspace(&self, p: &[f64; N_DOF], kind: Kind, tick: u64) -> Option<Violation> {
        let v = |axis: u64, value, limit| Violation {
            kind,
            joint: Some(axis as usize),
            value,
            limit,
            tick,
        };
        let (radius, height) = (safety_kind::AXIS_RADIUS, safety_kind::AXIS_HEIGHT);
        let r = p[0].hypot(p[1]);
        if !(r <= self.workspace_radius_m) {
            return Some(v(radius, r, self.workspace_radius_m));
        }
        if !(p[2] >= self.workspace_z_min_m) {
            return Some(v(height, p[2], self.workspace_z_min_m));
        }
        if !(p[2] <= self.workspace_z_max_m) {
            return Some(v(height, p[2], self.workspace_z_max_m));
        }
        None
    }
}

/// The latched supervisor of one driver.
#[derive(Clone, Copy, Debug)]
pub struct Supervisor {
    limits: Limits,
    state: SafetyState,
    /// The category of the stop latched (the configured one, or the operator's).
    category: StopCategory,
    /// The previous tick's joint speeds (the speed check's extrapolation).
    q_dot_prev: [f64; N_JOINTS],
    /// Stops latched since start.
    stops: u64,
    /// The newest stop's cause (kept after a reset, for the status).
    last: Option<Violation>,
}

impl Supervisor {
    pub fn new(limits: Limits) -> Supervisor {
        Supervisor {
            limits,
            state: SafetyState::Ok,
            category: limits.stop_category,
            q_dot_prev: [0.0; N_JOINTS],
            stops: 0,
            last: None,
        }
    }

    /// The newest stop's cause, latched or since reset.
    pub fn last_cause(&self) -> Option<Violation> {
        self.last
    }

    /// The category of the latched stop (meaningful while not [`SafetyState::Ok`]).
    pub fn category(&self) -> StopCategory {
        self.category
    }

    /// Stops latched since start.
    pub fn stops(&self) -> u64 {
        self.stops
    }

    pub fn state(&self) -> SafetyState {
        self.state
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Judges tick `state.tick` and returns what the driver applies. `x_d` is the reference
    /// of the tick while a controller is active (judged against the workspace); None in the
    /// driver's hold, which follows none. `track`: the tracking error |x_d − x| is judged too
    /// (the driver says when: a controller's own torque applied, settled after a transition).
    /// A stop latches: nothing a controller, a swap or a parameter does clears it, only
    /// [`Supervisor::reset`].
    pub fn tick(&mut self, state: &State, x_d: Option<&[f64; N_DOF]>, track: bool) -> Action {
        if self.state == SafetyState::Ok {
            let found = self
                .limits
                .check_state(state, &self.q_dot_prev)
                .or_else(|| {
                    let x_d = x_d?;
                    let l = &self.limits;
                    l.check_reference(x_d, state.tick)
                        .or_else(|| l.check_tracking(state, x_d).filter(|_| track))
                });
            if let Some(cause) = found {
                self.stop(cause, self.limits.stop_category);
            }
        }
        self.q_dot_prev = state.q_dot;
        if let SafetyState::Stopping { cause, since } = self.state
            && state.tick >= since + self.limits.controlled_stop_ticks
        {
            self.state = SafetyState::Stopped { cause };
        }
        self.action()
    }

    /// An operator's or an emergency-stop input's stop at `tick`, of `category` (the
    /// configured one when None). An emergency stop is category 0 or 1 (IEC 60204-1 allows
    /// no other): a configured 2 becomes 1. While stopped, a more severe category escalates
    /// the latched stop (its cause stays the first one); a milder one changes nothing.
    pub fn request_stop(&mut self, kind: Kind, category: Option<StopCategory>, tick: u64) {
        let mut category = category.unwrap_or(self.limits.stop_category);
        if kind == Kind::Estop {
            category = category.min(StopCategory::One);
        }
        if self.state != SafetyState::Ok {
            if category < self.category {
                self.category = category;
                if let SafetyState::Stopping { cause, .. } = self.state
                    && category == StopCategory::Zero
                {
                    self.state = SafetyState::Stopped { cause };
                }
            }
            return;
        }
        let cause = Violation {
            kind,
            joint: None,
            value: 0.0,
            limit: 0.0,
            tick,
        };
        self.stop(cause, category);
    }

    fn stop(&mut self, cause: Violation, category: StopCategory) {
        self.stops += 1;
        self.last = Some(cause);
        self.category = category;
        self.state = match category {
            StopCategory::One => SafetyState::Stopping {
                cause,
                since: cause.tick,
            },
            StopCategory::Zero | StopCategory::Two => SafetyState::Stopped { cause },
        };
    }

    /// What the driver applies in the current state.
    pub fn action(&self) -> Action {
        match (self.state, self.category) {
            (SafetyState::Ok, _) => Action::Pass,
            (SafetyState::Stopping { .. }, _) => Action::Hold,
            (SafetyState::Stopped { .. }, StopCategory::Two) => Action::Hold,
            (SafetyState::Stopped { .. }, _) => Action::TorqueOff,
        }
    }

    /// Clears a stop, refused with the violation that persists: the measured state still
    /// beyond a limit (judged at rest-or-moving as every tick), or the emergency-stop input
    /// still pressed. After a reset the driver holds the pose until a controller is
    /// activated again, make before break.
    pub fn reset(&mut self, state: &State, estop_pressed: bool) -> Result<(), Violation> {
        if estop_pressed {
            return Err(Violation {
                kind: Kind::Estop,
                joint: None,
                value: 1.0,
                limit: 0.0,
                tick: state.tick,
            });
        }
        if let Some(v) = self.limits.check_state(state, &state.q_dot) {
            return Err(v);
        }
        self.state = SafetyState::Ok;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            joint_min_rad: [-0.2; N_JOINTS],
            joint_max_rad: [1.4; N_JOINTS],
            joint_speed_max_rad_s: [30.0; N_JOINTS],
            joint_decel_rad_s2: [1000.0; N_JOINTS],
            workspace_radius_m: 0.25,
            workspace_z_min_m: -0.75,
            workspace_z_max_m: -0.40,
            plate_decel_m_s2: 200.0,
            stop_damping_n_s_m: 300.0,
            tracking_error_max_m: 0.02,
            tracking_settle_ticks: 0,
            stop_category: StopCategory::Two,
            controlled_stop_ticks: 100,
        }
    }

    /// A state at rest at the workspace's centre, joints at 0.47 rad.
    fn at_rest(tick: u64) -> State {
        State {
            tick,
            q: [0.47; N_JOINTS],
            x: [0.0, 0.0, -0.55],
            ..State::default()
        }
    }

    #[test]
    fn a_joint_is_stopped_a_braking_distance_before_its_limit_not_at_it() {
        let l = limits();
        // 1.3 rad at 20 rad/s: 0.1 rad from the limit, 0.2 rad of braking at 1000 rad/s².
        let mut s = at_rest(7);
        s.q[2] = 1.3;
        s.q_dot[2] = 20.0;
        let v = l
            .check_state(&s, &s.q_dot)
            .expect("stopped before the limit");
        assert_eq!((v.kind, v.joint, v.tick), (Kind::JointPosition, Some(2), 7));
        assert!((v.value - 1.5).abs() < 1e-12 && v.limit == 1.4, "{v:?}");
        // The same place moving away from the limit is fine.
        s.q_dot[2] = -20.0;
        assert_eq!(l.check_state(&s, &s.q_dot), None);
        // And toward the lower one it is judged against that one.
        s.q[2] = -0.1;
        let v = l.check_state(&s, &s.q_dot).expect("the lower limit");
        assert_eq!(v.limit, -0.2, "{v:?}");
    }

    #[test]
    fn speeds_the_plate_the_reference_and_the_tracking_error_are_each_judged() {
        let l = limits();
        let mut s = at_rest(1);
        s.q[1] = 0.0;
        s.q_dot[1] = -31.0;
        // −31 rad/s brakes over 0.48 rad: from 0 past −0.2, a position verdict first.
        assert_eq!(
            l.check_state(&s, &s.q_dot).unwrap().kind,
            Kind::JointPosition
        );
        s.q[1] = 1.0;
        let v = l.check_state(&s, &s.q_dot).unwrap();
        assert_eq!(
            (v.kind, v.joint, v.value),
            (Kind::JointSpeed, Some(1), -31.0)
        );
        let mut s = at_rest(1);
        s.x = [0.2, 0.0, -0.55];
        s.x_dot = [10.0, 0.0, 0.0]; // stops 0.25 m further out
        assert_eq!(l.check_state(&s, &s.q_dot).unwrap().kind, Kind::Workspace);
        let s = at_rest(1);
        assert_eq!(
            l.check_reference(&[0.0, 0.0, -0.3], 1).unwrap().kind,
            Kind::Reference
        );
        let v = l.check_tracking(&s, &[0.0, 0.03, -0.55]).unwrap();
        assert!((v.value - 0.03).abs() < 1e-12, "{v:?}");
        assert_eq!(l.check_tracking(&s, &[0.0, 0.01, -0.55]), None);
        // NaN is never within a limit.
        let mut s = at_rest(1);
        s.q_dot[0] = f64::NAN;
        assert!(l.check_state(&s, &s.q_dot).is_some());
    }

    #[test]
    fn a_stop_latches_until_a_reset_that_is_refused_while_the_cause_persists() {
        let mut sup = Supervisor::new(limits());
        assert_eq!(sup.tick(&at_rest(0), None, false), Action::Pass);
        let mut bad = at_rest(1);
        bad.q[0] = 1.45;
        assert_eq!(
            sup.tick(&bad, None, false),
            Action::Hold,
            "category 2: the hold"
        );
        // Back within the limits, still stopped: only a reset clears it.
        assert_eq!(sup.tick(&at_rest(2), None, false), Action::Hold);
        let refused = sup.reset(&bad, false).expect_err("the cause persists");
        assert_eq!(refused.kind, Kind::JointPosition);
        assert!(matches!(sup.state(), SafetyState::Stopped { .. }));
        sup.reset(&at_rest(3), false).expect("cleared");
        assert_eq!(sup.tick(&at_rest(4), None, false), Action::Pass);
    }

    #[test]
    fn category_one_holds_then_takes_the_torque_off_and_zero_at_once() {
        let mut l = limits();
        l.stop_category = StopCategory::One;
        let mut sup = Supervisor::new(l);
        sup.request_stop(Kind::Operator, None, 10);
        assert_eq!(sup.tick(&at_rest(10), None, false), Action::Hold);
        assert_eq!(sup.tick(&at_rest(109), None, false), Action::Hold);
        assert_eq!(sup.tick(&at_rest(110), None, false), Action::TorqueOff);
        let mut sup = Supervisor::new(limits());
        sup.request_stop(Kind::Estop, Some(StopCategory::Zero), 5);
        assert_eq!(sup.tick(&at_rest(5), None, false), Action::TorqueOff);
        match sup.state() {
            SafetyState::Stopped { cause } => {
                assert_eq!((cause.kind, cause.tick), (Kind::Estop, 5))
            }
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn the_same_states_give_the_same_stop_on_the_same_tick() {
        let run = || {
            let mut sup = Supervisor::new(limits());
            (0..200u64)
                .map(|k| {
                    let mut s = at_rest(k);
                    s.q_dot[3] = 0.2 * k as f64; // speeding up
                    s.q[3] = 0.47 + 0.0001 * (k * k) as f64;
                    sup.tick(&s, None, false)
                })
                .position(|a| a != Action::Pass)
        };
        let first = run().expect("it stops");
        assert_eq!(run(), Some(first));
    }
}
