use super::*;

fn drive() -> JointDrive {
    JointDrive {
        slave_position: 0,
        counts_per_rev: 1 << 20,
        gear_ratio: 1.0,
        rated_torque_nm: 127.0,
        direction: 1,
        offset_counts: 0,
        torque_limit_nm: 127.0,
    }
}

#[test]
fn statusword_decodes_every_state_of_the_table() {
    use PowerState::*;
    // CiA 402 "State coding" examples, with unrelated bits (remote, warning, target reached) set.
    let cases = [
        (0x0000, NotReadyToSwitchOn),
        (0x0250, SwitchOnDisabled),
        (0x0231, ReadyToSwitchOn),
        (0x0233, SwitchedOn),
        (0x0637, OperationEnabled),
        (0x0217, QuickStopActive),
        (0x021F, FaultReactionActive),
        (0x0218, Fault),
        (0x0208, Fault),
    ];
    for (sw, st) in cases {
        assert_eq!(PowerState::from_statusword(sw), Some(st), "{sw:#06x}");
    }
    // A drive's own bits decode to the state they came from.
    for st in [
        NotReadyToSwitchOn,
        SwitchOnDisabled,
        ReadyToSwitchOn,
        SwitchedOn,
        OperationEnabled,
        QuickStopActive,
        FaultReactionActive,
        Fault,
    ] {
        assert_eq!(
            PowerState::from_statusword(st.statusword_bits() | sw::REMOTE),
            Some(st)
        );
    }
    // 0x0001 (ready to switch on without bit 5) is not a state of the table.
    assert_eq!(PowerState::from_statusword(0x0001), None);
}

#[test]
fn controlword_commands_have_the_standard_bits() {
    assert_eq!(Controlword::Shutdown.bits(), 0x06);
    assert_eq!(Controlword::SwitchOn.bits(), 0x07);
    assert_eq!(Controlword::EnableOperation.bits(), 0x0F);
    assert_eq!(Controlword::DisableVoltage.bits(), 0x00);
    assert_eq!(Controlword::QuickStop.bits(), 0x02);
    assert_eq!(Controlword::FaultReset.bits(), 0x80);
    for c in [
        Controlword::Shutdown,
        Controlword::SwitchOn,
        Controlword::EnableOperation,
        Controlword::DisableVoltage,
        Controlword::QuickStop,
        Controlword::FaultReset,
    ] {
        assert_eq!(Controlword::decode(c.bits()), c);
    }
    // Don't-care bits: 0x0E is shutdown, 0x0B (bit 2 clear) quick stop, 0x0D disable voltage.
    assert_eq!(Controlword::decode(0x0E), Controlword::Shutdown);
    assert_eq!(Controlword::decode(0x0B), Controlword::QuickStop);
    assert_eq!(Controlword::decode(0x0D), Controlword::DisableVoltage);
    assert_eq!(Controlword::decode(0x8F), Controlword::FaultReset);
}

#[test]
fn enable_sequence_is_shutdown_switch_on_enable_operation() {
    use PowerState::*;
    assert_eq!(
        next_controlword(SwitchOnDisabled, false),
        Controlword::Shutdown
    );
    assert_eq!(
        next_controlword(ReadyToSwitchOn, false),
        Controlword::SwitchOn
    );
    assert_eq!(
        next_controlword(SwitchedOn, false),
        Controlword::EnableOperation
    );
    assert_eq!(
        next_controlword(OperationEnabled, false),
        Controlword::EnableOperation
    );
    assert_eq!(
        next_controlword(NotReadyToSwitchOn, false),
        Controlword::DisableVoltage
    );
    assert_eq!(
        next_controlword(QuickStopActive, false),
        Controlword::DisableVoltage
    );
}

#[test]
fn fault_is_reset_only_when_asked() {
    assert_eq!(
        next_controlword(PowerState::Fault, false),
        Controlword::DisableVoltage
    );
    assert_eq!(
        next_controlword(PowerState::Fault, true),
        Controlword::FaultReset
    );
    assert_eq!(
        next_controlword(PowerState::FaultReactionActive, true),
        Controlword::DisableVoltage
    );
}

#[test]
fn pdos_pack_little_endian_and_round_trip() {
    let rx = RxPdo {
        controlword: 0x010F,
        mode: MODE_CST,
        target_torque: -2,
        digital_outputs: GRIPPER_OUTPUT | 1,
    };
    let mut b = [0u8; RxPdo::LEN];
    rx.pack(&mut b);
    assert_eq!(b, [0x0F, 0x01, 10, 0xFE, 0xFF, 0x01, 0x00, 0x01, 0x00]);
    assert_eq!(RxPdo::unpack(&b), rx);

    let tx = TxPdo {
        statusword: 0x1237,
        mode_display: MODE_CST,
        position: -0x0102_0304,
        velocity: 0x0A0B_0C0D,
        torque: i16::MIN,
        error_code: 0x7305,
        digital_inputs: 0x0001_0008,
    };
    let mut b = [0u8; TxPdo::LEN];
    tx.pack(&mut b);
    assert_eq!(
        b,
        [
            0x37, 0x12, 10, 0xFC, 0xFC, 0xFD, 0xFE, 0x0D, 0x0C, 0x0B, 0x0A, 0x00, 0x80, 0x05, 0x73,
            0x08, 0x00, 0x01, 0x00
        ]
    );
    assert_eq!(TxPdo::unpack(&b), tx);
}

#[test]
fn the_estop_input_is_active_low() {
    let e = EstopInput { slave: 0, bit: 16 };
    assert_eq!(e.mask(), 0x0001_0000);
    // The circuit closed: not pressed, whatever the other inputs say.
    assert!(!e.pressed(0x0001_0000));
    assert!(!e.pressed(0xFFFF_FFFF));
    // Open (pressed, or a broken wire), or never read: pressed.
    assert!(e.pressed(0));
    assert!(e.pressed(0xFFFE_FFFF));
    assert!(EstopInput { slave: 2, bit: 31 }.pressed(0x7FFF_FFFF));
    assert!(!EstopInput { slave: 2, bit: 31 }.pressed(0x8000_0000));
}

#[test]
fn pdo_entry_lists_add_up_to_the_packed_lengths() {
    let bits = |e: &[PdoEntry]| e.iter().map(|e| e.bits as usize).sum::<usize>();
    assert_eq!(bits(&RxPdo::ENTRIES), 8 * RxPdo::LEN);
    assert_eq!(bits(&TxPdo::ENTRIES), 8 * TxPdo::LEN);
}

#[test]
fn counts_round_trip_with_offset_direction_and_gear() {
    let d = JointDrive {
        gear_ratio: 50.0,
        direction: -1,
        offset_counts: 123_456,
        ..drive()
    };
    for q in [-1.3, -0.25, 0.0, 1e-7, 0.5, 1.1] {
        let c = d.rad_to_counts(q);
        assert!(
            (d.counts_to_rad(c) - q).abs() <= d.rad_per_count() / 2.0 + 1e-15,
            "{q}"
        );
    }
    // q = 0 is the offset; one joint revolution is cpr × gear counts, reversed.
    assert_eq!(d.rad_to_counts(0.0), 123_456);
    assert_eq!(d.rad_to_counts(TAU), 123_456 - 50 * (1 << 20));
    assert_eq!(d.counts_to_rad(123_456 - (1 << 20)), TAU / 50.0);
}

#[test]
fn counts_quantise_exactly_as_the_simulated_encoder() {
    // SimPlant rounds q / (2π / cpr) and multiplies back: a direct drive gives the same bits.
    let d = JointDrive {
        offset_counts: -77,
        direction: -1,
        ..drive()
    };
    let quantum = TAU / (1u64 << 20) as f64;
    for q in [0.7312345, -0.2, 0.0000031, 1.2345678] {
        let sim = (q / quantum).round() * quantum;
        assert_eq!(d.counts_to_rad(d.rad_to_counts(q)), sim);
    }
}

#[test]
fn counts_saturate_at_i32_and_survive_the_extremes() {
    let d = drive();
    assert_eq!(d.rad_to_counts(1e12), i32::MAX);
    assert_eq!(d.rad_to_counts(-1e12), i32::MIN);
    let d = JointDrive {
        offset_counts: i32::MAX,
        direction: -1,
        ..drive()
    };
    // (MIN − MAX) does not overflow.
    let q = d.counts_to_rad(i32::MIN);
    assert_eq!(q, (u32::MAX as f64) * d.rad_per_count());
}

#[test]
fn torque_per_mille_round_trips_and_saturates_at_int16() {
    let d = drive();
    assert_eq!(d.nm_to_permille(127.0), 1000);
    assert_eq!(d.nm_to_permille(-0.127), -1);
    assert_eq!(d.nm_to_permille(0.0635), 1); // 0.5 per mille rounds away from zero
    assert_eq!(d.nm_to_permille(f64::NAN), 0);
    for pm in [-1000i16, -3, 0, 1, 999] {
        assert_eq!(d.nm_to_permille(d.permille_to_nm(pm)), pm);
    }
    // A limit at the int16 edge: 32.767 × rated.
    let wide = JointDrive {
        rated_torque_nm: 1.0,
        torque_limit_nm: 32.767,
        ..drive()
    };
    assert_eq!(wide.nm_to_permille(32.767), i16::MAX);
    assert_eq!(wide.nm_to_permille(1e9), i16::MAX);
    assert_eq!(wide.nm_to_permille(-1e9), -i16::MAX);
    assert_eq!(wide.nm_to_permille(f64::NEG_INFINITY), -i16::MAX);
    assert_eq!(wide.permille_to_nm(i16::MIN), -32.768);
    // The torque limit clamps before conversion.
    let limited = JointDrive {
        torque_limit_nm: 60.0,
        ..drive()
    };
    assert_eq!(limited.nm_to_permille(127.0), limited.nm_to_permille(60.0));
}

#[test]
fn torque_follows_gear_and_direction() {
    let d = JointDrive {
        gear_ratio: 10.0,
        direction: -1,
        rated_torque_nm: 2.0,
        ..drive()
    };
    // 10 N·m at the joint = 1 N·m at the motor, reversed = −500 per mille of 2 N·m.
    assert_eq!(d.nm_to_permille(10.0), -500);
    assert_eq!(d.permille_to_nm(-500), 10.0);
}

#[test]
fn validation_names_the_field_and_range() {
    assert!(drive().validate().is_ok());
    let e = JointDrive {
        rated_torque_nm: 0.0,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "rated_torque_nm");
    assert!(e.to_string().contains("rated_torque_nm = 0"), "{e}");
    let e = JointDrive {
        direction: 0,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!((e.field, e.allowed.as_str()), ("direction", "1 or -1"));
    let e = JointDrive {
        counts_per_rev: 0,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "counts_per_rev");
    let e = JointDrive {
        gear_ratio: f64::NAN,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "gear_ratio");
    let e = JointDrive {
        slave_position: 256,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "slave_position");
    // 127 N·m rated fits 32.767 × 127 N·m; a limit beyond it is refused with the bound.
    let e = JointDrive {
        torque_limit_nm: 5000.0,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "torque_limit_nm");
    assert!(e.allowed.starts_with("(0, 4161.409"), "{}", e.allowed);
    let e = JointDrive {
        torque_limit_nm: -1.0,
        ..drive()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "torque_limit_nm");
}
