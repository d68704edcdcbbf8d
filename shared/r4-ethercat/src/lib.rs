//! The EtherCAT backend of r4's driver: four CiA 402 drives in cyclic synchronous torque mode
//! (CST, mode 10), behind [`r4_plant::Hardware`], through the `ethercrab` MainDevice.
//!
//! - [`Drives::open`] brings the bus up (INIT → PRE-OP → SAFE-OP → OP, each transition bounded
//!   by `state_timeout`), checks that every configured drive is there and maps CST process
//!   data, sets the drives' sync-manager watchdog, and enables the drives (shutdown, switch on,
//!   enable operation; a drive in fault is reset only when the operator asked).
//! - Each [`Hardware::write`] is one process-data exchange (one LRW frame), inside the tick:
//!   set-points out, encoders in, the working counter and every drive's statusword checked.
//! - A short working counter, frames that stop coming back, a slave that leaves OP, a drive
//!   fault or a drive that disables itself: [`PlantError::Bus`] names the slave and the code;
//!   from then on the drives are commanded to quick stop (on a bus that still works), and the
//!   drives' own watchdog turns their torque off if the bus does not.
//! - [`Hardware::torque_off`] (the safety supervisor's category 0 stop, and a category 1's
//!   end) sends quick stop with zero torque: the drives' own quick-stop reaction, then switch
//!   on disabled, which is no fault while it is the driver's doing. The first
//!   [`Hardware::write`] after it (after `r4 reset`) takes the drives back to Operation
//!   Enabled through the power state machine, one step per exchange, torque zero until all
//!   four are enabled.
//! - [`Hardware::shutdown`] brings the drives to switch on disabled, then the bus out of OP.
//!
//! The frames go out through our own raw socket on the calling thread ([`link`]).

mod bringup;
mod link;
pub mod socket;
pub mod verdict;

use std::time::{Duration, Instant};

use ethercrab::subdevice_group::Op;
use ethercrab::{DefaultLock, MainDevice, SubDeviceGroup};
use r4_cia402::{
    Controlword, EstopInput, GRIPPER_OUTPUT, JointDrive, MODE_CST, PowerState, RxPdo, TxPdo,
};
use r4_model::Vector4;
use r4_plant::{BusCounters, BusFault, BusFaultKind, Hardware, PlantError};

use crate::bringup::LeaveOpError;
use crate::link::Link;
use crate::verdict::Reply;
pub use crate::verdict::{LOST_FRAMES_TO_FAULT, WKC_PER_DRIVE};

pub use bringup::BringUpError;

/// Slaves a bus may hold (ethercrab wants a power of two).
pub const MAX_SLAVES: usize = 8;
/// Process-data image: 4 × (9 output + 19 input bytes) = 112, with room.
pub const PDI_LEN: usize = 128;
/// The bound on each step from OP down to INIT at shutdown (chosen).
pub const LEAVE_OP_STEP_TIMEOUT: Duration = Duration::from_secs(1);

/// After a safety stop, the drives must be back in Operation Enabled within this many
/// exchanges (ticks) of the first write; otherwise that is a fault naming the drive and its
/// statusword (chosen: 1 s at 10 kHz, room for a real drive's power stage and brake release;
/// the emulated drives take 3).
pub const REENABLE_EXCHANGES: u32 = 10_000;

/// Any one frame of the bring-up (and EEPROM read) must come back within this: on a shared
/// 2-core machine the master itself was seen 13 ms late, and ethercrab's default EEPROM timeout
/// (10 ms) was missed.
pub const BRING_UP_PDU_TIMEOUT: Duration = Duration::from_millis(200);

type OpGroup = SubDeviceGroup<MAX_SLAVES, PDI_LEN, DefaultLock, Op>;

/// How to open the bus.
#[derive(Clone, Debug)]
pub struct Options {
    pub interface: String,
    /// Joint i's drive (its `slave_position` says where it is on the bus).
    pub joints: [JointDrive; 4],
    /// Each AL state transition must finish within this.
    pub state_timeout: Duration,
    /// The drives' sync-manager watchdog; `None` turns it off (lockstep).
    pub watchdog: Option<Duration>,
    /// A process-data frame of a tick not back within this is lost (bring-up frames have
    /// their own, longer bound: [`BRING_UP_PDU_TIMEOUT`]).
    pub cycle_timeout: Duration,
    /// Reset a drive found in fault at start (only when the operator asked for it).
    pub reset_faults: bool,
    /// The emergency-stop circuit: a digital input (0x60FD) of one of the joints' drives,
    /// active low; `None`: no emergency-stop input wired.
    pub estop: Option<EstopInput>,
}

/// The four drives on the bus, in OP and enabled.
pub struct Drives {
    md: &'static MainDevice<'static>,
    /// Station address of each slave, by position.
    addresses: Vec<u16>,
    group: Option<OpGroup>,
    link: Link,
    opts: Options,
    q: Vector4<f64>,
    inputs: [TxPdo; 4],
    gripping: bool,
    counters: BusCounters,
    fault: Option<BusFault>,
    lost_in_row: u32,
    /// The emergency-stop input and the joint whose drive carries it.
    estop: Option<(EstopInput, usize)>,
    /// The driver turned the torque off (quick stop): the drives may have left Operation
    /// Enabled, and the next write brings them back.
    torque_off: bool,
    /// Exchanges spent bringing them back so far.
    reenabling: u32,
}

impl Drives {
    /// Brings the bus up and enables the drives; the error names the slave and the state it
    /// stuck in, or what is missing.
    pub fn open(opts: Options) -> Result<Drives, BringUpError> {
        let estop = match opts.estop {
            None => None,
            Some(e) => match opts.joints.iter().position(|j| j.slave_position == e.slave) {
                Some(i) => Some((e, i)),
                None => return Err(BringUpError::EstopNotOnADrive { slave: e.slave }),
            },
        };
        let (md, group, link, addresses) = bringup::bring_up(&opts)?;
        let mut d = Drives {
            md,
            addresses,
            group: Some(group),
            link,
            counters: BusCounters {
                slaves: 4,
                ..Default::default()
            },
            opts,
            q: Vector4::zeros(),
            inputs: [TxPdo::default(); 4],
            gripping: false,
            fault: None,
            lost_in_row: 0,
            estop,
            torque_off: false,
            reenabling: 0,
        };
        d.enable()?;
        // From here on every exchange is inside a tick: ethercrab's own messages (a frame
        // that came back after its tick gave up on it, say) would be logging on the 10 kHz
        // path. What they would say is in the counters and the faults.
        log::set_max_level(log::LevelFilter::Off);
        Ok(d)
    }

    /// The latest statusword, encoder and error code of each joint's drive.
    pub fn inputs(&self) -> &[TxPdo; 4] {
        &self.inputs
    }

    pub fn fault(&self) -> Option<BusFault> {
        self.fault
    }

    /// Shutdown, switch on, enable operation, one step per exchange, until every drive is in
    /// Operation Enabled in CST; at most 100 exchanges.
    fn enable(&mut self) -> Result<(), BringUpError> {
        for _ in 0..100 {
            let mut all = true;
            let mut cw = [Controlword::DisableVoltage; 4];
            for (i, tx) in self.inputs.iter().enumerate() {
                let state = PowerState::from_statusword(tx.statusword)
                    .unwrap_or(PowerState::NotReadyToSwitchOn);
                if state == PowerState::Fault && !self.opts.reset_faults {
                    return Err(BringUpError::DriveInFault {
                        slave: self.opts.joints[i].slave_position,
                        joint: i + 1,
                        code: tx.error_code,
                    });
                }
                all &= state == PowerState::OperationEnabled && tx.mode_display == MODE_CST;
                cw[i] = r4_cia402::next_controlword(state, self.opts.reset_faults);
            }
            if all {
                return Ok(());
            }
            self.set_outputs(cw.map(|c| c.bits()), [0; 4]);
            match self.exchange() {
                Ok(()) => {}
                Err(f) => return Err(BringUpError::Bus(f)),
            }
        }
        let (i, tx) = self
            .inputs
            .iter()
            .enumerate()
            .find(|(_, t)| {
                PowerState::from_statusword(t.statusword) != Some(PowerState::OperationEnabled)
            })
            .unwrap_or((0, &self.inputs[0]));
        Err(BringUpError::NotEnabled {
            slave: self.opts.joints[i].slave_position,
            joint: i + 1,
            statusword: tx.statusword,
        })
    }

    fn set_outputs(&mut self, controlwords: [u16; 4], torque_pm: [i16; 4]) {
        let Some(group) = &self.group else { return };
        for (i, j) in self.opts.joints.iter().enumerate() {
            let rx = RxPdo {
                controlword: controlwords[i],
                mode: MODE_CST,
                target_torque: torque_pm[i],
                digital_outputs: if i == 0 && self.gripping {
                    GRIPPER_OUTPUT
                } else {
                    0
                },
            };
            let mut b = [0u8; RxPdo::LEN];
            rx.pack(&mut b);
            if let Ok(sd) = group.subdevice(self.md, j.slave_position as usize) {
                let mut out = sd.outputs_raw_mut();
                if out.len() >= RxPdo::LEN {
                    out[..RxPdo::LEN].copy_from_slice(&b);
                }
            }
        }
    }

    /// One process-data exchange; checks the working counter and the slaves' states
    /// ([`verdict::judge`]); a tolerated lost frame leaves the previous inputs.
    fn exchange(&mut self) -> Result<(), BusFault> {
        let Some(group) = &self.group else {
            return Err(self.fault.unwrap_or(BusFault {
                slave: 0,
                kind: BusFaultKind::AlState,
                code: 0,
            }));
        };
        let deadline = Instant::now() + self.opts.cycle_timeout;
        let drives = self.opts.joints.len() as u16;
        let r = self.link.run(group.tx_rx(self.md), deadline);
        let verdict = match &r {
            Some(Ok(resp)) => verdict::judge(
                Reply::Answered {
                    wkc: resp.working_counter,
                    states: &resp.subdevice_states,
                },
                drives,
                &mut self.lost_in_row,
            ),
            Some(Err(ethercrab::error::Error::WorkingCounter { received, .. })) => verdict::judge(
                Reply::ShortCounter(*received),
                drives,
                &mut self.lost_in_row,
            ),
            _ => verdict::judge(Reply::Lost, drives, &mut self.lost_in_row),
        };
        match verdict {
            Ok(true) => {
                self.read_inputs();
                Ok(())
            }
            Ok(false) => {
                self.counters.wkc_errors += 1;
                Ok(())
            }
            Err(f) => {
                self.counters.wkc_errors += 1;
                Err(f)
            }
        }
    }

    fn read_inputs(&mut self) {
        let Some(group) = &self.group else { return };
        for (i, j) in self.opts.joints.iter().enumerate() {
            if let Ok(sd) = group.subdevice(self.md, j.slave_position as usize) {
                let inp = sd.inputs_raw();
                if inp.len() >= TxPdo::LEN {
                    let mut b = [0u8; TxPdo::LEN];
                    b.copy_from_slice(&inp[..TxPdo::LEN]);
                    self.inputs[i] = TxPdo::unpack(&b);
                }
            }
            self.q[i] = j.counts_to_rad(self.inputs[i].position);
        }
    }

    fn check_drives(&self) -> Result<(), BusFault> {
        verdict::check_drives(&self.inputs, &self.opts.joints)
    }

    /// After a fault: quick stop on a bus that still works; torque zero either way.
    fn faulted(&mut self) -> PlantError {
        self.set_outputs([Controlword::QuickStop.bits(); 4], [0; 4]);
        let _ = self.exchange();
        self.record(self.fault.expect("called with a fault"))
    }

    /// One step of the way back to Operation Enabled after a safety stop: `Ok(true)` once
    /// every drive is enabled in CST (the caller then writes its torque in this tick),
    /// `Ok(false)` after an exchange with the next controlwords and zero torque.
    fn reenable_step(&mut self) -> Result<bool, BusFault> {
        let mut all = true;
        let mut cw = [Controlword::DisableVoltage.bits(); 4];
        for (i, tx) in self.inputs.iter().enumerate() {
            let state = PowerState::from_statusword(tx.statusword)
                .unwrap_or(PowerState::NotReadyToSwitchOn);
            all &= state == PowerState::OperationEnabled && tx.mode_display == MODE_CST;
            cw[i] = r4_cia402::next_controlword(state, false).bits();
        }
        if all {
            self.torque_off = false;
            self.reenabling = 0;
            return Ok(true);
        }
        if self.reenabling >= REENABLE_EXCHANGES {
            // Named as a drive that does not enable: the first one still out.
            return self.check_drives().map(|_| true);
        }
        self.reenabling += 1;
        self.set_outputs(cw, [0; 4]);
        self.exchange()
            .and_then(|_| verdict::check_drives_stopped(&self.inputs, &self.opts.joints))
            .map(|_| false)
    }

    fn record(&mut self, f: BusFault) -> PlantError {
        if self.fault.is_none() {
            self.fault = Some(f);
            self.counters.faults += 1;
        }
        PlantError::Bus(self.fault.unwrap_or(f))
    }

    fn shutdown_bus(&mut self) -> Result<(), LeaveOpError> {
        if self.group.is_none() {
            return Ok(());
        }
        // Disable voltage until every reachable drive reports switch on disabled.
        for _ in 0..100 {
            self.set_outputs([Controlword::DisableVoltage.bits(); 4], [0; 4]);
            let ok = self.exchange().is_ok();
            let all_off = self.inputs.iter().all(|t| {
                PowerState::from_statusword(t.statusword) == Some(PowerState::SwitchOnDisabled)
            });
            if all_off || !ok {
                break;
            }
        }
        let group = self.group.take().expect("checked above");
        // Each step of the way down gets at most a second: slaves leave OP in milliseconds,
        // and on a broken bus waiting longer only delays the driver's exit (systemd's stop
        // timeout is 10 s).
        let step = self.opts.state_timeout.min(LEAVE_OP_STEP_TIMEOUT);
        bringup::leave_op(self.md, &mut self.link, group, step)
    }
}

impl Hardware for Drives {
    fn read(&mut self) -> Vector4<f64> {
        self.q
    }

    fn write(&mut self, torque: &Vector4<f64>) -> Result<(), PlantError> {
        self.counters.cycles += 1;
        if self.fault.is_some() {
            return Err(self.faulted());
        }
        if self.torque_off {
            match self.reenable_step() {
                Ok(true) => {}
                Ok(false) => return Ok(()),
                Err(f) => return Err(self.record(f)),
            }
        }
        let mut pm = [0i16; 4];
        for (i, j) in self.opts.joints.iter().enumerate() {
            pm[i] = j.nm_to_permille(torque[i]);
        }
        self.set_outputs([Controlword::EnableOperation.bits(); 4], pm);
        match self.exchange().and_then(|_| self.check_drives()) {
            Ok(()) => Ok(()),
            Err(f) => Err(self.record(f)),
        }
    }

    /// Quick stop (controlword 0x0002) with zero target torque, every tick of the stop: each
    /// drive does its quick-stop reaction (its option code 0x605A: torque off or a ramp), then
    /// goes to switch on disabled. Neither is a fault here; a drive fault still is.
    fn torque_off(&mut self) -> Result<(), PlantError> {
        self.counters.cycles += 1;
        if self.fault.is_some() {
            return Err(self.faulted());
        }
        self.torque_off = true;
        self.reenabling = 0;
        self.set_outputs([Controlword::QuickStop.bits(); 4], [0; 4]);
        match self
            .exchange()
            .and_then(|_| verdict::check_drives_stopped(&self.inputs, &self.opts.joints))
        {
            Ok(()) => Ok(()),
            Err(f) => Err(self.record(f)),
        }
    }

    fn gripper(&mut self, event: u64) {
        match event {
            r4_bus::gripper::PICK => self.gripping = true,
            r4_bus::gripper::PLACE => self.gripping = false,
            _ => {}
        }
    }

    /// The emergency-stop input in the inputs of the last exchange that came back: pressed
    /// when its bit is clear (active low: a broken wire is pressed).
    fn estop_pressed(&self) -> bool {
        self.estop
            .is_some_and(|(e, i)| e.pressed(self.inputs[i].digital_inputs))
    }

    fn bus(&self) -> Option<BusCounters> {
        Some(self.counters)
    }

    /// Arms the drives' watchdog (real time), right before the first tick: armed at bring-up,
    /// it would expire while the driver sets itself up (memory locking alone can take longer).
    /// A process-data exchange first refreshes the outputs, then one broadcast write arms every
    /// slave at once, then another exchange: the watchdog never sees outputs older than the
    /// arming. Tried again if the arming came too late after the refresh.
    fn start(&mut self) -> Result<(), PlantError> {
        let Some(w) = self.opts.watchdog else {
            return Ok(());
        };
        let units = bringup::watchdog_units(self.md, &mut self.link, self.addresses[0], w)
            .map_err(PlantError::backend)?;
        for _ in 0..3 {
            self.set_outputs([Controlword::EnableOperation.bits(); 4], [0; 4]);
            if let Err(f) = self.exchange().and_then(|_| self.check_drives()) {
                return Err(self.record(f));
            }
            let refreshed = Instant::now();
            bringup::arm_watchdogs(self.md, &mut self.link, units, self.addresses.len())
                .map_err(PlantError::backend)?;
            let late = refreshed.elapsed() > w / 2;
            if let Err(f) = self.exchange().and_then(|_| self.check_drives()) {
                return Err(self.record(f));
            }
            if !late {
                return Ok(());
            }
        }
        Err(PlantError::BadValue(format!(
            "could not arm the drives' watchdog within {} ms of a process-data exchange, three \
             times: this thread is not getting the CPU",
            w.as_millis() / 2
        )))
    }

    fn shutdown(&mut self) -> Result<(), PlantError> {
        self.shutdown_bus().map_err(PlantError::backend)
    }
}

impl Drop for Drives {
    fn drop(&mut self) {
        let _ = self.shutdown_bus();
    }
}
