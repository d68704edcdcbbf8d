//! The application of one emulated drive: the CiA 402 power state machine on the device side
//! (IEC 61800-7-201 transitions 0-16) in cyclic synchronous torque mode, and what its inputs
//! report about its motor.

use r4_cia402::{Controlword, JointDrive, MODE_CST, PowerState, RxPdo, TxPdo, sw};

/// 0x603F when the process data stop while operation is enabled (the drive's own
/// communication watchdog; CiA 402 0x8700, "sync controller").
pub const ERROR_PD_LOST: u16 = 0x8700;

#[derive(Clone, Debug)]
pub struct Drive {
    pub cfg: JointDrive,
    pub state: PowerState,
    pub error_code: u16,
    /// Bit 7 of the previous controlword: fault reset acts on a rising edge.
    last_reset_bit: bool,
    mode: i8,
    /// Torque now applied, per mille of rated torque.
    pub torque_pm: i16,
    /// The last digital outputs 0x60FE:01 received.
    pub digital_outputs: u32,
    /// The digital inputs 0x60FD (what is wired to them: the emergency-stop circuit).
    pub digital_inputs: u32,
    /// Encoder reading (0x6064) and velocity (0x606C, counts/s) of the motor.
    position: i32,
    velocity: i32,
}

impl Drive {
    pub fn new(cfg: JointDrive) -> Drive {
        Drive {
            cfg,
            // Transition 1 (automatic after initialisation) has happened.
            state: PowerState::SwitchOnDisabled,
            error_code: 0,
            last_reset_bit: false,
            mode: 0,
            torque_pm: 0,
            digital_outputs: 0,
            digital_inputs: 0,
            position: cfg.offset_counts,
            velocity: 0,
        }
    }

    /// A fault now (transition 13): torque off, 0x603F = `code`; the reaction completes at
    /// the end of the next frame ([`Drive::end_of_frame`], transition 14).
    pub fn inject_fault(&mut self, code: u16) {
        self.error_code = code;
        self.state = PowerState::FaultReactionActive;
        self.torque_pm = 0;
    }

    /// The outputs are no longer valid (the slave left OP, or its watchdog expired): torque
    /// off; with operation enabled that is a fault.
    pub fn outputs_lost(&mut self) {
        if self.state == PowerState::OperationEnabled {
            self.inject_fault(ERROR_PD_LOST);
        }
        self.torque_pm = 0;
    }

    /// Transition 14: the fault reaction (torque off) is done once a frame has passed.
    pub fn end_of_frame(&mut self) {
        if self.state == PowerState::FaultReactionActive {
            self.state = PowerState::Fault;
        }
    }

    /// New outputs from the master: the controlword's transition, then the torque to apply
    /// (zero unless operation is enabled in CST mode), N·m at the joint.
    pub fn apply(&mut self, rx: &RxPdo) -> f64 {
        use PowerState::*;
        self.mode = rx.mode;
        self.digital_outputs = rx.digital_outputs;
        let reset = rx.controlword & 0x80 != 0;
        let rising = reset && !self.last_reset_bit;
        self.last_reset_bit = reset;
        self.state = match (self.state, Controlword::decode(rx.controlword)) {
            (Fault, Controlword::FaultReset) if rising => {
                self.error_code = 0;
                SwitchOnDisabled // 15
            }
            (Fault | FaultReactionActive | NotReadyToSwitchOn, _) => self.state,
            (_, Controlword::FaultReset) => self.state,
            (SwitchOnDisabled, Controlword::Shutdown) => ReadyToSwitchOn, // 2
            (ReadyToSwitchOn, Controlword::SwitchOn) => SwitchedOn,       // 3
            (ReadyToSwitchOn, Controlword::EnableOperation) => SwitchedOn, // 3 first
            (SwitchedOn, Controlword::EnableOperation) => OperationEnabled, // 4
            (OperationEnabled, Controlword::SwitchOn) => SwitchedOn,      // 5
            (SwitchedOn | OperationEnabled, Controlword::Shutdown) => ReadyToSwitchOn, // 6, 8
            (OperationEnabled, Controlword::QuickStop) => QuickStopActive, // 11
            // Quick stop option code 0 (0x605A): the drive function is disabled at once (torque
            // zero: the motor is braked, see the segment), and quick stop active leaves for
            // switch on disabled (12) with the next outputs, whatever they command: no
            // transition 16 back to operation enabled (that is for option codes 5-8).
            (QuickStopActive, _) => SwitchOnDisabled,
            (_, Controlword::DisableVoltage | Controlword::QuickStop) => SwitchOnDisabled, // 7, 9, 10
            (s, _) => s,
        };
        self.torque_pm = if self.state == OperationEnabled && self.mode == MODE_CST {
            rx.target_torque
        } else {
            0
        };
        self.cfg.permille_to_nm(self.torque_pm)
    }

    /// The motor's encoder reading and velocity after a step (or at start).
    pub fn set_motor(&mut self, position: i32, velocity: i32) {
        self.position = position;
        self.velocity = velocity;
    }

    pub fn position(&self) -> i32 {
        self.position
    }

    /// The inputs the drive reports now.
    pub fn inputs(&self) -> TxPdo {
        TxPdo {
            statusword: self.state.statusword_bits() | sw::REMOTE,
            mode_display: self.mode,
            position: self.position,
            velocity: self.velocity,
            torque: self.torque_pm,
            error_code: self.error_code,
            digital_inputs: self.digital_inputs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use PowerState::*;

    fn drive() -> Drive {
        Drive::new(JointDrive {
            slave_position: 0,
            counts_per_rev: 1 << 20,
            gear_ratio: 1.0,
            rated_torque_nm: 40.0,
            direction: 1,
            offset_counts: 0,
            torque_limit_nm: 127.0,
        })
    }

    fn rx(cw: Controlword, pm: i16) -> RxPdo {
        RxPdo {
            controlword: cw.bits(),
            mode: MODE_CST,
            target_torque: pm,
            digital_outputs: 0,
        }
    }

    fn enabled() -> Drive {
        let mut d = drive();
        for cw in [
            Controlword::Shutdown,
            Controlword::SwitchOn,
            Controlword::EnableOperation,
        ] {
            d.apply(&rx(cw, 100));
        }
        assert_eq!(d.state, OperationEnabled);
        d
    }

    /// The master's sequence (r4_cia402::next_controlword) reaches operation enabled on this
    /// device in three cycles, and only then is torque applied.
    #[test]
    fn master_sequence_enables_the_device() {
        let mut d = drive();
        let mut states = vec![];
        for _ in 0..4 {
            let cw = r4_cia402::next_controlword(d.state, false);
            let tau = d.apply(&rx(cw, 500));
            states.push((d.state, tau));
        }
        assert_eq!(
            states,
            [
                (ReadyToSwitchOn, 0.0),
                (SwitchedOn, 0.0),
                (OperationEnabled, 20.0),
                (OperationEnabled, 20.0)
            ]
        );
        let tx = d.inputs();
        assert_eq!(
            PowerState::from_statusword(tx.statusword),
            Some(OperationEnabled)
        );
        assert_eq!((tx.torque, tx.mode_display), (500, MODE_CST));
    }

    #[test]
    fn no_torque_outside_cst_mode() {
        let mut d = enabled();
        let mut r = rx(Controlword::EnableOperation, 300);
        r.mode = 8; // cyclic synchronous position: not supported
        assert_eq!(d.apply(&r), 0.0);
        assert_eq!(d.inputs().torque, 0);
    }

    #[test]
    fn injected_fault_stops_torque_and_reports_its_code_until_reset() {
        let mut d = enabled();
        d.inject_fault(0x2310);
        let tx = d.inputs();
        assert_eq!(
            PowerState::from_statusword(tx.statusword),
            Some(FaultReactionActive)
        );
        assert_ne!(tx.statusword & sw::FAULT, 0);
        assert_eq!((tx.error_code, tx.torque), (0x2310, 0));
        assert_eq!(d.apply(&rx(Controlword::EnableOperation, 100)), 0.0);
        d.end_of_frame();
        assert_eq!(d.state, Fault);
        // Without a reset the fault stays; a rising edge of bit 7 clears it.
        d.apply(&rx(Controlword::DisableVoltage, 0));
        assert_eq!(d.state, Fault);
        d.apply(&rx(Controlword::FaultReset, 0));
        assert_eq!((d.state, d.error_code), (SwitchOnDisabled, 0));
        // Holding bit 7 is no second reset, and the drive enables again.
        d.apply(&rx(Controlword::FaultReset, 0));
        assert_eq!(d.state, SwitchOnDisabled);
    }

    #[test]
    fn quick_stop_disables_torque_then_switches_on_disabled() {
        let mut d = enabled();
        assert_eq!(d.apply(&rx(Controlword::QuickStop, 100)), 0.0);
        assert_eq!(d.state, QuickStopActive);
        assert_eq!(d.inputs().torque, 0);
        // Enable operation does not bring it back from quick stop active (no transition 16):
        // it goes on to switch on disabled.
        assert_eq!(d.apply(&rx(Controlword::EnableOperation, 100)), 0.0);
        assert_eq!(d.state, SwitchOnDisabled);
        // Quick stop held: it stays there, torque off.
        assert_eq!(d.apply(&rx(Controlword::QuickStop, 100)), 0.0);
        assert_eq!(d.state, SwitchOnDisabled);
        // The master's sequence enables it again in three cycles (after `r4 reset`).
        for _ in 0..3 {
            let cw = r4_cia402::next_controlword(d.state, false);
            d.apply(&rx(cw, 100));
        }
        assert_eq!(d.state, OperationEnabled);
        assert_eq!(d.inputs().torque, 100);
    }

    #[test]
    fn lost_outputs_fault_an_enabled_drive_only() {
        let mut d = enabled();
        d.outputs_lost();
        assert_eq!(
            (d.state, d.error_code, d.torque_pm),
            (FaultReactionActive, ERROR_PD_LOST, 0)
        );
        let mut d = drive();
        d.apply(&rx(Controlword::Shutdown, 0));
        d.outputs_lost();
        assert_eq!((d.state, d.error_code), (ReadyToSwitchOn, 0));
    }

    #[test]
    fn torque_follows_the_direction_and_the_gear() {
        let mut d = drive();
        d.cfg.direction = -1;
        d.cfg.gear_ratio = 2.0;
        for cw in [
            Controlword::Shutdown,
            Controlword::SwitchOn,
            Controlword::EnableOperation,
        ] {
            d.apply(&rx(cw, 0));
        }
        // 250 ‰ of 40 N·m at the motor, ×2 at the joint, reversed.
        assert_eq!(d.apply(&rx(Controlword::EnableOperation, 250)), -20.0);
    }
}
