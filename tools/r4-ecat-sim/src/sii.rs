//! The SII EEPROM image of an emulated drive, laid out as ETG.1000.6 §5.4 and ETG.2010 define
//! it: the fixed words 0x00-0x3F (configuration area with its CRC, identity, mailbox offsets,
//! size and version), then categories from word 0x40 (strings, general, FMMU, sync managers,
//! TxPDO, RxPDO, end). The drive has no mailbox: its process-data mapping is the fixed one of
//! the PDO categories, so a master configures it from the SII alone.

use r4_cia402::{PdoEntry, RxPdo, TxPdo, obj};

/// Identity of an emulated drive (SII words 0x08-0x0F, same as CoE 0x1018).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Identity {
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
}

/// Vendor id of the emulated drives: outside the range ETG has assigned so far (a placeholder
/// that names no real vendor).
pub const VENDOR_ID: u32 = 0x0000_5234;
/// Product code: a CiA 402 drive.
pub const PRODUCT_CODE: u32 = 0x0000_0402;
pub const REVISION: u32 = 1;

impl Identity {
    /// The drive at bus position `position`: its serial number is the position + 1.
    pub fn of_drive(position: usize) -> Identity {
        Identity {
            vendor_id: VENDOR_ID,
            product_code: PRODUCT_CODE,
            revision: REVISION,
            serial: position as u32 + 1,
        }
    }
}

/// Physical address and length of the process-data sync managers.
pub const SM_OUTPUTS_ADDR: u16 = 0x1000;
pub const SM_INPUTS_ADDR: u16 = 0x1100;
/// Sync manager control bytes (ESC register 0x0804): 3-buffered, ECAT writes, AL event,
/// watchdog trigger (outputs); 3-buffered, ECAT reads, AL event (inputs).
pub const SM_OUTPUTS_CONTROL: u8 = 0x64;
pub const SM_INPUTS_CONTROL: u8 = 0x20;

/// The device name (general category, order index) a master reports.
pub const ORDER_NAME: &str = "R4-EMU-CST";
pub const DEVICE_NAME: &str = "r4 emulated CiA 402 drive (CST)";

pub const CAT_STRINGS: u16 = 10;
pub const CAT_GENERAL: u16 = 30;
pub const CAT_FMMU: u16 = 40;
pub const CAT_SYNCM: u16 = 41;
pub const CAT_TXPDO: u16 = 50;
pub const CAT_RXPDO: u16 = 51;
pub const CAT_END: u16 = 0xFFFF;
/// The first category's word address.
pub const FIRST_CATEGORY_WORD: usize = 0x40;

/// CRC-8 of the configuration area (words 0-6): polynomial x⁸+x²+x+1, initial 0xFF.
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for &b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn push_category(out: &mut Vec<u8>, kind: u16, mut data: Vec<u8>) {
    if data.len() % 2 == 1 {
        data.push(0);
    }
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&((data.len() / 2) as u16).to_le_bytes());
    out.extend_from_slice(&data);
}

/// CoE data type of a mapped object (ETG.1000.6 Table 64): UNSIGNED16 0x06, UNSIGNED32 0x07,
/// INTEGER8 0x02, INTEGER16 0x03, INTEGER32 0x04.
fn data_type(e: &PdoEntry) -> u8 {
    match (e.index, e.bits) {
        (obj::CONTROLWORD | obj::STATUSWORD | obj::ERROR_CODE, _) => 0x06,
        (obj::DIGITAL_OUTPUTS | obj::DIGITAL_INPUTS, _) => 0x07,
        (_, 8) => 0x02,
        (_, 16) => 0x03,
        _ => 0x04,
    }
}

/// A TxPDO/RxPDO category body (ETG.2010 Table 13/14): the PDO header, then 8 bytes per entry.
fn pdo_category(pdo_index: u16, sm: u8, name_idx: u8, entries: &[PdoEntry]) -> Vec<u8> {
    let mut d = Vec::new();
    d.extend_from_slice(&pdo_index.to_le_bytes());
    d.push(entries.len() as u8);
    d.push(sm); // sync manager
    d.push(0); // DC sync
    d.push(name_idx);
    d.extend_from_slice(&0u16.to_le_bytes()); // flags
    for e in entries {
        d.extend_from_slice(&e.index.to_le_bytes());
        d.push(e.sub_index);
        d.push(0); // name index
        d.push(data_type(e));
        d.push(e.bits);
        d.extend_from_slice(&0u16.to_le_bytes()); // flags
    }
    d
}

/// The general category (ETG.2010 Table 9, 32 bytes): group 3, image 0, order 2, name 1,
/// reserved, CoE 0, FoE 0, EoE 0, SoE channels 0, DS402 channels 1, sysman class 0, flags 0,
/// E-bus current 0, group (compatibility) 3, reserved, physical ports (0 and 1 MII), physical
/// memory address 0, reserved.
fn general() -> Vec<u8> {
    let mut g = vec![3, 0, 2, 1, 0, 0, 0, 0, 0, 1, 0, 0];
    g.extend_from_slice(&0i16.to_le_bytes());
    g.extend_from_slice(&[3, 0]);
    g.extend_from_slice(&0x0011u16.to_le_bytes());
    g.extend_from_slice(&0u16.to_le_bytes());
    g.resize(32, 0);
    g
}

/// The whole EEPROM image, byte-addressed (word n at bytes 2n, 2n+1), 2 KiB.
pub fn image(id: &Identity) -> Vec<u8> {
    let mut e = vec![0u8; 2 * FIRST_CATEGORY_WORD];
    // Configuration area: PDI control 0 (the drive's application is emulated), alias 0.
    e[14] = crc8(&e[0..14]);
    let put32 = |e: &mut Vec<u8>, word: usize, v: u32| {
        e[word * 2..word * 2 + 4].copy_from_slice(&v.to_le_bytes())
    };
    put32(&mut e, 0x08, id.vendor_id);
    put32(&mut e, 0x0A, id.product_code);
    put32(&mut e, 0x0C, id.revision);
    put32(&mut e, 0x0E, id.serial);
    // Words 0x14-0x1C: no bootstrap or standard mailbox, no mailbox protocols.
    // Word 0x3E: EEPROM size in KiBit − 1 (2 KiB device); word 0x3F: version 1.
    e[0x7C..0x7E].copy_from_slice(&15u16.to_le_bytes());
    e[0x7E..0x80].copy_from_slice(&1u16.to_le_bytes());

    // Strings: 1 device name, 2 order number, 3 group, 4 RxPDO name, 5 TxPDO name.
    let strings = [
        DEVICE_NAME,
        ORDER_NAME,
        "Drives",
        "Outputs (CST)",
        "Inputs (CST)",
    ];
    let mut s = vec![strings.len() as u8];
    for st in strings {
        s.push(st.len() as u8);
        s.extend_from_slice(st.as_bytes());
    }
    push_category(&mut e, CAT_STRINGS, s);
    push_category(&mut e, CAT_GENERAL, general());
    // FMMU usage: FMMU0 outputs, FMMU1 inputs.
    push_category(&mut e, CAT_FMMU, vec![0x01, 0x02]);
    // Sync managers: start, length, control, status (reserved), enable, type (3 outputs,
    // 4 inputs).
    let mut sm = Vec::new();
    for (addr, len, control, kind) in [
        (SM_OUTPUTS_ADDR, RxPdo::LEN as u16, SM_OUTPUTS_CONTROL, 3u8),
        (SM_INPUTS_ADDR, TxPdo::LEN as u16, SM_INPUTS_CONTROL, 4u8),
    ] {
        sm.extend_from_slice(&addr.to_le_bytes());
        sm.extend_from_slice(&len.to_le_bytes());
        sm.extend_from_slice(&[control, 0, 0x01, kind]);
    }
    push_category(&mut e, CAT_SYNCM, sm);
    let tx = pdo_category(obj::TXPDO, 1, 5, &TxPdo::ENTRIES);
    push_category(&mut e, CAT_TXPDO, tx);
    let rx = pdo_category(obj::RXPDO, 0, 4, &RxPdo::ENTRIES);
    push_category(&mut e, CAT_RXPDO, rx);
    e.extend_from_slice(&CAT_END.to_le_bytes());
    e.extend_from_slice(&0u16.to_le_bytes());
    e.resize(2048, 0xFF);
    e
}

/// One category found in an image: its type and its body.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Category<'a> {
    pub kind: u16,
    pub data: &'a [u8],
}

/// Walks the categories from word 0x40 as a master does, up to the end marker (or the end of
/// the image).
pub fn categories(e: &[u8]) -> Vec<Category<'_>> {
    let mut w = FIRST_CATEGORY_WORD;
    let mut out = Vec::new();
    while w * 2 + 4 <= e.len() {
        let kind = u16::from_le_bytes([e[w * 2], e[w * 2 + 1]]);
        let len = u16::from_le_bytes([e[w * 2 + 2], e[w * 2 + 3]]) as usize;
        if kind == CAT_END {
            break;
        }
        let body = (w + 2) * 2..((w + 2 + len) * 2).min(e.len());
        out.push(Category {
            kind,
            data: &e[body],
        });
        w += 2 + len;
    }
    out
}

/// A PDO category decoded: (PDO index, sync manager, entries).
pub fn parse_pdo(data: &[u8]) -> Option<(u16, u8, Vec<PdoEntry>)> {
    let index = u16::from_le_bytes([*data.first()?, *data.get(1)?]);
    let (n, sm) = (*data.get(2)? as usize, *data.get(3)?);
    let mut entries = Vec::with_capacity(n);
    for i in 0..n {
        let e = data.get(8 + 8 * i..16 + 8 * i)?;
        entries.push(PdoEntry {
            index: u16::from_le_bytes([e[0], e[1]]),
            sub_index: e[2],
            bits: e[5],
        });
    }
    Some((index, sm, entries))
}

/// The strings category decoded (index 1 first).
pub fn parse_strings(data: &[u8]) -> Vec<String> {
    let mut out = Vec::new();
    let n = data.first().copied().unwrap_or(0) as usize;
    let mut p = 1;
    for _ in 0..n {
        let Some(&len) = data.get(p) else { break };
        let Some(s) = data.get(p + 1..p + 1 + len as usize) else {
            break;
        };
        out.push(String::from_utf8_lossy(s).into_owned());
        p += 1 + len as usize;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id() -> Identity {
        Identity::of_drive(6)
    }

    #[test]
    fn crc8_matches_a_real_drives_configuration_area() {
        // Words 0-6 of a Kollmorgen AKD's SII with station alias 0xABCD; its CRC word is 0x0004
        // (the vector ethercrab's own EEPROM test checks against a dump of that drive).
        let area = [0x09, 0x00, 0x00, 0x08, 0, 0, 0, 0, 0xcd, 0xab, 0, 0, 0, 0];
        assert_eq!(crc8(&area), 0x04);
        assert_eq!(crc8(b"123456789"), 0xFB);
    }

    #[test]
    fn image_has_identity_crc_and_every_category() {
        let e = image(&id());
        assert_eq!(e[14], crc8(&e[0..14]));
        let word32 = |w: usize| u32::from_le_bytes(e[w * 2..w * 2 + 4].try_into().unwrap());
        assert_eq!(
            (word32(0x08), word32(0x0A), word32(0x0C), word32(0x0E)),
            (VENDOR_ID, PRODUCT_CODE, REVISION, 7)
        );
        // No mailbox: the standard mailbox words and the protocols are zero.
        assert!(e[0x30..0x3A].iter().all(|&b| b == 0));
        let kinds: Vec<u16> = categories(&e).iter().map(|c| c.kind).collect();
        assert_eq!(
            kinds,
            [
                CAT_STRINGS,
                CAT_GENERAL,
                CAT_FMMU,
                CAT_SYNCM,
                CAT_TXPDO,
                CAT_RXPDO
            ]
        );
        assert_eq!(e.len(), (15 + 1) * 128, "size word = KiBit − 1");
    }

    /// The round trip: what the categories say decodes back to the shared PDO layout, the
    /// names a master shows and sync managers that hold exactly the PDOs.
    #[test]
    fn categories_decode_back_to_the_pdo_layout_names_and_sync_managers() {
        let e = image(&id());
        let cats = categories(&e);
        let body = |k: u16| cats.iter().find(|c| c.kind == k).unwrap().data;
        let (tx_index, tx_sm, tx) = parse_pdo(body(CAT_TXPDO)).unwrap();
        let (rx_index, rx_sm, rx) = parse_pdo(body(CAT_RXPDO)).unwrap();
        assert_eq!(
            (tx_index, tx_sm, tx.as_slice()),
            (obj::TXPDO, 1, &TxPdo::ENTRIES[..])
        );
        assert_eq!(
            (rx_index, rx_sm, rx.as_slice()),
            (obj::RXPDO, 0, &RxPdo::ENTRIES[..])
        );
        let bits = |v: &[PdoEntry]| v.iter().map(|e| e.bits as usize).sum::<usize>();
        assert_eq!((bits(&tx), bits(&rx)), (8 * TxPdo::LEN, 8 * RxPdo::LEN));

        let strings = parse_strings(body(CAT_STRINGS));
        let general = body(CAT_GENERAL);
        assert_eq!(general.len(), 32);
        // The order index names the device for a master (ethercrab's `name()`), the name index
        // describes it.
        assert_eq!(strings[general[2] as usize - 1], ORDER_NAME);
        assert_eq!(strings[general[3] as usize - 1], DEVICE_NAME);

        let sm = body(CAT_SYNCM);
        assert_eq!(sm.len(), 16);
        let field = |i: usize, o: usize| u16::from_le_bytes([sm[8 * i + o], sm[8 * i + o + 1]]);
        assert_eq!(
            (field(0, 0), field(0, 2)),
            (SM_OUTPUTS_ADDR, RxPdo::LEN as u16)
        );
        assert_eq!(
            (field(1, 0), field(1, 2)),
            (SM_INPUTS_ADDR, TxPdo::LEN as u16)
        );
        assert_eq!((sm[7], sm[15]), (3, 4), "types: outputs, inputs");
        assert_eq!(body(CAT_FMMU), [0x01, 0x02]);
    }

    #[test]
    fn a_category_walk_stops_at_the_end_of_a_blank_image() {
        assert!(categories(&[0xFF; 0x90]).is_empty());
        assert!(categories(&[]).is_empty());
    }
}
