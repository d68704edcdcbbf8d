//! A plan judged before anything moves: every tick of it, the arch included, against the
//! robot's reach and the safety supervisor's limits, and the model's torque estimate against
//! the motors' limit. Every entry point (a scenario when it is loaded, a job when the generator
//! takes it, a job-list file) checks with [`check`]; what fails is a [`Refusal`] naming the
//! check, the tick, the point and the limit.

use r4_bus::gripper;
use r4_model::{MassModel, Robot, Vector3, inverse_dynamics};

use crate::Plan;

/// What a plan is held to (from robot.toml: `[limits]`, `[mass]`, `[safety]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Every point at least this far (0..1) from a leg's reach limit and singularity.
    pub reach_margin: f64,
    /// The plate's workspace: a cylinder about the z axis, m.
    pub workspace_radius_m: f64,
    pub workspace_z_min_m: f64,
    pub workspace_z_max_m: f64,
    pub joint_min_rad: [f64; 4],
    pub joint_max_rad: [f64; 4],
    pub joint_speed_max_rad_s: [f64; 4],
    /// Per motor, N·m.
    pub torque_nm: f64,
    /// The design model's masses without payload.
    pub mass: MassModel,
}

/// Which check failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Check {
    Reach,
    Workspace,
    JointRange,
    JointSpeed,
    Torque,
}

impl Check {
    pub fn label(&self) -> &'static str {
        match self {
            Check::Reach => "reach",
            Check::Workspace => "workspace",
            Check::JointRange => "joint range",
            Check::JointSpeed => "joint speed",
            Check::Torque => "torque",
        }
    }
}

/// Why a plan (or the part of it a job adds) is refused.
#[derive(Clone, Debug, PartialEq)]
pub struct Refusal {
    pub check: Check,
    /// The first tick that fails, and how far into the checked part it is, s.
    pub tick: u64,
    pub after_s: f64,
    pub point: [f64; 3],
    /// What is wrong and the limit, a sentence.
    pub why: String,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = self.point;
        write!(
            f,
            "{} check failed at tick {} ({:.4} s in), point ({:.4}, {:.4}, {:.4}) m: {}",
            self.check.label(),
            self.tick,
            self.after_s,
            p[0],
            p[1],
            p[2],
            self.why
        )
    }
}

impl std::error::Error for Refusal {}

/// Checks every tick of `plan` from `from` to `to` (inclusive), the payload carried at `from`
/// being `carried_kg` (then as the plan's gripper events say).
pub fn check(plan: &Plan, from: u64, to: u64, carried_kg: f64, l: &Limits) -> Result<(), Refusal> {
    let robot = plan.robot();
    let mut carried = carried_kg;
    for k in from..=to {
        match plan.gripper(k) {
            (gripper::PICK, kg) => carried = kg,
            (gripper::PLACE, _) => carried = 0.0,
            _ => {}
        }
        let (x, v, a) = plan.motion(k);
        let refuse = |check, why: String| Refusal {
            check,
            tick: k,
            after_s: (k - from) as f64 * plan.dt(),
            point: x.into(),
            why,
        };
        check_tick(robot, &x, &v, &a, carried, l).map_err(|(c, why)| refuse(c, why))?;
    }
    Ok(())
}

/// One point of a plan: reach, workspace, joints, joint speeds, torque.
fn check_tick(
    robot: &Robot,
    x: &Vector3<f64>,
    v: &Vector3<f64>,
    a: &Vector3<f64>,
    carried_kg: f64,
    l: &Limits,
) -> Result<(), (Check, String)> {
    robot.check_reachable(x, l.reach_margin).map_err(|e| {
        let m = l.reach_margin;
        (
            Check::Reach,
            format!("{e} (with [limits] reach_margin = {m})"),
        )
    })?;
    let r = x[0].hypot(x[1]);
    if r > l.workspace_radius_m {
        let why = format!(
            "its radius {r:.4} m is beyond [safety] workspace_radius_m = {}",
            l.workspace_radius_m
        );
        return Err((Check::Workspace, why));
    }
    if !(l.workspace_z_min_m..=l.workspace_z_max_m).contains(&x[2]) {
        let why = format!(
            "its height {:.4} m is outside [safety] [workspace_z_min_m, workspace_z_max_m] = \
             [{}, {}]",
            x[2], l.workspace_z_min_m, l.workspace_z_max_m
        );
        return Err((Check::Workspace, why));
    }
    let pose = robot.pose(x).map_err(|e| (Check::Reach, e.to_string()))?;
    let (q, jm) = (pose.q(), pose.jm());
    let q_dot = jm * v;
    for j in 0..4 {
        if !(l.joint_min_rad[j]..=l.joint_max_rad[j]).contains(&q[j]) {
            let why = format!(
                "joint {} at {:.4} rad is outside [safety] [joint_min_rad, joint_max_rad] = \
                 [{}, {}]",
                j + 1,
                q[j],
                l.joint_min_rad[j],
                l.joint_max_rad[j]
            );
            return Err((Check::JointRange, why));
        }
        if q_dot[j].abs() > l.joint_speed_max_rad_s[j] {
            let why = format!(
                "joint {} at {:.3} rad/s is beyond [safety] joint_speed_max_rad_s = {}",
                j + 1,
                q_dot[j].abs(),
                l.joint_speed_max_rad_s[j]
            );
            return Err((Check::JointSpeed, why));
        }
    }
    let mass = MassModel {
        m_tot: l.mass.m_tot + carried_kg,
        ..l.mass
    };
    let h = Robot::h(&jm);
    let torque = inverse_dynamics(&mass, &jm, &h, &pose.jm_dot(v), v, a);
    for j in 0..4 {
        if torque[j].abs() > l.torque_nm {
            let why = format!(
                "the model's torque estimate for joint {} is {:.1} N·m (payload {carried_kg} kg), \
                 beyond [limits] torque_nm = {}",
                j + 1,
                torque[j].abs(),
                l.torque_nm
            );
            return Err((Check::Torque, why));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Job, Timing};

    /// robot.toml's numbers.
    const LIMITS: Limits = Limits {
        reach_margin: 0.02,
        workspace_radius_m: 0.22,
        workspace_z_min_m: -0.60,
        workspace_z_max_m: -0.48,
        joint_min_rad: [-0.25; 4],
        joint_max_rad: [1.25; 4],
        joint_speed_max_rad_s: [25.0; 4],
        torque_nm: 127.0,
        mass: MassModel {
            m_tot: 0.625,
            i_tot: 0.012,
        },
    };

    fn move_to(to: [f64; 3], time_s: f64) -> Job {
        Job::Move {
            to,
            timing: Timing::Time(time_s),
            arch_m: 0.025,
            skip_below_m: 1e-5,
        }
    }

    /// The job planned from the middle of the workspace at tick 100, checked whole.
    fn judge(job: Job, carried_kg: f64, l: &Limits) -> Result<(), Refusal> {
        let x0 = Vector3::new(0.0, 0.0, -0.55);
        let mut plan = Plan::from_jobs(Robot::paper(), 1e-4, &[], x0, 100, 1).unwrap();
        let (from, to) = plan.push(&job).unwrap();
        check(&plan, from, to, carried_kg, l)
    }

    #[test]
    fn a_job_within_every_limit_is_accepted() {
        judge(move_to([0.05, 0.05, -0.53], 0.2), 0.0, &LIMITS).unwrap();
        let pick_place = Job::PickPlace {
            pick: [0.1, 0.0, -0.55],
            place: [-0.1, -0.1, -0.55],
            payload_kg: 0.3,
            dwell_s: 0.02,
            timing: Timing::Time(0.1),
            arch_m: 0.025,
            skip_below_m: 1e-5,
        };
        judge(pick_place, 0.0, &LIMITS).unwrap();
    }

    #[test]
    fn an_unreachable_target_is_refused_by_the_reach_check_naming_the_point() {
        // (with a workspace and joint range wider than the arms reach: the path leaves
        // [safety]'s first)
        let wide = Limits {
            workspace_radius_m: 1.0,
            joint_min_rad: [-3.0; 4],
            joint_max_rad: [3.0; 4],
            ..LIMITS
        };
        let r = judge(move_to([0.5, 0.0, -0.55], 1.0), 0.0, &wide).unwrap_err();
        assert_eq!(r.check, Check::Reach, "{r}");
        assert!(r.tick > 100 && r.after_s > 0.0, "{r}");
        assert!(r.to_string().contains("reach check failed at tick"), "{r}");
        assert!(r.to_string().contains("reach_margin = 0.02"), "{r}");
    }

    #[test]
    fn a_reachable_point_outside_the_safety_workspace_is_refused_with_the_limit() {
        let r = judge(move_to([0.2, 0.1, -0.55], 1.0), 0.0, &LIMITS).unwrap_err();
        assert_eq!(r.check, Check::Workspace, "{r}");
        assert!(r.why.contains("workspace_radius_m = 0.22"), "{r}");
        let r = judge(move_to([0.0, 0.0, -0.47], 1.0), 0.0, &LIMITS).unwrap_err();
        assert_eq!(r.check, Check::Workspace, "{r}");
        assert!(r.why.contains("workspace_z_max_m] = [-0.6, -0.48]"), "{r}");
    }

    #[test]
    fn a_joint_outside_its_range_is_refused() {
        let narrow = Limits {
            joint_max_rad: [0.7; 4],
            ..LIMITS
        };
        let r = judge(move_to([0.1, 0.1, -0.55], 1.0), 0.0, &narrow).unwrap_err();
        assert_eq!(r.check, Check::JointRange, "{r}");
        assert!(r.why.contains("joint_max_rad] = [-0.25, 0.7]"), "{r}");
    }

    #[test]
    fn a_move_too_fast_for_the_joints_is_refused_by_the_speed_check() {
        let strong = Limits {
            torque_nm: 1e9,
            ..LIMITS
        };
        let r = judge(move_to([0.1, 0.1, -0.55], 0.02), 0.0, &strong).unwrap_err();
        assert_eq!(r.check, Check::JointSpeed, "{r}");
        assert!(r.why.contains("joint_speed_max_rad_s = 25"), "{r}");
    }

    #[test]
    fn the_torque_check_counts_the_payload_carried() {
        // Fine empty, too heavy for the motors with 8 kg on the plate.
        let job = move_to([0.1, 0.1, -0.55], 0.06);
        judge(job, 0.0, &LIMITS).unwrap();
        let r = judge(job, 8.0, &LIMITS).unwrap_err();
        assert_eq!(r.check, Check::Torque, "{r}");
        assert!(
            r.why.contains("payload 8 kg") && r.why.contains("torque_nm = 127"),
            "{r}"
        );
    }
}
