//! One emulated EtherCAT slave controller (ESC): its address space (registers 0x0000-0x0FFF and
//! 8 KiB of process RAM from 0x1000), which bytes the EtherCAT side may read or write, the side
//! effects of the registers a master uses (AL control → AL status with the refusal of invalid
//! transitions, the SII EEPROM interface, sync managers, FMMUs) and the sync-manager watchdog.
//! Register addresses and bit layouts follow ETG.1000.4 §6 and Beckhoff's ESC datasheet,
//! section II (register description); the AL state machine follows ETG.1000.6 §6.4.
//!
//! The emulated ESC has no distributed clocks (register 0x0008 bit 2 clear), byte-oriented
//! FMMUs and no mailbox. Its "PDI side" (the drive's firmware) is the code that calls
//! [`Esc::pdi_read`] and [`Esc::pdi_write`]; it activates the process-data sync managers by
//! state as a slave stack does: inputs from SAFE-OP, outputs in OP only.

use crate::sii;

/// ESC registers the emulator gives meaning to.
pub mod reg {
    pub const TYPE: u16 = 0x0000;
    pub const REVISION: u16 = 0x0001;
    pub const FMMU_COUNT: u16 = 0x0004;
    pub const SM_COUNT: u16 = 0x0005;
    pub const RAM_SIZE: u16 = 0x0006;
    pub const PORT_DESCRIPTOR: u16 = 0x0007;
    pub const FEATURES: u16 = 0x0008;
    pub const STATION_ADDRESS: u16 = 0x0010;
    pub const STATION_ALIAS: u16 = 0x0012;
    pub const DL_CONTROL: u16 = 0x0100;
    pub const DL_STATUS: u16 = 0x0110;
    pub const AL_CONTROL: u16 = 0x0120;
    pub const AL_STATUS: u16 = 0x0130;
    pub const AL_STATUS_CODE: u16 = 0x0134;
    pub const WATCHDOG_DIVIDER: u16 = 0x0400;
    pub const WATCHDOG_PDI: u16 = 0x0410;
    pub const WATCHDOG_PD: u16 = 0x0420;
    pub const WATCHDOG_STATUS: u16 = 0x0440;
    pub const SII_CONFIG: u16 = 0x0500;
    pub const SII_CONTROL: u16 = 0x0502;
    pub const SII_ADDRESS: u16 = 0x0504;
    pub const SII_DATA: u16 = 0x0508;
    pub const FMMU0: u16 = 0x0600;
    pub const SM0: u16 = 0x0800;
}

/// AL states (AL control / AL status bits 0-3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum AlState {
    Init = 1,
    PreOp = 2,
    Boot = 3,
    SafeOp = 4,
    Op = 8,
}

impl AlState {
    pub fn from_bits(v: u8) -> Option<AlState> {
        match v {
            1 => Some(AlState::Init),
            2 => Some(AlState::PreOp),
            3 => Some(AlState::Boot),
            4 => Some(AlState::SafeOp),
            8 => Some(AlState::Op),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            AlState::Init => "INIT",
            AlState::PreOp => "PRE-OP",
            AlState::Boot => "BOOT",
            AlState::SafeOp => "SAFE-OP",
            AlState::Op => "OP",
        }
    }
}

/// AL status codes (ETG.1000.6 Table 11) the emulator raises.
pub mod al_code {
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    pub const UNKNOWN_STATE: u16 = 0x0012;
    pub const BOOT_NOT_SUPPORTED: u16 = 0x0013;
    pub const NO_VALID_OUTPUTS: u16 = 0x0019;
    pub const SM_WATCHDOG: u16 = 0x001B;
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
}

/// A sync manager as configured in registers 0x0800 + 8n.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncManager {
    pub start: u16,
    pub len: u16,
    pub control: u8,
    /// Activated by the master (0x0806 bit 0).
    pub enabled: bool,
    /// Deactivated by the PDI (0x0807 bit 0): the slave application does not serve it now.
    pub pdi_off: bool,
}

impl SyncManager {
    /// Buffered (3-buffer) mode: control bits 0-1 = 00.
    pub fn buffered(&self) -> bool {
        self.control & 0x03 == 0
    }

    /// The EtherCAT side writes it (control bits 2-3 = 01): the master's outputs.
    pub fn ecat_writes(&self) -> bool {
        (self.control >> 2) & 0x03 == 1
    }

    /// The address range the sync manager occupies: three buffers in buffered mode, of which
    /// only the first is visible from EtherCAT.
    fn occupied(&self) -> (u32, u32) {
        let n = if self.buffered() { 3 } else { 1 };
        (self.start as u32, self.start as u32 + n * self.len as u32)
    }
}

/// An FMMU as configured in registers 0x0600 + 16n.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fmmu {
    pub logical_start: u32,
    pub len: u16,
    pub physical_start: u16,
    pub read: bool,
    pub write: bool,
    pub enabled: bool,
}

pub const FMMUS: usize = 8;
pub const SMS: usize = 8;
/// The first process RAM byte; registers lie below.
pub const RAM_START: usize = 0x1000;
/// Process RAM, bytes (register 0x0006 in KiB).
pub const RAM_BYTES: usize = 0x2000;
const SPACE: usize = RAM_START + RAM_BYTES;

/// Bits of register 0x0008 (ETG.1000.4 Table 31): FMMUs are byte-oriented; no DC.
pub const FEATURES: u16 = 0x0001;

pub struct Esc {
    mem: Vec<u8>,
    eeprom: Vec<u8>,
    /// Refuse SAFE-OP → OP with this AL status code (fault injection "never-op").
    pub refuse_op: Option<u16>,
    /// Start of the running watchdog interval (last trigger, or entering OP), µs.
    wd_since_us: u64,
    /// The output buffer was written completely since the application last took it.
    outputs_written: bool,
    /// The ESC left OP since this flag was last taken.
    left_op: bool,
}

impl Esc {
    pub fn new(eeprom: Vec<u8>) -> Esc {
        let mut e = Esc {
            mem: vec![0u8; SPACE],
            eeprom,
            refuse_op: None,
            wd_since_us: 0,
            outputs_written: false,
            left_op: false,
        };
        // An ET1100-like ESC: type 0x11, revision 0; 8 FMMUs, 8 SMs, 8 KiB RAM; ports 0 and 1
        // MII, 2 and 3 not implemented.
        e.mem[reg::TYPE as usize] = 0x11;
        e.mem[reg::REVISION as usize] = 0x00;
        e.mem[reg::FMMU_COUNT as usize] = FMMUS as u8;
        e.mem[reg::SM_COUNT as usize] = SMS as u8;
        e.mem[reg::RAM_SIZE as usize] = (RAM_BYTES / 1024) as u8;
        e.mem[reg::PORT_DESCRIPTOR as usize] = 0x0F;
        e.put16(reg::FEATURES, FEATURES);
        e.put16(reg::WATCHDOG_DIVIDER, 0x09C2); // 100 µs units at 25 MHz
        e.put16(reg::WATCHDOG_PDI, 1000);
        e.put16(reg::WATCHDOG_PD, 1000); // 100 ms
        e.put16(reg::WATCHDOG_STATUS, 0x0001);
        e.put16(reg::AL_STATUS, AlState::Init as u16);
        // SII: 4-byte reads, 2 address bytes; the configuration area is loaded at power-on.
        e.put16(reg::SII_CONTROL, 0x0080);
        e.mem[reg::SII_CONTROL as usize + 1] |= e.sii_reload();
        e.set_links(false);
        e
    }

    pub fn get16(&self, a: u16) -> u16 {
        u16::from_le_bytes([self.mem[a as usize], self.mem[a as usize + 1]])
    }

    fn put16(&mut self, a: u16, v: u16) {
        self.mem[a as usize..a as usize + 2].copy_from_slice(&v.to_le_bytes());
    }

    fn get32(&self, a: u16) -> u32 {
        let a = a as usize;
        u32::from_le_bytes([
            self.mem[a],
            self.mem[a + 1],
            self.mem[a + 2],
            self.mem[a + 3],
        ])
    }

    /// Is this ESC addressed by a configured-address datagram for `adp` (the station address,
    /// or the alias when DL control bit 24 enables it)?
    pub fn addressed_by(&self, adp: u16) -> bool {
        let alias_on = self.mem[reg::DL_CONTROL as usize + 3] & 0x01 != 0;
        adp == self.get16(reg::STATION_ADDRESS)
            || (alias_on && adp == self.get16(reg::STATION_ALIAS))
    }

    pub fn al_state(&self) -> AlState {
        AlState::from_bits(self.mem[reg::AL_STATUS as usize] & 0x0F).unwrap_or(AlState::Init)
    }

    pub fn al_error(&self) -> bool {
        self.mem[reg::AL_STATUS as usize] & 0x10 != 0
    }

    pub fn al_status_code(&self) -> u16 {
        self.get16(reg::AL_STATUS_CODE)
    }

    /// Sets DL status: link and communication on port 0; on port 1 when a slave follows,
    /// otherwise port 1's loop is closed (ETG.1000.4 Table 32).
    pub fn set_links(&mut self, downstream: bool) {
        let mut v = 0x0001 | 0x0002; // PDI operational, PDI watchdog ok
        v |= 1 << 4; // link port 0
        v |= 1 << 9; // communication on port 0
        if downstream {
            v |= (1 << 5) | (1 << 11);
        } else {
            v |= 1 << 10; // loop port 1 closed
        }
        self.put16(reg::DL_STATUS, v);
    }

    pub fn sync_manager(&self, n: usize) -> SyncManager {
        let a = reg::SM0 + 8 * n as u16;
        SyncManager {
            start: self.get16(a),
            len: self.get16(a + 2),
            control: self.mem[a as usize + 4],
            enabled: self.mem[a as usize + 6] & 1 != 0,
            pdi_off: self.mem[a as usize + 7] & 1 != 0,
        }
    }

    pub fn fmmu(&self, n: usize) -> Fmmu {
        let a = reg::FMMU0 + 16 * n as u16;
        let m = &self.mem[a as usize..a as usize + 16];
        Fmmu {
            logical_start: self.get32(a),
            len: self.get16(a + 4),
            physical_start: self.get16(a + 8),
            read: m[11] & 1 != 0,
            write: m[11] & 2 != 0,
            enabled: m[12] & 1 != 0,
        }
    }

    /// The enabled FMMUs.
    pub fn fmmus(&self) -> impl Iterator<Item = Fmmu> + '_ {
        (0..FMMUS)
            .map(|n| self.fmmu(n))
            .filter(|f| f.enabled && f.len > 0)
    }

    /// Whether a sync manager keeps the EtherCAT side from this process RAM byte.
    fn sm_denies(&self, a: usize, write: bool) -> bool {
        for n in 0..SMS {
            let sm = self.sync_manager(n);
            let (lo, hi) = sm.occupied();
            if !sm.enabled || sm.len == 0 || (a as u32) < lo || a as u32 >= hi {
                continue;
            }
            let hidden = a as u32 >= sm.start as u32 + sm.len as u32;
            return sm.pdi_off || hidden || write != sm.ecat_writes();
        }
        false
    }

    /// The bits of register byte `a` the EtherCAT side may write (0: read-only, still counted).
    fn register_write_mask(&self, a: usize) -> u8 {
        const FMMU_END: usize = reg::FMMU0 as usize + 16 * FMMUS;
        const SM_END: usize = reg::SM0 as usize + 8 * SMS;
        match a {
            0x0010..=0x0011 | 0x0100..=0x0103 | 0x0120..=0x0121 => 0xFF,
            0x0400..=0x0401 | 0x0410..=0x0411 | 0x0420..=0x0421 => 0xFF,
            0x0500 => 0x03,
            0x0502 => 0x01,
            0x0503 => 0x07,
            0x0504..=0x050F => 0xFF,
            0x0600..FMMU_END if (a - 0x0600) % 16 <= 12 => 0xFF,
            0x0800..SM_END => {
                let (n, off) = ((a - 0x0800) / 8, (a - 0x0800) % 8);
                match off {
                    // Start, length and control are locked while the SM is activated.
                    0..=4 if !self.sync_manager(n).enabled => 0xFF,
                    6 => 0xC3,
                    _ => 0,
                }
            }
            _ => 0,
        }
    }

    /// EtherCAT read of `out.len()` bytes at `addr` into `out` (replacing, or OR-ing for a
    /// broadcast read). Bytes the ESC does not give out are left alone. True when at least one
    /// byte was read (the working counter's rule).
    pub fn read(&self, addr: u16, out: &mut [u8], or: bool) -> bool {
        let mut any = false;
        for (i, o) in out.iter_mut().enumerate() {
            let a = addr as usize + i;
            if a >= SPACE || (a >= RAM_START && self.sm_denies(a, false)) {
                continue;
            }
            *o = if or { *o | self.mem[a] } else { self.mem[a] };
            any = true;
        }
        any
    }

    /// EtherCAT write of `data` at `addr`, then the side effects of what was written. True
    /// when at least one byte was accepted (read-only registers count, denied bytes do not).
    pub fn write(&mut self, addr: u16, data: &[u8], now_us: u64) -> bool {
        let mut any = false;
        let mut masks = Vec::with_capacity(data.len());
        for i in 0..data.len() {
            let a = addr as usize + i;
            let mask = if a >= SPACE {
                None
            } else if a >= RAM_START {
                (!self.sm_denies(a, true)).then_some(0xFF)
            } else {
                Some(self.register_write_mask(a))
            };
            masks.push(mask);
        }
        for (i, (&d, mask)) in data.iter().zip(masks).enumerate() {
            let Some(mask) = mask else { continue };
            let a = addr as usize + i;
            self.mem[a] = (self.mem[a] & !mask) | (d & mask);
            any = true;
        }
        if any {
            self.after_write(addr, data.len(), now_us);
        }
        any
    }

    /// A master write covered `[addr, addr + len)`: register side effects.
    fn after_write(&mut self, addr: u16, len: usize, now_us: u64) {
        let (lo, hi) = (addr as usize, addr as usize + len);
        let covers = |r: u16| lo <= r as usize && (r as usize) < hi;
        if covers(reg::AL_CONTROL) {
            self.al_control(self.get16(reg::AL_CONTROL), now_us);
        }
        if covers(reg::SII_CONFIG) && self.mem[reg::SII_CONFIG as usize] & 0x02 != 0 {
            // "Force ECAT access": self-clearing, and the PDI's access is cancelled.
            self.mem[reg::SII_CONFIG as usize] &= !0x02;
            self.mem[reg::SII_CONFIG as usize + 1] &= !0x01;
        }
        if covers(reg::SII_CONTROL + 1) {
            self.sii_command();
        }
        if (lo..hi).any(|a| (reg::SM0 as usize..reg::SM0 as usize + 8 * SMS).contains(&a)) {
            self.pdi_activate_sms();
        }
        // The output buffer is exchanged when its last byte is written; that write triggers
        // the watchdog when the sync manager's control asks for it (bit 6).
        for n in 0..SMS {
            let sm = self.sync_manager(n);
            let last = sm.start as usize + sm.len as usize;
            if sm.enabled
                && !sm.pdi_off
                && sm.ecat_writes()
                && sm.len > 0
                && covers(last as u16 - 1)
            {
                self.outputs_written = true;
                if sm.control & 0x40 != 0 {
                    self.wd_since_us = now_us;
                    self.mem[reg::WATCHDOG_STATUS as usize] |= 1;
                }
            }
        }
    }

    fn set_al(&mut self, state: AlState, error: Option<u16>, now_us: u64) {
        let was = self.al_state();
        let mut v = state as u16;
        if let Some(code) = error {
            v |= 0x10;
            self.put16(reg::AL_STATUS_CODE, code);
        }
        self.put16(reg::AL_STATUS, v);
        if state == AlState::Op && was != AlState::Op {
            self.wd_since_us = now_us;
            self.outputs_written = false;
        }
        if was == AlState::Op && state != AlState::Op {
            self.left_op = true;
        }
        self.pdi_activate_sms();
    }

    /// The slave application serves the process-data sync managers by state (0x0807 bit 0 is
    /// its "deactivate"): inputs in SAFE-OP and OP, outputs in OP only.
    fn pdi_activate_sms(&mut self) {
        let state = self.al_state();
        for n in 0..SMS {
            let sm = self.sync_manager(n);
            let off = sm.buffered()
                && if sm.ecat_writes() {
                    state != AlState::Op
                } else {
                    !matches!(state, AlState::SafeOp | AlState::Op)
                };
            let a = reg::SM0 as usize + 8 * n + 7;
            self.mem[a] = (self.mem[a] & !1) | off as u8;
        }
    }

    /// AL control written: the AL state machine of ETG.1000.6 §6.4.1 (Table 9). With the
    /// error indication set, a request for the same or a higher state without the acknowledge
    /// bit is ignored (as the ETG slave stack does); a lower one is taken.
    fn al_control(&mut self, v: u16, now_us: u64) {
        let ack = v & 0x10 != 0;
        let cur = self.al_state();
        let requested = (v & 0x0F) as u8;
        if self.al_error() && !ack && requested >= cur as u8 {
            return;
        }
        if ack {
            self.put16(reg::AL_STATUS_CODE, 0);
            self.put16(reg::AL_STATUS, cur as u16);
        }
        let Some(req) = AlState::from_bits(requested) else {
            self.set_al(cur, Some(al_code::UNKNOWN_STATE), now_us);
            return;
        };
        use AlState::*;
        let (state, error) = match (cur, req) {
            (a, b) if a == b => (cur, None),
            (_, Init) => (Init, None),
            (Init, PreOp) => (PreOp, None),
            (Init, Boot) => (cur, Some(al_code::BOOT_NOT_SUPPORTED)),
            (PreOp, SafeOp) => match self.check_pd_config() {
                Ok(()) => (SafeOp, None),
                Err(code) => (PreOp, Some(code)),
            },
            (SafeOp | Op, PreOp) => (PreOp, None),
            (Op, SafeOp) => (SafeOp, None),
            (SafeOp, Op) => match self.refuse_op {
                Some(code) => (SafeOp, Some(code)),
                None => (Op, None),
            },
            _ => (cur, Some(al_code::INVALID_STATE_CHANGE)),
        };
        self.set_al(state, error, now_us);
    }

    /// PRE-OP → SAFE-OP: the process-data sync managers must be those of the SII, buffered,
    /// in the right direction and activated.
    fn check_pd_config(&self) -> Result<(), u16> {
        let (o, i) = (self.sync_manager(0), self.sync_manager(1));
        let ok_o = o.enabled
            && o.start == sii::SM_OUTPUTS_ADDR
            && o.len as usize == r4_cia402::RxPdo::LEN
            && o.control & 0x0F == sii::SM_OUTPUTS_CONTROL & 0x0F;
        if !ok_o {
            return Err(al_code::INVALID_OUTPUT_CONFIG);
        }
        let ok_i = i.enabled
            && i.start == sii::SM_INPUTS_ADDR
            && i.len as usize == r4_cia402::TxPdo::LEN
            && i.control & 0x0F == sii::SM_INPUTS_CONTROL & 0x0F;
        if !ok_i {
            return Err(al_code::INVALID_INPUT_CONFIG);
        }
        Ok(())
    }

    /// SII control/status byte 1 written: run the command (at once: busy is never seen set).
    /// Read: 4 bytes from the word address into 0x0508; write: the word at 0x0508, only with
    /// write enable (0x0502 bit 0); reload: the configuration area again. More than one
    /// command bit is a command error (bit 13); a write without enable sets bit 14.
    fn sii_command(&mut self) {
        let cmd = self.mem[reg::SII_CONTROL as usize + 1] & 0x07;
        let word = (self.get32(reg::SII_ADDRESS) & 0xFFFF) as usize;
        let mut status = self.mem[reg::SII_CONTROL as usize + 1] & 0x18; // config area errors
        match cmd {
            0 => {}
            0x01 => {
                for i in 0..4 {
                    let b = self.eeprom.get(word * 2 + i).copied().unwrap_or(0xFF);
                    self.mem[reg::SII_DATA as usize + i] = b;
                }
            }
            0x02 if self.mem[reg::SII_CONTROL as usize] & 0x01 == 0 => status |= 0x40,
            0x02 => {
                if word * 2 + 1 < self.eeprom.len() {
                    self.eeprom[word * 2] = self.mem[reg::SII_DATA as usize];
                    self.eeprom[word * 2 + 1] = self.mem[reg::SII_DATA as usize + 1];
                }
                self.mem[reg::SII_CONTROL as usize] &= !0x01;
            }
            0x04 => {
                status &= !0x18;
                status |= self.sii_reload();
            }
            _ => status |= 0x20,
        }
        self.mem[reg::SII_CONTROL as usize + 1] = status;
    }

    /// Loads the station alias from SII word 4 when the configuration area's CRC is right;
    /// returns the checksum error bit (of 0x0503) otherwise.
    fn sii_reload(&mut self) -> u8 {
        if self.eeprom.len() < 16 || sii::crc8(&self.eeprom[0..14]) != self.eeprom[14] {
            return 0x08;
        }
        let alias = u16::from_le_bytes([self.eeprom[8], self.eeprom[9]]);
        self.put16(reg::STATION_ALIAS, alias);
        0
    }

    /// The sync-manager watchdog: in OP, with the watchdog on (0x0420 ≠ 0 and a sync manager
    /// whose control byte has the trigger bit), outputs not refreshed for longer than
    /// (divider + 2) × 40 ns × 0x0420 expire. The ESC then reports it (0x0440 bit 0 clear) and
    /// the slave falls back to SAFE-OP with AL status code 0x001B, as a slave stack does.
    /// True at the expiry.
    pub fn check_watchdog(&mut self, now_us: u64) -> bool {
        let div = self.get16(reg::WATCHDOG_DIVIDER) as u64;
        let time = self.get16(reg::WATCHDOG_PD) as u64;
        let triggered = (0..SMS).any(|n| {
            let sm = self.sync_manager(n);
            sm.enabled && sm.control & 0x40 != 0
        });
        if time == 0 || !triggered || self.al_state() != AlState::Op {
            return false;
        }
        let limit_us = (div + 2) * time / 25;
        if now_us.saturating_sub(self.wd_since_us) <= limit_us {
            return false;
        }
        self.mem[reg::WATCHDOG_STATUS as usize] &= !1;
        self.set_al(AlState::SafeOp, Some(al_code::SM_WATCHDOG), now_us);
        true
    }

    /// True once after the output buffer was written completely (the application takes it).
    pub fn take_outputs(&mut self) -> bool {
        std::mem::take(&mut self.outputs_written)
    }

    /// True once after the ESC left OP (its outputs are no longer valid).
    pub fn take_left_op(&mut self) -> bool {
        std::mem::take(&mut self.left_op)
    }

    /// The slave application's view of its RAM (no sync-manager rules on the PDI side here).
    pub fn pdi_read(&self, addr: u16, out: &mut [u8]) {
        out.copy_from_slice(&self.mem[addr as usize..addr as usize + out.len()]);
    }

    pub fn pdi_write(&mut self, addr: u16, data: &[u8]) {
        self.mem[addr as usize..addr as usize + data.len()].copy_from_slice(data);
    }
}

#[cfg(test)]
mod tests;
