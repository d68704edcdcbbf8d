//! Jobs taken by a running generator: a bounded queue over one [`Plan`] that starts where the
//! robot holds. A job is planned and checked ([`r4_trajectory::check`]) when it is submitted,
//! from where the job before it ends, so it is refused before anything moves, and accepted
//! jobs run in order; its state then follows from the ticks: queued before its first tick,
//! running until its end, done at its end (with `final_error_m` = |x − target| from the State
//! of that tick). An abort stops smoothly ([`Plan::stop_at`]); a stop at the end of the current
//! move ends the plan where that segment ends. A full queue refuses the new job and never drops
//! an old one.
//!
//! Submitting, aborting and listing allocate (they are requests); [`Jobs::follow`] and
//! [`Jobs::reference`], which run every wake of the generator, do not.

use std::collections::VecDeque;

use r4_bus::{Reference, State};
use r4_config::RobotConfig;
use r4_model::Vector3;
use r4_trajectory::check::{Limits, check};
use r4_trajectory::{Job, Plan, PlanError};

/// Jobs queued or running at most.
pub const QUEUE_LEN: usize = 16;
/// Jobs kept in the table (the newest; finished ones leave first).
pub const TABLE_LEN: usize = 32;

/// Where a job is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobState {
    Queued,
    Running,
    Done,
    Refused,
    Aborted,
}

impl JobState {
    pub fn label(&self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Refused => "refused",
            JobState::Aborted => "aborted",
        }
    }

    fn finished(&self) -> bool {
        matches!(self, JobState::Done | JobState::Refused | JobState::Aborted)
    }
}

/// One job as the table keeps it.
#[derive(Clone, Debug, PartialEq)]
pub struct JobRecord {
    pub id: u64,
    /// `r4_trajectory::job::kind` code.
    pub kind: u64,
    pub state: JobState,
    /// Why it was refused or aborted (empty otherwise).
    pub reason: String,
    pub start_tick: u64,
    pub end_tick: u64,
    /// Where it ends at rest.
    pub target: [f64; 3],
    /// |x − target| from the first State at or after its end tick (the generator sees every
    /// State within a wake, 10 ticks in real time), m (done jobs only).
    pub final_error_m: Option<f64>,
}

/// Why a job was refused.
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("cannot plan it: {0}")]
    Plan(PlanError),
    #[error("refused before motion: {0}")]
    Check(r4_trajectory::check::Refusal),
}

/// The generator's jobs.
#[derive(Clone, Debug)]
pub struct Jobs {
    plan: Plan,
    limits: Limits,
    decel_mps2: f64,
    table: VecDeque<JobRecord>,
    next_id: u64,
    /// The payload carried at the plan's end (what the next job starts with), kg.
    carried_kg: f64,
}

impl Jobs {
    /// No job yet: the plan holds `x` from tick `tick` on.
    pub fn new(robot: &RobotConfig, x: [f64; 3], tick: u64, epoch: u64) -> Result<Jobs, PlanError> {
        let plan = Plan::from_jobs(
            robot.robot(),
            robot.dt(),
            &[],
            Vector3::from(x),
            tick,
            epoch,
        )?;
        Ok(Jobs {
            plan,
            limits: robot.plan_limits(),
            decel_mps2: robot.safety.plate_decel_m_s2,
            table: VecDeque::with_capacity(TABLE_LEN + 1),
            next_id: 1,
            carried_kg: 0.0,
        })
    }

    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Every job in the table, oldest first.
    pub fn table(&self) -> impl Iterator<Item = &JobRecord> {
        self.table.iter()
    }

    pub fn get(&self, id: u64) -> Option<&JobRecord> {
        self.table.iter().find(|j| j.id == id)
    }

    /// Takes `job` after the jobs already accepted, starting no earlier than tick `now` (the
    /// first tick not yet published). Returns its id; a refused job is in the table too, with
    /// its reason, and nothing of it is in the plan.
    pub fn submit(&mut self, job: &Job, now: u64) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        let waiting = self.table.iter().filter(|j| !j.state.finished()).count();
        let mut record = JobRecord {
            id,
            kind: job.kind(),
            state: JobState::Refused,
            reason: String::new(),
            start_tick: 0,
            end_tick: 0,
            target: self.plan.end_point().into(),
            final_error_m: None,
        };
        if waiting >= QUEUE_LEN {
            record.reason = format!(
                "the queue is full ({QUEUE_LEN} jobs queued or running); no job was dropped"
            );
        } else {
            match self.plan_job(job, now) {
                Ok((plan, from, to)) => {
                    self.plan = plan;
                    if let Job::PickPlace { .. } = job {
                        self.carried_kg = 0.0;
                    }
                    record.state = JobState::Queued;
                    record.start_tick = from;
                    record.end_tick = to;
                    record.target = self.plan.end_point().into();
                }
                Err(why) => record.reason = why.to_string(),
            }
        }
        self.keep(record);
        id
    }

    /// The plan with `job` appended, and the job's ticks, if it passes every check.
    fn plan_job(&self, job: &Job, now: u64) -> Result<(Plan, u64, u64), Refused> {
        let mut plan = self.plan.clone();
        plan.hold_until(now);
        let (from, to) = plan.push(job).map_err(Refused::Plan)?;
        check(&plan, from, to, self.carried_kg, &self.limits).map_err(Refused::Check)?;
        Ok((plan, from, to))
    }

    fn keep(&mut self, record: JobRecord) {
        self.table.push_back(record);
        while self.table.len() > TABLE_LEN {
            // the oldest finished job leaves; a waiting one never does (QUEUE_LEN < TABLE_LEN)
            match self.table.iter().position(|j| j.state.finished()) {
                Some(i) => self.table.remove(i),
                None => self.table.pop_front(),
            };
        }
    }

    /// Stops at tick k: at once with a smooth stop (`now`), or at the end of the current move.
    /// Every job not finished by then is aborted. Returns the tick the robot is at rest.
    pub fn abort(&mut self, k: u64, now: bool) -> u64 {
        let end = if now {
            self.plan.stop_at(k, self.decel_mps2)
        } else {
            self.plan.finish_current(k)
        };
        for j in self.table.iter_mut().filter(|j| !j.state.finished()) {
            if j.end_tick <= end && !now {
                continue;
            }
            j.reason = if j.start_tick >= k {
                "aborted before it started".into()
            } else if now {
                format!("aborted at tick {k}: a smooth stop to rest by tick {end}")
            } else {
                format!("stopped at the end of its current move, tick {end}")
            };
            j.state = JobState::Aborted;
            j.end_tick = end.max(j.start_tick);
        }
        end
    }

    /// Follows the robot: jobs whose first tick has come run, jobs whose end has come are
    /// done, with their final error from this State. No allocation.
    pub fn follow(&mut self, state: &State) {
        for j in self.table.iter_mut() {
            match j.state {
                JobState::Queued | JobState::Running if state.tick >= j.end_tick => {
                    let e = (Vector3::from(state.x) - Vector3::from(j.target)).norm();
                    j.final_error_m = Some(e);
                    j.state = JobState::Done;
                }
                JobState::Queued if state.tick >= j.start_tick => j.state = JobState::Running,
                _ => {}
            }
        }
    }

    /// Reference(k) of the plan.
    pub fn reference(&self, k: u64) -> Reference {
        self.plan.reference(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_config::ConfigSource;
    use r4_trajectory::Timing;

    fn robot() -> RobotConfig {
        ConfigSource::builtin().robot().unwrap()
    }

    fn move_to(to: [f64; 3], time_s: f64) -> Job {
        Job::Move {
            to,
            timing: Timing::Time(time_s),
            arch_m: 0.025,
            skip_below_m: 1e-5,
        }
    }

    const HOME: [f64; 3] = [0.0, 0.0, -0.55];

    /// The State of tick k with the plate exactly on the reference.
    fn on_plan(jobs: &Jobs, k: u64) -> State {
        State {
            tick: k,
            x: jobs.reference(k).x_d,
            ..Default::default()
        }
    }

    #[test]
    fn jobs_run_in_order_and_end_done_with_their_final_error() {
        let mut jobs = Jobs::new(&robot(), HOME, 0, 1).unwrap();
        let a = jobs.submit(&move_to([0.05, 0.0, -0.55], 0.1), 10);
        let b = jobs.submit(&move_to([0.05, 0.05, -0.54], 0.1), 10);
        let (ra, rb) = (jobs.get(a).unwrap().clone(), jobs.get(b).unwrap().clone());
        assert_eq!((ra.state, rb.state), (JobState::Queued, JobState::Queued));
        assert_eq!((ra.start_tick, ra.end_tick), (10, 1010));
        assert_eq!(rb.start_tick, ra.end_tick, "b starts where a ends");
        jobs.follow(&on_plan(&jobs, 500));
        assert_eq!(jobs.get(a).unwrap().state, JobState::Running);
        assert_eq!(jobs.get(b).unwrap().state, JobState::Queued);
        jobs.follow(&on_plan(&jobs, ra.end_tick));
        jobs.follow(&on_plan(&jobs, rb.end_tick));
        for id in [a, b] {
            let j = jobs.get(id).unwrap();
            assert_eq!(j.state, JobState::Done, "{j:?}");
            assert!(j.final_error_m.unwrap() < 1e-12, "{j:?}");
        }
        assert_eq!(
            Vector3::from(jobs.reference(5000).x_d),
            Vector3::new(0.05, 0.05, -0.54)
        );
    }

    #[test]
    fn a_refused_job_says_why_and_leaves_the_plan_as_it_was() {
        let mut jobs = Jobs::new(&robot(), HOME, 0, 1).unwrap();
        let before = jobs.plan().clone();
        let id = jobs.submit(&move_to([0.5, 0.0, -0.55], 1.0), 0);
        let j = jobs.get(id).unwrap();
        assert_eq!(j.state, JobState::Refused);
        assert!(
            j.reason.contains("refused before motion") && j.reason.contains("check failed at tick"),
            "{}",
            j.reason
        );
        assert_eq!(jobs.plan(), &before);
    }

    #[test]
    fn a_full_queue_refuses_the_new_job_and_drops_none() {
        let mut jobs = Jobs::new(&robot(), HOME, 0, 1).unwrap();
        let ids: Vec<u64> = (0..QUEUE_LEN + 1)
            .map(|i| {
                let x = if i % 2 == 0 { 0.05 } else { -0.05 };
                jobs.submit(&move_to([x, 0.0, -0.55], 0.1), 0)
            })
            .collect();
        for id in &ids[..QUEUE_LEN] {
            assert_eq!(jobs.get(*id).unwrap().state, JobState::Queued);
        }
        let last = jobs.get(ids[QUEUE_LEN]).unwrap();
        assert_eq!(last.state, JobState::Refused);
        assert!(last.reason.contains("queue is full"), "{}", last.reason);
    }

    #[test]
    fn an_abort_mid_move_stops_smoothly_and_aborts_what_is_left() {
        let mut jobs = Jobs::new(&robot(), HOME, 0, 1).unwrap();
        let a = jobs.submit(&move_to([0.1, 0.0, -0.55], 0.1), 0);
        let b = jobs.submit(&move_to([0.0, 0.1, -0.55], 0.1), 0);
        let k = 400;
        let end = jobs.abort(k, true);
        assert!(end > k, "{end}");
        for id in [a, b] {
            assert_eq!(jobs.get(id).unwrap().state, JobState::Aborted);
        }
        assert!(jobs.get(b).unwrap().reason.contains("before it started"));
        let r = jobs.reference(end + 1);
        assert_eq!((r.x_dot_d, r.x_ddot_d), ([0.0; 3], [0.0; 3]));
        // a job after the abort starts from where the stop came to rest
        let c = jobs.submit(&move_to(HOME, 0.1), end + 10);
        let c = jobs.get(c).unwrap();
        assert_eq!((c.state, c.start_tick), (JobState::Queued, end + 10));
    }
}
