//! `r4 remote-probe`: what a cell's bridge costs and how late its samples are, measured on the
//! control PC itself (one clock for both ends): the driver's statuses and tick log are read at
//! once from the local bus and through the bridge over Zenoh, and each status's two arrival
//! times are compared. The bridge's own status gives its CPU time and the bytes it sent.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use clap::Args;
use r4_bus::{Bus, DriverStatus, TickLog, Topic};
use r4_remote::{RemoteArgs, Stream};
use serde_json::json;

#[derive(Args)]
pub struct ProbeArgs {
    /// The local stack the bridge publishes.
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// How long to measure, s.
    #[arg(long, default_value_t = 30.0, value_parser = r4_rt::cli::positive_seconds)]
    pub seconds: f64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Ticks in the tick-log samples of one drain.
fn ticks(stream: &mut Stream<TickLog>, seen: &mut u64) -> anyhow::Result<()> {
    stream.drain(|l| *seen += l.records().len() as u64)?;
    Ok(())
}

pub fn main(a: ProbeArgs) -> anyhow::Result<()> {
    let Some(mut r) = crate::remote::Remote::of(&a.remote)? else {
        anyhow::bail!("say which cell: --remote CELL (its bridge must publish --namespace here)");
    };
    r.reach(crate::remote::REACH_TIMEOUT)?;
    let bus = Bus::open(&a.namespace, &format!("probe-{}", std::process::id()))?;
    let mut local: Stream<DriverStatus> = bus
        .subscriber::<DriverStatus>(DriverStatus::QOS.subscriber_max_buffer_size)?
        .into();
    let mut remote = Stream::<DriverStatus>::remote(&r.session, &r.keys, 1024)?;
    let mut local_log: Stream<TickLog> = bus
        .subscriber::<TickLog>(TickLog::QOS.subscriber_max_buffer_size)?
        .into();
    let mut remote_log = Stream::<TickLog>::remote(&r.session, &r.keys, 4096)?;
    let mut bridge = r.bridge_status()?;
    let first = loop {
        if let Some(b) = bridge.poll() {
            break b.clone();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut at_local, mut lat_ms) = (HashMap::<u64, Instant>::new(), Vec::new());
    let (mut ticks_local, mut ticks_remote) = (0u64, 0u64);
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < a.seconds {
        let now = Instant::now();
        local.drain(|s| {
            at_local.insert(s.tick, now);
        })?;
        remote.drain(|s| {
            if let Some(t) = at_local.remove(&s.tick) {
                lat_ms.push(now.duration_since(t).as_secs_f64() * 1e3);
            }
        })?;
        ticks(&mut local_log, &mut ticks_local)?;
        ticks(&mut remote_log, &mut ticks_remote)?;
        at_local.retain(|_, t| now.duration_since(*t) < Duration::from_secs(5));
        std::thread::sleep(Duration::from_micros(200));
    }
    std::thread::sleep(Duration::from_millis(1100));
    let last = bridge.poll().cloned().unwrap_or(serde_json::Value::Null);
    lat_ms.sort_by(f64::total_cmp);
    let wall = t0.elapsed().as_secs_f64();
    let span = last["uptime_s"].as_f64().unwrap_or(0.0) - first["uptime_s"].as_f64().unwrap_or(0.0);
    let delta = |k: &str| {
        last[k]["bytes"].as_f64().unwrap_or(0.0) - first[k]["bytes"].as_f64().unwrap_or(0.0)
    };
    let bytes: f64 = [
        "ticklog",
        "reference",
        "driver_status",
        "logger_status",
        "events",
    ]
    .iter()
    .map(|k| delta(k))
    .sum();
    let cpu =
        last["cpu_s"].as_f64().unwrap_or(f64::NAN) - first["cpu_s"].as_f64().unwrap_or(f64::NAN);
    println!(
        "{}",
        json!({
            "seconds": wall,
            "status_latency_ms": {"p50": percentile(&lat_ms, 0.5), "p99": percentile(&lat_ms, 0.99), "max": lat_ms.last(), "n": lat_ms.len()},
            "ticks_local": ticks_local, "ticks_remote": ticks_remote,
            "ticks_lost_remote": ticks_local.saturating_sub(ticks_remote),
            "bridge_cpu_share": cpu / span,
            "bridge_mb_per_s": bytes / span / 1e6,
            "bridge_ticklog_mb_per_s": delta("ticklog") / span / 1e6,
            "bridge_input_lost_ticks": last["input_lost_ticks"],
        })
    );
    Ok(())
}
