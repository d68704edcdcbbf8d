//! On demand (`cargo test --release -p r4-system-tests --test soak -- --ignored --nocapture`):
//! a ten-minute real-time soak with the logger attached, and the logger's cost per message for
//! each compression. Both print their figures (BENCHMARKS.md, "Logger"); the soak asserts that
//! no sample was lost, nothing asserts a time.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use r4_system_tests::*;

#[test]
#[ignore = "ten minutes of real time; run on demand"]
fn ten_minutes_of_real_time_with_the_logger_attached_lose_no_sample() {
    let secs: u64 = std::env::var("R4_SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let ns = unique_namespace("soak");
    let dir = TempDir::new("soak");
    let base = dir.join("soak.mcap");
    let _ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let _ff = Daemon::start("r4-controller", &ns, &["--name", "feedforward"]);
    let _tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    // Logging first, so it sees every tick from 0; rotating every minute.
    let logger = Daemon::start(
        "r4-logger",
        &ns,
        &["--out", &base.display().to_string(), "--rotate-s", "60"],
    );
    wait_logger_attached(&ns);
    // The driver with robot.toml's real-time settings (SCHED_FIFO, its own CPU, mlockall,
    // DMA latency), as under systemd; where they are refused it warns and goes on.
    let mut drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--activate", "adaptive"],
    );
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < Duration::from_secs(secs) {
        // Time is the point: one line of figures every ten seconds of the soak.
        std::thread::sleep(Duration::from_secs(10));
        assert!(
            drv.is_running(),
            "the driver stopped after {:?}",
            t0.elapsed()
        );
        if let Some(s) = status(&ns) {
            println!(
                "{:>4.0} s: tick {}, missed {}, logger lost {}, {} messages, {:.0} MB",
                t0.elapsed().as_secs_f64(),
                s["driver"]["tick"],
                s["driver"]["missed_ticks"],
                s["logger"]["lost_total"],
                s["logger"]["samples_written"],
                s["logger"]["bytes_written"].as_f64().unwrap_or(0.0) / 1e6
            );
            last = Some(s);
        }
    }
    let last = last.expect("r4 status answered during the soak");
    let elapsed = t0.elapsed().as_secs_f64();
    let ticks = last["driver"]["tick"].as_f64().unwrap_or(0.0);
    println!(
        "driver: {ticks} ticks in {elapsed:.0} s = {:.0} ticks/s; overruns {}, missed {}; logger: {:.2} messages per tick",
        ticks / elapsed,
        last["driver"]["overruns"],
        last["driver"]["missed_ticks"],
        last["logger"]["samples_written"].as_f64().unwrap_or(0.0) / ticks.max(1.0)
    );
    assert_eq!(
        last["logger"]["lost_total"], 0,
        "the logger lost samples: {}",
        last["logger"]
    );
    assert!(
        logger.stop(),
        "the logger did not finish cleanly on SIGTERM"
    );
    let mut parts: Vec<_> = std::fs::read_dir(&dir.path)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    parts.sort();
    let bytes: u64 = parts
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    // The last part's closing record holds the logger's final counts for the whole run.
    let rep = report_json(&[parts.last().expect("log files")]);
    println!(
        "{} files, {:.0} MB; last part: {}",
        parts.len(),
        bytes as f64 / 1e6,
        rep["files"]
    );
    assert_eq!(
        rep["logger_lost_samples"], 0,
        "the logger's closing counts report lost samples"
    );
    assert!(
        parts.len() as u64 >= secs / 60,
        "rotation every 60 s made {} files",
        parts.len()
    );
}

#[test]
#[ignore = "a measurement; run on demand"]
fn logger_cost_per_message_for_each_compression() {
    let ns = unique_namespace("bench");
    let dir = TempDir::new("bench");
    let file = dir.join("input.mcap");
    let f = file.display().to_string();
    r4_json(&[
        "run",
        "--namespace",
        &ns,
        "--log",
        &f,
        "--swap-to",
        "feedforward",
        "--swap-at-tick",
        "4000",
    ]);
    let out = Command::new(bin("r4-logger"))
        .args([
            "--bench-from",
            &f,
            "--bench-repeat",
            "20",
            "--dir",
            &dir.path.display().to_string(),
        ])
        .stdin(Stdio::null())
        .output()
        .expect("run r4-logger --bench-from");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).expect("JSON lines");
        println!(
            "{:>5} (level {}): {:>9} messages, {:6.1} bytes/message on disk ({:.1} of payload), {:6.3} µs/message, {:6.3} µs of CPU",
            v["compression"].as_str().unwrap_or("?"),
            v["level"],
            v["messages"],
            v["bytes_per_message"].as_f64().unwrap_or(0.0),
            v["payload_bytes_per_message"].as_f64().unwrap_or(0.0),
            v["write_ns_per_message"].as_f64().unwrap_or(0.0) / 1e3,
            v["write_cpu_ns_per_message"].as_f64().unwrap_or(0.0) / 1e3
        );
    }
    assert_eq!(text.lines().count(), 3);
}
