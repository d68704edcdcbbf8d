//! The segment driven by a small master written here: the bring-up ethercrab performs
//! (station addresses, sync managers and FMMUs from the SII's layout, inputs first in the
//! logical image), then process-data frames.

use super::*;
use crate::esc::reg;
use crate::frame::{Pdu, build, parse};
use r4_cia402::{Controlword, MODE_CST, next_controlword};
use r4_config::ConfigSource;

const MASTER: [u8; 6] = [0x10; 6];
const IN: usize = TxPdo::LEN;
const OUT: usize = RxPdo::LEN;

fn plant_and_joints(scenario: &str) -> (SimPlant, [JointDrive; 4]) {
    let src = ConfigSource::builtin();
    let robot = src.robot().unwrap();
    let s = src.scenario(scenario, &robot).unwrap();
    let plant = SimPlant::new(s.plant_params(&robot)).unwrap();
    (plant, robot.ethercat.unwrap().joints())
}

fn segment(n: usize) -> Segment {
    let (plant, joints) = plant_and_joints(r4_config::DEFAULT_SCENARIO);
    Segment::new(n, joints, plant).unwrap()
}

/// One frame through the segment at `now_us`; the datagrams as they came back.
fn exchange_at(seg: &mut Segment, pdus: Vec<Pdu>, now_us: u64) -> Option<Vec<Pdu>> {
    let mut f = build(MASTER, &pdus);
    match seg.process(&mut f, now_us) {
        Verdict::Reply => {
            assert_eq!(
                f[6], 0x12,
                "the source address's locally administered bit is set"
            );
            Some(parse(&f).unwrap())
        }
        _ => None,
    }
}

fn one(seg: &mut Segment, pdu: Pdu) -> Pdu {
    exchange_at(seg, vec![pdu], 0).expect("answered").remove(0)
}

fn fmmu(logical: usize, len: usize, phys: u16, write: bool) -> Vec<u8> {
    let mut v = vec![0u8; 16];
    v[0..4].copy_from_slice(&(logical as u32).to_le_bytes());
    v[4..6].copy_from_slice(&(len as u16).to_le_bytes());
    v[7] = 7;
    v[8..10].copy_from_slice(&phys.to_le_bytes());
    v[11] = if write { 2 } else { 1 };
    v[12] = 1;
    v
}

fn station(i: usize) -> u16 {
    0x1000 + i as u16
}

fn request_all(seg: &mut Segment, state: AlState) -> u16 {
    one(
        seg,
        Pdu::node(cmd::BWR, 0, reg::AL_CONTROL, vec![state as u8, 0]),
    )
    .wkc
}

/// Station addresses, PRE-OP, sync managers and FMMUs, SAFE-OP, OP.
fn bring_up(seg: &mut Segment) {
    let n = seg.len();
    for i in 0..n {
        let p = Pdu::node(
            cmd::APWR,
            0u16.wrapping_sub(i as u16),
            reg::STATION_ADDRESS,
            station(i).to_le_bytes().to_vec(),
        );
        assert_eq!(one(seg, p).wkc, 1);
    }
    assert_eq!(request_all(seg, AlState::PreOp) as usize, n);
    for i in 0..n {
        let a = station(i);
        let sms = [
            (reg::SM0, vec![0x00, 0x10, OUT as u8, 0, 0x64, 0, 1, 0]),
            (reg::SM0 + 8, vec![0x00, 0x11, IN as u8, 0, 0x20, 0, 1, 0]),
            (reg::FMMU0, fmmu(IN * n + OUT * i, OUT, 0x1000, true)),
            (reg::FMMU0 + 16, fmmu(IN * i, IN, 0x1100, false)),
        ];
        for (r, data) in sms {
            assert_eq!(one(seg, Pdu::node(cmd::FPWR, a, r, data)).wkc, 1);
        }
    }
    for s in [AlState::SafeOp, AlState::Op] {
        assert_eq!(request_all(seg, s) as usize, n);
    }
}

/// The LRW of the whole image at `now_us`: its working counter and every slave's inputs.
fn pd_at(seg: &mut Segment, outs: &[RxPdo], now_us: u64) -> (u16, Vec<TxPdo>) {
    let n = seg.len();
    let mut data = vec![0u8; n * (IN + OUT)];
    for (i, o) in outs.iter().enumerate() {
        o.pack((&mut data[IN * n + OUT * i..][..OUT]).try_into().unwrap());
    }
    let r = exchange_at(seg, vec![Pdu::logical(cmd::LRW, 0, data)], now_us).expect("answered");
    let tx = (0..n)
        .map(|i| TxPdo::unpack(r[0].data[IN * i..][..IN].try_into().unwrap()))
        .collect();
    (r[0].wkc, tx)
}

fn pd(seg: &mut Segment, outs: &[RxPdo]) -> (u16, Vec<TxPdo>) {
    pd_at(seg, outs, 0)
}

fn state(t: &TxPdo) -> PowerState {
    PowerState::from_statusword(t.statusword).expect("a valid statusword")
}

/// Each drive's next step toward operation enabled, with `torque` per mille.
fn step_outputs(tx: &[TxPdo], torque: i16) -> Vec<RxPdo> {
    tx.iter()
        .map(|t| RxPdo {
            controlword: next_controlword(state(t), false).bits(),
            mode: MODE_CST,
            target_torque: torque,
            digital_outputs: 0,
        })
        .collect()
}

/// Runs the enable sequence with zero torque until every drive reports operation enabled.
fn enable(seg: &mut Segment) -> Vec<TxPdo> {
    let mut tx = pd(seg, &vec![RxPdo::default(); seg.len()]).1;
    for _ in 0..5 {
        if tx.iter().all(|t| state(t) == PowerState::OperationEnabled) {
            return tx;
        }
        tx = pd(seg, &step_outputs(&tx, 0)).1;
    }
    panic!("not enabled: {:?}", seg.status());
}

fn ready(n: usize) -> Segment {
    let mut seg = segment(n);
    bring_up(&mut seg);
    seg
}

#[test]
fn working_counters_of_node_and_broadcast_addressing() {
    let mut seg = segment(4);
    // BRD counts every slave and ORs their data; the position is incremented by each.
    let r = one(&mut seg, Pdu::node(cmd::BRD, 0, reg::TYPE, vec![0]));
    assert_eq!((r.wkc, r.data[0], r.address & 0xFFFF), (4, 0x11, 4));
    // APRD with position −2 reaches the third slave only.
    let r = one(&mut seg, Pdu::node(cmd::APRD, 0xFFFE, reg::TYPE, vec![0]));
    assert_eq!((r.wkc, r.address & 0xFFFF), (1, 2));
    // A position beyond the segment reaches none.
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::APRD, 0xFFFB, 0, vec![0])).wkc,
        0
    );
    // BWR: every slave; then each answers its own configured address.
    let w = Pdu::node(cmd::BWR, 0, reg::STATION_ADDRESS, vec![0x34, 0x12]);
    assert_eq!(one(&mut seg, w).wkc, 4);
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::APWR, 0xFFFF, 0x10, vec![7, 0])).wkc,
        1
    );
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::FPRD, 7, 0x10, vec![0, 0])).wkc,
        1
    );
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::FPRD, 0x1234, 0x10, vec![0; 2])).wkc,
        3
    );
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::FPRD, 0x5555, 0x10, vec![0; 2])).wkc,
        0
    );
    // FPRW: read +1, write +2; the old value comes back.
    let r = one(&mut seg, Pdu::node(cmd::FPRW, 7, 0x0400, vec![0x10, 0x00]));
    assert_eq!(
        (r.wkc, r.data.clone()),
        (3, 0x09C2u16.to_le_bytes().to_vec())
    );
    let r = one(&mut seg, Pdu::node(cmd::APRD, 0xFFFF, 0x0400, vec![0; 2]));
    assert_eq!(r.data, [0x10, 0x00]);
    // APRW on a read-only register: read and (ignored) write both count.
    assert_eq!(one(&mut seg, Pdu::node(cmd::APRW, 0, 0, vec![0])).wkc, 3);
    // BRW: OR of the old values, every slave writes.
    let r = one(&mut seg, Pdu::node(cmd::BRW, 0, 0x0410, vec![0x01, 0x00]));
    assert_eq!((r.wkc, r.data[0]), (12, 0xE9), "1000 = 0x03E8, | 0x01");
    // Nothing outside the address space.
    assert_eq!(
        one(&mut seg, Pdu::node(cmd::BRD, 0, 0x4000, vec![0; 4])).wkc,
        0
    );
    assert_eq!(one(&mut seg, Pdu::node(cmd::NOP, 0, 0, vec![0; 4])).wkc, 0);
}

#[test]
fn armw_and_frmw_read_at_one_slave_and_write_at_the_others() {
    let mut seg = segment(4);
    for i in 0..4u16 {
        let p = Pdu::node(
            cmd::APWR,
            0u16.wrapping_sub(i),
            0x10,
            station(i as usize).to_le_bytes().to_vec(),
        );
        one(&mut seg, p);
        let v = (0x100 * (i + 1)).to_le_bytes().to_vec();
        one(
            &mut seg,
            Pdu::node(cmd::FPWR, station(i as usize), 0x0420, v),
        );
    }
    // ARMW at position 1: slave 0 writes the frame's value, slave 1 reads, 2 and 3 write it.
    let r = one(
        &mut seg,
        Pdu::node(cmd::ARMW, 0xFFFF, 0x0420, vec![0xAA, 0x00]),
    );
    assert_eq!((r.wkc, r.data.clone()), (4, vec![0x00, 0x02]));
    let get = |seg: &mut Segment, i: usize| {
        one(seg, Pdu::node(cmd::FPRD, station(i), 0x0420, vec![0; 2])).data
    };
    assert_eq!(get(&mut seg, 0), [0xAA, 0x00]);
    assert_eq!(get(&mut seg, 1), [0x00, 0x02]);
    assert_eq!(get(&mut seg, 3), [0x00, 0x02]);
    // FRMW at station 0x1002: its value goes to the slaves after it.
    let r = one(
        &mut seg,
        Pdu::node(cmd::FRMW, station(2), 0x0420, vec![0x55, 0x00]),
    );
    assert_eq!((r.wkc, r.data.clone()), (4, vec![0x00, 0x02]));
    assert_eq!(get(&mut seg, 0), [0x55, 0x00]);
    assert_eq!(get(&mut seg, 2), [0x00, 0x02]);
}

#[test]
fn logical_working_counters_follow_the_state_of_each_slave() {
    let mut seg = ready(4);
    let image = vec![0u8; 4 * (IN + OUT)];
    let lrw = |seg: &mut Segment| one(seg, Pdu::logical(cmd::LRW, 0, image.clone())).wkc;
    assert_eq!(lrw(&mut seg), 12, "OP: read +1, write +2 per slave");
    assert_eq!(
        one(&mut seg, Pdu::logical(cmd::LRD, 0, image.clone())).wkc,
        4
    );
    assert_eq!(
        one(&mut seg, Pdu::logical(cmd::LWR, 0, image.clone())).wkc,
        4
    );
    // Only the inputs part: the write FMMUs do not match.
    assert_eq!(
        one(&mut seg, Pdu::logical(cmd::LRW, 0, vec![0; 4 * IN])).wkc,
        4
    );
    // A range no FMMU maps.
    assert_eq!(
        one(&mut seg, Pdu::logical(cmd::LRW, 0x10_0000, vec![0; 8])).wkc,
        0
    );
    // One slave back in SAFE-OP: its outputs are not served, its inputs are.
    let p = Pdu::node(
        cmd::FPWR,
        station(1),
        reg::AL_CONTROL,
        vec![AlState::SafeOp as u8, 0],
    );
    one(&mut seg, p);
    assert_eq!(lrw(&mut seg), 10);
    // All in PRE-OP: nothing is served.
    request_all(&mut seg, AlState::PreOp);
    assert_eq!(lrw(&mut seg), 0);
}

#[test]
fn fmmus_map_logical_ranges_to_each_slaves_physical_memory() {
    let mut seg = segment(3);
    for i in 0..3 {
        let p = Pdu::node(
            cmd::APWR,
            0u16.wrapping_sub(i as u16),
            0x10,
            station(i).to_le_bytes().to_vec(),
        );
        one(&mut seg, p);
    }
    // Slave i: 4 bytes at logical 0x100 + 4i written to its RAM 0x1800, and its AL status
    // register read into logical 0x200 + 2i (a status FMMU).
    for i in 0..3 {
        let w = fmmu(0x100 + 4 * i, 4, 0x1800, true);
        one(&mut seg, Pdu::node(cmd::FPWR, station(i), reg::FMMU0, w));
        let r = fmmu(0x200 + 2 * i, 2, reg::AL_STATUS, false);
        one(
            &mut seg,
            Pdu::node(cmd::FPWR, station(i), reg::FMMU0 + 16, r),
        );
    }
    // An LWR from 0x102 to 0x10A covers the end of slave 0's range, all of slave 1's and the
    // start of slave 2's.
    let r = one(&mut seg, Pdu::logical(cmd::LWR, 0x102, (1..=8).collect()));
    assert_eq!(r.wkc, 3);
    let ram = |seg: &mut Segment, i: usize| {
        one(seg, Pdu::node(cmd::FPRD, station(i), 0x1800, vec![0; 4])).data
    };
    assert_eq!(ram(&mut seg, 0), [0, 0, 1, 2]);
    assert_eq!(ram(&mut seg, 1), [3, 4, 5, 6]);
    assert_eq!(ram(&mut seg, 2), [7, 8, 0, 0]);
    // The status FMMUs: one LRD collects the three AL status words; unmapped bytes stay.
    let p = Pdu::node(
        cmd::FPWR,
        station(1),
        reg::AL_CONTROL,
        vec![AlState::PreOp as u8, 0],
    );
    one(&mut seg, p);
    let r = one(&mut seg, Pdu::logical(cmd::LRD, 0x1FF, vec![0xEE; 8]));
    assert_eq!(r.wkc, 3);
    assert_eq!(r.data, [0xEE, 1, 0, 2, 0, 1, 0, 0xEE]);
}

#[test]
fn no_physics_step_until_all_four_drives_are_enabled() {
    let mut seg = ready(4);
    let start: Vec<i32> = (0..4).map(|i| seg.slave(i).drive.position()).collect();
    let mut tx = pd(&mut seg, &[RxPdo::default(); 4]).1;
    // Three drives follow the enable sequence with torque; the fourth stays at shutdown.
    for _ in 0..6 {
        let mut outs = step_outputs(&tx, 300);
        outs[3].controlword = Controlword::Shutdown.bits();
        tx = pd(&mut seg, &outs).1;
        assert_eq!(seg.stats.steps, 0, "braked while a drive is not enabled");
    }
    assert_eq!(tx.iter().map(|t| t.position).collect::<Vec<_>>(), start);
    assert_eq!(
        tx.iter().map(|t| t.torque).collect::<Vec<_>>(),
        [300, 300, 300, 0]
    );
    // The fourth follows (switch on, then enable operation): the frame that enables it is
    // the first step.
    tx = pd(&mut seg, &step_outputs(&tx, 300)).1;
    assert_eq!(
        (state(&tx[3]), seg.stats.steps),
        (PowerState::SwitchedOn, 0)
    );
    tx = pd(&mut seg, &step_outputs(&tx, 300)).1;
    assert_eq!(
        (state(&tx[3]), seg.stats.steps),
        (PowerState::OperationEnabled, 1)
    );
    assert_ne!(tx.iter().map(|t| t.position).collect::<Vec<_>>(), start);
}

#[test]
fn exactly_one_step_per_process_data_frame_and_none_without_one() {
    let mut seg = ready(4);
    let tx = enable(&mut seg);
    let steps = seg.stats.steps;
    let outs = step_outputs(&tx, 100);
    let mut image = vec![0u8; 4 * (IN + OUT)];
    for (i, o) in outs.iter().enumerate() {
        o.pack((&mut image[4 * IN + OUT * i..][..OUT]).try_into().unwrap());
    }
    // Two LRWs in one frame: one step.
    let two = vec![
        Pdu::logical(cmd::LRW, 0, image.clone()),
        Pdu::logical(cmd::LRW, 0, image.clone()),
    ];
    let r = exchange_at(&mut seg, two, 0).unwrap();
    assert_eq!((r[0].wkc, r[1].wkc, seg.stats.steps), (12, 12, steps + 1));
    // Reads only, or node-addressed writes of the outputs: no step.
    one(&mut seg, Pdu::logical(cmd::LRD, 0, image.clone()));
    for i in 0..4 {
        let p = Pdu::node(
            cmd::FPWR,
            station(i),
            0x1000,
            image[4 * IN + OUT * i..][..OUT].to_vec(),
        );
        assert_eq!(one(&mut seg, p).wkc, 1);
    }
    assert_eq!(seg.stats.steps, steps + 1);
    // An LWR of the outputs steps; an LRW of only three drives' outputs does not.
    one(&mut seg, Pdu::logical(cmd::LWR, 0, image.clone()));
    assert_eq!(seg.stats.steps, steps + 2);
    one(
        &mut seg,
        Pdu::logical(cmd::LRW, 0, image[..4 * IN + 3 * OUT].to_vec()),
    );
    assert_eq!(seg.stats.steps, steps + 2);
    for k in 1..=5 {
        pd(&mut seg, &outs);
        assert_eq!(seg.stats.steps, steps + 2 + k);
    }
}

#[test]
fn the_frame_that_carries_tau_k_returns_q_k_plus_1() {
    let mut seg = ready(4);
    let (mut reference, joints) = plant_and_joints(r4_config::DEFAULT_SCENARIO);
    let tx = enable(&mut seg);
    // The enabling frame stepped once, with zero torque.
    reference.write(&Vector4::zeros()).unwrap();
    let mut outs = step_outputs(&tx, 0);
    let torques = [250i16, -120, 80, 400];
    let mut last = tx;
    for k in 0..20 {
        for (o, &pm) in outs.iter_mut().zip(&torques) {
            o.target_torque = pm * (k % 3 - 1) as i16;
        }
        let (wkc, tx) = pd(&mut seg, &outs);
        let tau = Vector4::from_fn(|j, _| joints[j].permille_to_nm(outs[j].target_torque));
        reference.write(&tau).unwrap();
        let q = reference.read();
        for j in 0..4 {
            assert_eq!(
                tx[j].position,
                joints[j].rad_to_counts(q[j]),
                "frame {k} joint {j}"
            );
            let dv = (tx[j].position - last[j].position) as f64 / reference.params().dt;
            assert_eq!(tx[j].velocity, dv.round() as i32);
            assert_eq!(tx[j].torque, outs[j].target_torque);
        }
        assert_eq!(wkc, 12);
        last = tx;
    }
    assert_eq!(seg.plant().truth(), reference.truth());
}

#[test]
fn dropped_frames_get_no_answer_and_change_nothing() {
    let mut seg = ready(4);
    let tx = enable(&mut seg);
    let steps = seg.stats.steps;
    seg.drop_frames(2);
    let image = vec![0u8; 4 * (IN + OUT)];
    for _ in 0..2 {
        assert!(exchange_at(&mut seg, vec![Pdu::logical(cmd::LRW, 0, image.clone())], 0).is_none());
    }
    assert_eq!((seg.stats.steps, seg.stats.dropped), (steps, 2));
    assert_eq!(pd(&mut seg, &step_outputs(&tx, 0)).0, 12);
}

#[test]
fn an_injected_fault_stops_torque_and_the_physics() {
    let mut seg = ready(4);
    let tx = enable(&mut seg);
    seg.fault(2, 0x2310).unwrap();
    assert!(seg.fault(4, 1).is_err());
    let steps = seg.stats.steps;
    let (_, tx) = pd(&mut seg, &step_outputs(&tx, 200));
    assert_eq!(state(&tx[2]), PowerState::FaultReactionActive);
    assert_eq!((tx[2].error_code, tx[2].torque), (0x2310, 0));
    assert_ne!(tx[2].statusword & r4_cia402::sw::FAULT, 0);
    let (_, tx) = pd(&mut seg, &step_outputs(&tx, 200));
    assert_eq!(state(&tx[2]), PowerState::Fault);
    assert_eq!(seg.stats.steps, steps, "a faulted drive brakes the robot");
    // An operator's reset, then the sequence again.
    let mut outs = step_outputs(&tx, 0);
    outs[2].controlword = Controlword::FaultReset.bits();
    let (_, tx) = pd(&mut seg, &outs);
    assert_eq!(
        (state(&tx[2]), tx[2].error_code),
        (PowerState::SwitchOnDisabled, 0)
    );
}

#[test]
fn a_link_down_shortens_the_working_counter_and_brakes() {
    let mut seg = ready(4);
    let tx = enable(&mut seg);
    let steps = seg.stats.steps;
    seg.set_link(2, false).unwrap();
    let r = one(&mut seg, Pdu::node(cmd::BRD, 0, reg::TYPE, vec![0]));
    assert_eq!((r.wkc, r.address & 0xFFFF), (2, 2));
    let (wkc, after) = pd(&mut seg, &step_outputs(&tx, 100));
    assert_eq!(wkc, 6, "two slaves × (read + 2 × write)");
    assert_eq!(seg.stats.steps, steps);
    // The slaves behind the break return nothing: their part of the image is as sent.
    assert_eq!(after[2], TxPdo::unpack(&[0; IN]));
    // Slave 1 lost its port 1 link: its loop is closed.
    let dl = one(
        &mut seg,
        Pdu::node(cmd::FPRD, station(1), reg::DL_STATUS, vec![0; 2]),
    );
    assert_eq!(
        u16::from_le_bytes([dl.data[0], dl.data[1]]) & 0x0420,
        0x0400
    );
    seg.set_link(2, true).unwrap();
    assert_eq!(pd(&mut seg, &step_outputs(&tx, 100)).0, 12);
    assert_eq!(seg.stats.steps, steps + 1);
    // A link down before the first slave: the frame comes back as it went (no slave set the
    // source address bit), which a master does not take for an answer.
    seg.set_link(0, false).unwrap();
    let mut f = build(MASTER, &[Pdu::node(cmd::BRD, 0, 0, vec![0])]);
    assert_eq!(seg.process(&mut f, 0), Verdict::Reply);
    assert_eq!((f[6], parse(&f).unwrap()[0].wkc), (0x10, 0));
}

#[test]
fn a_slave_that_never_goes_to_op_reports_why() {
    let mut seg = segment(4);
    seg.never_op(1, true).unwrap();
    // The OP request is written to every slave (a write's working counter), not taken by all.
    bring_up(&mut seg);
    let st = one(&mut seg, Pdu::node(cmd::BRD, 0, reg::AL_STATUS, vec![0; 2]));
    assert_eq!(st.data[0], 0x08 | 0x04 | 0x10, "OP | SAFE-OP | error");
    let code = one(
        &mut seg,
        Pdu::node(cmd::FPRD, station(1), reg::AL_STATUS_CODE, vec![0; 2]),
    );
    assert_eq!(code.data, al_code::NO_VALID_OUTPUTS.to_le_bytes());
    assert!(
        seg.status().contains("slave1=SAFE-OP!0x0019"),
        "{}",
        seg.status()
    );
}

#[test]
fn a_watchdog_expiry_takes_the_slave_to_safe_op_and_its_torque_off() {
    let mut seg = ready(4);
    let tx = enable(&mut seg);
    let outs = step_outputs(&tx, 100);
    // Slave 3's watchdog at 1 ms, the others' off.
    for i in 0..4 {
        let v = if i == 3 { 10u16 } else { 0 };
        one(
            &mut seg,
            Pdu::node(
                cmd::FPWR,
                station(i),
                reg::WATCHDOG_PD,
                v.to_le_bytes().to_vec(),
            ),
        );
    }
    pd_at(&mut seg, &outs, 10_000);
    seg.poll(10_900);
    assert_eq!(pd_at(&mut seg, &outs, 10_950).0, 12, "refreshed in time");
    let steps = seg.stats.steps;
    seg.poll(12_000);
    let (wkc, tx) = pd_at(&mut seg, &outs, 12_100);
    assert_eq!(wkc, 3 * 3 + 1, "slave 3 serves its inputs only");
    assert_eq!(seg.slave(3).esc.al_state(), AlState::SafeOp);
    assert_eq!(seg.slave(3).esc.al_status_code(), al_code::SM_WATCHDOG);
    assert_eq!(
        (tx[3].error_code, tx[3].torque),
        (crate::drive::ERROR_PD_LOST, 0)
    );
    assert_eq!(seg.stats.steps, steps, "no step without slave 3's outputs");
    // The others' watchdog is off: no expiry however long.
    seg.poll(60_000_000);
    assert_eq!(seg.slave(0).esc.al_state(), AlState::Op);
}

#[test]
fn joint_1s_gripper_output_picks_and_places() {
    let (plant, joints) = plant_and_joints("pick-place-alternating");
    let mut seg = Segment::new(4, joints, plant).unwrap();
    bring_up(&mut seg);
    let tx = enable(&mut seg);
    let payload = |seg: &Segment| seg.plant().truth().unwrap().payload;
    assert_eq!(payload(&seg), 0.0);
    let mut outs = step_outputs(&tx, 0);
    let g = joints[0].slave_position as usize;
    outs[g].digital_outputs = GRIPPER_OUTPUT;
    pd(&mut seg, &outs);
    assert!(payload(&seg) > 0.0);
    // Another drive's bit 16 is not the gripper.
    outs[g].digital_outputs = 0;
    outs[(g + 1) % 4].digital_outputs = GRIPPER_OUTPUT;
    pd(&mut seg, &outs);
    assert_eq!(payload(&seg), 0.0);
}

#[test]
fn a_missing_slave_leaves_its_joint_without_a_drive() {
    let mut seg = ready(3);
    let tx = enable(&mut seg);
    assert_eq!(tx.len(), 3);
    for _ in 0..3 {
        assert_eq!(pd(&mut seg, &step_outputs(&tx, 0)).0, 9);
    }
    assert_eq!(seg.stats.steps, 0, "joint 4 has no drive: braked");
}

#[test]
fn malformed_and_foreign_frames_are_not_answered() {
    let mut seg = segment(2);
    let mut f = build(MASTER, &[Pdu::node(cmd::BRD, 0, 0, vec![0; 30])]);
    f.truncate(40);
    assert_eq!(seg.process(&mut f, 0), Verdict::Drop);
    let mut ip = build(MASTER, &[]);
    ip[12..14].copy_from_slice(&0x0800u16.to_be_bytes());
    assert_eq!(seg.process(&mut ip, 0), Verdict::Ignore);
    assert_eq!(seg.stats.malformed, 1);
}

#[test]
fn the_estop_input_reads_closed_until_pressed_and_quick_stop_brakes() {
    let mut seg = ready(4);
    assert!(
        seg.press_estop(true)
            .unwrap_err()
            .to_string()
            .contains("estop_input"),
        "nothing wired: refused"
    );
    let e = EstopInput { slave: 1, bit: 16 };
    seg.wire_estop(Some(e));
    let tx = enable(&mut seg);
    // Closed: the bit is set on its drive only (active low), and not pressed.
    let inputs: Vec<u32> = tx.iter().map(|t| t.digital_inputs).collect();
    assert_eq!(inputs, [0, 1 << 16, 0, 0]);
    assert!(!e.pressed(tx[1].digital_inputs));
    assert!(
        seg.status().contains("estop=released@1:16"),
        "{}",
        seg.status()
    );
    seg.press_estop(true).unwrap();
    let (_, tx) = pd(&mut seg, &step_outputs(&tx, 200));
    assert!(e.pressed(tx[1].digital_inputs));
    assert!(
        seg.status().contains("estop=pressed@1:16"),
        "{}",
        seg.status()
    );
    // The master's quick stop: quick stop active, torque zero, no step; then switch on
    // disabled.
    let steps = seg.stats.steps;
    let quick_stop = |tx: &[TxPdo]| -> Vec<RxPdo> {
        tx.iter()
            .map(|_| RxPdo {
                controlword: Controlword::QuickStop.bits(),
                mode: MODE_CST,
                target_torque: 0,
                digital_outputs: 0,
            })
            .collect()
    };
    let (_, tx) = pd(&mut seg, &quick_stop(&tx));
    assert!(
        tx.iter()
            .all(|t| state(t) == PowerState::QuickStopActive && t.torque == 0)
    );
    let (_, tx) = pd(&mut seg, &quick_stop(&tx));
    assert!(tx.iter().all(|t| state(t) == PowerState::SwitchOnDisabled));
    assert_eq!(seg.stats.steps, steps, "stopped drives brake the robot");
    // Released: the bit is set again, and the sequence enables the drives.
    seg.press_estop(false).unwrap();
    let tx = enable(&mut seg);
    assert!(!e.pressed(tx[1].digital_inputs));
    let enabled = seg.stats.steps;
    assert!(enabled > steps, "the physics steps again");
    let (_, _) = pd(&mut seg, &step_outputs(&tx, 10));
    assert_eq!(seg.stats.steps, enabled + 1);
}
