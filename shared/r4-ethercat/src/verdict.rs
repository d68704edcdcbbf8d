//! The judgement of one process-data exchange and of the drives' reports, apart from the bus
//! so that it is tested on its own: which fault, which slave, which code.

use ethercrab::SubDeviceState;
use r4_cia402::{JointDrive, PowerState, TxPdo};
use r4_plant::{BusFault, BusFaultKind};

/// Working counter of one LRW that every drive answered: +1 read (inputs) +2 write (outputs).
pub const WKC_PER_DRIVE: u16 = 3;
/// Exchanges in a row whose frame did not come back before that is a fault (one or two lost
/// frames happen on a real wire; the drives hold their set-point meanwhile).
pub const LOST_FRAMES_TO_FAULT: u32 = 3;

/// What one exchange came back with.
#[derive(Clone, Copy, Debug)]
pub enum Reply<'a> {
    /// The frame did not come back in time (or could not be sent).
    Lost,
    /// ethercrab refused the reply for its working counter.
    ShortCounter(u16),
    /// The LRW's working counter and each slave's AL state (read in the same frame; `None`
    /// for a slave that did not answer).
    Answered {
        wkc: u16,
        states: &'a [SubDeviceState],
    },
}

/// `Ok(true)`: the inputs are fresh; `Ok(false)`: a lost frame, tolerated (`lost_in_row`
/// counts them); `Err`: the fault, located. `drives` is how many drives answer the LRW.
pub fn judge(reply: Reply, drives: u16, lost_in_row: &mut u32) -> Result<bool, BusFault> {
    let fault = |slave: u16, kind, code: u32| BusFault { slave, kind, code };
    let (wkc, states) = match reply {
        Reply::Lost => {
            *lost_in_row += 1;
            if *lost_in_row >= LOST_FRAMES_TO_FAULT {
                return Err(fault(0, BusFaultKind::LostFrames, *lost_in_row));
            }
            return Ok(false);
        }
        Reply::ShortCounter(received) => {
            *lost_in_row = 0;
            return Err(fault(
                received / WKC_PER_DRIVE,
                BusFaultKind::WorkingCounter,
                received as u32,
            ));
        }
        Reply::Answered { wkc, states } => (wkc, states),
    };
    *lost_in_row = 0;
    // A slave that did not answer its state check: the link into it is gone (and every slave
    // after it is unreachable on a line).
    if let Some(pos) = states.iter().position(|s| *s == SubDeviceState::None) {
        return Err(fault(pos as u16, BusFaultKind::WorkingCounter, wkc as u32));
    }
    if let Some((pos, s)) = states
        .iter()
        .enumerate()
        .find(|(_, s)| **s != SubDeviceState::Op)
    {
        return Err(fault(
            pos as u16,
            BusFaultKind::AlState,
            u8::from(*s) as u32,
        ));
    }
    if wkc < WKC_PER_DRIVE * drives {
        return Err(fault(
            wkc / WKC_PER_DRIVE,
            BusFaultKind::WorkingCounter,
            wkc as u32,
        ));
    }
    Ok(true)
}

/// The drives' own report: a fault bit with its error code, or a drive that is no longer in
/// Operation Enabled.
pub fn check_drives(inputs: &[TxPdo; 4], joints: &[JointDrive; 4]) -> Result<(), BusFault> {
    for (tx, j) in inputs.iter().zip(joints) {
        let slave = j.slave_position;
        match PowerState::from_statusword(tx.statusword) {
            Some(PowerState::OperationEnabled) => {}
            Some(PowerState::Fault) | Some(PowerState::FaultReactionActive) => {
                return Err(BusFault {
                    slave,
                    kind: BusFaultKind::DriveFault,
                    code: tx.error_code as u32,
                });
            }
            _ => {
                return Err(BusFault {
                    slave,
                    kind: BusFaultKind::DriveDisabled,
                    code: tx.statusword as u32,
                });
            }
        }
    }
    Ok(())
}

/// The drives' report while the driver has their torque off (a safety stop: quick stop, or
/// the way back to Operation Enabled after `r4 reset`): leaving Operation Enabled is the
/// driver's own doing then, so only a fault is one.
pub fn check_drives_stopped(inputs: &[TxPdo; 4], joints: &[JointDrive; 4]) -> Result<(), BusFault> {
    for (tx, j) in inputs.iter().zip(joints) {
        if let Some(PowerState::Fault | PowerState::FaultReactionActive) =
            PowerState::from_statusword(tx.statusword)
        {
            return Err(BusFault {
                slave: j.slave_position,
                kind: BusFaultKind::DriveFault,
                code: tx.error_code as u32,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use SubDeviceState::{None as Gone, Op, SafeOp};

    const OP4: [SubDeviceState; 4] = [Op; 4];

    #[test]
    fn a_full_answer_from_four_drives_in_op_is_fresh_inputs() {
        let mut lost = 2;
        let r = judge(
            Reply::Answered {
                wkc: 12,
                states: &OP4,
            },
            4,
            &mut lost,
        );
        assert_eq!(r, Ok(true));
        assert_eq!(lost, 0, "a good frame ends a run of lost ones");
    }

    #[test]
    fn lost_frames_are_tolerated_twice_and_a_fault_the_third_time() {
        let mut lost = 0;
        assert_eq!(judge(Reply::Lost, 4, &mut lost), Ok(false));
        assert_eq!(judge(Reply::Lost, 4, &mut lost), Ok(false));
        let f = judge(Reply::Lost, 4, &mut lost).unwrap_err();
        assert_eq!((f.kind, f.code), (BusFaultKind::LostFrames, 3));
    }

    #[test]
    fn a_link_down_names_the_first_slave_that_did_not_answer() {
        // Link into slave 2 down: slaves 0 and 1 answer the LRW (6) and their state checks.
        let states = [Op, Op, Gone, Gone];
        let f = judge(
            Reply::Answered {
                wkc: 6,
                states: &states,
            },
            4,
            &mut 0,
        )
        .unwrap_err();
        assert_eq!(
            (f.slave, f.kind, f.code),
            (2, BusFaultKind::WorkingCounter, 6)
        );
        // Without state checks, the counter alone: 3 per drive before the break.
        let f = judge(
            Reply::Answered {
                wkc: 9,
                states: &[],
            },
            4,
            &mut 0,
        )
        .unwrap_err();
        assert_eq!((f.slave, f.kind), (3, BusFaultKind::WorkingCounter));
        let f = judge(Reply::ShortCounter(3), 4, &mut 0).unwrap_err();
        assert_eq!(f.slave, 1);
    }

    #[test]
    fn a_slave_out_of_op_is_named_with_its_state_before_the_counter_is_blamed() {
        // All four fell to SAFE-OP (watchdog): each answers 1 to the LRW, 4 in all. The
        // counter alone would point at slave 1; the states say what happened, and where first.
        let states = [Op, SafeOp, SafeOp, SafeOp];
        let f = judge(
            Reply::Answered {
                wkc: 6,
                states: &states,
            },
            4,
            &mut 0,
        )
        .unwrap_err();
        assert_eq!((f.slave, f.kind, f.code), (1, BusFaultKind::AlState, 4));
    }

    fn drive(slave: u16) -> JointDrive {
        JointDrive {
            slave_position: slave,
            counts_per_rev: 1 << 20,
            gear_ratio: 1.0,
            rated_torque_nm: 40.0,
            direction: 1,
            offset_counts: 0,
            torque_limit_nm: 127.0,
        }
    }

    #[test]
    fn drive_reports_become_faults_naming_the_slave_and_the_code() {
        let joints = [drive(3), drive(2), drive(1), drive(0)];
        let enabled = TxPdo {
            statusword: PowerState::OperationEnabled.statusword_bits(),
            ..Default::default()
        };
        let mut inputs = [enabled; 4];
        assert_eq!(check_drives(&inputs, &joints), Ok(()));
        inputs[1] = TxPdo {
            statusword: PowerState::Fault.statusword_bits(),
            error_code: 0x2310,
            ..Default::default()
        };
        let f = check_drives(&inputs, &joints).unwrap_err();
        assert_eq!(
            (f.slave, f.kind, f.code),
            (2, BusFaultKind::DriveFault, 0x2310)
        );
        inputs[1] = TxPdo {
            statusword: PowerState::SwitchOnDisabled.statusword_bits(),
            ..Default::default()
        };
        let f = check_drives(&inputs, &joints).unwrap_err();
        assert_eq!((f.slave, f.kind), (2, BusFaultKind::DriveDisabled));
    }

    #[test]
    fn a_stopped_drive_is_a_fault_only_when_it_reports_one() {
        let joints = [drive(0), drive(1), drive(2), drive(3)];
        let at = |s: PowerState| TxPdo {
            statusword: s.statusword_bits(),
            error_code: 0x2310,
            ..Default::default()
        };
        for s in [
            PowerState::OperationEnabled,
            PowerState::QuickStopActive,
            PowerState::SwitchOnDisabled,
            PowerState::ReadyToSwitchOn,
            PowerState::SwitchedOn,
        ] {
            let inputs = [at(PowerState::OperationEnabled), at(s), at(s), at(s)];
            assert_eq!(check_drives_stopped(&inputs, &joints), Ok(()), "{s}");
            // The same reports while the torque is on: a drive that disabled itself.
            if s != PowerState::OperationEnabled {
                let f = check_drives(&inputs, &joints).unwrap_err();
                assert_eq!((f.slave, f.kind), (1, BusFaultKind::DriveDisabled), "{s}");
            }
        }
        for s in [PowerState::Fault, PowerState::FaultReactionActive] {
            let inputs = [
                at(PowerState::QuickStopActive),
                at(PowerState::SwitchOnDisabled),
                at(s),
                at(s),
            ];
            let f = check_drives_stopped(&inputs, &joints).unwrap_err();
            assert_eq!(
                (f.slave, f.kind, f.code),
                (2, BusFaultKind::DriveFault, 0x2310),
                "{s}"
            );
        }
    }
}
