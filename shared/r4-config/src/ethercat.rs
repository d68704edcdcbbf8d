//! robot.toml's `[driver] backend` and `[ethercat]` table: which hardware the driver opens at
//! start, and how each joint's motor is wired to its EtherCAT drive.

use r4_cia402::{EstopInput, JointDrive};
use serde::{Deserialize, Deserializer};

use crate::ConfigError;

/// The robot the driver moves: its built-in simulator or EtherCAT drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    #[default]
    Sim,
    Ethercat,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Ethercat => "ethercat",
        }
    }
}

/// A name given on a command line (or in a file) that is not one the driver takes.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("`{0}` is not a backend: sim or ethercat")]
    NotABackend(String),
    #[error(
        "`{0}` is not a network interface name: 1 to {max} printable characters, no '/' or ':'",
        max = IfName::MAX
    )]
    NotAnInterface(String),
}

impl std::str::FromStr for Backend {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Backend, NameError> {
        match s {
            "sim" => Ok(Backend::Sim),
            "ethercat" => Ok(Backend::Ethercat),
            _ => Err(NameError::NotABackend(s.to_string())),
        }
    }
}

/// A network interface name as the kernel takes it: 1 to 15 bytes (IFNAMSIZ − 1), no '/',
/// no whitespace. Fixed-size so the robot's configuration stays `Copy`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct IfName {
    len: u8,
    bytes: [u8; IfName::MAX],
}

impl IfName {
    pub const MAX: usize = 15;

    pub fn new(s: &str) -> Result<IfName, NameError> {
        let ok = !s.is_empty()
            && s.len() <= Self::MAX
            && s != "."
            && s != ".."
            && s.bytes()
                .all(|b| b.is_ascii_graphic() && b != b'/' && b != b':');
        if !ok {
            return Err(NameError::NotAnInterface(s.to_string()));
        }
        let mut bytes = [0u8; Self::MAX];
        bytes[..s.len()].copy_from_slice(s.as_bytes());
        Ok(IfName {
            len: s.len() as u8,
            bytes,
        })
    }

    pub fn as_str(&self) -> &str {
        // Built from a &str of printable ASCII only.
        std::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }
}

impl std::fmt::Debug for IfName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for IfName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for IfName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<IfName, D::Error> {
        let s = String::deserialize(d)?;
        IfName::new(&s).map_err(serde::de::Error::custom)
    }
}

/// The `[ethercat]` table.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatSection {
    /// The network interface the drives hang on (a raw socket is opened on it).
    pub interface: IfName,
    /// Each AL state transition of the bring-up (INIT → PRE-OP → SAFE-OP → OP) must finish
    /// within this, ms.
    pub state_timeout_ms: u64,
    /// The drives' sync-manager watchdog in real time: with no process data for this long a
    /// drive turns its torque off by itself, ms (0 = off; lockstep always turns it off, as the
    /// driver waits for its controller there).
    pub watchdog_ms: u64,
    /// The four drives, in joint order (the first `[[ethercat.joint]]` is joint 1).
    #[serde(deserialize_with = "four_joints")]
    pub joint: [JointDrive; 4],
    /// The emergency-stop circuit: a digital input (0x60FD) of one joint's drive, active low
    /// (normally closed: a clear bit, or a broken wire, is pressed). Absent: none wired.
    #[serde(default)]
    pub estop_input: Option<EstopInput>,
}

/// Bounds of the `[ethercat]` values.
pub const MAX_STATE_TIMEOUT_MS: u64 = 60_000;
/// The ESC's watchdog register holds 16 bits of 100 µs (with the usual divider): 6.5 s.
pub const MAX_WATCHDOG_MS: u64 = 6_500;

fn four_joints<'de, D: Deserializer<'de>>(d: D) -> Result<[JointDrive; 4], D::Error> {
    let v = Vec::<JointDrive>::deserialize(d)?;
    let n = v.len();
    v.try_into().map_err(|_| {
        serde::de::Error::custom(format!(
            "needs 4 [[ethercat.joint]] tables, one per joint in joint order; found {n}"
        ))
    })
}

impl EthercatSection {
    /// The drives, joint i ↔ the slave at `joints()[i].slave_position`.
    pub fn joints(&self) -> [JointDrive; 4] {
        self.joint
    }
}

/// Checks the `[ethercat]` table against the robot's own torque limit.
pub(crate) fn validate(e: &EthercatSection, torque_nm: f64, f: &str) -> Result<(), ConfigError> {
    let err = |key: String, message: String| ConfigError {
        file: f.into(),
        key: Some(key),
        message,
    };
    if !(1..=MAX_STATE_TIMEOUT_MS).contains(&e.state_timeout_ms) {
        return Err(err(
            "ethercat.state_timeout_ms".into(),
            format!(
                "{} is out of range: must be in 1..={MAX_STATE_TIMEOUT_MS}",
                e.state_timeout_ms
            ),
        ));
    }
    if e.watchdog_ms > MAX_WATCHDOG_MS {
        return Err(err(
            "ethercat.watchdog_ms".into(),
            format!(
                "{} is out of range: must be in 0..={MAX_WATCHDOG_MS}",
                e.watchdog_ms
            ),
        ));
    }
    for (i, j) in e.joint.iter().enumerate() {
        if let Err(bad) = j.validate() {
            let key = match bad.field {
                "slave_position" => "slave",
                other => other,
            };
            return Err(err(
                format!("ethercat.joint[{i}].{key}"),
                format!("{} is out of range: {}", bad.value, bad.allowed),
            ));
        }
        if j.torque_limit_nm > torque_nm {
            return Err(err(
                format!("ethercat.joint[{i}].torque_limit_nm"),
                format!(
                    "{} is out of range: must not exceed limits.torque_nm = {torque_nm}",
                    j.torque_limit_nm
                ),
            ));
        }
        if let Some(k) = e.joint[..i]
            .iter()
            .position(|o| o.slave_position == j.slave_position)
        {
            return Err(err(
                format!("ethercat.joint[{i}].slave"),
                format!(
                    "{} is taken by ethercat.joint[{k}]: each joint has its own drive",
                    j.slave_position
                ),
            ));
        }
    }
    if let Some(x) = e.estop_input {
        if !EstopInput::BITS.contains(&x.bit) {
            return Err(err(
                "ethercat.estop_input.bit".into(),
                format!(
                    "{} is out of range: must be in {}..={} (the manufacturer-specific bits of \
                     0x60FD; 0-15 are CiA 402's limit switches, home switch and interlock)",
                    x.bit,
                    EstopInput::BITS.start(),
                    EstopInput::BITS.end()
                ),
            ));
        }
        if !e.joint.iter().any(|j| j.slave_position == x.slave) {
            let slaves: Vec<String> = e
                .joint
                .iter()
                .map(|j| j.slave_position.to_string())
                .collect();
            return Err(err(
                "ethercat.estop_input.slave".into(),
                format!(
                    "{} is out of range: must be one of the joints' drives ({})",
                    x.slave,
                    slaves.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> (EthercatSection, f64) {
        let r = crate::ConfigSource::builtin().robot().unwrap();
        (r.ethercat.unwrap(), r.limits.torque_nm)
    }

    #[test]
    fn the_estop_input_is_checked_with_file_key_and_range() {
        let (mut e, torque) = shipped();
        assert_eq!(e.estop_input, Some(EstopInput { slave: 0, bit: 16 }));
        assert_eq!(validate(&e, torque, "robot.toml"), Ok(()));
        e.estop_input = None;
        assert_eq!(validate(&e, torque, "robot.toml"), Ok(()), "optional");
        for (x, key, range) in [
            (
                EstopInput { slave: 0, bit: 3 },
                "ethercat.estop_input.bit",
                "16..=31",
            ),
            (
                EstopInput { slave: 0, bit: 32 },
                "ethercat.estop_input.bit",
                "16..=31",
            ),
            (
                EstopInput { slave: 4, bit: 16 },
                "ethercat.estop_input.slave",
                "one of the joints' drives (0, 1, 2, 3)",
            ),
        ] {
            e.estop_input = Some(x);
            let err = validate(&e, torque, "robot.toml").unwrap_err();
            let msg = err.to_string();
            assert_eq!(err.key.as_deref(), Some(key), "{msg}");
            assert!(
                msg.contains("robot.toml") && msg.contains(key) && msg.contains(range),
                "{msg}"
            );
        }
    }
}
