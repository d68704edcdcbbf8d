//! `r4 bench`, the EtherCAT section (root only): on one veth pair, a raw-socket ping-pong
//! against r4-ecat-sim's echo, then the process-data round trip of the driver's backend against
//! the emulated segment (one LRW with four drives, as in every tick), then the driver's
//! per-tick cost (DriverCore holding, no controller) with the EtherCAT backend and with the
//! simulator, in the same process. Both emulators run at normal priority, like the bench.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use r4_child::ChildGroup;
use r4_config::ConfigSource;
use r4_ethercat::socket::{ETHERTYPE, RawSocket};
use r4_model::Vector4;
use r4_plant::{Hardware, SimPlant};
use r4_rt::LatencyHistogram;
use r4_stack::driver::DriverCore;
use r4_wire::VirtualWire;
use serde_json::{Value, json};

use r4_ops::emulator::{SegmentArgs, require_root, spawn_emulator};

fn summary(h: &LatencyHistogram) -> Value {
    json!({
        "p50_us": h.percentile(50.0) as f64 / 1e3,
        "p99_us": h.percentile(99.0) as f64 / 1e3,
        "max_us": h.max() as f64 / 1e3,
        "n": h.count(),
    })
}

pub fn measure(dir: &Path, quick: bool) -> anyhow::Result<Value> {
    if require_root().is_err() {
        return Ok(json!({"skipped": "needs root (network namespace, veth pair, raw sockets)"}));
    }
    let n = if quick { 5_000 } else { 50_000 };
    let wire = VirtualWire::create(&VirtualWire::unique_tag())?;
    let src = ConfigSource::builtin();
    let robot = src.robot()?;
    let scenario = src.scenario(r4_config::DEFAULT_SCENARIO, &robot)?;
    let args = |extra: &'static [String]| SegmentArgs {
        scenario: &scenario.name,
        config_dir: None,
        pcap: None,
        extra,
        realtime_beside_cpu: None,
    };
    static ECHO: std::sync::LazyLock<Vec<String>> =
        std::sync::LazyLock::new(|| vec!["--echo".to_string()]);
    let mut group = ChildGroup::new(Duration::from_secs(5));
    spawn_emulator(&wire, dir, &args(&ECHO), &mut group)?;
    let raw = raw_pingpong(wire.master_interface(), n)?;
    group.stop_all();
    let mut group = ChildGroup::new(Duration::from_secs(5));
    spawn_emulator(&wire, dir, &args(&[]), &mut group)?;
    let e = robot
        .ethercat
        .context("robot.toml has no [ethercat] table")?;
    let mut drives = r4_ethercat::Drives::open(r4_ethercat::Options {
        interface: wire.master_interface().to_string(),
        joints: e.joints(),
        state_timeout: Duration::from_millis(e.state_timeout_ms),
        watchdog: None,
        cycle_timeout: Duration::from_millis(100),
        reset_faults: false,
        estop: e.estop_input,
    })?;
    let pd = round_trips(&mut drives, n)?;
    let opts = |mode| r4_stack::sim::driver_options(&robot, &scenario, mode, 1);
    let sched = || r4_stack::sim::schedule(&scenario, &[], false);
    let mut ecat: DriverCore<Box<dyn Hardware>> = DriverCore::new(
        Box::new(drives),
        opts(r4_bus::driver_mode::LOCKSTEP),
        sched()?,
    );
    let ecat_tick = per_tick(&mut ecat, n)?;
    let plant = SimPlant::new(scenario.plant_params(&robot))?;
    let mut sim: DriverCore<Box<dyn Hardware>> = DriverCore::new(
        Box::new(plant),
        opts(r4_bus::driver_mode::LOCKSTEP),
        sched()?,
    );
    let sim_tick = per_tick(&mut sim, n)?;
    drop(ecat);
    group.stop_all();
    let ratio = pd["p50_us"].as_f64().unwrap_or(0.0) / raw["p50_us"].as_f64().unwrap_or(1.0);
    Ok(json!({
        "veth_raw_pingpong": raw,
        "process_data_round_trip": pd,
        "pd_to_raw_p50_ratio": ratio,
        "driver_tick_ethercat": ecat_tick,
        "driver_tick_sim": sim_tick,
    }))
}

/// A minimal EtherCAT frame (one NOP datagram of 2 bytes), padded to Ethernet's 60 bytes.
fn nop_frame() -> [u8; 60] {
    let mut f = [0u8; 60];
    f[0..6].copy_from_slice(&[0xFF; 6]);
    f[6..12].copy_from_slice(&[0x10; 6]);
    f[12..14].copy_from_slice(&ETHERTYPE.to_be_bytes());
    // EtherCAT header: length 14 (10 header + 2 data + 2 wkc), type 1 (datagrams).
    let len: u16 = 14 | (1 << 12);
    f[14..16].copy_from_slice(&len.to_le_bytes());
    // Datagram: cmd 0 (NOP), index, address 0, length 2, no more datagrams.
    f[16] = 0;
    f[17] = 0x42;
    f[22..24].copy_from_slice(&2u16.to_le_bytes());
    f
}

/// Round trips of one frame through the echo, through our raw socket (the backend's).
fn raw_pingpong(interface: &str, n: usize) -> anyhow::Result<Value> {
    let sock = RawSocket::open(interface)?;
    let frame = nop_frame();
    let mut buf = [0u8; 1536];
    let mut h = LatencyHistogram::new();
    let mut lost = 0u64;
    for _ in 0..n {
        let t0 = Instant::now();
        sock.send(&frame)?;
        let deadline = t0 + Duration::from_millis(100);
        loop {
            match sock.recv_spinning(&mut buf, deadline, t0 + Duration::from_micros(150)) {
                Ok(Some(k)) if k >= 18 && buf[6] == 0x12 && buf[17] == 0x42 => {
                    h.record(t0.elapsed().as_nanos() as u64);
                    break;
                }
                Ok(Some(_)) => continue,
                _ => {
                    lost += 1;
                    break;
                }
            }
        }
    }
    let mut v = summary(&h);
    v["lost"] = lost.into();
    Ok(v)
}

/// Process-data exchanges at zero torque, each timed.
fn round_trips(hw: &mut impl Hardware, n: usize) -> anyhow::Result<Value> {
    let mut h = LatencyHistogram::new();
    for _ in 0..n {
        let t0 = Instant::now();
        hw.write(&Vector4::zeros())?;
        h.record(t0.elapsed().as_nanos() as u64);
    }
    Ok(summary(&h))
}

/// The driver's whole tick (begin, hold, finish: one exchange with the EtherCAT backend).
fn per_tick(core: &mut DriverCore<Box<dyn Hardware>>, n: usize) -> anyhow::Result<Value> {
    let mut h = LatencyHistogram::new();
    for _ in 0..n {
        let t0 = Instant::now();
        core.begin_tick();
        core.finish_tick()?;
        h.record(t0.elapsed().as_nanos() as u64);
    }
    Ok(summary(&h))
}

/// The section as table lines.
pub fn print(e: &Value) {
    let us = |x: &Value| format!("p50 {} µs p99 {} µs", x["p50_us"], x["p99_us"]);
    if e.get("veth_raw_pingpong").is_some() {
        println!(
            "EtherCAT on a veth to the emulated segment: raw-socket ping-pong {}; process-data round trip {} ({:.2}× the ping-pong's p50)",
            us(&e["veth_raw_pingpong"]),
            us(&e["process_data_round_trip"]),
            e["pd_to_raw_p50_ratio"].as_f64().unwrap_or(f64::NAN)
        );
        println!(
            "  driver tick (holding): ethercat {}, sim {}",
            us(&e["driver_tick_ethercat"]),
            us(&e["driver_tick_sim"])
        );
    } else {
        println!("EtherCAT: {e}");
    }
}
