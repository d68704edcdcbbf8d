#![allow(dead_code)]
use r4_config::{ConfigSource, ControllerConfig, RobotConfig, Scenario};
use r4_stack::sim::SimSpec;

pub fn src() -> ConfigSource {
    ConfigSource::builtin()
}

pub fn robot() -> RobotConfig {
    src().robot().unwrap()
}

/// The robot without the unmodelled effects: the controllers' model is then exact.
pub fn ideal_robot() -> RobotConfig {
    let mut r = robot();
    r.plant.friction.enabled = false;
    r.plant.encoder_counts_per_rev = 0;
    r
}

pub fn scenario(name: &str, robot: &RobotConfig) -> Scenario {
    src().scenario(name, robot).unwrap()
}

pub fn controller(name: &str) -> (String, ControllerConfig) {
    src().controller(name).unwrap()
}

pub fn spec(robot: RobotConfig, scenario_name: &str, controllers: &[&str]) -> SimSpec {
    let scenario = scenario(scenario_name, &robot);
    SimSpec {
        robot,
        scenario,
        controllers: controllers.iter().map(|c| controller(c)).collect(),
        swaps: vec![],
        force_swaps: false,
        cycles: None,
    }
}

/// The adaptive configuration with θ̂₁(0) changed.
pub fn adaptive_from(m0: f64) -> (String, ControllerConfig) {
    let (n, mut c) = controller("adaptive");
    let p = c.params_mut::<r4_control::AdaptiveParams>().unwrap();
    p.m_tot.initial = m0;
    (n, c)
}

/// Safety limits that stop nothing: what lies behind the supervisor (the simulator's own fault,
/// the swap guard, a hostile controller's effect without a supervisor).
pub fn no_safety_limits(l: &mut r4_stack::supervisor::Limits) {
    l.joint_min_rad = [-1e9; 4];
    l.joint_max_rad = [1e9; 4];
    l.joint_speed_max_rad_s = [1e9; 4];
    l.workspace_radius_m = 1e9;
    (l.workspace_z_min_m, l.workspace_z_max_m) = (-1e9, 1e9);
    l.tracking_error_max_m = 1e9;
}
