//! The CiA 402 drive profile as r4's EtherCAT drives use it, in cyclic synchronous torque (CST)
//! mode: the power state machine ([`PowerState`], [`Controlword`], [`next_controlword`]), the
//! unit conversions of one joint ([`JointDrive`]: encoder counts ↔ rad, per mille of rated
//! torque ↔ N·m, int16 saturation included), the object indices ([`obj`]) and the process-data
//! layout ([`RxPdo`], [`TxPdo`]) that the master (`r4-ethercat`) and the emulated drives
//! (`r4-ecat-sim`) both use, so the two cannot disagree on a byte.
//!
//! Pure: no I/O, no threads, no allocation outside errors.
//!
//! References: IEC 61800-7-201 (CiA 402) §"Device control" (statusword 0x6041 bit patterns,
//! controlword 0x6040 commands, transitions 0-16), ETG.6010 (CiA 402 on EtherCAT).

use std::f64::consts::TAU;
use std::fmt;

/// Object dictionary indices used by the CST process data (CiA 402).
pub mod obj {
    pub const CONTROLWORD: u16 = 0x6040;
    pub const STATUSWORD: u16 = 0x6041;
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    pub const POSITION_ACTUAL: u16 = 0x6064;
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Rated torque, mN·m (the unit of 0x6071/0x6077 is 1/1000 of it).
    pub const RATED_TORQUE: u16 = 0x6076;
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    pub const ERROR_CODE: u16 = 0x603F;
    /// Digital outputs, sub-index 1 = physical outputs (bits 16-31 manufacturer-specific).
    pub const DIGITAL_OUTPUTS: u16 = 0x60FE;
    /// Digital inputs (u32): bits 0-15 the profile's (0 negative limit switch, 1 positive limit
    /// switch, 2 home switch, 3 interlock, 4-15 reserved), 16-31 manufacturer-specific.
    pub const DIGITAL_INPUTS: u16 = 0x60FD;
    /// The RxPDO (master → drive) mapping object.
    pub const RXPDO: u16 = 0x1600;
    /// The TxPDO (drive → master) mapping object.
    pub const TXPDO: u16 = 0x1A00;
}

/// Modes of operation (0x6060): cyclic synchronous torque.
pub const MODE_CST: i8 = 10;

// ----- power state machine ------------------------------------------------------------------------

/// The states of the CiA 402 power state machine, decoded from the statusword.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PowerState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl PowerState {
    /// Decodes statusword 0x6041 (bits 0-3 ready/switched on/operation enabled/fault, bit 5 quick
    /// stop, bit 6 switch on disabled). Patterns outside the standard's table return `None`.
    pub fn from_statusword(sw: u16) -> Option<PowerState> {
        use PowerState::*;
        // CiA 402 table "State coding": x = don't care.
        match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => Some(NotReadyToSwitchOn),
            (0x40, _) => Some(SwitchOnDisabled),
            (_, 0x21) => Some(ReadyToSwitchOn),
            (_, 0x23) => Some(SwitchedOn),
            (_, 0x27) => Some(OperationEnabled),
            (_, 0x07) => Some(QuickStopActive),
            (0x0F, _) => Some(FaultReactionActive),
            (0x08, _) => Some(Fault),
            _ => None,
        }
    }

    /// The statusword bits 0-3, 5, 6 of this state (a drive's side of the table above); bit 4
    /// (voltage enabled) is set wherever the power stage is on.
    pub fn statusword_bits(self) -> u16 {
        use PowerState::*;
        match self {
            NotReadyToSwitchOn => 0x0000,
            SwitchOnDisabled => 0x0040,
            ReadyToSwitchOn => 0x0021,
            SwitchedOn => 0x0033,
            OperationEnabled => 0x0037,
            QuickStopActive => 0x0017,
            FaultReactionActive => 0x001F,
            Fault => 0x0008,
        }
    }
}

impl fmt::Display for PowerState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use PowerState::*;
        f.write_str(match self {
            NotReadyToSwitchOn => "not ready to switch on",
            SwitchOnDisabled => "switch on disabled",
            ReadyToSwitchOn => "ready to switch on",
            SwitchedOn => "switched on",
            OperationEnabled => "operation enabled",
            QuickStopActive => "quick stop active",
            FaultReactionActive => "fault reaction active",
            Fault => "fault",
        })
    }
}

/// Statusword bits beyond the state coding.
pub mod sw {
    /// Bit 3: a fault is present (0x603F holds its code).
    pub const FAULT: u16 = 1 << 3;
    /// Bit 7: warning.
    pub const WARNING: u16 = 1 << 7;
    /// Bit 9: remote (the drive follows the controlword).
    pub const REMOTE: u16 = 1 << 9;
}

/// Device control commands of controlword 0x6040 (bits 0-3 and 7).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Controlword {
    /// Transitions 2, 6, 8: → ready to switch on.
    Shutdown,
    /// Transition 3: → switched on.
    SwitchOn,
    /// Transition 4 (and 3+4 at once): → operation enabled.
    EnableOperation,
    /// Transition 5: operation enabled → switched on.
    DisableOperation,
    /// Transitions 7, 9, 10, 12: → switch on disabled.
    DisableVoltage,
    /// Transition 11: operation enabled → quick stop active (then switch on disabled).
    QuickStop,
    /// Transition 15 on a rising edge of bit 7: fault → switch on disabled.
    FaultReset,
}

impl Controlword {
    pub fn bits(self) -> u16 {
        match self {
            Controlword::Shutdown => 0x0006,
            Controlword::SwitchOn => 0x0007,
            Controlword::EnableOperation => 0x000F,
            Controlword::DisableOperation => 0x0007,
            Controlword::DisableVoltage => 0x0000,
            Controlword::QuickStop => 0x0002,
            Controlword::FaultReset => 0x0080,
        }
    }

    /// Decodes a controlword as a drive does (CiA 402 table "Device control commands"); bit 7
    /// (fault reset) wins; the four low bits always decode to one command. Switch on and
    /// disable operation share a pattern: this returns `SwitchOn`.
    pub fn decode(cw: u16) -> Controlword {
        if cw & 0x80 != 0 {
            return Controlword::FaultReset;
        }
        match cw & 0x0F {
            x if x & 0x02 == 0 => Controlword::DisableVoltage,
            x if x & 0x04 == 0 => Controlword::QuickStop,
            0x07 => Controlword::SwitchOn,
            0x0F => Controlword::EnableOperation,
            _ => Controlword::Shutdown, // 0x06, 0x0E: bit 0 clear
        }
    }
}

/// The controlword that moves a drive in `state` one step toward operation enabled. A fault is
/// reset only when `reset_fault` is true (an operator asked); otherwise the drive is held in
/// fault with its voltage disabled. Quick stop active goes back through switch on disabled.
pub fn next_controlword(state: PowerState, reset_fault: bool) -> Controlword {
    use PowerState::*;
    match state {
        NotReadyToSwitchOn | FaultReactionActive | QuickStopActive => Controlword::DisableVoltage,
        SwitchOnDisabled => Controlword::Shutdown,
        ReadyToSwitchOn => Controlword::SwitchOn,
        SwitchedOn | OperationEnabled => Controlword::EnableOperation,
        Fault if reset_fault => Controlword::FaultReset,
        Fault => Controlword::DisableVoltage,
    }
}

// ----- process data -------------------------------------------------------------------------------

/// One PDO entry as mapped in 0x1600/0x1A00 and in the SII PDO categories.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoEntry {
    pub index: u16,
    pub sub_index: u8,
    pub bits: u8,
}

/// RxPDO (master → drive), little-endian on the wire.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RxPdo {
    pub controlword: u16,
    pub mode: i8,
    /// Per mille of rated torque (0x6076).
    pub target_torque: i16,
    /// 0x60FE:01, the drive's physical outputs; [`GRIPPER_OUTPUT`] closes the gripper.
    pub digital_outputs: u32,
}

/// The bit of 0x60FE:01 wired to the gripper (the first manufacturer-specific output, on the
/// drive of joint 1): set = gripping.
pub const GRIPPER_OUTPUT: u32 = 1 << 16;

impl RxPdo {
    pub const LEN: usize = 9;
    pub const ENTRIES: [PdoEntry; 4] = [
        PdoEntry {
            index: obj::CONTROLWORD,
            sub_index: 0,
            bits: 16,
        },
        PdoEntry {
            index: obj::MODES_OF_OPERATION,
            sub_index: 0,
            bits: 8,
        },
        PdoEntry {
            index: obj::TARGET_TORQUE,
            sub_index: 0,
            bits: 16,
        },
        PdoEntry {
            index: obj::DIGITAL_OUTPUTS,
            sub_index: 1,
            bits: 32,
        },
    ];

    pub fn pack(&self, out: &mut [u8; Self::LEN]) {
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2] = self.mode as u8;
        out[3..5].copy_from_slice(&self.target_torque.to_le_bytes());
        out[5..9].copy_from_slice(&self.digital_outputs.to_le_bytes());
    }

    pub fn unpack(b: &[u8; Self::LEN]) -> RxPdo {
        RxPdo {
            controlword: u16::from_le_bytes([b[0], b[1]]),
            mode: b[2] as i8,
            target_torque: i16::from_le_bytes([b[3], b[4]]),
            digital_outputs: u32::from_le_bytes([b[5], b[6], b[7], b[8]]),
        }
    }
}

/// TxPDO (drive → master), little-endian on the wire.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TxPdo {
    pub statusword: u16,
    pub mode_display: i8,
    /// Encoder counts (0x6064).
    pub position: i32,
    /// Counts per second (0x606C).
    pub velocity: i32,
    /// Per mille of rated torque (0x6077).
    pub torque: i16,
    /// 0x603F, 0 without a fault.
    pub error_code: u16,
    /// 0x60FD, the drive's digital inputs ([`EstopInput`] names the emergency-stop circuit's).
    pub digital_inputs: u32,
}

impl TxPdo {
    pub const LEN: usize = 19;
    pub const ENTRIES: [PdoEntry; 7] = [
        PdoEntry {
            index: obj::STATUSWORD,
            sub_index: 0,
            bits: 16,
        },
        PdoEntry {
            index: obj::MODES_OF_OPERATION_DISPLAY,
            sub_index: 0,
            bits: 8,
        },
        PdoEntry {
            index: obj::POSITION_ACTUAL,
            sub_index: 0,
            bits: 32,
        },
        PdoEntry {
            index: obj::VELOCITY_ACTUAL,
            sub_index: 0,
            bits: 32,
        },
        PdoEntry {
            index: obj::TORQUE_ACTUAL,
            sub_index: 0,
            bits: 16,
        },
        PdoEntry {
            index: obj::ERROR_CODE,
            sub_index: 0,
            bits: 16,
        },
        PdoEntry {
            index: obj::DIGITAL_INPUTS,
            sub_index: 0,
            bits: 32,
        },
    ];

    pub fn pack(&self, out: &mut [u8; Self::LEN]) {
        out[0..2].copy_from_slice(&self.statusword.to_le_bytes());
        out[2] = self.mode_display as u8;
        out[3..7].copy_from_slice(&self.position.to_le_bytes());
        out[7..11].copy_from_slice(&self.velocity.to_le_bytes());
        out[11..13].copy_from_slice(&self.torque.to_le_bytes());
        out[13..15].copy_from_slice(&self.error_code.to_le_bytes());
        out[15..19].copy_from_slice(&self.digital_inputs.to_le_bytes());
    }

    pub fn unpack(b: &[u8; Self::LEN]) -> TxPdo {
        TxPdo {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            mode_display: b[2] as i8,
            position: i32::from_le_bytes([b[3], b[4], b[5], b[6]]),
            velocity: i32::from_le_bytes([b[7], b[8], b[9], b[10]]),
            torque: i16::from_le_bytes([b[11], b[12]]),
            error_code: u16::from_le_bytes([b[13], b[14]]),
            digital_inputs: u32::from_le_bytes([b[15], b[16], b[17], b[18]]),
        }
    }
}

// ----- the emergency-stop input ------------------------------------------------------------------

/// The emergency-stop circuit as one digital input (0x60FD) of one drive: robot.toml's
/// `[ethercat] estop_input = { slave = 0, bit = 16 }`.
///
/// **Active low**: the bit is set while the circuit is closed (not pressed), and a clear bit is
/// pressed. Emergency-stop circuits are normally closed so that a broken wire, a pulled
/// connector or an unpowered input reads as pressed: active high would read them as "all
/// well". (So does a drive whose inputs have never been read: zero is pressed.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstopInput {
    /// The position on the bus of the drive whose input it is (one of the joints' drives).
    pub slave: u16,
    /// The bit of 0x60FD: a manufacturer-specific one, 16..=31 (0-15 are the profile's).
    pub bit: u8,
}

impl EstopInput {
    /// The bits of 0x60FD the emergency-stop input may use.
    pub const BITS: std::ops::RangeInclusive<u8> = 16..=31;

    /// The input's bit as a mask of 0x60FD.
    pub fn mask(&self) -> u32 {
        1u32 << (self.bit & 31)
    }

    /// Pressed (or the circuit broken) in `digital_inputs` (0x60FD): the bit is clear.
    pub fn pressed(&self, digital_inputs: u32) -> bool {
        digital_inputs & self.mask() == 0
    }
}

// ----- one joint's drive --------------------------------------------------------------------------

/// How one joint's motor is wired to its drive: the configuration of one EtherCAT slave, as
/// one `[[ethercat.joint]]` table of robot.toml gives it (`slave` there).
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDrive {
    /// Position of the slave on the bus, 0 = first after the master.
    #[serde(rename = "slave")]
    pub slave_position: u16,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Motor revolutions per joint revolution (1 = direct drive).
    pub gear_ratio: f64,
    /// The drive's rated torque 0x6076 at the motor, N·m (1 per mille = rated / 1000).
    pub rated_torque_nm: f64,
    /// +1 when positive counts are positive joint angles, −1 when reversed.
    pub direction: i8,
    /// Encoder counts at q = 0 (homing is out of scope: this comes from configuration).
    pub offset_counts: i32,
    /// The joint torque the backend never exceeds, N·m.
    pub torque_limit_nm: f64,
}

/// A refused [`JointDrive`] value: names the field and the allowed range.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveConfigError {
    pub field: &'static str,
    pub value: String,
    pub allowed: String,
}

impl fmt::Display for DriveConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} is outside the allowed range {}",
            self.field, self.value, self.allowed
        )
    }
}

impl std::error::Error for DriveConfigError {}

/// Largest slave position accepted (a segment of this robot has a handful of slaves).
pub const MAX_SLAVE_POSITION: u16 = 255;
/// Largest gear ratio accepted.
pub const MAX_GEAR_RATIO: f64 = 1000.0;

impl JointDrive {
    /// Checks every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<(), DriveConfigError> {
        let err = |field, value: String, allowed: String| {
            Err(DriveConfigError {
                field,
                value,
                allowed,
            })
        };
        if self.slave_position > MAX_SLAVE_POSITION {
            return err(
                "slave_position",
                self.slave_position.to_string(),
                format!("0..={MAX_SLAVE_POSITION}"),
            );
        }
        if self.counts_per_rev == 0 {
            return err("counts_per_rev", "0".into(), format!("1..={}", u32::MAX));
        }
        if !(self.gear_ratio.is_finite()
            && self.gear_ratio > 0.0
            && self.gear_ratio <= MAX_GEAR_RATIO)
        {
            return err(
                "gear_ratio",
                self.gear_ratio.to_string(),
                format!("(0, {MAX_GEAR_RATIO}]"),
            );
        }
        if !(self.rated_torque_nm.is_finite() && self.rated_torque_nm > 0.0) {
            return err(
                "rated_torque_nm",
                self.rated_torque_nm.to_string(),
                "(0, inf) N·m".into(),
            );
        }
        if self.direction != 1 && self.direction != -1 {
            return err("direction", self.direction.to_string(), "1 or -1".into());
        }
        // The limit must be representable: |target torque| ≤ i16::MAX per mille at the motor.
        let max = self.max_joint_torque_nm();
        if !(self.torque_limit_nm.is_finite()
            && self.torque_limit_nm > 0.0
            && self.torque_limit_nm <= max)
        {
            return err(
                "torque_limit_nm",
                self.torque_limit_nm.to_string(),
                format!("(0, {max}] N·m (32.767 × rated torque × gear ratio)"),
            );
        }
        Ok(())
    }

    /// The largest joint torque an int16 per-mille set-point can carry, N·m.
    pub fn max_joint_torque_nm(&self) -> f64 {
        i16::MAX as f64 * self.rated_torque_nm / 1000.0 * self.gear_ratio
    }

    /// Joint angle per encoder count, rad.
    pub fn rad_per_count(&self) -> f64 {
        TAU / (self.counts_per_rev as f64 * self.gear_ratio)
    }

    /// Joint angle of an encoder reading (0x6064), rad.
    pub fn counts_to_rad(&self, counts: i32) -> f64 {
        let n = (counts as i64 - self.offset_counts as i64) * self.direction as i64;
        n as f64 * self.rad_per_count()
    }

    /// The encoder reading of joint angle `q` (rounded to the nearest count, saturated to i32):
    /// the drive's side, used by the emulator.
    pub fn rad_to_counts(&self, q: f64) -> i32 {
        let n = (q / self.rad_per_count()).round();
        let c = self.offset_counts as f64 + self.direction as f64 * n;
        c.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }

    /// Joint velocity of a velocity reading (0x606C, counts/s), rad/s.
    pub fn counts_per_s_to_rad_s(&self, v: i32) -> f64 {
        (v as i64 * self.direction as i64) as f64 * self.rad_per_count()
    }

    /// Joint velocity as the drive reports it, counts/s (rounded, saturated).
    pub fn rad_s_to_counts_per_s(&self, q_dot: f64) -> i32 {
        let c = self.direction as f64 * (q_dot / self.rad_per_count()).round();
        c.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }

    /// The target torque 0x6071 for joint torque `tau` (N·m): clamped to ±torque limit, divided
    /// by the gear, in per mille of rated torque, rounded, saturated to int16. NaN gives 0.
    pub fn nm_to_permille(&self, tau: f64) -> i16 {
        if tau.is_nan() {
            return 0;
        }
        let tau = tau.clamp(-self.torque_limit_nm, self.torque_limit_nm);
        let motor = self.direction as f64 * tau / self.gear_ratio;
        let pm = (motor / self.rated_torque_nm * 1000.0).round();
        pm.clamp(i16::MIN as f64, i16::MAX as f64) as i16
    }

    /// The joint torque of a per-mille torque value (0x6071 or 0x6077), N·m.
    pub fn permille_to_nm(&self, pm: i16) -> f64 {
        self.direction as f64 * pm as f64 * self.rated_torque_nm / 1000.0 * self.gear_ratio
    }
}

#[cfg(test)]
mod tests;
