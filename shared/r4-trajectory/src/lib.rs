//! The references r4 follows, tick by tick: the pick-and-place plan of the paper (section IV;
//! docs/model.md, "Trajectory") and the jobs sent from outside.
//!
//! A [`Plan`] is a sequence of segments from a start tick and a measured position — moves with
//! the quintic profile and the z arch, dwells, smooth stops — optionally followed by the
//! paper's cycle of four moves repeated `cycles` times; then it holds the final point. A
//! scenario's plan ([`Plan::new`]) is its approach move followed by its cycles; a job list's
//! ([`Plan::from_jobs`], [`job`]) is the segments of its jobs, and a job list written like a
//! scenario's plan gives the same references bit for bit. [`Plan::reference`] fills a bus
//! [`Reference`] for any tick, with joint-space references from the model; [`check`] judges a
//! plan against the robot's limits before anything moves. Pure: no clock.

pub mod check;
pub mod job;
mod stop;

use r4_bus::{Reference, gripper, segment};
use r4_model::{KinError, Robot, Vector3};
use serde::{Deserialize, Serialize};
use smallvec::SmallVec;

pub use job::{Job, Timing};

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

impl CycleSpec {
    /// Corner i (taken modulo 4) at the working height.
    pub fn corner(&self, i: usize) -> Vector3<f64> {
        let c = self.corners_xy[i % 4];
        Vector3::new(c[0], c[1], self.z)
    }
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
    Unreachable {
        what: String,
        err: KinError,
    },
    BadTiming(String),
    /// A job that cannot be planned (its values), or a plan that cannot take it.
    BadJob(String),
}

impl std::fmt::Display for PlanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlanError::Unreachable { what, err } => write!(f, "{what}: {err}"),
            PlanError::BadTiming(s) | PlanError::BadJob(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for PlanError {}

/// What a segment does between its first tick and the next segment's.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Shape {
    /// A quintic move, with the z arch if `arch` ≠ 0.
    Move {
        from: Vector3<f64>,
        to: Vector3<f64>,
        arch: f64,
    },
    /// At rest at a point.
    Dwell { at: Vector3<f64> },
    /// From a point, velocity and acceleration to rest ([`stop`]).
    Stop(stop::Stop),
}

/// A piece of a plan: ticks `start_tick .. start_tick + len`, of a shape that lasts `ticks`
/// (`len` is shorter when the plan was cut during it).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Segment {
    start_tick: u64,
    ticks: u64,
    len: u64,
    shape: Shape,
    /// The Reference's `segment` and `cycle` during it.
    label: (u64, u64),
}

impl Segment {
    fn end_tick(&self) -> u64 {
        self.start_tick + self.len
    }

    /// Position, velocity, acceleration at tick k (clamped to the segment).
    fn eval(&self, k: u64, dt: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        match self.shape {
            Shape::Move { from, to, arch } => eval_move(
                from,
                to,
                arch,
                k.saturating_sub(self.start_tick),
                self.ticks,
                dt,
            ),
            Shape::Dwell { at } => (at, Vector3::zeros(), Vector3::zeros()),
            Shape::Stop(s) => s.eval(k.saturating_sub(self.start_tick), dt),
        }
    }

    /// Where it ends, at rest.
    fn end_point(&self) -> Vector3<f64> {
        match self.shape {
            Shape::Move { to, .. } => to,
            Shape::Dwell { at } => at,
            Shape::Stop(s) => s.end_point(),
        }
    }
}

/// A move from `from` to `to` of `ticks` ticks, `i` ticks after its start (clamped to it).
fn eval_move(
    from: Vector3<f64>,
    to: Vector3<f64>,
    arch: f64,
    i: u64,
    ticks: u64,
    dt: f64,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let t_move = ticks as f64 * dt;
    let tau = i as f64 / ticks as f64;
    let (s, sd, sdd) = quintic(tau);
    let d = to - from;
    let mut x = from + d * s;
    let mut v = d * (sd / t_move);
    let mut a = d * (sdd / (t_move * t_move));
    if arch != 0.0 {
        // z rises by h: s(2τ) on the first half, s(2 − 2τ) on the second (chosen;
        // docs/model.md, "Trajectory").
        let (zs, zsd, zsdd) = if tau <= 0.5 {
            let (a0, a1, a2) = quintic(2.0 * tau);
            (a0, 2.0 * a1, 4.0 * a2)
        } else {
            let (a0, a1, a2) = quintic(2.0 - 2.0 * tau);
            (a0, -2.0 * a1, 4.0 * a2)
        };
        x.z += arch * zs;
        v.z += arch * zsd / t_move;
        a.z += arch * zsdd / (t_move * t_move);
    }
    (x, v, a)
}

/// A gripper event of a plan's segments: `code` ([`gripper`]) at `tick`, and the payload a
/// PICK takes, kg.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperEvent {
    pub tick: u64,
    pub code: u64,
    pub payload_kg: f64,
}

/// The paper's cycle after the segments: four moves of `move_ticks` each, `spec.cycles` times
/// (0: forever).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cycles {
    spec: CycleSpec,
    move_ticks: u64,
    start_tick: u64,
}

/// Segments and gripper events a [`Plan`] holds without allocating.
pub const INLINE_SEGMENTS: usize = 8;

/// A whole plan: segments, the cycles, the final hold.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    robot: Robot,
    dt: f64,
    start_tick: u64,
    epoch: u64,
    /// Held before the start.
    start_point: Vector3<f64>,
    /// Contiguous from `start_tick`, in tick order. Inline up to [`INLINE_SEGMENTS`]: a
    /// scenario's plan (its approach) is made on an event in the generator's real-time loop
    /// and must not allocate.
    segments: SmallVec<[Segment; INLINE_SEGMENTS]>,
    /// The gripper events of the segments, in tick order.
    events: SmallVec<[GripperEvent; INLINE_SEGMENTS]>,
    cycles: Option<Cycles>,
    /// The payload the cycles' PICKs take, kg.
    cycle_payload_kg: f64,
    /// Held after the end.
    end_point: Vector3<f64>,
    /// Arched moves so far: the next one's label (docs/model.md, "Jobs").
    arched: u64,
}

/// Whole ticks of a duration: exact to 1e-6 when it is one, else rounded up; at least 2.
fn ticks_of(t: f64, dt: f64) -> u64 {
    let f = t / dt;
    let r = f.round();
    let n = if (f - r).abs() <= 1e-6 { r } else { f.ceil() };
    (n as u64).max(2)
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
        let ticks_f = cycle.move_time_s / dt;
        let move_ticks = ticks_f.round() as u64;
        if dt > 0.0 && (move_ticks < 2 || (ticks_f - move_ticks as f64).abs() > 1e-6) {
            return Err(PlanError::BadTiming(format!(
                "move time {} s is not a whole number (≥ 2) of control periods of {dt} s",
                cycle.move_time_s
            )));
        }
        // The approach is the plan's first job: a straight move, timed by its peak
        // acceleration, none when the robot is already there.
        let first = Job::Move {
            to: cycle.corner(0).into(),
            timing: Timing::Accel {
                max_accel_mps2: approach.max_accel_mps2,
                min_time_s: approach.min_time_s,
            },
            arch_m: 0.0,
            skip_below_m: approach.skip_below_m,
        };
        let mut plan = Plan::from_jobs(robot, dt, &[first], x0, start_tick, epoch)?;
        if plan.segments.is_empty() {
            plan.start_point = cycle.corner(0);
        }
        plan.cycles = Some(Cycles {
            spec: cycle,
            move_ticks,
            start_tick: plan.segments_end(),
        });
        plan.end_point = cycle.corner(0);
        plan.check_reachable(margin)?;
        Ok(plan)
    }

    /// Plans the jobs in order from `x0` at tick `start_tick` (no check: see [`check`]).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn from_jobs(
        robot: Robot,
        dt: f64,
        jobs: &[Job],
        x0: Vector3<f64>,
        start_tick: u64,
        epoch: u64,
    ) -> Result<Plan, PlanError> {
        if !(dt > 0.0) {
            return Err(PlanError::BadTiming(format!(
                "Δt = {dt} s must be positive"
            )));
        }
        let mut plan = Plan {
            robot,
            dt,
            start_tick,
            epoch,
            start_point: x0,
            segments: SmallVec::new(),
            events: SmallVec::new(),
            cycles: None,
            cycle_payload_kg: 0.0,
            end_point: x0,
            arched: 0,
        };
        for j in jobs {
            plan.push(j)?;
        }
        Ok(plan)
    }

    /// The payload each of the cycles' PICKs takes, kg (a scenario's `gripper_payload_kg`).
    pub fn with_cycle_payload(mut self, kg: f64) -> Plan {
        self.cycle_payload_kg = kg;
        self
    }

    /// Appends a job at the plan's end; returns its first and end ticks. A plan with cycles
    /// takes no jobs.
    pub fn push(&mut self, job: &Job) -> Result<(u64, u64), PlanError> {
        if self.cycles.is_some() {
            return Err(PlanError::BadJob(
                "a scenario's plan takes no jobs after its cycles".into(),
            ));
        }
        let first = self.segments_end();
        job.plan_into(self)?;
        Ok((first, self.segments_end()))
    }

    /// Holds the end point at rest until tick k (a plan that ended before k: the next job
    /// starts at k). A plan with cycles, or one that ends at or after k, is left as it is.
    pub fn hold_until(&mut self, k: u64) {
        let end = self.segments_end();
        if self.cycles.is_none() && k > end {
            self.add(k - end, Shape::Dwell { at: self.end_point });
        }
    }

    /// The tick the segments end at (the plan's start tick when it has none).
    fn segments_end(&self) -> u64 {
        self.segments
            .last()
            .map_or(self.start_tick, Segment::end_tick)
    }

    /// Appends a segment of `ticks` ticks at the end (none when `ticks` is 0).
    fn add(&mut self, ticks: u64, shape: Shape) {
        if ticks == 0 {
            return;
        }
        let cycle = self.arched / 4;
        let label = match shape {
            Shape::Move { arch, .. } if arch != 0.0 => {
                self.arched += 1;
                ((self.arched - 1) % 4 + 1, cycle)
            }
            Shape::Move { .. } => (segment::APPROACH, cycle),
            _ => (segment::HOLD, self.arched.saturating_sub(1) / 4),
        };
        let start_tick = self.segments_end();
        let seg = Segment {
            start_tick,
            ticks,
            len: ticks,
            shape,
            label,
        };
        self.end_point = seg.end_point();
        self.segments.push(seg);
    }

    /// A gripper event at the end of the segments so far.
    fn add_event(&mut self, code: u64, payload_kg: f64) {
        let tick = self.segments_end();
        self.events.retain(|e| e.tick != tick);
        self.events.push(GripperEvent {
            tick,
            code,
            payload_kg,
        });
    }

    fn corner(&self, i: usize) -> Vector3<f64> {
        self.cycles.map_or(self.end_point, |c| c.spec.corner(i))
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
        // Every point the reference will visit: one cycle (they repeat) and the segments.
        for k in self.start_tick..=self.checked_end() {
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

    /// The last tick a check has to look at: the segments and one cycle (the cycles repeat).
    pub fn checked_end(&self) -> u64 {
        match self.cycles {
            Some(c) => c.start_tick + 4 * c.move_ticks,
            None => self.end_tick(),
        }
    }

    /// Last tick of the motion (the final point is reached here); u64::MAX repeats forever.
    pub fn end_tick(&self) -> u64 {
        match self.cycles {
            Some(c) => self.end_tick_of(c),
            None => self.segments_end(),
        }
    }

    pub fn start_tick(&self) -> u64 {
        self.start_tick
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The point held after the end.
    pub fn end_point(&self) -> Vector3<f64> {
        self.end_point
    }

    /// First tick of the first cycle (the segments end here).
    pub fn cycles_start_tick(&self) -> u64 {
        self.segments_end()
    }

    /// Ticks of one of the cycles' moves (0 for a plan without cycles).
    pub fn move_ticks(&self) -> u64 {
        self.cycles.map_or(0, |c| c.move_ticks)
    }

    /// The segment or cycle move at tick k, with its label; None before the start and after
    /// the end.
    fn locate(&self, k: u64) -> Option<Segment> {
        if k < self.start_tick || k >= self.end_tick() {
            return None;
        }
        let seg_end = self.segments_end();
        if k < seg_end {
            let i = self.segments.partition_point(|s| s.end_tick() <= k);
            return self.segments.get(i).copied();
        }
        let c = self.cycles?;
        let j = (k - c.start_tick) / c.move_ticks;
        let i = (j % 4) as usize;
        Some(Segment {
            start_tick: c.start_tick + j * c.move_ticks,
            ticks: c.move_ticks,
            len: c.move_ticks,
            shape: Shape::Move {
                from: c.spec.corner(i),
                to: c.spec.corner(i + 1),
                arch: c.spec.arch_height_m,
            },
            label: (i as u64 + 1, j / 4),
        })
    }

    /// The label after the end.
    fn end_label(&self) -> (u64, u64) {
        match self.cycles {
            Some(c) => (segment::HOLD, c.spec.cycles.saturating_sub(1)),
            None => (segment::HOLD, self.segments.last().map_or(0, |s| s.label.1)),
        }
    }

    fn eval(&self, k: u64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        match self.locate(k) {
            Some(s) => s.eval(k, self.dt),
            // Before the plan starts and after it ends, hold the nearest end point at rest.
            None if k < self.start_tick => (self.start_point, Vector3::zeros(), Vector3::zeros()),
            None => (self.end_point, Vector3::zeros(), Vector3::zeros()),
        }
    }

    /// Position, velocity and acceleration of the reference at tick k.
    pub fn motion(&self, k: u64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        self.eval(k)
    }

    /// The gripper event at tick k and the payload a PICK takes: the segments' own (a
    /// pick-and-place job's PICK when it leaves its pick point, PLACE when it reaches its
    /// place point); in the cycles, PICK when a loaded move starts (moves 1 and 3 start at the
    /// pick points), PLACE when an empty one starts; and PLACE at the end of the plan.
    pub fn gripper(&self, k: u64) -> (u64, f64) {
        if k == self.end_tick() && k > self.start_tick {
            return (gripper::PLACE, 0.0);
        }
        let seg_end = self.segments_end();
        if k < seg_end || self.cycles.is_none() {
            let i = self.events.partition_point(|e| e.tick < k);
            return match self.events.get(i) {
                Some(e) if e.tick == k => (e.code, e.payload_kg),
                _ => (gripper::NONE, 0.0),
            };
        }
        let Some(c) = self.cycles.filter(|_| k < self.end_tick()) else {
            return (gripper::NONE, 0.0);
        };
        if !(k - c.start_tick).is_multiple_of(c.move_ticks) {
            return (gripper::NONE, 0.0);
        }
        match ((k - c.start_tick) / c.move_ticks) % 4 {
            0 | 2 => (gripper::PICK, self.cycle_payload_kg),
            _ => (gripper::PLACE, 0.0),
        }
    }

    /// The gripper event at tick k ([`Plan::gripper`]).
    pub fn gripper_event(&self, k: u64) -> u64 {
        self.gripper(k).0
    }

    /// Reference(k), joint space included.
    pub fn reference(&self, k: u64) -> Reference {
        let (x, v, a) = self.eval(k);
        let (seg, cycle) = match self.locate(k) {
            Some(s) => s.label,
            None if k < self.start_tick => (segment::HOLD, 0),
            None => self.end_label(),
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

    /// The largest ‖ẍ_d‖ of the tracked moves (arched, segments 1..=4; of one cycle, since the
    /// cycles repeat), or of the whole plan when it has none, m/s², sampled at every tick.
    pub fn peak_accel(&self) -> f64 {
        let (mut tracked, mut all): (f64, f64) = (0.0, 0.0);
        for k in self.start_tick..self.checked_end() {
            let Some(s) = self.locate(k) else { continue };
            let a = s.eval(k, self.dt).2.norm();
            all = all.max(a);
            if (1..=4).contains(&s.label.0) {
                tracked = tracked.max(a);
            }
        }
        if tracked > 0.0 { tracked } else { all }
    }

    /// Cuts the plan at tick k: everything from k on is dropped, and a smooth stop from the
    /// reference's motion at k to rest takes its place (decelerating at most `decel_mps2`
    /// more than its acceleration at k, with no more jerk than the segment it stops;
    /// docs/model.md, "The smooth stop"). The cycles end too. Returns the stop's end tick.
    pub fn stop_at(&mut self, k: u64, decel_mps2: f64) -> u64 {
        let k = k.max(self.start_tick);
        let (x, v, a) = self.eval(k);
        let jerk = self.locate(k).map_or(0.0, |s| self.peak_jerk(&s));
        self.truncate(k);
        let s = stop::Stop::new(x, v, a, decel_mps2, jerk, self.dt);
        self.add(s.ticks(), Shape::Stop(s));
        self.segments_end()
    }

    /// The largest ‖Δẍ‖/Δt between two ticks of a segment, m/s³.
    fn peak_jerk(&self, s: &Segment) -> f64 {
        let mut prev = s.eval(s.start_tick, self.dt).2;
        let mut peak: f64 = 0.0;
        for k in s.start_tick + 1..=s.start_tick + s.ticks {
            let a = s.eval(k, self.dt).2;
            peak = peak.max((a - prev).norm() / self.dt);
            prev = a;
        }
        peak
    }

    /// Ends the plan at the end of the segment running at tick k (a stop at the end of the
    /// current move; at once when none runs); returns the end tick.
    pub fn finish_current(&mut self, k: u64) -> u64 {
        let end = match self.locate(k) {
            Some(s) => s.end_tick(),
            None => k.clamp(self.start_tick, self.end_tick()),
        };
        self.truncate(end);
        end
    }

    /// Drops everything from tick k on (the cycles become segments up to k); the plan holds
    /// its reference at k afterwards.
    fn truncate(&mut self, k: u64) {
        let at = self.eval(k).0;
        if let Some(c) = self.cycles.take() {
            let mut j = 0;
            while c.start_tick + j * c.move_ticks < k.min(self.end_tick_of(c)) {
                let i = (j % 4) as usize;
                let code = if i.is_multiple_of(2) {
                    gripper::PICK
                } else {
                    gripper::PLACE
                };
                let kg = if code == gripper::PICK {
                    self.cycle_payload_kg
                } else {
                    0.0
                };
                self.add_event(code, kg);
                let shape = Shape::Move {
                    from: c.spec.corner(i),
                    to: c.spec.corner(i + 1),
                    arch: c.spec.arch_height_m,
                };
                self.add(c.move_ticks, shape);
                j += 1;
            }
        }
        self.segments.retain(|s| s.start_tick < k);
        if let Some(last) = self.segments.last_mut()
            && last.end_tick() > k
        {
            // cut short: the shape keeps its timing and ends at k
            last.len = k - last.start_tick;
        }
        self.events.retain(|e| e.tick < k);
        self.end_point = at;
    }

    fn end_tick_of(&self, c: Cycles) -> u64 {
        if c.spec.cycles == 0 {
            u64::MAX
        } else {
            c.start_tick + c.spec.cycles * 4 * c.move_ticks
        }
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

    /// The default scenario's plan as jobs: the approach as a straight move timed by its
    /// acceleration, then pick-and-place jobs through the corners, then the move back.
    fn paper_jobs(c: &CycleSpec, a: &ApproachSpec) -> Vec<Job> {
        let corner = |i: usize| -> [f64; 3] { c.corner(i).into() };
        let timing = Timing::Time(c.move_time_s);
        let mut jobs = vec![Job::Move {
            to: corner(0),
            timing: Timing::Accel {
                max_accel_mps2: a.max_accel_mps2,
                min_time_s: a.min_time_s,
            },
            arch_m: 0.0,
            skip_below_m: a.skip_below_m,
        }];
        for _ in 0..c.cycles {
            for i in [0, 2] {
                jobs.push(Job::PickPlace {
                    pick: corner(i),
                    place: corner(i + 1),
                    payload_kg: 0.2,
                    dwell_s: 0.0,
                    timing,
                    arch_m: c.arch_height_m,
                    skip_below_m: a.skip_below_m,
                });
            }
        }
        jobs.push(Job::Move {
            to: corner(0),
            timing,
            arch_m: c.arch_height_m,
            skip_below_m: a.skip_below_m,
        });
        jobs
    }

    #[test]
    fn a_scenario_as_jobs_gives_the_same_references_bit_for_bit() {
        for x0 in [
            Vector3::new(-0.1, 0.1, -0.55),
            Vector3::new(0.05, 0.02, -0.52),
        ] {
            let c = paper_cycle(0.1);
            let scenario = Plan::new(Robot::paper(), 1e-4, c, APPROACH, x0, 7, 3, 0.02)
                .unwrap()
                .with_cycle_payload(0.2);
            let jobs = paper_jobs(&c, &APPROACH);
            let plan = Plan::from_jobs(Robot::paper(), 1e-4, &jobs, x0, 7, 3).unwrap();
            assert_eq!(plan.end_tick(), scenario.end_tick());
            for k in 0..scenario.end_tick() + 50 {
                assert_eq!(plan.reference(k), scenario.reference(k), "tick {k}");
                assert_eq!(plan.gripper(k), scenario.gripper(k), "tick {k}");
            }
            assert_eq!(plan.peak_accel(), scenario.peak_accel());
        }
    }

    #[test]
    fn jobs_appended_one_by_one_are_the_list_planned_at_once() {
        let c = paper_cycle(0.1);
        let jobs = paper_jobs(&c, &APPROACH);
        let x0 = Vector3::new(0.05, 0.02, -0.52);
        let whole = Plan::from_jobs(Robot::paper(), 1e-4, &jobs, x0, 0, 1).unwrap();
        let mut one = Plan::from_jobs(Robot::paper(), 1e-4, &[], x0, 0, 1).unwrap();
        let mut spans = Vec::new();
        for j in &jobs {
            spans.push(one.push(j).unwrap());
        }
        assert_eq!(one, whole);
        // each job starts where the one before ends
        assert!(spans.windows(2).all(|w| w[0].1 == w[1].0), "{spans:?}");
    }

    #[test]
    fn a_pick_and_place_dwells_at_both_ends_and_carries_its_payload_between() {
        let x0 = Vector3::new(0.0, 0.0, -0.55);
        let job = Job::PickPlace {
            pick: [0.05, 0.0, -0.55],
            place: [-0.05, 0.05, -0.53],
            payload_kg: 0.3,
            dwell_s: 0.01,
            timing: Timing::Time(0.1),
            arch_m: 0.02,
            skip_below_m: 1e-5,
        };
        let mut plan = Plan::from_jobs(Robot::paper(), 1e-4, &[], x0, 100, 1).unwrap();
        let (first, end) = plan.push(&job).unwrap();
        assert_eq!((first, end), (100, 100 + 1000 + 100 + 1000 + 100));
        assert_eq!(plan.gripper(100 + 1100), (gripper::PICK, 0.3));
        assert_eq!(plan.gripper(100 + 2100).0, gripper::PLACE);
        let r = plan.reference(100 + 1050);
        assert_eq!(r.x_d, [0.05, 0.0, -0.55], "dwelling at the pick point");
        assert_eq!(r.x_dot_d, [0.0; 3]);
        assert_eq!(
            Vector3::from(plan.reference(end).x_d),
            Vector3::new(-0.05, 0.05, -0.53)
        );
        // the arch: 2 cm above the straight line at the middle of the move
        let mid = plan.reference(100 + 1100 + 500);
        assert!((mid.x_d[2] - (-0.54 + 0.02)).abs() < 1e-9, "{:?}", mid.x_d);
    }

    #[test]
    fn a_move_timed_by_acceleration_peaks_below_it_arch_included() {
        let x0 = Vector3::new(0.0, 0.0, -0.55);
        let job = Job::Move {
            to: [0.1, 0.05, -0.53],
            timing: Timing::Accel {
                max_accel_mps2: 20.0,
                min_time_s: 0.0,
            },
            arch_m: 0.025,
            skip_below_m: 1e-5,
        };
        let plan = Plan::from_jobs(Robot::paper(), 1e-4, &[job], x0, 0, 1).unwrap();
        let peak = plan.peak_accel();
        assert!(peak <= 20.0 && peak > 10.0, "peak {peak} m/s²");
    }

    #[test]
    fn a_smooth_stop_mid_move_keeps_the_acceleration_continuous() {
        let c = paper_cycle(0.1);
        let x0 = Vector3::new(-0.1, 0.1, -0.55);
        let mut plan = Plan::new(Robot::paper(), 1e-4, c, APPROACH, x0, 0, 1, 0.02).unwrap();
        let s = plan.cycles_start_tick();
        let k = s + 1300;
        let before = plan.reference(k - 1);
        let end = plan.stop_at(k, 150.0);
        assert!(end > k && end < k + 1000, "stop ends at {end}");
        assert_eq!(plan.end_tick(), end);
        // The largest acceleration change per tick during the stop is no larger than the
        // moves' own.
        let step = |p: &Plan, a: u64, b: u64| {
            (a..b)
                .map(|k| {
                    let (x, y) = (p.reference(k), p.reference(k + 1));
                    (Vector3::from(y.x_ddot_d) - Vector3::from(x.x_ddot_d)).norm()
                })
                .fold(0.0, f64::max)
        };
        let moving = step(&plan, s, k - 1);
        let stopping = step(&plan, k - 1, end + 10);
        assert!(stopping <= moving, "{stopping} > {moving} m/s² per tick");
        let after = plan.reference(k - 1);
        assert_eq!(
            (after.x_d, after.x_dot_d, after.x_ddot_d),
            (before.x_d, before.x_dot_d, before.x_ddot_d),
            "nothing before the stop changes"
        );
        let last = plan.reference(end + 5);
        assert_eq!((last.x_dot_d, last.x_ddot_d), ([0.0; 3], [0.0; 3]));
        assert_eq!(last.segment, segment::HOLD);
    }

    #[test]
    fn a_stop_at_the_end_of_the_current_move_ends_the_plan_there() {
        let c = paper_cycle(0.1);
        let x0 = Vector3::new(-0.1, 0.1, -0.55);
        let mut plan = Plan::new(Robot::paper(), 1e-4, c, APPROACH, x0, 0, 1, 0.02).unwrap();
        let s = plan.cycles_start_tick();
        let end = plan.finish_current(s + 1300);
        assert_eq!(end, s + 2000);
        assert_eq!(plan.end_tick(), end);
        assert_eq!(Vector3::from(plan.reference(end + 1).x_d), c.corner(2));
        assert_eq!(
            plan.gripper(s + 1000).0,
            gripper::PLACE,
            "the move's own event stays"
        );
    }

    #[test]
    fn a_job_with_values_out_of_range_is_refused_naming_the_key() {
        for (job, key) in [
            (Job::Dwell { time_s: -1.0 }, "time_s"),
            (
                Job::Move {
                    to: [f64::NAN, 0.0, -0.55],
                    timing: Timing::Time(0.1),
                    arch_m: 0.0,
                    skip_below_m: 1e-5,
                },
                "to",
            ),
            (
                Job::Move {
                    to: [0.0, 0.0, -0.55],
                    timing: Timing::Time(0.0),
                    arch_m: 0.0,
                    skip_below_m: 1e-5,
                },
                "time_s",
            ),
        ] {
            let x0 = Vector3::new(0.0, 0.0, -0.5);
            let err = Plan::from_jobs(Robot::paper(), 1e-4, &[job], x0, 0, 1).unwrap_err();
            assert!(err.to_string().starts_with(key), "{err}");
        }
    }
}
