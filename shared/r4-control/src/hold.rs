//! The driver's built-in hold: a damped hold of the position at which it was activated,
//! Γ = Hᵀ (K_p (x_hold − x) − K_d ẋ), saturated to the torque limit.

use crate::{ControlInput, Controller, measured_jacobians, saturate};
use r4_model::{KinError, Robot, Vector3, Vector4};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldParams {
    /// Stiffness of the hold, N/m.
    pub kp: f64,
    /// Damping of the hold, N·s/m.
    pub kd: f64,
    /// The hold never asks more than this per motor, N·m (at most the drive's limit).
    pub torque_limit_nm: f64,
}

#[derive(Clone, Debug)]
pub struct Hold {
    robot: Robot,
    p: HoldParams,
    x_hold: Option<Vector3<f64>>,
}

impl Hold {
    pub fn new(robot: Robot, p: HoldParams) -> Hold {
        Hold {
            robot,
            p,
            x_hold: None,
        }
    }

    pub fn target(&self) -> Option<Vector3<f64>> {
        self.x_hold
    }
}

impl Controller for Hold {
    fn law(&self) -> &'static str {
        "hold"
    }

    fn reset(&mut self) {
        self.x_hold = None;
    }

    fn update(&mut self, input: &ControlInput<'_>) -> Result<Vector4<f64>, KinError> {
        let s = input.state;
        let x = Vector3::from(s.x);
        let target = *self.x_hold.get_or_insert(x);
        let (_, h) = measured_jacobians(&self.robot, s)?;
        let f = (target - x) * self.p.kp - Vector3::from(s.x_dot) * self.p.kd;
        Ok(saturate(&(h.transpose() * f), self.p.torque_limit_nm))
    }

    fn activate(&mut self, input: &ControlInput<'_>, _outgoing: &Vector4<f64>) {
        // Hold where the robot is now, not where an old reference wanted it.
        self.x_hold = Some(Vector3::from(input.state.x));
    }
}
