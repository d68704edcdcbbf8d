//! The emulator against the real, unmodified ethercrab 0.7 MainDevice: `r4-ecat-sim` runs in
//! its own network namespace at the far end of a veth pair, ethercrab here on the near end.
//! Root only (namespaces, raw sockets) and tshark: without them a test fails, naming what is
//! missing (README's test command, tools/test.sh, runs as root and installs tshark).
//!
//! The tests run one at a time (the machine has 2 cores, and ethercrab's PDU timeout is 30 ms).

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ethercrab::error::Error;
use ethercrab::std::{ethercat_now, tx_rx_task};
use ethercrab::subdevice_group::Op;
use ethercrab::{
    AlStatusCode, MainDevice, MainDeviceConfig, PduStorage, SubDeviceGroup, SubDeviceState,
    Timeouts,
};
use futures_lite::future::block_on;
use r4_cia402::{JointDrive, MODE_CST, PowerState, RxPdo, TxPdo, next_controlword};
use r4_config::ConfigSource;
use r4_ecat_sim::sii::{ORDER_NAME, PRODUCT_CODE, REVISION, VENDOR_ID};
use r4_model::Vector4;
use r4_plant::{Hardware, SimPlant};
use r4_system_tests::need;
use r4_wire::VirtualWire;

const MAX_SUBDEVICES: usize = 8;
const MAX_PDI: usize = 128;
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);
type Storage = PduStorage<MAX_FRAMES, MAX_PDU_DATA>;
type Group = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, ethercrab::DefaultLock, Op>;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// One emulated segment at a time; fails the test unless it runs as root.
fn serialised() -> MutexGuard<'static, ()> {
    need::root("network namespaces, veth pairs, raw sockets");
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The emulator running in a namespace of its own wire.
struct Sim {
    child: Child,
    dir: PathBuf,
    wire: VirtualWire,
}

impl Sim {
    fn start(args: &[&str]) -> Sim {
        let wire = VirtualWire::create(&VirtualWire::unique_tag()).expect("virtual wire");
        let dir = std::env::temp_dir().join(format!("r4-ecat-sim-{}", wire.namespace()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut child = wire
            .command(env!("CARGO_BIN_EXE_r4-ecat-sim"))
            .args(["--interface", wire.sim_interface()])
            .arg("--pcap")
            .arg(dir.join("capture.pcap"))
            .arg("--control")
            .arg(dir.join("control.sock"))
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start r4-ecat-sim");
        let (tx, rx) = mpsc::channel();
        let out = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx.recv_timeout(Duration::from_secs(20));
        let want = format!("r4-ecat-sim: ready on {}", wire.sim_interface());
        assert!(
            line.as_deref().is_ok_and(|l| l.starts_with(&want)),
            "no ready line from the emulator: {line:?}"
        );
        Sim { child, dir, wire }
    }

    /// One control command; its answer.
    fn control(&self, command: &str) -> String {
        let me = self.dir.join(format!("client-{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&me);
        let s = UnixDatagram::bind(&me).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        s.send_to(command.as_bytes(), self.dir.join("control.sock"))
            .unwrap();
        let mut buf = [0u8; 2048];
        let n = s.recv(&mut buf).expect("an answer from the control socket");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    /// SIGTERM, then its exit status and its capture (removed with the `Sim`).
    fn stop(&mut self) -> (ExitStatus, PathBuf) {
        // SAFETY: the pid is our child's (`ip netns exec` execs the emulator in place).
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "r4-ecat-sim ignored SIGTERM");
            std::thread::sleep(Duration::from_millis(10));
        };
        (status, self.dir.join("capture.pcap"))
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        // A failed test leaves its capture for a look.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        } else {
            eprintln!("the emulator's capture: {}", self.dir.display());
        }
    }
}

/// A MainDevice on `interface`, its TX/RX task on a thread of its own.
fn master(storage: &'static Storage, interface: &str) -> &'static MainDevice<'static> {
    let (tx, rx, pdu_loop) = storage.try_split().expect("storage split once");
    let task = tx_rx_task(interface, tx, rx).expect("raw socket on the master's end");
    std::thread::spawn(move || block_on(task));
    // ethercrab's defaults (30 ms a PDU, 10 ms an EEPROM read) are tight for a debug-built
    // test process on a shared 2-core machine: the master itself has been seen to send its
    // next datagram 13 ms after the emulator's answer.
    let timeouts = Timeouts {
        wait_loop_delay: Duration::from_millis(1),
        pdu: Duration::from_millis(200),
        eeprom: Duration::from_millis(200),
        ..Timeouts::default()
    };
    Box::leak(Box::new(MainDevice::new(
        pdu_loop,
        timeouts,
        MainDeviceConfig::default(),
    )))
}

type PreOpGroup = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI>;

/// init_single_group (to PRE-OP), then each slave's sync-manager watchdog time (×100 µs;
/// 0 = off, as a lockstep master sets it).
fn init(md: &'static MainDevice<'static>, watchdog: &[u16]) -> PreOpGroup {
    let group = block_on(md.init_single_group::<MAX_SUBDEVICES, MAX_PDI>(ethercat_now))
        .expect("init_single_group");
    assert_eq!(group.len(), watchdog.len(), "slaves found");
    for (sd, &w) in group.iter(md).zip(watchdog) {
        block_on(sd.register_write(0x0420u16, w)).expect("watchdog time");
    }
    group
}

/// One process-data cycle: `outs` written, tx_rx, every drive's inputs.
fn cycle(md: &'static MainDevice<'static>, g: &Group, outs: &[RxPdo]) -> (u16, Vec<TxPdo>) {
    for (sd, o) in g.iter(md).zip(outs) {
        let mut out = sd.outputs_raw_mut();
        o.pack((&mut out[..]).try_into().expect("9 output bytes"));
    }
    let r = block_on(g.tx_rx(md)).expect("tx_rx");
    let tx = g
        .iter(md)
        .map(|sd| TxPdo::unpack(sd.inputs_raw()[..].try_into().expect("19 input bytes")))
        .collect();
    (r.working_counter, tx)
}

fn state(t: &TxPdo) -> PowerState {
    PowerState::from_statusword(t.statusword).expect("a valid statusword")
}

fn outputs(tx: &[TxPdo], torque: i16) -> Vec<RxPdo> {
    tx.iter()
        .map(|t| RxPdo {
            controlword: next_controlword(state(t), false).bits(),
            mode: MODE_CST,
            target_torque: torque,
            digital_outputs: 0,
        })
        .collect()
}

fn all_enabled(tx: &[TxPdo]) -> bool {
    tx.iter().all(|t| state(t) == PowerState::OperationEnabled)
}

/// tshark's output lines for a display filter over a capture.
fn tshark(pcap: &Path, filter: &str) -> Vec<String> {
    let out = Command::new(need::tool("tshark", "tshark"))
        .arg("-r")
        .arg(pcap)
        .args(["-Y", filter])
        .stderr(Stdio::null())
        .output()
        .expect("run tshark to decode the capture");
    assert!(out.status.success(), "tshark -Y {filter} failed");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(String::from)
        .collect()
}

fn check_capture(pcap: &Path) {
    assert_eq!(tshark(pcap, "_ws.malformed"), Vec::<String>::new());
    assert!(tshark(pcap, "ecat").len() > 100, "EtherCAT frames captured");
    assert!(
        !tshark(pcap, "ecat.cmd == 12").is_empty(),
        "LRW frames captured"
    );
}

fn reference_plant() -> (SimPlant, [JointDrive; 4]) {
    let src = ConfigSource::builtin();
    let robot = src.robot().unwrap();
    let scenario = src.scenario(r4_config::DEFAULT_SCENARIO, &robot).unwrap();
    let plant = SimPlant::new(scenario.plant_params(&robot)).unwrap();
    (plant, robot.ethercat.unwrap().joints())
}

/// What init_single_group found: the four drives' identities, names, addresses, no DC, and
/// the watchdog time the master wrote.
fn check_identities(md: &'static MainDevice<'static>, group: &PreOpGroup) {
    for (i, sd) in group.iter(md).enumerate() {
        let id = sd.identity();
        assert_eq!(sd.name(), ORDER_NAME);
        assert_eq!(
            (id.vendor_id, id.product_id, id.revision, id.serial),
            (VENDOR_ID, PRODUCT_CODE, REVISION, i as u32 + 1)
        );
        assert_eq!(sd.configured_address(), 0x1000 + i as u16);
        assert!(!sd.dc_support().any(), "no distributed clocks");
        let wd: u16 = block_on(sd.register_read(0x0420u16)).unwrap();
        assert_eq!(wd, 0);
    }
}

/// The emulator's plant replayed here: `forced` gets the frames' torques, `free` none.
struct Replay {
    forced: SimPlant,
    free: SimPlant,
    joints: [JointDrive; 4],
}

impl Replay {
    fn new() -> Replay {
        let (forced, joints) = reference_plant();
        Replay {
            forced,
            free: reference_plant().0,
            joints,
        }
    }

    /// One step of both with `pm` per mille on every joint; the forced plant's encoders.
    fn step(&mut self, pm: i16) -> Vec<i32> {
        let tau = Vector4::from_fn(|j, _| self.joints[j].permille_to_nm(pm));
        self.forced.write(&tau).unwrap();
        self.free.write(&Vector4::zeros()).unwrap();
        self.counts()
    }

    fn counts(&mut self) -> Vec<i32> {
        let q = self.forced.read();
        (0..4).map(|j| self.joints[j].rad_to_counts(q[j])).collect()
    }
}

/// The enable sequence with zero torque: until every drive is enabled the joints are braked,
/// and the frame that enables the last one is the first step.
fn enable_in_lockstep(md: &'static MainDevice<'static>, g: &Group, r: &mut Replay) -> Vec<TxPdo> {
    let start = r.counts();
    let (_, mut tx) = cycle(md, g, &[RxPdo::default(); 4]);
    for _ in 0..10 {
        if all_enabled(&tx) {
            return tx;
        }
        let (wkc, next) = cycle(md, g, &outputs(&tx, 0));
        assert_eq!(wkc, 12, "4 × (read + 2 × write)");
        let expect = if all_enabled(&next) {
            r.step(0)
        } else {
            start.clone()
        };
        assert_eq!(next.iter().map(|t| t.position).collect::<Vec<_>>(), expect);
        tx = next;
    }
    panic!("not enabled: {tx:?}");
}

#[test]
fn ethercrab_brings_four_drives_to_op_and_their_torque_moves_the_joints() {
    let _one = serialised();
    static STORAGE: Storage = PduStorage::new();
    let mut sim = Sim::start(&[]);
    let md = master(&STORAGE, sim.wire.master_interface());
    // Lockstep: the master turns the sync-manager watchdog off (0x0420 = 0).
    let group = init(md, &[0; 4]);
    check_identities(md, &group);
    let group = block_on(group.into_op(md)).expect("into_op");
    for sd in group.iter(md) {
        assert_eq!((sd.inputs_raw().len(), sd.outputs_raw().len()), (19, 9));
    }
    let mut replay = Replay::new();
    let mut tx = enable_in_lockstep(md, &group, &mut replay);
    // 250 ‰ of 40 N·m on every joint for 100 cycles: each frame returns the plant's next
    // encoder reading, stepped here alike.
    let torque = 250;
    for k in 0..100 {
        let (wkc, next) = cycle(md, &group, &outputs(&tx, torque));
        let counts = replay.step(torque);
        assert_eq!(
            next.iter().map(|t| t.position).collect::<Vec<_>>(),
            counts,
            "cycle {k}"
        );
        assert!(next.iter().all(|t| t.torque == torque));
        assert_eq!(wkc, 12);
        tx = next;
        // Time is the point: a cycle period, as a master paces its process data.
        std::thread::sleep(Duration::from_micros(500));
    }
    // The right way: against the unforced plant the joints moved along the torque.
    let tau = Vector4::from_fn(|j, _| replay.joints[j].permille_to_nm(torque));
    let dq = replay.forced.read() - replay.free.read();
    assert!(tau.dot(&dq) > 0.0, "Δq {dq:?} against τ {tau:?}");
    let status = sim.control("status");
    assert!(
        status.starts_with("ok ") && status.contains("steps=101"),
        "{status}"
    );
    let (exit, pcap) = sim.stop();
    assert!(exit.success(), "SIGTERM: clean exit, got {exit:?}");
    check_capture(&pcap);
}

/// The master at OP with the drives enabled, watchdogs as `watchdog` gives them (×100 µs).
fn running(
    storage: &'static Storage,
    sim: &Sim,
    watchdog: [u16; 4],
) -> (&'static MainDevice<'static>, Group, Vec<TxPdo>) {
    let md = master(storage, sim.wire.master_interface());
    let group = block_on(init(md, &watchdog).into_op(md)).expect("into_op");
    let (_, mut tx) = cycle(md, &group, &[RxPdo::default(); 4]);
    while !all_enabled(&tx) {
        tx = cycle(md, &group, &outputs(&tx, 0)).1;
    }
    (md, group, tx)
}

/// Cycles for `d`, asserting every working counter is `wkc`; the last inputs.
fn run_for(
    md: &'static MainDevice<'static>,
    g: &Group,
    tx: Vec<TxPdo>,
    d: Duration,
    wkc: u16,
) -> Vec<TxPdo> {
    let end = Instant::now() + d;
    let mut tx = tx;
    while Instant::now() < end {
        let (w, next) = cycle(md, g, &outputs(&tx, 0));
        assert_eq!(w, wkc);
        // Slaves behind a break return nothing: keep the last inputs seen.
        for (t, n) in tx.iter_mut().zip(next) {
            if n.statusword != 0 {
                *t = n;
            }
        }
        // Time is the point: a 1 ms cycle period for `d` of wall time.
        std::thread::sleep(Duration::from_millis(1));
    }
    tx
}

#[test]
fn link_down_on_slave_2_gives_ethercrab_a_short_working_counter() {
    let _one = serialised();
    static STORAGE: Storage = PduStorage::new();
    let mut sim = Sim::start(&[]);
    // Slaves 2 and 3 watch their outputs (500 ms), 0 and 1 do not.
    let (md, group, tx) = running(&STORAGE, &sim, [0, 0, 5000, 5000]);
    let tx = run_for(md, &group, tx, Duration::from_millis(50), 12);
    assert_eq!(sim.control("link-down 2"), "ok");
    // ethercrab's tx_rx returns, with the working counter of slaves 0 and 1 only; its state
    // checks of slaves 2 and 3 come back unanswered.
    let r = block_on(group.tx_rx(md)).expect("tx_rx");
    assert_eq!(r.working_counter, 6);
    assert_eq!(
        &r.subdevice_states[..],
        [
            SubDeviceState::Op,
            SubDeviceState::Op,
            SubDeviceState::None,
            SubDeviceState::None
        ]
    );
    let tx = run_for(md, &group, tx, Duration::from_millis(50), 6);
    assert_eq!(sim.control("link-up 2"), "ok");
    let tx = run_for(md, &group, tx, Duration::from_millis(50), 12);
    // Longer than their watchdog: slaves 2 and 3 fall back to SAFE-OP, their drives fault.
    assert_eq!(sim.control("link-down 2"), "ok");
    let tx = run_for(md, &group, tx, Duration::from_millis(800), 6);
    assert_eq!(sim.control("link-up 2"), "ok");
    let (wkc, tx) = cycle(md, &group, &outputs(&tx, 0));
    assert_eq!(
        wkc, 8,
        "2 × 3, and slaves 2 and 3 serve their inputs only (+1 each)"
    );
    assert_eq!(
        (state(&tx[2]), tx[2].error_code),
        (PowerState::Fault, 0x8700)
    );
    let sd = group.subdevice(md, 2).unwrap();
    match block_on(sd.status()) {
        Err(Error::SubDevice(code)) => assert_eq!(code, AlStatusCode::SyncManagerWatchdog),
        other => panic!("slave 2: {other:?}"),
    }
    // A dropped frame is a timeout for ethercrab; the next one is answered.
    assert_eq!(sim.control("drop 1"), "ok");
    assert!(matches!(block_on(group.tx_rx(md)), Err(Error::Timeout(_))));
    // A fault on request reaches the master through the drive's inputs.
    assert_eq!(sim.control("fault 1 0x2310"), "ok");
    let (_, tx) = cycle(md, &group, &outputs(&tx, 0));
    assert_eq!(
        (state(&tx[1]), tx[1].error_code),
        (PowerState::FaultReactionActive, 0x2310)
    );
    assert!(sim.control("fault 7 1").starts_with("error: no slave 7"));
    let (exit, pcap) = sim.stop();
    assert!(exit.success());
    check_capture(&pcap);
}

#[test]
fn with_three_slaves_ethercrab_finds_three() {
    let _one = serialised();
    static STORAGE: Storage = PduStorage::new();
    let mut sim = Sim::start(&["--slaves", "3"]);
    let md = master(&STORAGE, sim.wire.master_interface());
    let group = block_on(init(md, &[0; 3]).into_op(md)).expect("into_op");
    assert_eq!(md.num_subdevices(), 3);
    let (wkc, tx) = cycle(md, &group, &[RxPdo::default(); 3]);
    assert_eq!((wkc, tx.len()), (9, 3));
    let (exit, _) = sim.stop();
    assert!(exit.success());
}

#[test]
fn a_slave_that_never_goes_to_op_is_reported_with_its_al_status_code() {
    let _one = serialised();
    static STORAGE: Storage = PduStorage::new();
    let mut sim = Sim::start(&["--never-op", "1"]);
    let md = master(&STORAGE, sim.wire.master_interface());
    let group = block_on(init(md, &[0; 4]).into_safe_op(md)).expect("into_safe_op");
    let group = block_on(group.request_into_op(md)).expect("the OP request is written");
    assert!(matches!(
        block_on(md.wait_for_state(SubDeviceState::Op)),
        Err(Error::StateTransition)
    ));
    match block_on(group.subdevice(md, 1).unwrap().status()) {
        Err(Error::SubDevice(code)) => assert_eq!(code, AlStatusCode::NoValidOutputs),
        other => panic!("slave 1: {other:?}"),
    }
    let sd = group.subdevice(md, 0).unwrap();
    assert_eq!(block_on(sd.status()).unwrap().0, SubDeviceState::Op);
    let (exit, _) = sim.stop();
    assert!(exit.success());
}
