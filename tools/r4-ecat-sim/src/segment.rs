//! The emulated segment: a line of drives (one ESC and one CiA 402 application each) behind the
//! master, whose motors are the joints of one simulated R4. A frame passes the slaves in bus
//! order; each datagram is processed by every slave it reaches, with the working counter
//! incremented per ETG.1000.4 §5.4 (read +1, write +1, and for the read/write commands read +1,
//! write +2; ARMW/FRMW +1 for the reading slave and +1 for each writing one).
//!
//! The physics steps once per process-data frame: a frame with an LRW or LWR that writes the
//! outputs of the four joints' drives, and only when all four are in operation enabled after
//! their new controlwords; otherwise the joints are braked (no step). Within that datagram the
//! order is: every slave takes its outputs, the drives apply them (controlword transitions,
//! torque, the gripper output of joint 1's drive), the plant steps once, and the drives' inputs
//! are refreshed before the slaves put them into the same datagram. So the master that writes
//! τ_k in frame k reads q_{k+1} from it.
//!
//! That order is the one deliberate departure from a real segment, where each slave reads and
//! writes as the frame passes it: here every logical datagram is written by all the slaves it
//! reaches before any of them reads. The two agree unless a slave reads logical bytes that a
//! slave before it wrote in the same datagram, or one slave maps the same byte for reading and
//! writing (slave-to-slave copies through the logical image), which this segment does not
//! model: its drives map their outputs and inputs to disjoint ranges.

use std::collections::BTreeSet;

use anyhow::{Context, anyhow, bail};
use r4_bus::gripper;
use r4_cia402::{EstopInput, GRIPPER_OUTPUT, JointDrive, PowerState, RxPdo, TxPdo};
use r4_model::Vector4;
use r4_plant::{Hardware, SimPlant};

use crate::drive::Drive;
use crate::esc::{AlState, Esc, al_code};
use crate::frame::{self, Datagram, FrameError, cmd};
use crate::sii::{self, Identity};

/// The largest segment the emulator builds.
pub const MAX_SLAVES: usize = 16;

/// One slave: its ESC and its drive; `joint` is the joint its motor moves (if any).
pub struct Slave {
    pub esc: Esc,
    pub drive: Drive,
    pub joint: Option<usize>,
}

/// What to do with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Send it back (processed by the slaves it reached).
    Reply,
    /// Lost on the segment (a requested drop, or a frame the ESCs cannot parse).
    Drop,
    /// Not EtherCAT: the segment does not answer it.
    Ignore,
}

/// Counters for the status line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    pub frames: u64,
    pub dropped: u64,
    pub malformed: u64,
    pub steps: u64,
}

pub struct Segment {
    slaves: Vec<Slave>,
    joints: [JointDrive; 4],
    plant: SimPlant,
    dt: f64,
    /// Slaves whose incoming link is down: they and every slave after them see no frames.
    link_down: BTreeSet<usize>,
    drop_next: u64,
    gripper_closed: bool,
    /// The plant stepped in the frame being processed.
    stepped: bool,
    pub stats: Stats,
    /// The first error the plant reported (it stops the plate where it was).
    pub plant_error: Option<String>,
    /// The emergency-stop circuit wired to a drive's digital input (robot.toml's
    /// `estop_input`), and whether it is open (pressed).
    estop: Option<EstopInput>,
    estop_open: bool,
}

impl Segment {
    /// `slaves` drives at positions 0..slaves; joint i's motor is on the drive at
    /// `joints[i].slave_position` (absent when that position is not on the segment).
    pub fn new(slaves: usize, joints: [JointDrive; 4], plant: SimPlant) -> anyhow::Result<Segment> {
        if slaves > MAX_SLAVES {
            bail!("--slaves {slaves}: at most {MAX_SLAVES}");
        }
        for (i, j) in joints.iter().enumerate() {
            j.validate().with_context(|| format!("joint {}", i + 1))?;
            if joints[..i]
                .iter()
                .any(|o| o.slave_position == j.slave_position)
            {
                bail!(
                    "joint {}: slave position {} is another joint's",
                    i + 1,
                    j.slave_position
                );
            }
        }
        let slaves = (0..slaves)
            .map(|p| {
                let joint = joints.iter().position(|j| j.slave_position as usize == p);
                let cfg = JointDrive {
                    slave_position: p as u16,
                    ..joints[joint.unwrap_or(0)]
                };
                Slave {
                    esc: Esc::new(sii::image(&Identity::of_drive(p))),
                    drive: Drive::new(cfg),
                    joint,
                }
            })
            .collect();
        let dt = plant.params().dt;
        let mut s = Segment {
            slaves,
            joints,
            plant,
            dt,
            link_down: BTreeSet::new(),
            drop_next: 0,
            gripper_closed: false,
            stepped: false,
            stats: Stats::default(),
            plant_error: None,
            estop: None,
            estop_open: false,
        };
        s.update_links();
        s.read_encoders();
        Ok(s)
    }

    pub fn len(&self) -> usize {
        self.slaves.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slaves.is_empty()
    }

    pub fn slave(&self, i: usize) -> &Slave {
        &self.slaves[i]
    }

    pub fn plant(&self) -> &SimPlant {
        &self.plant
    }

    /// How many slaves a frame reaches.
    pub fn visible(&self) -> usize {
        let first_down = self.link_down.iter().next().copied();
        first_down
            .unwrap_or(self.slaves.len())
            .min(self.slaves.len())
    }

    /// Processes a frame in place as the segment does and says whether it comes back.
    pub fn process(&mut self, f: &mut [u8], now_us: u64) -> Verdict {
        let dgs = match frame::datagrams(f) {
            Ok(d) => d,
            Err(FrameError::NotEthercat) => return Verdict::Ignore,
            Err(FrameError::Malformed) => {
                self.stats.malformed += 1;
                return Verdict::Drop;
            }
        };
        self.stats.frames += 1;
        if self.drop_next > 0 {
            self.drop_next -= 1;
            self.stats.dropped += 1;
            return Verdict::Drop;
        }
        self.stepped = false;
        for d in &dgs {
            self.datagram(f, d, now_us);
            self.settle();
        }
        if self.visible() > 0 {
            // The first ESC sets the locally administered bit of the source address: that is
            // how a master tells its returning frames from its own.
            f[6] |= 0x02;
        }
        for s in &mut self.slaves {
            s.drive.end_of_frame();
        }
        Verdict::Reply
    }

    /// One datagram through every slave it reaches.
    fn datagram(&mut self, f: &mut [u8], d: &Datagram, now_us: u64) {
        let n = self.visible();
        let (adp, ado) = (d.adp(f), d.ado(f));
        let logical = d.logical(f);
        let mut inc = 0u16;
        let mut pos = adp;
        let data = &mut f[d.data()];
        match d.cmd {
            cmd::APRD | cmd::APWR | cmd::APRW | cmd::BRD | cmd::BWR | cmd::BRW | cmd::ARMW => {
                let broadcast = matches!(d.cmd, cmd::BRD | cmd::BWR | cmd::BRW);
                for s in 0..n {
                    if broadcast || pos == 0 {
                        inc += self.node(s, d.cmd, ado, data, now_us);
                    } else if d.cmd == cmd::ARMW {
                        inc += self.slaves[s].esc.write(ado, data, now_us) as u16;
                    }
                    pos = pos.wrapping_add(1);
                }
            }
            cmd::FPRD | cmd::FPWR | cmd::FPRW | cmd::FRMW => {
                for s in 0..n {
                    if self.slaves[s].esc.addressed_by(adp) {
                        inc += self.node(s, d.cmd, ado, data, now_us);
                    } else if d.cmd == cmd::FRMW {
                        inc += self.slaves[s].esc.write(ado, data, now_us) as u16;
                    }
                }
            }
            cmd::LRD | cmd::LWR | cmd::LRW => inc = self.logical(d.cmd, logical, data, now_us),
            _ => {}
        }
        if !matches!(d.cmd, cmd::LRD | cmd::LWR | cmd::LRW) {
            // Outputs written by node addressing are taken too (no physics step).
            self.application(false);
        }
        if matches!(
            d.cmd,
            cmd::APRD | cmd::APWR | cmd::APRW | cmd::BRD | cmd::BWR | cmd::BRW | cmd::ARMW
        ) {
            d.set_adp(f, pos);
        }
        d.set_wkc(f, d.wkc(f).wrapping_add(inc));
    }

    /// A node-addressed (or broadcast) access by slave `s`; returns its working counter share.
    fn node(&mut self, s: usize, c: u8, ado: u16, data: &mut [u8], now_us: u64) -> u16 {
        let esc = &mut self.slaves[s].esc;
        match c {
            cmd::APRD | cmd::FPRD | cmd::ARMW | cmd::FRMW => esc.read(ado, data, false) as u16,
            cmd::BRD => esc.read(ado, data, true) as u16,
            cmd::APWR | cmd::FPWR | cmd::BWR => esc.write(ado, data, now_us) as u16,
            cmd::APRW | cmd::FPRW | cmd::BRW => {
                // The memory's old content comes back; the frame's data is written.
                let incoming = data.to_vec();
                let read = esc.read(ado, data, c == cmd::BRW);
                let written = esc.write(ado, &incoming, now_us);
                read as u16 + 2 * written as u16
            }
            _ => 0,
        }
    }

    /// A logical datagram: the writes of every slave it reaches, the application, then the
    /// reads. Working counter: LWR +1, LRW +2 per slave whose write FMMU matched; LRD, LRW +1
    /// per slave whose read FMMU matched.
    fn logical(&mut self, c: u8, addr: u32, data: &mut [u8], now_us: u64) -> u16 {
        let n = self.visible();
        let mut inc = 0;
        if c != cmd::LRD {
            for s in 0..n {
                if self.fmmu_access(s, addr, data, true, now_us) {
                    inc += if c == cmd::LRW { 2 } else { 1 };
                }
            }
        }
        self.application(c != cmd::LRD);
        if c != cmd::LWR {
            for s in 0..n {
                if self.fmmu_access(s, addr, data, false, now_us) {
                    inc += 1;
                }
            }
        }
        inc
    }

    /// The part of logical `[addr, addr + data.len())` that slave `s`'s read (or write) FMMUs
    /// map, read from (or written to) its memory. True when a byte was accessed.
    fn fmmu_access(&mut self, s: usize, addr: u32, data: &mut [u8], write: bool, now: u64) -> bool {
        let esc = &mut self.slaves[s].esc;
        let maps: Vec<_> = esc
            .fmmus()
            .filter(|f| if write { f.write } else { f.read })
            .collect();
        let (lo, hi) = (addr as u64, addr as u64 + data.len() as u64);
        let mut any = false;
        for m in maps {
            let (mlo, mhi) = (
                m.logical_start as u64,
                m.logical_start as u64 + m.len as u64,
            );
            let (a, b) = (lo.max(mlo), hi.min(mhi));
            if a >= b {
                continue;
            }
            let phys = m.physical_start.wrapping_add((a - mlo) as u16);
            let part = &mut data[(a - lo) as usize..(b - lo) as usize];
            any |= if write {
                esc.write(phys, part, now)
            } else {
                esc.read(phys, part, false)
            };
        }
        any
    }

    /// The drives' application: new outputs applied, the plant stepped when `pd` allows it
    /// (see the module docs), the inputs refreshed.
    fn application(&mut self, pd: bool) {
        let mut fresh: Vec<Option<f64>> = vec![None; self.slaves.len()];
        for (k, s) in self.slaves.iter_mut().enumerate() {
            if s.esc.take_outputs() {
                let mut b = [0u8; RxPdo::LEN];
                s.esc.pdi_read(sii::SM_OUTPUTS_ADDR, &mut b);
                fresh[k] = Some(s.drive.apply(&RxPdo::unpack(&b)));
            }
        }
        let g = self.joints[0].slave_position as usize;
        if fresh.get(g).is_some_and(|t| t.is_some()) {
            let closed = self.slaves[g].drive.digital_outputs & GRIPPER_OUTPUT != 0;
            if closed != self.gripper_closed {
                self.gripper_closed = closed;
                let event = if closed {
                    gripper::PICK
                } else {
                    gripper::PLACE
                };
                self.plant.gripper(event);
            }
        }
        if pd
            && !self.stepped
            && let Some(torque) = self.step_torque(&fresh)
        {
            self.step(&torque);
        }
        self.refresh_inputs();
    }

    /// The joint torques of this frame when all four joints' drives took new outputs and are
    /// in operation enabled.
    fn step_torque(&self, fresh: &[Option<f64>]) -> Option<Vector4<f64>> {
        let mut torque = Vector4::zeros();
        for (j, cfg) in self.joints.iter().enumerate() {
            let p = cfg.slave_position as usize;
            let tau = (*fresh.get(p)?)?;
            if self.slaves[p].drive.state != PowerState::OperationEnabled {
                return None;
            }
            torque[j] = tau;
        }
        Some(torque)
    }

    fn step(&mut self, torque: &Vector4<f64>) {
        self.stepped = true;
        self.stats.steps += 1;
        if let Err(e) = self.plant.write(torque) {
            self.plant_error.get_or_insert_with(|| e.to_string());
        }
        self.read_encoders();
    }

    /// Each joint's drive reads its encoder: position in counts, velocity over the last step.
    fn read_encoders(&mut self) {
        let q = self.plant.read();
        let first = self.stats.steps == 0;
        for (j, cfg) in self.joints.iter().enumerate() {
            let Some(s) = self.slaves.get_mut(cfg.slave_position as usize) else {
                continue;
            };
            let counts = s.drive.cfg.rad_to_counts(q[j]);
            let delta = counts as i64 - s.drive.position() as i64;
            let velocity = if first {
                0
            } else {
                (delta as f64 / self.dt).round() as i32
            };
            s.drive.set_motor(counts, velocity);
        }
    }

    /// The drives put their inputs into the input buffer while it is served (SAFE-OP, OP).
    fn refresh_inputs(&mut self) {
        for s in &mut self.slaves {
            if matches!(s.esc.al_state(), AlState::SafeOp | AlState::Op) {
                let mut b = [0u8; TxPdo::LEN];
                s.drive.inputs().pack(&mut b);
                s.esc.pdi_write(sii::SM_INPUTS_ADDR, &b);
            }
        }
    }

    /// A slave that left OP has no valid outputs any more: its drive turns the torque off.
    fn settle(&mut self) {
        for s in &mut self.slaves {
            if s.esc.take_left_op() {
                s.drive.outputs_lost();
            }
        }
    }

    /// Time passes: the sync-manager watchdogs (the only wall-clock dependence).
    pub fn poll(&mut self, now_us: u64) {
        for s in &mut self.slaves {
            s.esc.check_watchdog(now_us);
        }
        self.settle();
    }

    fn update_links(&mut self) {
        let n = self.slaves.len();
        for k in 0..n {
            let downstream = k + 1 < n && !self.link_down.contains(&(k + 1));
            self.slaves[k].esc.set_links(downstream);
        }
    }

    fn check_slave(&self, slave: usize) -> anyhow::Result<()> {
        if slave < self.slaves.len() {
            Ok(())
        } else {
            Err(anyhow!(
                "no slave {slave}: the segment has slaves 0..{}",
                self.slaves.len()
            ))
        }
    }

    /// Drop (do not answer) the next `n` frames.
    pub fn drop_frames(&mut self, n: u64) {
        self.drop_next = self.drop_next.saturating_add(n);
    }

    /// Wires the emergency-stop circuit to `input` (none: `None`), closed (not pressed): its
    /// bit of 0x60FD is set (active low, as the master reads it). A drive the segment lacks
    /// (`--slaves`) has no input to wire: the master finds the drive missing.
    pub fn wire_estop(&mut self, input: Option<EstopInput>) {
        if let Some(old) = self.estop.take()
            && let Some(s) = self.slaves.get_mut(old.slave as usize)
        {
            s.drive.digital_inputs &= !old.mask();
        }
        self.estop = input;
        self.set_estop(false);
    }

    /// Presses (opens the circuit: the bit clears) or releases the emergency stop.
    pub fn press_estop(&mut self, pressed: bool) -> anyhow::Result<()> {
        if self.estop.is_none() {
            bail!("no emergency-stop input is wired: robot.toml's [ethercat] has no estop_input");
        }
        self.set_estop(pressed);
        Ok(())
    }

    fn set_estop(&mut self, open: bool) {
        self.estop_open = open;
        let Some(e) = self.estop else { return };
        if let Some(s) = self.slaves.get_mut(e.slave as usize) {
            if open {
                s.drive.digital_inputs &= !e.mask();
            } else {
                s.drive.digital_inputs |= e.mask();
            }
        }
    }

    /// The drive at `slave` faults with 0x603F = `code`.
    pub fn fault(&mut self, slave: usize, code: u16) -> anyhow::Result<()> {
        self.check_slave(slave)?;
        self.slaves[slave].drive.inject_fault(code);
        Ok(())
    }

    /// The link into `slave` goes down (or comes back): it and every slave after it no longer
    /// see frames while any link before them is down.
    pub fn set_link(&mut self, slave: usize, up: bool) -> anyhow::Result<()> {
        self.check_slave(slave)?;
        if up {
            self.link_down.remove(&slave);
        } else {
            self.link_down.insert(slave);
        }
        self.update_links();
        Ok(())
    }

    /// `slave` refuses SAFE-OP → OP (with AL status code 0x0019, no valid outputs), or no
    /// longer does.
    pub fn never_op(&mut self, slave: usize, refuse: bool) -> anyhow::Result<()> {
        self.check_slave(slave)?;
        self.slaves[slave].esc.refuse_op = refuse.then_some(al_code::NO_VALID_OUTPUTS);
        Ok(())
    }

    /// One line: counters, and per slave its AL state (with error code) and drive state.
    pub fn status(&self) -> String {
        let st = &self.stats;
        let mut out = format!(
            "frames={} dropped={} malformed={} steps={} visible={}/{}",
            st.frames,
            st.dropped,
            st.malformed,
            st.steps,
            self.visible(),
            self.slaves.len()
        );
        if let Some(e) = self.estop {
            let state = if self.estop_open {
                "pressed"
            } else {
                "released"
            };
            out += &format!(" estop={state}@{}:{}", e.slave, e.bit);
        }
        for (k, s) in self.slaves.iter().enumerate() {
            let al = s.esc.al_state().name();
            let err = if s.esc.al_error() {
                format!("!{:#06x}", s.esc.al_status_code())
            } else {
                String::new()
            };
            let d = &s.drive;
            out += &format!(
                " slave{k}={al}{err}/{:?}/{:#06x}/{}",
                d.state,
                d.error_code,
                d.position()
            );
        }
        out
    }
}

#[cfg(test)]
mod tests;
