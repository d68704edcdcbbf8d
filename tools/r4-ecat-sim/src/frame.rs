//! EtherCAT frames on Ethernet (ETG.1000.4 §5): the Ethernet header with ethertype 0x88A4, the
//! 2-byte EtherCAT header (length, type 1 = DL PDUs), then datagrams, each a 10-byte header
//! (command, index, address, length with the "more follows" bit, IRQ), its data and a 2-byte
//! working counter.

use std::ops::Range;

pub const ETHERTYPE: u16 = 0x88A4;
pub const ETH_HEADER: usize = 14;
pub const ECAT_HEADER: usize = 2;
pub const DATAGRAM_HEADER: usize = 10;
/// The shortest Ethernet frame without its FCS; shorter ones are padded.
pub const MIN_FRAME: usize = 60;

/// Datagram command codes (ETG.1000.4 Table 19).
pub mod cmd {
    pub const NOP: u8 = 0;
    pub const APRD: u8 = 1;
    pub const APWR: u8 = 2;
    pub const APRW: u8 = 3;
    pub const FPRD: u8 = 4;
    pub const FPWR: u8 = 5;
    pub const FPRW: u8 = 6;
    pub const BRD: u8 = 7;
    pub const BWR: u8 = 8;
    pub const BRW: u8 = 9;
    pub const LRD: u8 = 10;
    pub const LWR: u8 = 11;
    pub const LRW: u8 = 12;
    pub const ARMW: u8 = 13;
    pub const FRMW: u8 = 14;
}

/// Where one datagram lies in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Datagram {
    pub cmd: u8,
    pub index: u8,
    /// Offset of its header in the frame.
    pub at: usize,
    /// Data length, bytes.
    pub len: usize,
}

impl Datagram {
    pub fn data(&self) -> Range<usize> {
        self.at + DATAGRAM_HEADER..self.at + DATAGRAM_HEADER + self.len
    }

    /// Offset of the working counter.
    pub fn wkc_at(&self) -> usize {
        self.data().end
    }

    /// The address field: position/station address (ADP) and register offset (ADO), or one
    /// 32-bit logical address.
    pub fn adp(&self, f: &[u8]) -> u16 {
        u16::from_le_bytes([f[self.at + 2], f[self.at + 3]])
    }

    pub fn set_adp(&self, f: &mut [u8], v: u16) {
        f[self.at + 2..self.at + 4].copy_from_slice(&v.to_le_bytes());
    }

    pub fn ado(&self, f: &[u8]) -> u16 {
        u16::from_le_bytes([f[self.at + 4], f[self.at + 5]])
    }

    pub fn logical(&self, f: &[u8]) -> u32 {
        u32::from_le_bytes([
            f[self.at + 2],
            f[self.at + 3],
            f[self.at + 4],
            f[self.at + 5],
        ])
    }

    pub fn wkc(&self, f: &[u8]) -> u16 {
        u16::from_le_bytes([f[self.wkc_at()], f[self.wkc_at() + 1]])
    }

    pub fn set_wkc(&self, f: &mut [u8], v: u16) {
        let a = self.wkc_at();
        f[a..a + 2].copy_from_slice(&v.to_le_bytes());
    }
}

/// Why a frame is not processed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// Not an EtherCAT frame of DL PDUs (other ethertype, or another EtherCAT frame type).
    NotEthercat,
    /// The EtherCAT header or a datagram runs past the frame.
    Malformed,
}

/// The datagrams of an EtherCAT frame, in order.
pub fn datagrams(f: &[u8]) -> Result<Vec<Datagram>, FrameError> {
    if f.len() < ETH_HEADER + ECAT_HEADER || u16::from_be_bytes([f[12], f[13]]) != ETHERTYPE {
        return Err(FrameError::NotEthercat);
    }
    let header = u16::from_le_bytes([f[ETH_HEADER], f[ETH_HEADER + 1]]);
    if header >> 12 != 1 {
        return Err(FrameError::NotEthercat);
    }
    let start = ETH_HEADER + ECAT_HEADER;
    let end = start + (header & 0x07FF) as usize;
    if end > f.len() {
        return Err(FrameError::Malformed);
    }
    let mut out = Vec::new();
    let mut at = start;
    loop {
        if at + DATAGRAM_HEADER + 2 > end {
            return Err(FrameError::Malformed);
        }
        let flags = u16::from_le_bytes([f[at + 6], f[at + 7]]);
        let d = Datagram {
            cmd: f[at],
            index: f[at + 1],
            at,
            len: (flags & 0x07FF) as usize,
        };
        if d.wkc_at() + 2 > end {
            return Err(FrameError::Malformed);
        }
        out.push(d);
        at = d.wkc_at() + 2;
        if flags & 0x8000 == 0 {
            return Ok(out);
        }
    }
}

/// One datagram to put in a frame built by [`build`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Pdu {
    pub cmd: u8,
    pub index: u8,
    /// ADP in the low 16 bits and ADO in the high ones, or the logical address.
    pub address: u32,
    pub data: Vec<u8>,
    pub wkc: u16,
}

impl Pdu {
    /// A datagram for node addressing: position/station address and register.
    pub fn node(cmd: u8, adp: u16, ado: u16, data: Vec<u8>) -> Pdu {
        Pdu {
            cmd,
            index: 0,
            address: adp as u32 | (ado as u32) << 16,
            data,
            wkc: 0,
        }
    }

    pub fn logical(cmd: u8, address: u32, data: Vec<u8>) -> Pdu {
        Pdu {
            cmd,
            index: 0,
            address,
            data,
            wkc: 0,
        }
    }
}

/// An EtherCAT frame from `src` to the broadcast address with these datagrams (padded to the
/// Ethernet minimum), as a master sends it.
pub fn build(src: [u8; 6], pdus: &[Pdu]) -> Vec<u8> {
    let mut f = vec![0xFF; 6];
    f.extend_from_slice(&src);
    f.extend_from_slice(&ETHERTYPE.to_be_bytes());
    let len: usize = pdus
        .iter()
        .map(|p| DATAGRAM_HEADER + p.data.len() + 2)
        .sum();
    f.extend_from_slice(&(len as u16 | 0x1000).to_le_bytes());
    for (i, p) in pdus.iter().enumerate() {
        let more = if i + 1 < pdus.len() { 0x8000 } else { 0 };
        f.push(p.cmd);
        f.push(p.index);
        f.extend_from_slice(&p.address.to_le_bytes());
        f.extend_from_slice(&(p.data.len() as u16 | more).to_le_bytes());
        f.extend_from_slice(&0u16.to_le_bytes());
        f.extend_from_slice(&p.data);
        f.extend_from_slice(&p.wkc.to_le_bytes());
    }
    if f.len() < MIN_FRAME {
        f.resize(MIN_FRAME, 0);
    }
    f
}

/// The datagrams of a frame read back as [`Pdu`]s (for tests and tools).
pub fn parse(f: &[u8]) -> Result<Vec<Pdu>, FrameError> {
    Ok(datagrams(f)?
        .into_iter()
        .map(|d| Pdu {
            cmd: d.cmd,
            index: d.index,
            address: d.logical(f),
            data: f[d.data()].to_vec(),
            wkc: d.wkc(f),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_built_frame_parses_back() {
        let pdus = vec![
            Pdu::node(cmd::FPRD, 0x1001, 0x0130, vec![0, 0]),
            Pdu::logical(cmd::LRW, 0x10, vec![1, 2, 3, 4, 5]),
        ];
        let f = build([0x10; 6], &pdus);
        assert_eq!(f.len(), MIN_FRAME);
        assert_eq!(parse(&f).unwrap(), pdus);
        let d = datagrams(&f).unwrap();
        assert_eq!((d[0].adp(&f), d[0].ado(&f)), (0x1001, 0x0130));
    }

    #[test]
    fn truncated_and_foreign_frames_are_refused() {
        let mut f = build([0x10; 6], &[Pdu::node(cmd::BRD, 0, 0, vec![0; 30])]);
        f.truncate(40);
        assert_eq!(datagrams(&f), Err(FrameError::Malformed));
        let mut ip = build([0x10; 6], &[]);
        ip[12..14].copy_from_slice(&0x0800u16.to_be_bytes());
        assert_eq!(datagrams(&ip), Err(FrameError::NotEthercat));
        // A length field longer than the datagrams it announces.
        let mut f = build([0x10; 6], &[Pdu::node(cmd::BRD, 0, 0, vec![0; 2])]);
        f[ETH_HEADER + ECAT_HEADER + 6] = 40;
        assert_eq!(datagrams(&f), Err(FrameError::Malformed));
    }
}
