//! robot.toml `[safety]`: the limits the driver's safety supervisor holds the robot to
//! (docs/safety.md). Parsed and validated here; judged by `r4_stack::supervisor`.

use serde::Deserialize;

use crate::RobotConfig;
use crate::{ConfigError, check, positive};
use r4_trajectory::Plan;
use r4_trajectory::check as plan_check;

/// The longest controlled phase of a category 1 stop, ticks (10 s at 10 kHz).
pub const MAX_CONTROLLED_STOP_TICKS: u64 = 100_000;

/// `[safety]`: per-joint values are arrays of the 4 joints.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetySettings {
    pub joint_min_rad: [f64; 4],
    pub joint_max_rad: [f64; 4],
    pub joint_speed_max_rad_s: [f64; 4],
    /// The deceleration a stop can count on at each joint (braking distance q̇²/2a), rad/s².
    pub joint_decel_rad_s2: [f64; 4],
    /// The damping of the stop's hold (categories 1 and 2), N·s/m: it brakes with the motors'
    /// full torque (`[limits] torque_nm`), then holds the pose with `[driver.hold] kp`.
    pub stop_damping_n_s_m: f64,
    /// The measured plate's workspace: a cylinder about the z axis.
    pub workspace_radius_m: f64,
    pub workspace_z_min_m: f64,
    pub workspace_z_max_m: f64,
    /// The deceleration a stop can count on at the plate, m/s².
    pub plate_decel_m_s2: f64,
    /// |x_d − x| beyond this stops the robot whenever a controller's torque is applied.
    pub tracking_error_max_m: f64,
    /// Ticks after a transition (switch, blend, resume) before the tracking error is judged.
    pub tracking_settle_ticks: u64,
    /// IEC 60204-1 stop category of a limit's stop and of `r4 stop` without `--category`.
    pub stop_category: u8,
    /// The controlled phase of a category 1 stop before the torque goes off, ticks.
    pub controlled_stop_ticks: u64,
}

pub(crate) fn validate(s: &SafetySettings, f: &str) -> Result<(), ConfigError> {
    for j in 0..4 {
        let (lo, hi) = (s.joint_min_rad[j], s.joint_max_rad[j]);
        check(
            f,
            &format!("safety.joint_min_rad[{j}]"),
            lo,
            lo > -3.2,
            "must be > -3.2 rad",
        )?;
        check(
            f,
            &format!("safety.joint_max_rad[{j}]"),
            hi,
            hi > lo && hi < 3.2,
            &format!("must be in (joint_min_rad[{j}] = {lo}, 3.2) rad"),
        )?;
        positive(
            f,
            &format!("safety.joint_speed_max_rad_s[{j}]"),
            s.joint_speed_max_rad_s[j],
        )?;
        positive(
            f,
            &format!("safety.joint_decel_rad_s2[{j}]"),
            s.joint_decel_rad_s2[j],
        )?;
    }
    positive(f, "safety.stop_damping_n_s_m", s.stop_damping_n_s_m)?;
    positive(f, "safety.workspace_radius_m", s.workspace_radius_m)?;
    let (lo, hi) = (s.workspace_z_min_m, s.workspace_z_max_m);
    check(
        f,
        "safety.workspace_z_min_m",
        lo,
        lo.is_finite(),
        "must be finite",
    )?;
    check(
        f,
        "safety.workspace_z_max_m",
        hi,
        hi > lo,
        &format!("must be above workspace_z_min_m = {lo} m"),
    )?;
    positive(f, "safety.plate_decel_m_s2", s.plate_decel_m_s2)?;
    positive(f, "safety.tracking_error_max_m", s.tracking_error_max_m)?;
    let t = s.tracking_settle_ticks;
    check(
        f,
        "safety.tracking_settle_ticks",
        t as f64,
        t <= MAX_CONTROLLED_STOP_TICKS,
        &format!("must be at most {MAX_CONTROLLED_STOP_TICKS}"),
    )?;
    let c = s.stop_category;
    check(
        f,
        "safety.stop_category",
        c as f64,
        c <= 2,
        "must be 0, 1 or 2",
    )?;
    let t = s.controlled_stop_ticks;
    check(
        f,
        "safety.controlled_stop_ticks",
        t as f64,
        (1..=MAX_CONTROLLED_STOP_TICKS).contains(&t),
        &format!("must be in 1..={MAX_CONTROLLED_STOP_TICKS}"),
    )
}

/// Every reference point of `plan` within the robot's limits (`r4_trajectory::check`: reach,
/// the safety supervisor's workspace, joint range and speed, the model's torque with the
/// scenario's payload): a scenario whose plan leaves them is refused before any motion, naming
/// the check, the tick, the point and the limit (the driver would stop the robot at that tick).
pub(crate) fn check_plan(
    plan: &Plan,
    robot: &RobotConfig,
    payload_kg: f64,
    f: &str,
) -> Result<(), ConfigError> {
    let end = plan.checked_end();
    plan_check::check(
        plan,
        plan.start_tick(),
        end,
        payload_kg,
        &robot.plan_limits(),
    )
    .map_err(|r| ConfigError {
        file: f.into(),
        key: Some("cycle".into()),
        message: format!("the plan is refused: {r}"),
    })
}
