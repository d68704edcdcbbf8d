//! `r4 status` and `r4 swap`: talk to a running driver over its control service (or a remote
//! cell's bridge) through `r4_ops`, and print what it says.

use std::time::Duration;

use clap::Args;
use r4_bus::{DriverStatus, LoggerStatus, Request, controller_state, driver_mode, fallback};
use r4_ops::status::{client, fault_text};
use r4_ops::swap::{SwapOrder, swap_and_wait};

#[derive(Args)]
pub struct StatusArgs {
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub remote: r4_remote::RemoteArgs,
}

#[derive(Args)]
pub struct SwapArgs {
    /// The controller instance to activate.
    pub name: String,
    /// Blend from the outgoing command over this many ticks (default: the driver's; at most
    /// 30000, checked by `SwapOrder`, as for Foxglove's `/r4/swap`).
    #[arg(long)]
    pub blend_ticks: Option<u64>,
    /// Skip the shadow gate (the candidate's standby commands against the applied torque); the
    /// guard still watches the switch and rolls it back if a bound is crossed.
    #[arg(long)]
    pub force: bool,
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    #[arg(long)]
    pub json: bool,
    /// Give up waiting for the switch after this long, s.
    #[arg(long, default_value_t = 5.0, value_parser = r4_rt::cli::positive_seconds)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub remote: r4_remote::RemoteArgs,
}

pub fn print_status(s: &DriverStatus) {
    println!(
        "driver   tick {} ({:.3} s), {}, active: {}, fallback: {}",
        s.tick,
        s.t,
        driver_mode::label(s.mode),
        s.active,
        fallback::label(s.fallback)
    );
    println!(
        "         missed {}, rejected {}, saturated {}, overruns {}",
        s.missed_ticks, s.rejected_commands, s.saturated_commands, s.overruns
    );
    if s.backend == r4_bus::backend::ETHERCAT {
        println!(
            "robot    EtherCAT: {} slaves, {} cycles, {} working-counter errors, {} faults",
            s.bus_slaves, s.bus_cycles, s.bus_wkc_errors, s.bus_faults
        );
    } else {
        println!("robot    simulated");
    }
    if s.fault_kind != r4_bus::fault_kind::NONE {
        println!("FAULT    tick {}: {}", s.fault_tick, fault_text(s));
    }
    crate::safety::print_safety(s);
    if let Some(text) = r4_ops::status::last_swap_text(s) {
        println!(
            "         {text} ({} refused, {} rolled back so far)",
            s.swaps_refused, s.rollbacks
        );
    }
    if s.mode == driver_mode::REALTIME {
        println!(
            "         jitter µs p50 {:.1} p99 {:.1} max {:.1}; state→command µs p50 {:.1} p99 {:.1} max {:.1}",
            s.jitter_p50_ns as f64 / 1e3,
            s.jitter_p99_ns as f64 / 1e3,
            s.jitter_max_ns as f64 / 1e3,
            s.latency_p50_ns as f64 / 1e3,
            s.latency_p99_ns as f64 / 1e3,
            s.latency_max_ns as f64 / 1e3
        );
    }
    println!(
        "{:<24} {:<8} {:>12} {:>12} {:>9}  last rejection",
        "controller", "state", "valid in row", "last tick", "rejected"
    );
    for c in &s.controllers[..s.n_controllers as usize] {
        println!(
            "{:<24} {:<8} {:>12} {:>12} {:>9}  {}",
            c.name.as_str(),
            controller_state::label(c.state),
            c.consecutive_valid,
            c.last_tick,
            c.rejected,
            r4_bus::reject_reason::label(c.last_reject)
        );
    }
}

pub fn status(a: StatusArgs) -> anyhow::Result<()> {
    if let Some(mut r) = crate::remote::Remote::of(&a.remote)? {
        let (st, trajgen, logger, bridge) = crate::remote::status(&mut r)?;
        return show_status(a.json, &st, trajgen, logger, Some(bridge));
    }
    let (bus, mut c) = client(&a.namespace)?;
    let r = r4_ops::swap::Ask::ask(&mut c, Request::Status)?;
    // A logger publishes its status every 100 ms; none attached answers at once.
    let logger = r4_ops::logger::logger_status(&bus, Duration::from_millis(500))?;
    // The driver holds the last reference when the generator is gone: say so, it is why.
    let trajgen = bus.is_alive(r4_bus::services::role::TRAJGEN)?;
    show_status(a.json, &r.status, trajgen, logger, None)
}

/// Prints a status, local or remote (with the bridge's own status).
fn show_status(
    json: bool,
    st: &DriverStatus,
    trajgen: bool,
    logger: Option<LoggerStatus>,
    bridge: Option<serde_json::Value>,
) -> anyhow::Result<()> {
    if json {
        let mut v = r4_ops::status::status_json(st);
        v["trajgen"] = serde_json::json!({ "running": trajgen });
        v["logger"] = logger
            .as_ref()
            .map_or(serde_json::Value::Null, r4_ops::logger::status_json);
        if let Some(b) = bridge {
            v["bridge"] = b;
        }
        println!("{v}");
        return Ok(());
    }
    print_status(st);
    if trajgen {
        println!("trajgen  running");
    } else {
        println!("trajgen  none running: no new references (the controllers hold the last one)");
    }
    match logger {
        Some(l) => println!(
            "logger   tick {}, {} messages, {:.1} MB in file #{}; lost {} (state {}, reference {}, command {}, truth {}, status {})",
            l.tick,
            l.samples_written,
            l.bytes_written as f64 / 1e6,
            l.file_index,
            l.lost_total,
            l.lost_state,
            l.lost_reference,
            l.lost_command,
            l.lost_truth,
            l.lost_driver_status
        ),
        None => println!("logger   none attached"),
    }
    if let Some(b) = bridge {
        println!(
            "bridge   cell {}, up {:.0} s, {} tick-log messages ({:.1} MB) sent, remote operation {}",
            b["cell"].as_str().unwrap_or("?"),
            b["uptime_s"].as_f64().unwrap_or(0.0),
            b["ticklog"]["messages"],
            b["ticklog"]["bytes"].as_f64().unwrap_or(0.0) / 1e6,
            b["remote_operation"].as_str().unwrap_or("?")
        );
    }
    Ok(())
}

pub fn swap(a: SwapArgs) -> anyhow::Result<()> {
    let order = SwapOrder::new(&a.name, a.blend_ticks, a.force)?;
    let name = order.name;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let done = match crate::remote::Remote::of(&a.remote)? {
        Some(mut r) => {
            r.reach(crate::remote::REACH_TIMEOUT)?;
            swap_and_wait(
                &mut crate::remote::RemoteDriver(r.control()),
                order,
                timeout,
            )?
        }
        None => {
            let (_bus, mut c) = client(&a.namespace)?;
            swap_and_wait(&mut c, order, timeout)?
        }
    };
    let st = &done.status;
    let record = done.record();
    // The guard switched back already: the swap did not hold, and says why.
    let rolled_back = record.filter(|r| r.outcome == r4_bus::swap_outcome::ROLLED_BACK);
    let rolled_back_why = rolled_back.map(|r| {
        format!(
            "the swap to {name} was rolled back at tick {}: {}",
            r.rollback_tick,
            r.reason_text()
        )
    });
    if a.json {
        // one object: the switch's figures, and the error when the guard rolled it back
        let mut v = done.json();
        if let (Some(why), Some(o)) = (&rolled_back_why, v.as_object_mut()) {
            o.insert("error".into(), why.clone().into());
        }
        println!("{v}");
    } else if let Some(r) = rolled_back {
        println!("{}", r.sentence());
    } else {
        println!(
            "switched {} → {name} at tick {}; torque step at the switch {:.4} N·m (largest in tracking so far {:.4} N·m); {:.1} ms from request",
            record.map_or(st.last_swap_from, |r| r.from).or_hold(),
            record.map_or(st.last_swap_tick, |r| r.tick),
            st.last_swap_step_nm,
            st.max_tracking_step_nm,
            done.latency_ms
        );
        if let Some(r) = record {
            println!("{}", r.sentence());
        }
        if st.active != name {
            println!(
                "since then: active {}, fallback {}",
                st.active.or_hold(),
                fallback::label(st.fallback)
            );
        }
    }
    match rolled_back_why {
        Some(why) if a.json => Err(crate::JsonReported(why).into()),
        Some(why) => Err(anyhow::anyhow!(why)),
        None => Ok(()),
    }
}
