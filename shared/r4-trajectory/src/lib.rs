//! The pick-and-place plan of the paper (section IV; docs/model.md, "Trajectory"), tick by tick.
//!
//! A [`Plan`] starts at a tick from the robot's measured position: first an approach move to the
//! cycle's start point (so the reference never jumps), then `cycles` cycles of four moves of
//! duration T each, then it holds the final point. [`Plan::reference`] fills a bus
//! [`Reference`] for any tick, with joint-space references from the model. Pure: no clock.

use r4_bus::{Reference, gripper, segment};
use r4_model::{KinError, Robot, Vector3};
use serde::{Deserialize, Serialize};

/// The quintic s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and its first two derivatives with respect to τ.
#[inline]
pub fn quintic(tau: f64) -> (f64, f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let t2 = t * t;
    let t3 = t2 * t;
    (
        t3 * (10.0 - 15.0 * t + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * t + t2),
        60.0 * t * (1.0 - 3.0 * t + 2.0 * t2),
    )
}

/// Peak acceleration of a quintic move of length `d` in time `t`: (10/√3)·D/T².
pub fn quintic_peak_accel(d: f64, t: f64) -> f64 {
    10.0 / 3f64.sqrt() * d / (t * t)
}

/// The cycle of the paper: four moves through four x-y corners at height z.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CycleSpec {
    /// The x-y corners in order: pick 1, place 1, pick 2, place 2 (m). Move i goes from corner
    /// i to corner i+1 (the fourth back to the first).
    pub corners_xy: [[f64; 2]; 4],
    /// Working height of the corners, m.
    pub z: f64,
    /// Rise of the z arch in the middle of each move, m.
    pub arch_height_m: f64,
    /// Duration T of one move, s.
    pub move_time_s: f64,
    /// Number of cycles (0 is allowed only for "repeat forever" in the trajectory daemon).
    pub cycles: u64,
}

/// The slow move from wherever the robot is to the cycle's start point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproachSpec {
    /// Peak acceleration of the approach quintic, m/s².
    pub max_accel_mps2: f64,
    /// Shortest approach, s.
    pub min_time_s: f64,
    /// A robot closer than this to the start point starts the cycle directly, m.
    pub skip_below_m: f64,
}

/// Why a plan cannot be made.
#[derive(Clone, Debug, PartialEq)]
pub enum PlanError {
    Unreachable { what: String, err: KinError },
    BadTiming(String),
}

impl std::fmt::Display for PlanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlanError::Unreachable { what, err } => write!(f, "{what}: {err}"),
            PlanError::BadTiming(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for PlanError {}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Move {
    from: Vector3<f64>,
    to: Vector3<f64>,
    start_tick: u64,
    ticks: u64,
    /// Arch height (0 for the approach, which is a straight line).
    arch: f64,
}

impl Move {
    /// Position, velocity, acceleration at tick k (clamped to the move).
    fn eval(&self, k: u64, dt: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let t_move = self.ticks as f64 * dt;
        let tau = (k.saturating_sub(self.start_tick)) as f64 / self.ticks as f64;
        let (s, sd, sdd) = quintic(tau);
        let d = self.to - self.from;
        let mut x = self.from + d * s;
        let mut v = d * (sd / t_move);
        let mut a = d * (sdd / (t_move * t_move));
        if self.arch != 0.0 {
            // z rises by h: s(2τ) on the first half, s(2 − 2τ) on the second (chosen;
            // docs/model.md, "Trajectory").
            let (zs, zsd, zsdd) = if tau <= 0.5 {
                let (a0, a1, a2) = quintic(2.0 * tau);
                (a0, 2.0 * a1, 4.0 * a2)
            } else {
                let (a0, a1, a2) = quintic(2.0 - 2.0 * tau);
                (a0, -2.0 * a1, 4.0 * a2)
            };
            x.z += self.arch * zs;
            v.z += self.arch * zsd / t_move;
            a.z += self.arch * zsdd / (t_move * t_move);
        }
        (x, v, a)
    }
}

/// A whole plan: approach, cycles, final hold.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    robot: Robot,
    dt: f64,
    start_tick: u64,
    approach: Option<Move>,
    cycle: CycleSpec,
    move_ticks: u64,
    cycles_start_tick: u64,
    epoch: u64,
}

impl Plan {
    /// Plans from measured position `x0` at tick `start_tick`. Checks that every point of the
    /// plan is reachable (with `margin`, 0..1) before any motion.
    #[allow(clippy::too_many_arguments)]
    // the plan is its scenario's parts, each named at the call
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn new(
        robot: Robot,
        dt: f64,
        cycle: CycleSpec,
        approach: ApproachSpec,
        x0: Vector3<f64>,
        start_tick: u64,
        epoch: u64,
        margin: f64,
    ) -> Result<Plan, PlanError> {
        if !(dt > 0.0) {
            return Err(PlanError::BadTiming(format!(
                "Δt = {dt} s must be positive"
            )));
        }
        let ticks_f = cycle.move_time_s / dt;
        let move_ticks = ticks_f.round() as u64;
        if move_ticks < 2 || (ticks_f - move_ticks as f64).abs() > 1e-6 {
            return Err(PlanError::BadTiming(format!(
                "move time {} s is not a whole number (≥ 2) of control periods of {dt} s",
                cycle.move_time_s
            )));
        }
        let start = Vector3::new(cycle.corners_xy[0][0], cycle.corners_xy[0][1], cycle.z);
        let d = (start - x0).norm();
        let approach_move = if d > approach.skip_below_m {
            let t = approach
                .min_time_s
                .max((10.0 / 3f64.sqrt() * d / approach.max_accel_mps2).sqrt());
            let ticks = ((t / dt).ceil() as u64).max(2);
            Some(Move {
                from: x0,
                to: start,
                start_tick,
                ticks,
                arch: 0.0,
            })
        } else {
            None
        };
        let cycles_start_tick = start_tick + approach_move.map_or(0, |m| m.ticks);
        let plan = Plan {
            robot,
            dt,
            start_tick,
            approach: approach_move,
            cycle,
            move_ticks,
            cycles_start_tick,
            epoch,
        };
        plan.check_reachable(margin)?;
        Ok(plan)
    }

    fn corner(&self, i: usize) -> Vector3<f64> {
        let c = self.cycle.corners_xy[i % 4];
        Vector3::new(c[0], c[1], self.cycle.z)
    }

    fn check_reachable(&self, margin: f64) -> Result<(), PlanError> {
        for i in 0..4 {
            self.robot
                .check_reachable(&self.corner(i), margin)
                .map_err(|err| PlanError::Unreachable {
                    what: format!("corner {} of the cycle", i + 1),
                    err,
                })?;
        }
        // Every point the reference will visit: one cycle (they repeat) and the approach.
        let end = self.cycles_start_tick + 4 * self.move_ticks;
        for k in self.start_tick..=end {
            let (x, _, _) = self.eval(k);
            self.robot
                .check_reachable(&x, margin)
                .map_err(|err| PlanError::Unreachable {
                    what: format!("the reference at tick {k}"),
                    err,
                })?;
        }
        Ok(())
    }

    /// Last tick of the motion (the final point is reached here); u64::MAX repeats forever.
    pub fn end_tick(&self) -> u64 {
        if self.cycle.cycles == 0 {
            u64::MAX
        } else {
            self.cycles_start_tick + self.cycle.cycles * 4 * self.move_ticks
        }
    }

    pub fn start_tick(&self) -> u64 {
        self.start_tick
    }

    /// First tick of the first cycle (the approach ends here).
    pub fn cycles_start_tick(&self) -> u64 {
        self.cycles_start_tick
    }

    pub fn move_ticks(&self) -> u64 {
        self.move_ticks
    }

    /// (segment, cycle, move) at tick k.
    fn locate(&self, k: u64) -> (u64, u64, Option<Move>) {
        if k < self.cycles_start_tick {
            return (segment::APPROACH, 0, self.approach);
        }
        if k >= self.end_tick() {
            return (segment::HOLD, self.cycle.cycles.saturating_sub(1), None);
        }
        let j = (k - self.cycles_start_tick) / self.move_ticks;
        let cycle = j / 4;
        let i = (j % 4) as usize;
        let m = Move {
            from: self.corner(i),
            to: self.corner(i + 1),
            start_tick: self.cycles_start_tick + j * self.move_ticks,
            ticks: self.move_ticks,
            arch: self.cycle.arch_height_m,
        };
        (i as u64 + 1, cycle, Some(m))
    }

    fn eval(&self, k: u64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        match self.locate(k) {
            (_, _, Some(m)) => m.eval(k, self.dt),
            // Before the plan starts and after it ends, hold the nearest end point at rest.
            _ if k < self.start_tick => (
                self.approach.map_or(self.corner(0), |m| m.from),
                Vector3::zeros(),
                Vector3::zeros(),
            ),
            _ => (self.corner(0), Vector3::zeros(), Vector3::zeros()),
        }
    }

    /// The gripper event at tick k: PICK when a loaded move starts (moves 1 and 3 start at the
    /// pick points), PLACE when an empty one starts, and PLACE at the end of the plan.
    pub fn gripper_event(&self, k: u64) -> u64 {
        if k < self.cycles_start_tick || self.move_ticks == 0 {
            return gripper::NONE;
        }
        if k == self.end_tick() {
            return gripper::PLACE;
        }
        if k > self.end_tick() || !(k - self.cycles_start_tick).is_multiple_of(self.move_ticks) {
            return gripper::NONE;
        }
        match ((k - self.cycles_start_tick) / self.move_ticks) % 4 {
            0 | 2 => gripper::PICK,
            _ => gripper::PLACE,
        }
    }

    /// Reference(k), joint space included.
    pub fn reference(&self, k: u64) -> Reference {
        let (x, v, a) = self.eval(k);
        let (seg, cycle, _) = self.locate(k);
        let seg = if k < self.start_tick {
            segment::HOLD
        } else {
            seg
        };
        let mut r = Reference {
            tick: k,
            t: k as f64 * self.dt,
            x_d: x.into(),
            x_dot_d: v.into(),
            x_ddot_d: a.into(),
            segment: seg,
            cycle,
            gripper: self.gripper_event(k),
            plan_epoch: self.epoch,
            plan_end_tick: self.end_tick(),
            ..Default::default()
        };
        fill_joint_space(&self.robot, &mut r);
        r
    }

    /// The largest ‖ẍ_d‖ of one cycle (the cycles repeat), m/s², sampled at every tick.
    pub fn peak_accel(&self) -> f64 {
        let mut peak: f64 = 0.0;
        for k in self.cycles_start_tick..self.cycles_start_tick + 4 * self.move_ticks {
            let (_, _, a) = self.eval(k);
            peak = peak.max(a.norm());
        }
        peak
    }
}

/// Fills q_d, q̇_d, q̈_d of a reference from its Cartesian part. The plan was checked reachable,
/// so a failure here means the reference was not made by a plan; it is then left at zero.
pub fn fill_joint_space(robot: &Robot, r: &mut Reference) {
    let x = Vector3::from(r.x_d);
    let v = Vector3::from(r.x_dot_d);
    let a = Vector3::from(r.x_ddot_d);
    let Ok(pose) = robot.pose(&x) else { return };
    let (jm, jd) = (pose.jm(), pose.jm_dot(&v));
    r.q_d = pose.q().into();
    r.q_dot_d = (jm * v).into();
    r.q_ddot_d = (jm * a + jd * v).into();
}

/// A reference that holds `r`'s position at rest (used when the trajectory generator is gone).
pub fn held(robot: &Robot, r: &Reference, k: u64, dt: f64) -> Reference {
    let mut h = Reference {
        tick: k,
        t: k as f64 * dt,
        x_d: r.x_d,
        segment: segment::HOLD,
        cycle: r.cycle,
        plan_epoch: r.plan_epoch,
        plan_end_tick: r.plan_end_tick,
        ..Default::default()
    };
    fill_joint_space(robot, &mut h);
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_cycle(t: f64) -> CycleSpec {
        CycleSpec {
            corners_xy: [[-0.1, 0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, -0.1]],
            z: -0.55,
            arch_height_m: 0.025,
            move_time_s: t,
            cycles: 2,
        }
    }

    const APPROACH: ApproachSpec = ApproachSpec {
        max_accel_mps2: 2.0,
        min_time_s: 0.2,
        skip_below_m: 1e-5,
    };

    #[test]
    fn quintic_peak_acceleration_is_ten_over_root_three_d_over_t_squared() {
        let (d, t) = (0.283, 0.08);
        let n = 200_000;
        let peak = (0..=n)
            .map(|i| quintic(i as f64 / n as f64).2.abs())
            .fold(0.0, f64::max)
            * d
            / (t * t);
        let formula = quintic_peak_accel(d, t);
        assert!(
            (peak - formula).abs() < 1e-6 * formula,
            "{peak} vs {formula}"
        );
        assert!((formula - 255.0).abs() < 1.0, "26 G case: {formula}");
    }

    #[test]
    fn plan_peak_acceleration_matches_the_diagonal_move() {
        for (t, expect) in [(0.08, 255.0), (0.1, 163.0)] {
            let plan = Plan::new(
                Robot::paper(),
                1e-4,
                paper_cycle(t),
                APPROACH,
                Vector3::new(-0.1, 0.1, -0.55),
                0,
                1,
                0.02,
            )
            .unwrap();
            let xy_formula = quintic_peak_accel(0.2 * 2f64.sqrt(), t);
            assert!((xy_formula - expect).abs() < 1.0);
            // The z arch adds its own acceleration, so the 3-D peak is at least the x-y one.
            assert!(
                plan.peak_accel() >= xy_formula * 0.999,
                "{} < {xy_formula}",
                plan.peak_accel()
            );
        }
    }

    #[test]
    fn reference_is_continuous_and_starts_from_the_measured_point() {
        let x0 = Vector3::new(0.05, 0.02, -0.52);
        let plan = Plan::new(
            Robot::paper(),
            1e-4,
            paper_cycle(0.1),
            APPROACH,
            x0,
            10,
            1,
            0.02,
        )
        .unwrap();
        let r0 = plan.reference(10);
        assert!((Vector3::from(r0.x_d) - x0).norm() < 1e-15);
        assert_eq!(Vector3::from(r0.x_dot_d), Vector3::zeros());
        let mut prev = plan.reference(0);
        let mut max_dx: f64 = 0.0;
        for k in 1..plan.end_tick() + 100 {
            let r = plan.reference(k);
            let dx = (Vector3::from(r.x_d) - Vector3::from(prev.x_d)).norm();
            let dv = (Vector3::from(r.x_dot_d) - Vector3::from(prev.x_dot_d)).norm();
            max_dx = max_dx.max(dx);
            // No jump: positions move by at most v_max·Δt (peak 1.875·D/T = 5.3 m/s here),
            // velocities by at most a_max·Δt.
            assert!(dx < 6.0 * 1e-4, "position jump {dx} at tick {k}");
            assert!(dv < 300.0 * 1e-4, "velocity jump {dv} at tick {k}");
            prev = r;
        }
        let last = plan.reference(plan.end_tick());
        assert!((Vector3::from(last.x_d) - Vector3::new(-0.1, 0.1, -0.55)).norm() < 1e-12);
        assert_eq!(plan.reference(plan.end_tick() + 5).segment, segment::HOLD);
    }

    #[test]
    fn joint_references_are_consistent_with_the_model() {
        let plan = Plan::new(
            Robot::paper(),
            1e-4,
            paper_cycle(0.08),
            APPROACH,
            Vector3::new(-0.1, 0.1, -0.55),
            0,
            1,
            0.02,
        )
        .unwrap();
        let r = plan.reference(plan.cycles_start_tick() + 300);
        let x = Vector3::from(r.x_d);
        let q = Robot::paper().ik(&x).unwrap();
        for i in 0..4 {
            assert!((r.q_d[i] - q[i]).abs() < 1e-12);
        }
        // q̇_d by central difference of q_d over one tick.
        let (a, b) = (plan.reference(r.tick - 1), plan.reference(r.tick + 1));
        for i in 0..4 {
            let fd = (b.q_d[i] - a.q_d[i]) / 2e-4;
            assert!(
                (fd - r.q_dot_d[i]).abs() < 1e-3 * (1.0 + fd.abs()),
                "{fd} vs {}",
                r.q_dot_d[i]
            );
            let fdd = (b.q_dot_d[i] - a.q_dot_d[i]) / 2e-4;
            assert!(
                (fdd - r.q_ddot_d[i]).abs() < 1e-2 * (1.0 + fdd.abs()),
                "{fdd} vs {}",
                r.q_ddot_d[i]
            );
        }
    }

    #[test]
    fn gripper_picks_at_picks_and_places_at_places() {
        let plan = Plan::new(
            Robot::paper(),
            1e-4,
            paper_cycle(0.1),
            APPROACH,
            Vector3::new(-0.1, 0.1, -0.55),
            0,
            1,
            0.02,
        )
        .unwrap();
        let s = plan.cycles_start_tick();
        let n = plan.move_ticks();
        assert_eq!(plan.gripper_event(s), gripper::PICK);
        assert_eq!(plan.gripper_event(s + n), gripper::PLACE);
        assert_eq!(plan.gripper_event(s + 2 * n), gripper::PICK);
        assert_eq!(plan.gripper_event(s + 3 * n), gripper::PLACE);
        assert_eq!(plan.gripper_event(s + 1), gripper::NONE);
        assert_eq!(plan.gripper_event(plan.end_tick()), gripper::PLACE);
    }

    #[test]
    fn unreachable_plans_are_refused_before_motion() {
        let mut c = paper_cycle(0.1);
        c.corners_xy[2] = [0.6, 0.1];
        let err = Plan::new(
            Robot::paper(),
            1e-4,
            c,
            APPROACH,
            Vector3::new(-0.1, 0.1, -0.55),
            0,
            1,
            0.02,
        )
        .unwrap_err();
        assert!(err.to_string().contains("unreachable"), "{err}");
        assert!(err.to_string().contains("corner 3"), "{err}");
    }

    #[test]
    fn move_time_must_be_whole_ticks() {
        let err = Plan::new(
            Robot::paper(),
            1e-4,
            paper_cycle(0.10005),
            APPROACH,
            Vector3::new(-0.1, 0.1, -0.55),
            0,
            1,
            0.02,
        )
        .unwrap_err();
        assert!(matches!(err, PlanError::BadTiming(_)));
    }
}
