//! Bring-up and take-down of the bus: INIT → PRE-OP → SAFE-OP → OP with a bound on each
//! transition, the checks that the configured drives are there and speak CST, and errors that
//! name the slave and the state it stuck in.

use std::time::{Duration, Instant};

use ethercrab::subdevice_group::Op;
use ethercrab::{Command, MainDevice, MainDeviceConfig, PduStorage, Timeouts};
use r4_cia402::{RxPdo, TxPdo};
use r4_plant::BusFault;

use crate::link::Link;
use crate::socket::RawSocket;
use crate::{BRING_UP_PDU_TIMEOUT, MAX_SLAVES, OpGroup, Options, PDI_LEN};

/// Frames in flight at once, and the largest PDU payload (the EEPROM and PDI fit).
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

static STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// ESC registers read or written here (ETG.1000.4).
const REG_AL_STATUS: u16 = 0x0130;
const REG_AL_STATUS_CODE: u16 = 0x0134;
const REG_WATCHDOG_DIVIDER: u16 = 0x0400;
const REG_WATCHDOG_PD: u16 = 0x0420;

#[derive(Debug, thiserror::Error)]
pub enum BringUpError {
    #[error("EtherCAT interface `{interface}`: {message}")]
    Interface { interface: String, message: String },
    #[error("one EtherCAT backend per process: its frame storage is already taken")]
    StorageTaken,
    #[error(
        "the emergency-stop input is on slave {slave}, which is none of the joints' drives \
         (robot.toml's [ethercat] estop_input.slave)"
    )]
    EstopNotOnADrive { slave: u16 },
    #[error(
        "no EtherCAT slave answered on `{interface}` ({detail}): is the segment connected and powered?"
    )]
    NoAnswer { interface: String, detail: String },
    #[error(
        "the bus on `{interface}` has {found} slave(s); robot.toml's [ethercat] puts joint \
         {joint}'s drive at position {slave} (0 = first after the master): no drive there"
    )]
    MissingDrive {
        interface: String,
        found: usize,
        slave: u16,
        joint: usize,
    },
    #[error(
        "the bus on `{interface}` has {found} slaves; robot.toml's [ethercat] names 4 drives \
         (one per joint) and nothing else"
    )]
    ExtraSlaves { interface: String, found: usize },
    #[error(
        "slave {slave} ({name}) maps {inputs} input and {outputs} output bytes; a CST drive for \
         r4 maps {} and {} (statusword, mode, position, velocity, torque, error code, \
         digital inputs / controlword, mode, target torque, digital outputs)",
        TxPdo::LEN,
        RxPdo::LEN
    )]
    NotACstDrive {
        slave: u16,
        name: String,
        inputs: usize,
        outputs: usize,
    },
    #[error("slave {slave} ({name}) stuck in {state} on the way to {wanted}{al}")]
    Stuck {
        slave: u16,
        name: String,
        state: String,
        wanted: &'static str,
        al: String,
    },
    #[error("bringing the bus to {wanted}: {detail}")]
    Transition {
        wanted: &'static str,
        detail: String,
    },
    #[error(
        "drive at slave {slave} (joint {joint}) is in fault, error code {code:#06x}: check the \
         drive, then start again with --reset-drive-faults (of r4-driver or r4 run)"
    )]
    DriveInFault { slave: u16, joint: usize, code: u16 },
    #[error(
        "drive at slave {slave} (joint {joint}) did not reach Operation Enabled in cyclic \
         synchronous torque mode (statusword {statusword:#06x})"
    )]
    NotEnabled {
        slave: u16,
        joint: usize,
        statusword: u16,
    },
    #[error("EtherCAT: {0}")]
    Bus(BusFault),
}

/// Arming the drives' sync-manager watchdog failed (right before the first tick).
#[derive(Debug, thiserror::Error)]
pub enum WatchdogError {
    #[error("reading the watchdog divider timed out")]
    DividerTimedOut,
    #[error("reading the watchdog divider: {0}")]
    Divider(#[source] ethercrab::error::Error),
    #[error("arming the watchdog timed out")]
    ArmTimedOut,
    #[error("arming the watchdog (every slave must take the broadcast write): {0}")]
    Arm(#[source] ethercrab::error::Error),
}

/// A step of the bus's way down from OP at shutdown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DownStep {
    LeaveOp,
    PreOp,
    Init,
}

impl std::fmt::Display for DownStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DownStep::LeaveOp => "leaving OP",
            DownStep::PreOp => "going to PRE-OP",
            DownStep::Init => "going to INIT",
        })
    }
}

/// Taking the bus out of OP failed at one step.
#[derive(Debug, thiserror::Error)]
pub enum LeaveOpError {
    #[error("timed out {0}")]
    TimedOut(DownStep),
    #[error("{step}: {source}")]
    Failed {
        step: DownStep,
        source: ethercrab::error::Error,
    },
}

/// What is known of each slave, for naming it in errors after a failed transition.
struct Known {
    address: u16,
    name: String,
}

/// The bus in OP: the MainDevice, the group, the link and the slaves' station addresses.
pub(crate) type Up = (&'static MainDevice<'static>, OpGroup, Link, Vec<u16>);

pub(crate) fn bring_up(o: &Options) -> Result<Up, BringUpError> {
    let iface_err = |message: String| BringUpError::Interface {
        interface: o.interface.clone(),
        message,
    };
    let sock = RawSocket::open(&o.interface).map_err(|e| iface_err(e.to_string()))?;
    let (tx, rx, pdu_loop) = STORAGE
        .try_split()
        .map_err(|_| BringUpError::StorageTaken)?;
    let md: &'static MainDevice<'static> = Box::leak(Box::new(MainDevice::new(
        pdu_loop,
        Timeouts {
            state_transition: o.state_timeout,
            pdu: BRING_UP_PDU_TIMEOUT,
            eeprom: BRING_UP_PDU_TIMEOUT,
            wait_loop_delay: Duration::from_millis(1),
            ..Timeouts::default()
        },
        MainDeviceConfig::default(),
    )));
    let mut link = Link::new(sock, tx, rx);
    let long = Instant::now() + o.state_timeout * 4;
    let group = link
        .run(
            md.init_single_group::<MAX_SLAVES, PDI_LEN>(ethercrab::std::ethercat_now),
            long,
        )
        .ok_or_else(|| no_answer(o, "no answer within the state timeout".into()))?
        .map_err(|e| no_answer(o, e.to_string()))?;
    check_slaves(o, group.len())?;
    let known: Vec<Known> = group
        .iter(md)
        .map(|sd| Known {
            address: sd.configured_address(),
            name: sd.name().to_string(),
        })
        .collect();
    // Off until the driver's first tick (`Drives::start`): its set-up takes longer than a
    // watchdog period.
    let addresses: Vec<u16> = known.iter().map(|k| k.address).collect();
    set_watchdogs(md, &mut link, &addresses, None)?;
    let deadline = || Instant::now() + o.state_timeout * 2;
    let group = step(
        &mut link,
        md,
        &known,
        "PRE-OP",
        group.into_pre_op_pdi(md),
        deadline(),
    )?;
    for (pos, sd) in group.iter(md).enumerate() {
        let io = sd.io_raw();
        let (i, out) = (io.inputs().len(), io.outputs().len());
        if i != TxPdo::LEN || out != RxPdo::LEN {
            return Err(BringUpError::NotACstDrive {
                slave: pos as u16,
                name: known[pos].name.clone(),
                inputs: i,
                outputs: out,
            });
        }
    }
    let group = step(
        &mut link,
        md,
        &known,
        "SAFE-OP",
        group.into_safe_op(md),
        deadline(),
    )?;
    let group = step(
        &mut link,
        md,
        &known,
        "OP",
        group.request_into_op(md),
        deadline(),
    )?;
    wait_for_op(md, &mut link, &group, &known, o)?;
    Ok((md, group, link, addresses))
}

fn no_answer(o: &Options, detail: String) -> BringUpError {
    BringUpError::NoAnswer {
        interface: o.interface.clone(),
        detail,
    }
}

fn check_slaves(o: &Options, found: usize) -> Result<(), BringUpError> {
    for (i, j) in o.joints.iter().enumerate() {
        if j.slave_position as usize >= found {
            return Err(BringUpError::MissingDrive {
                interface: o.interface.clone(),
                found,
                slave: j.slave_position,
                joint: i + 1,
            });
        }
    }
    if found > o.joints.len() {
        return Err(BringUpError::ExtraSlaves {
            interface: o.interface.clone(),
            found,
        });
    }
    Ok(())
}

/// Runs one transition; on failure, finds the slave that did not follow.
fn step<T>(
    link: &mut Link,
    md: &'static MainDevice<'static>,
    known: &[Known],
    wanted: &'static str,
    fut: impl std::future::Future<Output = Result<T, ethercrab::error::Error>>,
    deadline: Instant,
) -> Result<T, BringUpError> {
    match link.run(fut, deadline) {
        Some(Ok(g)) => Ok(g),
        Some(Err(e)) => Err(diagnose(md, link, known, wanted, e.to_string())),
        None => Err(diagnose(md, link, known, wanted, "timed out".into())),
    }
}

fn al_state_name(s: u16) -> String {
    match s & 0x0F {
        1 => "INIT".into(),
        2 => "PRE-OP".into(),
        3 => "BOOT".into(),
        4 => "SAFE-OP".into(),
        8 => "OP".into(),
        x => format!("AL state {x:#x}"),
    }
}

fn wanted_bits(wanted: &str) -> u16 {
    match wanted {
        "PRE-OP" => 2,
        "SAFE-OP" => 4,
        "OP" => 8,
        _ => 1,
    }
}

/// Reads every slave's AL status and status code; the first one not in `wanted` is named.
fn diagnose(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    known: &[Known],
    wanted: &'static str,
    detail: String,
) -> BringUpError {
    for (pos, k) in known.iter().enumerate() {
        let until = Instant::now() + Duration::from_millis(100);
        let status = link.run(
            Command::fprd(k.address, REG_AL_STATUS).receive::<u16>(md),
            until,
        );
        let Some(Ok(status)) = status else {
            return BringUpError::Stuck {
                slave: pos as u16,
                name: k.name.clone(),
                state: "no answer".into(),
                wanted,
                al: String::new(),
            };
        };
        if status & 0x0F != wanted_bits(wanted) || status & 0x10 != 0 {
            let code = link
                .run(
                    Command::fprd(k.address, REG_AL_STATUS_CODE).receive::<u16>(md),
                    Instant::now() + Duration::from_millis(100),
                )
                .and_then(|r| r.ok());
            let al = match code {
                Some(c) if c != 0 => {
                    format!(": AL status code {}", ethercrab::AlStatusCode::from(c))
                }
                _ => String::new(),
            };
            return BringUpError::Stuck {
                slave: pos as u16,
                name: k.name.clone(),
                state: al_state_name(status),
                wanted,
                al,
            };
        }
    }
    BringUpError::Transition { wanted, detail }
}

/// Sets each slave's process-data watchdog (register 0x0420, in units of the divider 0x0400);
/// `None` turns it off. `addresses` are the slaves' configured station addresses.
pub(crate) fn set_watchdogs(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    addresses: &[u16],
    watchdog: Option<Duration>,
) -> Result<(), BringUpError> {
    for (pos, &address) in addresses.iter().enumerate() {
        let fail = |detail: String| BringUpError::Transition {
            wanted: "OP",
            detail: format!("setting slave {pos}'s watchdog: {detail}"),
        };
        let until = Instant::now() + BRING_UP_PDU_TIMEOUT;
        let divider = link
            .run(
                Command::fprd(address, REG_WATCHDOG_DIVIDER).receive::<u16>(md),
                until,
            )
            .ok_or_else(|| fail("timed out".into()))?
            .map_err(|e| fail(e.to_string()))?;
        // One watchdog unit is (divider + 2) / 25 MHz.
        let unit_ns = (divider as u64 + 2) * 40;
        let units = match watchdog {
            None => 0,
            Some(w) => (w.as_nanos() as u64 / unit_ns).clamp(1, u16::MAX as u64) as u16,
        };
        link.run(
            Command::fpwr(address, REG_WATCHDOG_PD).send(md, units),
            Instant::now() + BRING_UP_PDU_TIMEOUT,
        )
        .ok_or_else(|| fail("timed out".into()))?
        .map_err(|e| fail(e.to_string()))?;
    }
    Ok(())
}

/// The watchdog register value (0x0420) for `watchdog`, from slave `address`'s divider.
pub(crate) fn watchdog_units(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    address: u16,
    watchdog: Duration,
) -> Result<u16, WatchdogError> {
    let divider = link
        .run(
            Command::fprd(address, REG_WATCHDOG_DIVIDER).receive::<u16>(md),
            Instant::now() + BRING_UP_PDU_TIMEOUT,
        )
        .ok_or(WatchdogError::DividerTimedOut)?
        .map_err(WatchdogError::Divider)?;
    // One watchdog unit is (divider + 2) / 25 MHz.
    let unit_ns = (divider as u64 + 2) * 40;
    Ok((watchdog.as_nanos() as u64 / unit_ns).clamp(1, u16::MAX as u64) as u16)
}

/// One broadcast write of the watchdog register to every slave; each must count it.
pub(crate) fn arm_watchdogs(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    units: u16,
    slaves: usize,
) -> Result<(), WatchdogError> {
    link.run(
        Command::bwr(REG_WATCHDOG_PD)
            .with_wkc(slaves as u16)
            .send_receive_slice(md, units),
        Instant::now() + BRING_UP_PDU_TIMEOUT,
    )
    .ok_or(WatchdogError::ArmTimedOut)?
    .map_err(WatchdogError::Arm)?;
    Ok(())
}

/// Exchanges process data (outputs all zero: drives disabled) until every slave reports OP.
fn wait_for_op(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    group: &OpGroup,
    known: &[Known],
    o: &Options,
) -> Result<(), BringUpError> {
    let end = Instant::now() + o.state_timeout;
    while Instant::now() < end {
        let r = link.run(group.tx_rx(md), Instant::now() + BRING_UP_PDU_TIMEOUT);
        if let Some(Ok(resp)) = r
            && resp.subdevice_states.len() == known.len()
            && resp
                .subdevice_states
                .iter()
                .all(|s| *s == ethercrab::SubDeviceState::Op)
        {
            return Ok(());
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    Err(diagnose(md, link, known, "OP", "timed out".into()))
}

/// OP → SAFE-OP → PRE-OP → INIT (the drives are already switch on disabled).
pub(crate) fn leave_op(
    md: &'static MainDevice<'static>,
    link: &mut Link,
    group: SubDeviceGroupOp,
    timeout: Duration,
) -> Result<(), LeaveOpError> {
    let until = || Instant::now() + timeout;
    let failed = |step| move |source| LeaveOpError::Failed { step, source };
    let g = link
        .run(group.into_safe_op(md), until())
        .ok_or(LeaveOpError::TimedOut(DownStep::LeaveOp))?
        .map_err(failed(DownStep::LeaveOp))?;
    let g = link
        .run(g.into_pre_op(md), until())
        .ok_or(LeaveOpError::TimedOut(DownStep::PreOp))?
        .map_err(failed(DownStep::PreOp))?;
    link.run(g.into_init(md), until())
        .ok_or(LeaveOpError::TimedOut(DownStep::Init))?
        .map_err(failed(DownStep::Init))?;
    Ok(())
}

type SubDeviceGroupOp = ethercrab::SubDeviceGroup<MAX_SLAVES, PDI_LEN, ethercrab::DefaultLock, Op>;
