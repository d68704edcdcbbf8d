//! The contract between `r4-controller` and an external controller (`law = "external"`):
//! `r4-controller --name NAME` executes the instance's `command` with these variables set, so
//! `r4 run`, `r4-controller@NAME.service`, `r4 swap` and the monitor treat the program as any
//! other instance. The Python package (`python/r4_client/env.py`) reads the same variables.
//!
//! | variable | value |
//! |---|---|
//! | `R4_NAMESPACE` | the stack's namespace (`r4`) |
//! | `R4_CONTROLLER` | the instance name (`python-pd`) |
//! | `R4_DT` | the control period, s |
//! | `R4_POLL_US` | how long to poll before blocking while on the critical path, µs |
//! | `R4_LOCKSTEP_TIMEOUT_MS` | how long a lockstep wait for a reference may last, ms |
//! | `R4_ROBOT_JSON` | `{"geometry": {"r_b", "r_tp", "l", "forearm"}, "m_tot", "i_tot", "torque_nm", "dt_s"}` |
//! | `R4_PARAMS_JSON` | the controller file's `[params]` table, as a JSON object |
//! | `R4_TUNABLE_JSON` | the controller file's `[tunable]` table (`{"kp": [min, max]}`): bounds of live changes of the program's own gains |

use std::time::Duration;

use r4_config::RobotConfig;
use r4_model::{Geometry, Robot};
use serde::{Deserialize, Serialize};

use crate::ClientError;

pub const NAMESPACE: &str = "R4_NAMESPACE";
pub const CONTROLLER: &str = "R4_CONTROLLER";
pub const DT: &str = "R4_DT";
pub const POLL_US: &str = "R4_POLL_US";
pub const LOCKSTEP_TIMEOUT_MS: &str = "R4_LOCKSTEP_TIMEOUT_MS";
pub const ROBOT_JSON: &str = "R4_ROBOT_JSON";
pub const PARAMS_JSON: &str = "R4_PARAMS_JSON";
pub const TUNABLE_JSON: &str = "R4_TUNABLE_JSON";

/// What a controller needs to know of the robot: its geometry, the model's masses, the torque
/// limit the driver saturates to, and the control period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotInfo {
    pub geometry: Geometry,
    /// M_tot of the model, kg.
    pub m_tot: f64,
    /// I_tot of the model, kg·m².
    pub i_tot: f64,
    pub torque_nm: f64,
    pub dt_s: f64,
}

impl RobotInfo {
    pub fn from_config(r: &RobotConfig) -> RobotInfo {
        RobotInfo {
            geometry: r.geometry,
            m_tot: r.mass.m_tot,
            i_tot: r.mass.i_tot,
            torque_nm: r.limits.torque_nm,
            dt_s: r.dt(),
        }
    }

    /// The kinematic model (IK, J_m, H).
    pub fn robot(&self) -> Robot {
        Robot::new(self.geometry)
    }
}

/// Everything a controller process is started with.
#[derive(Clone, Debug)]
pub struct Options {
    pub namespace: String,
    pub name: String,
    pub robot: RobotInfo,
    /// Poll this long before blocking while on the critical path.
    pub poll: Duration,
    pub lockstep_timeout: Duration,
    /// The instance's `[params]`.
    pub params: serde_json::Map<String, serde_json::Value>,
    /// The instance's `[tunable]`: bounds of live changes of the program's gains.
    pub tunable: r4_control::GainBounds,
}

impl Options {
    /// Options for instance `name` of a stack run with `robot` (the built-in config's defaults
    /// for the rest).
    pub fn new(namespace: &str, name: &str, robot: &RobotConfig) -> Options {
        Options {
            namespace: namespace.into(),
            name: name.into(),
            robot: RobotInfo::from_config(robot),
            poll: Duration::from_micros(robot.driver.controller_poll_us),
            lockstep_timeout: Duration::from_millis(robot.driver.lockstep_timeout_ms),
            params: serde_json::Map::new(),
            tunable: r4_control::GainBounds::default(),
        }
    }

    /// The options `r4-controller` set (the table at the top of this module). Without
    /// `R4_ROBOT_JSON` (a program started by hand) the built-in robot.toml is used;
    /// `R4_CONTROLLER` is required.
    pub fn from_env() -> Result<Options, ClientError> {
        let var = |k: &'static str| std::env::var(k).ok();
        let name = var(CONTROLLER).ok_or(ClientError::Env {
            var: CONTROLLER,
            problem: "is not set: start this program as `r4-controller --name NAME` \
                      (law = \"external\"), or set it to the instance name"
                .into(),
        })?;
        let builtin = r4_config::ConfigSource::builtin()
            .robot()
            .map_err(|e| ClientError::Env {
                var: ROBOT_JSON,
                problem: format!("is not set and the built-in robot.toml fails: {e}"),
            })?;
        let mut o = Options::new(
            &var(NAMESPACE).unwrap_or_else(|| r4_bus::services::DEFAULT_NAMESPACE.into()),
            &name,
            &builtin,
        );
        if let Some(j) = var(ROBOT_JSON) {
            o.robot = json(ROBOT_JSON, &j)?;
        }
        if let Some(j) = var(PARAMS_JSON) {
            o.params = json(PARAMS_JSON, &j)?;
        }
        if let Some(j) = var(TUNABLE_JSON) {
            o.tunable = json(TUNABLE_JSON, &j)?;
        }
        if let Some(v) = var(POLL_US) {
            o.poll = Duration::from_micros(number(POLL_US, &v)?);
        }
        if let Some(v) = var(LOCKSTEP_TIMEOUT_MS) {
            o.lockstep_timeout = Duration::from_millis(number(LOCKSTEP_TIMEOUT_MS, &v)?);
        }
        Ok(o)
    }

    /// The variables that hand these options to a program (what `r4-controller` sets).
    pub fn to_env(&self) -> Vec<(&'static str, String)> {
        let robot = serde_json::to_string(&self.robot).expect("plain numbers serialise");
        let params = serde_json::Value::Object(self.params.clone()).to_string();
        let tunable = serde_json::to_string(&self.tunable).expect("plain numbers serialise");
        vec![
            (NAMESPACE, self.namespace.clone()),
            (CONTROLLER, self.name.clone()),
            (DT, format!("{:?}", self.robot.dt_s)),
            (POLL_US, self.poll.as_micros().to_string()),
            (
                LOCKSTEP_TIMEOUT_MS,
                self.lockstep_timeout.as_millis().to_string(),
            ),
            (ROBOT_JSON, robot),
            (PARAMS_JSON, params),
            (TUNABLE_JSON, tunable),
        ]
    }

    /// A number from `[params]`, or an error naming the key.
    pub fn param_f64(&self, key: &str) -> Result<f64, ClientError> {
        self.params
            .get(key)
            .and_then(|v| v.as_f64())
            .filter(|v| v.is_finite())
            .ok_or_else(|| ClientError::Param {
                key: key.into(),
                problem: match self.params.get(key) {
                    None => "is missing from the controller file's [params]".into(),
                    Some(v) => format!("must be a finite number, not {v}"),
                },
            })
    }
}

fn json<T: for<'de> Deserialize<'de>>(var: &'static str, text: &str) -> Result<T, ClientError> {
    serde_json::from_str(text).map_err(|e| ClientError::Env {
        var,
        problem: format!("is not valid: {e}"),
    })
}

fn number(var: &'static str, text: &str) -> Result<u64, ClientError> {
    text.trim().parse().map_err(|_| ClientError::Env {
        var,
        problem: format!("must be a whole number, not `{text}`"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_environment_round_trips_and_names_what_is_wrong() {
        let robot = r4_config::ConfigSource::builtin().robot().unwrap();
        let mut o = Options::new("lab", "mine", &robot);
        o.params.insert("kp".into(), 8000.0.into());
        o.tunable.insert("kp", 0.0, 9000.0).unwrap();
        let env = o.to_env();
        let get = |k| env.iter().find(|(n, _)| *n == k).unwrap().1.clone();
        let back: RobotInfo = serde_json::from_str(&get(ROBOT_JSON)).unwrap();
        assert_eq!(back, o.robot);
        assert_eq!(get(DT).parse::<f64>().unwrap(), robot.dt());
        assert_eq!(get(PARAMS_JSON), r#"{"kp":8000.0}"#);
        assert_eq!(get(TUNABLE_JSON), r#"{"kp":[0.0,9000.0]}"#);
        let back: r4_control::GainBounds = serde_json::from_str(&get(TUNABLE_JSON)).unwrap();
        assert_eq!(back, o.tunable);
        assert_eq!(o.param_f64("kp").unwrap(), 8000.0);
        let e = o.param_f64("kd").unwrap_err().to_string();
        assert!(e.contains("kd") && e.contains("[params]"), "{e}");
        let e = json::<RobotInfo>(ROBOT_JSON, "{}").unwrap_err().to_string();
        assert!(e.contains(ROBOT_JSON), "{e}");
    }
}
