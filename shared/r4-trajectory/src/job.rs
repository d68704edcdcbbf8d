//! Jobs: what a plan is made of when it comes from outside (a vision system, a PLC, `r4 move`,
//! a job-list file). Each job appends segments to a [`Plan`] from where the plan ends, so jobs
//! run in order and the reference never jumps (docs/model.md, "Jobs").

use r4_bus::gripper;
use r4_model::Vector3;

use crate::{Plan, PlanError, Shape, ticks_of};

/// How long a move takes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Timing {
    /// This long, s (whole ticks to 1e-6, else rounded up).
    Time(f64),
    /// As short as its peak acceleration allows, and at least `min_time_s`: the scenario's
    /// approach is such a move.
    Accel {
        max_accel_mps2: f64,
        min_time_s: f64,
    },
}

/// One job.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Job {
    /// A quintic move to `to`, rising by `arch_m` in the middle (0: a straight line). A move
    /// shorter than `skip_below_m` takes no time.
    Move {
        to: [f64; 3],
        timing: Timing,
        arch_m: f64,
        skip_below_m: f64,
    },
    /// A move to `pick`, a dwell, PICK (the payload is carried from here), a move to `place`,
    /// PLACE, a dwell. Both moves are timed by `timing` and arched by `arch_m`.
    PickPlace {
        pick: [f64; 3],
        place: [f64; 3],
        payload_kg: f64,
        dwell_s: f64,
        timing: Timing,
        arch_m: f64,
        skip_below_m: f64,
    },
    /// At rest where the plan is, for `time_s` (0: none).
    Dwell { time_s: f64 },
}

/// The kinds of job, as the bus and the tools name them.
pub mod kind {
    pub const MOVE: u64 = 1;
    pub const PICK_PLACE: u64 = 2;
    pub const DWELL: u64 = 3;
    pub const STOP: u64 = 4;

    pub fn label(code: u64) -> &'static str {
        match code {
            MOVE => "move",
            PICK_PLACE => "pick_place",
            DWELL => "dwell",
            STOP => "stop",
            _ => "?",
        }
    }
}

impl Job {
    /// Its [`kind`] code.
    pub fn kind(&self) -> u64 {
        match self {
            Job::Move { .. } => kind::MOVE,
            Job::PickPlace { .. } => kind::PICK_PLACE,
            Job::Dwell { .. } => kind::DWELL,
        }
    }

    /// The point it ends at, if it moves.
    pub fn target(&self) -> Option<[f64; 3]> {
        match *self {
            Job::Move { to, .. } => Some(to),
            Job::PickPlace { place, .. } => Some(place),
            Job::Dwell { .. } => None,
        }
    }

    /// The payload it carries at most, kg.
    pub fn payload_kg(&self) -> f64 {
        match *self {
            Job::PickPlace { payload_kg, .. } => payload_kg,
            _ => 0.0,
        }
    }

    /// Its values, each within what a plan can be made of.
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn check(&self) -> Result<(), PlanError> {
        let bad = |what: &str, v: f64, allowed: &str| {
            Err(PlanError::BadJob(format!("{what} = {v}: {allowed}")))
        };
        let timing = |t: &Timing| match *t {
            Timing::Time(s) if !(s > 0.0 && s <= 3600.0) => {
                bad("time_s", s, "must be in (0, 3600] s")
            }
            Timing::Accel {
                max_accel_mps2: a, ..
            } if !(a > 0.0 && a.is_finite()) => bad("accel_mps2", a, "must be positive"),
            Timing::Accel { min_time_s: t, .. } if !(0.0..=3600.0).contains(&t) => {
                bad("min_time_s", t, "must be in [0, 3600] s")
            }
            _ => Ok(()),
        };
        let point = |what: &str, p: &[f64; 3]| match p.iter().find(|v| !v.is_finite()) {
            Some(v) => bad(what, *v, "must be finite"),
            None => Ok(()),
        };
        let arch = |h: f64| match h {
            h if !(0.0..=0.1).contains(&h) => bad("arch_m", h, "must be in [0, 0.1] m"),
            _ => Ok(()),
        };
        match self {
            Job::Move {
                to,
                timing: t,
                arch_m,
                ..
            } => {
                point("to", to)?;
                timing(t)?;
                arch(*arch_m)
            }
            Job::PickPlace {
                pick,
                place,
                payload_kg,
                dwell_s,
                timing: t,
                arch_m,
                ..
            } => {
                point("pick", pick)?;
                point("place", place)?;
                timing(t)?;
                arch(*arch_m)?;
                if !(0.0..=10.0).contains(payload_kg) {
                    return bad("payload_kg", *payload_kg, "must be in [0, 10] kg");
                }
                if !(0.0..=3600.0).contains(dwell_s) {
                    return bad("dwell_s", *dwell_s, "must be in [0, 3600] s");
                }
                Ok(())
            }
            Job::Dwell { time_s } if !(0.0..=3600.0).contains(time_s) => {
                bad("time_s", *time_s, "must be in [0, 3600] s")
            }
            Job::Dwell { .. } => Ok(()),
        }
    }

    /// Appends its segments and gripper events to `plan`.
    pub(crate) fn plan_into(&self, plan: &mut Plan) -> Result<(), PlanError> {
        self.check()?;
        match *self {
            Job::Move {
                to,
                timing,
                arch_m,
                skip_below_m,
            } => move_to(plan, to.into(), timing, arch_m, skip_below_m),
            Job::PickPlace {
                pick,
                place,
                payload_kg,
                dwell_s,
                timing,
                arch_m,
                skip_below_m,
            } => {
                let dwell = if dwell_s > 0.0 {
                    ticks_of(dwell_s, plan.dt)
                } else {
                    0
                };
                move_to(plan, pick.into(), timing, arch_m, skip_below_m);
                plan.add(dwell, Shape::Dwell { at: plan.end_point });
                plan.add_event(gripper::PICK, payload_kg);
                move_to(plan, place.into(), timing, arch_m, skip_below_m);
                plan.add_event(gripper::PLACE, 0.0);
                plan.add(dwell, Shape::Dwell { at: plan.end_point });
            }
            Job::Dwell { time_s } => {
                let ticks = if time_s > 0.0 {
                    ticks_of(time_s, plan.dt)
                } else {
                    0
                };
                plan.add(ticks, Shape::Dwell { at: plan.end_point });
            }
        }
        Ok(())
    }
}

/// A move from the plan's end to `to` (none when it is closer than `skip_below_m`).
fn move_to(plan: &mut Plan, to: Vector3<f64>, timing: Timing, arch: f64, skip_below_m: f64) {
    let from = plan.end_point;
    let d = (to - from).norm();
    if d <= skip_below_m {
        return;
    }
    let ticks = match timing {
        Timing::Time(t) => ticks_of(t, plan.dt),
        Timing::Accel {
            max_accel_mps2,
            min_time_s,
        } => {
            // The arch's z peak is (10/√3)·4h/T², so (10/√3)·(d + 4h)/T² bounds the whole
            // move's (docs/model.md, "Jobs"); with no arch this is the approach's timing.
            let t = min_time_s.max((10.0 / 3f64.sqrt() * (d + 4.0 * arch) / max_accel_mps2).sqrt());
            ((t / plan.dt).ceil() as u64).max(2)
        }
    };
    plan.add(ticks, Shape::Move { from, to, arch });
}
