use super::*;
use crate::sii::Identity;

fn esc() -> Esc {
    Esc::new(sii::image(&Identity::of_drive(0)))
}

fn write(e: &mut Esc, a: u16, data: &[u8]) -> bool {
    e.write(a, data, 0)
}

fn read(e: &Esc, a: u16, n: usize) -> (bool, Vec<u8>) {
    let mut out = vec![0; n];
    let ok = e.read(a, &mut out, false);
    (ok, out)
}

/// SM0 and SM1 as the SII describes them (what a master writes), activated.
fn configure_sms(e: &mut Esc) {
    write(e, reg::SM0, &[0x00, 0x10, 9, 0, 0x64, 0, 1, 0]);
    write(e, reg::SM0 + 8, &[0x00, 0x11, 19, 0, 0x20, 0, 1, 0]);
}

fn request(e: &mut Esc, s: AlState) {
    write(e, reg::AL_CONTROL, &[s as u8, 0]);
}

fn to_op(e: &mut Esc) {
    configure_sms(e);
    for s in [AlState::PreOp, AlState::SafeOp, AlState::Op] {
        request(e, s);
    }
    assert_eq!((e.al_state(), e.al_error()), (AlState::Op, false));
}

#[test]
fn identification_registers_read_as_an_esc_without_dc() {
    let e = esc();
    let (_, r) = read(&e, 0, 10);
    assert_eq!(r[4..8], [8, 8, 8, 0x0F]);
    // 0x0008: byte-oriented FMMUs (bit 0), no distributed clocks (bit 2 clear).
    assert_eq!(e.get16(reg::FEATURES) & 0x0004, 0);
    assert_eq!(e.get16(reg::FEATURES) & 0x0001, 1);
    assert_eq!(e.get16(reg::AL_STATUS), AlState::Init as u16);
}

#[test]
fn read_only_registers_count_but_keep_their_value() {
    let mut e = esc();
    assert!(
        write(&mut e, reg::TYPE, &[0x99]),
        "a register write is counted"
    );
    assert_eq!(read(&e, reg::TYPE, 1).1, [0x11]);
    assert!(write(&mut e, reg::AL_STATUS, &[0x08, 0]));
    assert_eq!(e.al_state(), AlState::Init);
    assert!(write(&mut e, reg::STATION_ADDRESS, &[0x01, 0x10]));
    assert!(e.addressed_by(0x1001) && !e.addressed_by(0x1002));
    // Beyond RAM there is nothing: neither read nor write is counted.
    assert!(!write(&mut e, 0x3000, &[1]));
    assert!(!read(&e, 0x3000, 4).0);
    // An access that only starts in the address space still counts.
    assert!(read(&e, 0x2FFE, 4).0);
}

#[test]
fn the_station_alias_comes_from_the_sii_and_addresses_only_when_enabled() {
    let mut image = sii::image(&Identity::of_drive(0));
    image[8..10].copy_from_slice(&0x0ABCu16.to_le_bytes());
    image[14] = sii::crc8(&image[0..14]);
    let mut e = Esc::new(image);
    assert_eq!(e.get16(reg::STATION_ALIAS), 0x0ABC);
    assert!(!e.addressed_by(0x0ABC));
    write(&mut e, reg::DL_CONTROL + 3, &[0x01]);
    assert!(e.addressed_by(0x0ABC));
}

#[test]
fn al_state_machine_refuses_invalid_transitions() {
    let mut e = esc();
    request(&mut e, AlState::Op);
    assert_eq!((e.al_state(), e.al_error()), (AlState::Init, true));
    assert_eq!(e.al_status_code(), al_code::INVALID_STATE_CHANGE);
    // Without an acknowledge the error stays for the same or a higher state.
    request(&mut e, AlState::PreOp);
    assert_eq!((e.al_state(), e.al_error()), (AlState::Init, true));
    // Acknowledged, the request is taken and the code cleared.
    write(&mut e, reg::AL_CONTROL, &[AlState::PreOp as u8 | 0x10, 0]);
    assert_eq!((e.al_state(), e.al_error()), (AlState::PreOp, false));
    assert_eq!(e.al_status_code(), 0);
    // PRE-OP → OP skips SAFE-OP: refused.
    request(&mut e, AlState::Op);
    assert_eq!((e.al_state(), e.al_error()), (AlState::PreOp, true));
    // A lower state needs no acknowledge.
    request(&mut e, AlState::Init);
    assert_eq!((e.al_state(), e.al_error()), (AlState::Init, false));
    // Bootstrap is not supported; an unknown state is named as such.
    request(&mut e, AlState::Boot);
    assert_eq!(e.al_status_code(), al_code::BOOT_NOT_SUPPORTED);
    write(&mut e, reg::AL_CONTROL, &[0x15, 0]);
    assert_eq!(
        (e.al_state(), e.al_status_code()),
        (AlState::Init, al_code::UNKNOWN_STATE)
    );
}

#[test]
fn safe_op_needs_the_sync_managers_of_the_sii() {
    let mut e = esc();
    request(&mut e, AlState::PreOp);
    request(&mut e, AlState::SafeOp);
    assert_eq!((e.al_state(), e.al_error()), (AlState::PreOp, true));
    assert_eq!(e.al_status_code(), al_code::INVALID_OUTPUT_CONFIG);
    // The outputs right, the inputs of the old 5-byte layout: refused for the inputs.
    write(&mut e, reg::SM0, &[0x00, 0x10, 9, 0, 0x64, 0, 1, 0]);
    write(&mut e, reg::SM0 + 8, &[0x00, 0x11, 5, 0, 0x20, 0, 1, 0]);
    write(&mut e, reg::AL_CONTROL, &[AlState::SafeOp as u8 | 0x10, 0]);
    assert_eq!(e.al_status_code(), al_code::INVALID_INPUT_CONFIG);
    // Start and length are locked while the SM is activated: disable, then rewrite.
    write(&mut e, reg::SM0 + 8 + 6, &[0]);
    write(&mut e, reg::SM0 + 8, &[0x00, 0x11, 19, 0, 0x20, 0, 1, 0]);
    write(&mut e, reg::AL_CONTROL, &[AlState::SafeOp as u8 | 0x10, 0]);
    assert_eq!((e.al_state(), e.al_error()), (AlState::SafeOp, false));
    request(&mut e, AlState::Op);
    assert_eq!((e.al_state(), e.al_error()), (AlState::Op, false));
}

#[test]
fn a_locked_sync_manager_keeps_its_configuration() {
    let mut e = esc();
    configure_sms(&mut e);
    write(&mut e, reg::SM0, &[0x00, 0x12, 1, 0, 0x64, 0, 1, 0]);
    assert_eq!(
        (e.sync_manager(0).start, e.sync_manager(0).len),
        (0x1000, 9)
    );
    // The status and PDI control bytes are not the master's.
    write(&mut e, reg::SM0 + 5, &[0xFF, 0xFF, 0xFF]);
    let sm = e.sync_manager(0);
    assert_eq!(e.get16(reg::SM0 + 4) >> 8, 0, "status untouched");
    assert!(sm.pdi_off, "outputs are served in OP only");
}

#[test]
fn a_slave_told_to_refuse_op_stays_in_safe_op_with_its_code() {
    let mut e = esc();
    e.refuse_op = Some(al_code::NO_VALID_OUTPUTS);
    configure_sms(&mut e);
    for s in [AlState::PreOp, AlState::SafeOp, AlState::Op] {
        request(&mut e, s);
    }
    assert_eq!((e.al_state(), e.al_error()), (AlState::SafeOp, true));
    assert_eq!(e.al_status_code(), al_code::NO_VALID_OUTPUTS);
}

#[test]
fn process_data_buffers_are_served_by_state_and_direction() {
    let mut e = esc();
    configure_sms(&mut e);
    request(&mut e, AlState::PreOp);
    assert!(!write(&mut e, 0x1000, &[1; 9]), "outputs refused in PRE-OP");
    assert!(!read(&e, 0x1100, 19).0, "inputs refused in PRE-OP");
    request(&mut e, AlState::SafeOp);
    assert!(
        !write(&mut e, 0x1000, &[1; 9]),
        "outputs refused in SAFE-OP"
    );
    assert!(read(&e, 0x1100, 19).0, "inputs served in SAFE-OP");
    request(&mut e, AlState::Op);
    assert!(write(&mut e, 0x1000, &[1; 9]));
    assert!(e.take_outputs() && !e.take_outputs(), "taken once");
    // Wrong directions and the hidden buffers of the 3-buffer mode are not accessible.
    assert!(!read(&e, 0x1000, 9).0);
    assert!(!write(&mut e, 0x1100, &[0; 19]));
    assert!(!write(&mut e, 0x1009, &[0; 18]));
    // A write that misses the buffer's last byte exchanges nothing.
    assert!(write(&mut e, 0x1000, &[2; 8]));
    assert!(!e.take_outputs());
    // Free RAM is plain memory.
    assert!(write(&mut e, 0x1800, &[7]) && read(&e, 0x1800, 1).1 == [7]);
}

#[test]
fn sii_reads_four_bytes_at_a_word_address() {
    let mut e = esc();
    // Read request for word 0x08 (vendor id), 2-byte address, as a master writes it.
    write(
        &mut e,
        reg::SII_CONTROL,
        &[0x00, 0x01, 0x08, 0x00, 0x00, 0x00],
    );
    let ctl = e.get16(reg::SII_CONTROL);
    assert_eq!(ctl & 0xFF00, 0, "read and busy clear, no error");
    assert_eq!(
        ctl & 0x00C0,
        0x0080,
        "4-byte reads, 2 address bytes (read-only bits kept)"
    );
    assert_eq!(read(&e, reg::SII_DATA, 4).1, sii::VENDOR_ID.to_le_bytes());
    // Word 0x0E: the serial number.
    write(
        &mut e,
        reg::SII_CONTROL,
        &[0x00, 0x01, 0x0E, 0x00, 0x00, 0x00],
    );
    assert_eq!(read(&e, reg::SII_DATA, 4).1, 1u32.to_le_bytes());
}

#[test]
fn sii_writes_need_the_write_enable_and_two_commands_are_an_error() {
    let mut e = esc();
    write(&mut e, reg::SII_DATA, &[0x34, 0x12]);
    write(&mut e, reg::SII_CONTROL, &[0x00, 0x02, 0x3F, 0x00]);
    assert_ne!(
        e.get16(reg::SII_CONTROL) & (1 << 14),
        0,
        "write enable error"
    );
    write(&mut e, reg::SII_CONTROL, &[0x01, 0x02, 0x3F, 0x00]);
    assert_eq!(e.get16(reg::SII_CONTROL) & 0xFF00, 0);
    write(&mut e, reg::SII_CONTROL, &[0x00, 0x01, 0x3F, 0x00]);
    assert_eq!(read(&e, reg::SII_DATA, 2).1, [0x34, 0x12]);
    write(&mut e, reg::SII_CONTROL, &[0x00, 0x03, 0x00, 0x00]);
    assert_ne!(e.get16(reg::SII_CONTROL) & (1 << 13), 0, "command error");
}

#[test]
fn watchdog_expires_without_process_data_and_leaves_op() {
    let mut e = esc();
    to_op(&mut e);
    e.write(0x1000, &[0; 9], 1_000);
    assert!(!e.check_watchdog(100_000)); // 99 ms later: still fine
    assert!(e.check_watchdog(101_001)); // > 100 ms: expired
    assert_eq!(
        (e.al_state(), e.al_status_code()),
        (AlState::SafeOp, al_code::SM_WATCHDOG)
    );
    assert_eq!(e.get16(reg::WATCHDOG_STATUS) & 1, 0);
    assert!(e.take_left_op());
    assert!(!e.check_watchdog(1_000_000), "expires once");
}

#[test]
fn watchdog_counts_from_entering_op_and_a_master_can_turn_it_off() {
    let mut e = esc();
    to_op(&mut e);
    assert!(e.check_watchdog(100_001), "no outputs at all since OP");
    let mut e = esc();
    // 0x0420 = 0: off. A shorter time counts in units of (divider + 2) × 40 ns.
    write(&mut e, reg::WATCHDOG_PD, &[0, 0]);
    to_op(&mut e);
    assert!(!e.check_watchdog(10_000_000));
    write(&mut e, reg::WATCHDOG_PD, &[10, 0]); // 1 ms
    e.write(0x1000, &[0; 9], 5_000);
    assert!(!e.check_watchdog(6_000));
    assert!(e.check_watchdog(6_001));
}

#[test]
fn a_configuration_area_with_a_bad_crc_is_reported_and_not_loaded() {
    let mut image = sii::image(&Identity::of_drive(0));
    image[8] = 0x42; // alias changed, CRC not
    let e = Esc::new(image);
    assert_ne!(e.get16(reg::SII_CONTROL) & (1 << 11), 0, "checksum error");
    assert_eq!(e.get16(reg::STATION_ALIAS), 0);
}
