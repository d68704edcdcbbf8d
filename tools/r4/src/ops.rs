//! `r4 status` and `r4 swap`: talk to a running driver over its control service.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use r4_bus::{
    Bus, ControlResponse, DriverStatus, LoggerStatus, Name, Request, controller_state, driver_mode,
    fallback,
};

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

pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// Whoever answers the driver's control requests: its control service on this machine, or a
/// remote cell's bridge (remote.rs).
pub trait Ask {
    fn ask(&mut self, req: Request) -> anyhow::Result<ControlResponse>;
}

impl Ask for r4_bus::ControlClient {
    fn ask(&mut self, req: Request) -> anyhow::Result<ControlResponse> {
        Ok(self.request(req, ANSWER_TIMEOUT)?)
    }
}

pub fn client(namespace: &str) -> anyhow::Result<(Bus, r4_bus::ControlClient)> {
    act_as_stack_owner()?;
    let bus = Bus::open(namespace, &format!("tool-{}", std::process::id()))?;
    let c = bus.control_client()?;
    Ok((bus, c))
}

/// iceoryx2's state directory (its default root path; r4 ships no iceoryx2 config).
const ICEORYX_ROOT: &str = "/tmp/iceoryx2";

/// Run by root against a stack that belongs to another user (the services' `r4`), become that
/// user before touching the bus. iceoryx2 makes every file its creator's alone: a request
/// written by root would be unreadable to the driver, which would never answer. Root may act
/// as any user, so this grants nothing new; any other user stays who it is and is refused.
pub fn act_as_stack_owner() -> anyhow::Result<()> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Ok(());
    }
    let Ok(meta) = std::fs::metadata(ICEORYX_ROOT) else {
        return Ok(());
    };
    if meta.uid() == 0 {
        return Ok(());
    }
    // SAFETY: plain system calls on integer ids; the order (groups, gid, then uid) is the one
    // that leaves no privilege behind, and each result is checked.
    let failed = unsafe {
        libc::setgroups(0, std::ptr::null()) != 0
            || libc::setgid(meta.gid()) != 0
            || libc::setuid(meta.uid()) != 0
    };
    if failed {
        bail!(
            "cannot act as uid {}, the owner of {ICEORYX_ROOT} and of the running stack: {}",
            meta.uid(),
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

pub fn ask(c: &mut impl Ask, req: Request) -> anyhow::Result<ControlResponse> {
    c.ask(req)
}

pub fn status_json(s: &DriverStatus) -> serde_json::Value {
    let ctl: Vec<_> = s.controllers[..s.n_controllers as usize]
        .iter()
        .map(|c| {
            serde_json::json!({
                "name": c.name.as_str(),
                "state": controller_state::label(c.state),
                "consecutive_valid": c.consecutive_valid,
                "last_tick": c.last_tick,
                "rejected": c.rejected,
                "last_reject": r4_bus::reject_reason::label(c.last_reject),
            })
        })
        .collect();
    let active = (!s.active.is_none()).then(|| s.active.as_str().to_string());
    serde_json::json!({
        "driver": {
            "tick": s.tick,
            "t_s": s.t,
            "mode": driver_mode::label(s.mode),
            "active_controller": active,
            "fallback": fallback::label(s.fallback),
            "missed_ticks": s.missed_ticks,
            "rejected_commands": s.rejected_commands,
            "saturated_commands": s.saturated_commands,
            "overruns": s.overruns,
            "jitter_ns": {"p50": s.jitter_p50_ns, "p99": s.jitter_p99_ns, "p999": s.jitter_p999_ns, "max": s.jitter_max_ns},
            "latency_ns": {"p50": s.latency_p50_ns, "p99": s.latency_p99_ns, "p999": s.latency_p999_ns, "max": s.latency_max_ns},
            "last_swap": {"tick": s.last_swap_tick, "from": s.last_swap_from.to_string(), "to": s.last_swap_to.to_string(), "torque_step_nm": s.last_swap_step_nm},
            "max_tracking_step_nm": s.max_tracking_step_nm,
            "last_loss_to_hold_ticks": s.last_loss_to_hold_ticks,
            "swaps": swap_records(s).iter().map(swap_record_json).collect::<Vec<_>>(),
            "swaps_refused": s.swaps_refused,
            "rollbacks": s.rollbacks,
            "last_swap_text": swap_records(s).last().map(r4_bus::SwapRecord::sentence),
            "backend": r4_bus::backend::label(s.backend),
            "ethercat": ethercat_json(s),
            "fault": fault_json(s),
            "safety": crate::safety::safety_json(s),
        },
        "controllers": ctl,
    })
}

/// The bus counters, for the EtherCAT backend (null for the simulator).
pub fn ethercat_json(s: &DriverStatus) -> serde_json::Value {
    if s.backend != r4_bus::backend::ETHERCAT {
        return serde_json::Value::Null;
    }
    serde_json::json!({
        "slaves": s.bus_slaves,
        "cycles": s.bus_cycles,
        "wkc_errors": s.bus_wkc_errors,
        "faults": s.bus_faults,
    })
}

/// The robot's fault (null without one): kind, the slave on the bus, its code, the tick.
pub fn fault_json(s: &DriverStatus) -> serde_json::Value {
    if s.fault_kind == r4_bus::fault_kind::NONE {
        return serde_json::Value::Null;
    }
    serde_json::json!({
        "kind": r4_bus::fault_kind::label(s.fault_kind),
        "slave": s.fault_slave,
        "code": s.fault_code,
        "code_hex": format!("{:#06x}", s.fault_code),
        "tick": s.fault_tick,
        "text": fault_text(s),
    })
}

/// One line naming the fault: where on the bus and which code.
pub fn fault_text(s: &DriverStatus) -> String {
    r4_bus::fault_kind::describe(s.fault_kind, s.fault_slave, s.fault_code)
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
    if let Some(r) = swap_records(s).last() {
        println!(
            "         {} ({} refused, {} rolled back so far)",
            r.sentence(),
            s.swaps_refused,
            s.rollbacks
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
    let r = ask(&mut c, Request::Status)?;
    // A logger publishes its status every 100 ms; none attached answers at once.
    let logger = crate::logger_link::logger_status(&bus, Duration::from_millis(500))?;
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
        let mut v = status_json(st);
        v["trajgen"] = serde_json::json!({ "running": trajgen });
        v["logger"] = logger
            .as_ref()
            .map_or(serde_json::Value::Null, crate::logger_link::status_json);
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

/// A swap as an operator asks for it, checked once for every surface that takes one: `r4 swap`'s
/// arguments ([`SwapOrder::new`]) and Foxglove's `/r4/swap` JSON ([`SwapOrder::from_json`],
/// which checks the JSON's shape and then calls `new`). The blend's bound is the bus's own
/// ([`Request::check_blend`], which the driver applies again to what arrives).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SwapOrder {
    pub name: Name,
    pub blend_ticks: Option<u64>,
    pub force: bool,
}

impl SwapOrder {
    /// The JSON fields `/r4/swap` takes.
    pub const FIELDS: [&str; 3] = ["name", "blend_ticks", "force"];

    pub fn new(name: &str, blend_ticks: Option<u64>, force: bool) -> anyhow::Result<SwapOrder> {
        let name =
            Name::new(name).with_context(|| format!("`{name}` is not a valid controller name"))?;
        if let Some(t) = blend_ticks {
            Request::check_blend(t).map_err(|why| anyhow::anyhow!("blend_ticks {t}: {why}"))?;
        }
        Ok(SwapOrder {
            name,
            blend_ticks,
            force,
        })
    }

    /// `{"name": "feedforward", "blend_ticks": 200, "force": false}`: `name` is required,
    /// `blend_ticks` a whole number of ticks, `force` true or false; any other field, or a
    /// value of another type, is refused with a sentence naming it.
    pub fn from_json(v: &serde_json::Value) -> anyhow::Result<SwapOrder> {
        let o = v
            .as_object()
            .context("the request is not a JSON object: {\"name\": \"feedforward\"}")?;
        if let Some(k) = o.keys().find(|k| !Self::FIELDS.contains(&k.as_str())) {
            bail!(
                "unknown field `{k}` in the swap request (it takes {})",
                Self::FIELDS.join(", ")
            );
        }
        let name = o
            .get("name")
            .and_then(|n| n.as_str())
            .context("the request names no controller: {\"name\": \"feedforward\"}")?;
        let blend_ticks = match o.get("blend_ticks") {
            None | Some(serde_json::Value::Null) => None,
            Some(b) => Some(b.as_u64().with_context(|| {
                format!(
                    "blend_ticks must be a whole number of ticks from 0 to {}, not {b}",
                    Request::MAX_BLEND_TICKS
                )
            })?),
        };
        let force = match o.get("force") {
            None | Some(serde_json::Value::Null) => false,
            Some(f) => f
                .as_bool()
                .with_context(|| format!("force must be true or false, not {f}"))?,
        };
        SwapOrder::new(name, blend_ticks, force)
    }
}

pub fn swap(a: SwapArgs) -> anyhow::Result<()> {
    let order = SwapOrder::new(&a.name, a.blend_ticks, a.force)?;
    let name = order.name;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let done = match crate::remote::Remote::of(&a.remote)? {
        Some(mut r) => {
            r.reach(crate::remote::REACH_TIMEOUT)?;
            swap_and_wait(&mut r.control(), order, timeout)?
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

/// A swap the driver made: its status once switched, the tick it announced, and the time from
/// the request to the switch.
pub struct Swapped {
    pub to: Name,
    pub status: DriverStatus,
    pub announced_tick: u64,
    pub latency_ms: f64,
}

impl Swapped {
    /// The driver's record of this switch (its shadow gate's figures, a rollback since).
    pub fn record(&self) -> Option<r4_bus::SwapRecord> {
        swap_records(&self.status)
            .into_iter()
            .rev()
            .find(|r| r.to == self.to && r.tick >= self.announced_tick)
    }

    pub fn json(&self) -> serde_json::Value {
        let st = &self.status;
        let mut v = serde_json::json!({
            "switched": true, "to": self.to.as_str(), "from": st.last_swap_from.to_string(),
            "switch_tick": st.last_swap_tick, "announced_tick": self.announced_tick,
            "torque_step_nm": st.last_swap_step_nm,
            "active_now": st.active.to_string(), "fallback_now": fallback::label(st.fallback),
            "max_tracking_step_nm": st.max_tracking_step_nm, "request_to_switch_ms": self.latency_ms,
        });
        if let (Some(r), Some(o)) = (self.record(), v.as_object_mut()) {
            o.insert("swap".into(), swap_record_json(&r));
        }
        v
    }
}

/// The driver's newest swap decisions, oldest first.
pub fn swap_records(st: &DriverStatus) -> Vec<r4_bus::SwapRecord> {
    let n = (st.n_swaps as usize).min(r4_bus::SWAP_RECORDS);
    st.swaps[..n].to_vec()
}

/// One swap decision as `r4 run --json` and `r4 swap --json` give it.
pub fn swap_record_json(r: &r4_bus::SwapRecord) -> serde_json::Value {
    use r4_bus::{swap_outcome, swap_reason};
    let reason = match r.reason {
        swap_reason::NONE => serde_json::Value::Null,
        _ => r.reason_text().into(),
    };
    serde_json::json!({
        "tick": r.tick, "from": r.from.to_string(), "to": r.to.to_string(),
        "outcome": swap_outcome::label(r.outcome), "reason": reason,
        "figure": r.figure, "bound": r.bound,
        "shadow_max_diff_nm": (r.shadow_ticks > 0).then_some(r.shadow_max_diff_nm),
        "shadow_joint": (r.shadow_ticks > 0).then_some(r.shadow_joint),
        "shadow_ticks": r.shadow_ticks,
        "rollback_tick": (r.rollback_tick > 0).then_some(r.rollback_tick),
    })
}

/// Asks the driver to activate `name` and waits (up to `timeout`) until it has switched at a
/// tick boundary; a refusal, now or at the boundary, is an error that says why.
pub fn swap_and_wait(
    c: &mut impl Ask,
    order: SwapOrder,
    timeout: Duration,
) -> anyhow::Result<Swapped> {
    let t0 = Instant::now();
    let name = order.name;
    let r = ask(
        c,
        Request::Swap {
            name,
            blend_ticks: order.blend_ticks.unwrap_or(Request::DEFAULT_BLEND),
            force: order.force,
        },
    )?;
    if r.ok == 0 {
        bail!("swap refused: {}", r.message());
    }
    let at = r.switch_tick;
    // The driver switches at a tick boundary after the lead time; watch its status for it.
    let deadline = Instant::now() + timeout;
    loop {
        let s = ask(c, Request::Status)?.status;
        match judge_swap(&s, name, at) {
            SwapSeen::Switched => {
                return Ok(Swapped {
                    to: name,
                    status: s,
                    announced_tick: at,
                    latency_ms: t0.elapsed().as_secs_f64() * 1e3,
                });
            }
            SwapSeen::Refused => {
                bail!(
                    "the driver did not switch to {name} at tick {at} (active: {}, fallback: {}); it refused the candidate at the boundary",
                    s.active,
                    fallback::label(s.fallback)
                );
            }
            SwapSeen::Pending => {}
        }
        if Instant::now() > deadline {
            bail!("no switch to {name} within {} s", timeout.as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// What a status says of a swap to `name` announced for tick `at`.
#[derive(Debug, PartialEq, Eq)]
enum SwapSeen {
    /// The boundary has not been reached yet.
    Pending,
    /// The driver switched to `name` at `at` or later: a driver that was late (a missed
    /// deadline under load) switches at its first tick past the boundary, and a controller
    /// that switched in may be held again by the time the status is read; both are switches.
    Switched,
    /// The boundary has passed without a switch to `name`: the driver refused the candidate.
    Refused,
}

fn judge_swap(s: &DriverStatus, name: Name, at: u64) -> SwapSeen {
    // The guard may have switched back already (a forced bad candidate within ticks): the
    // driver's record of the switch says so.
    let recorded = swap_records(s)
        .iter()
        .any(|r| r.to == name && r.tick >= at && r.outcome != r4_bus::swap_outcome::REFUSED);
    if (s.last_swap_to == name && s.last_swap_tick >= at) || recorded {
        SwapSeen::Switched
    } else if s.tick > at + 2 {
        SwapSeen::Refused
    } else {
        SwapSeen::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 27, defect 8: Foxglove's `/r4/swap` switched with the defaults when a field was
    /// bad; it now refuses what `r4 swap` refuses, through the same checks.
    #[test]
    fn a_swap_order_with_a_bad_field_is_refused_naming_it() {
        let parse = |s: &str| SwapOrder::from_json(&serde_json::from_str(s).unwrap());
        let ok = parse(r#"{"name":"feedforward","blend_ticks":200,"force":true}"#).unwrap();
        assert_eq!(ok, SwapOrder::new("feedforward", Some(200), true).unwrap());
        assert_eq!(
            parse(r#"{"name":"feedforward"}"#).unwrap().blend_ticks,
            None
        );
        for (body, says) in [
            (
                r#"{"name":"feedforward","blend_ticks":-5}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":"abc"}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":1e30}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":2.5}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":30001}"#,
                "at most 30000",
            ),
            (
                r#"{"name":"feedforward","force":"yes"}"#,
                "force must be true or false",
            ),
            (
                r#"{"name":"feedforward","force":1}"#,
                "force must be true or false",
            ),
            (
                r#"{"name":"feedforward","blend":5}"#,
                "unknown field `blend`",
            ),
            (r#"{"blend_ticks":5}"#, "names no controller"),
            (r#"{"name":""}"#, "not a valid controller name"),
            (r#"["feedforward"]"#, "not a JSON object"),
        ] {
            let e = parse(body).expect_err(body);
            assert!(format!("{e:#}").contains(says), "{body}: {e:#}");
        }
        // the CLI's arguments go through the same bound
        let e = SwapOrder::new("feedforward", Some(30_001), false).unwrap_err();
        assert!(e.to_string().contains("at most 30000"), "{e}");
    }

    fn status(tick: u64, last_swap_tick: u64, to: &str, active: &str, fb: u64) -> DriverStatus {
        DriverStatus {
            tick,
            last_swap_tick,
            last_swap_to: Name::new(to).unwrap_or(Name::NONE),
            active: Name::new(active).unwrap_or(Name::NONE),
            fallback: fb,
            ..Default::default()
        }
    }

    /// Issue 12, defect 8: under load the driver switched one tick late, or the new controller
    /// was held again before the status was read; `r4 swap` said "refused" both times.
    #[test]
    fn a_late_switch_or_a_hold_after_it_is_still_a_switch() {
        let ff = Name::new("feedforward").unwrap();
        let late = status(5000, 4001, "feedforward", "feedforward", fallback::NONE);
        assert_eq!(judge_swap(&late, ff, 4000), SwapSeen::Switched);
        let held = status(5000, 4000, "feedforward", "", fallback::MISSED_DEADLINES);
        assert_eq!(judge_swap(&held, ff, 4000), SwapSeen::Switched);
        let before = status(3999, 0, "", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&before, ff, 4000), SwapSeen::Pending);
        let refused = status(4010, 0, "", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&refused, ff, 4000), SwapSeen::Refused);
        // an earlier swap to the same controller is not this one
        let earlier = status(4010, 100, "feedforward", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&earlier, ff, 4000), SwapSeen::Refused);
    }

    /// A candidate forced in and rolled back by the guard before `r4 swap` read the status:
    /// the last switch is the one back, but the driver's record shows the switch.
    #[test]
    fn a_switch_the_guard_already_rolled_back_is_a_switch() {
        use r4_bus::{SwapRecord, swap_outcome};
        let bad = Name::new("ff-x20").unwrap();
        let mut s = status(4030, 4022, "feedforward", "feedforward", fallback::NONE);
        s.swaps[0] = SwapRecord {
            tick: 4000,
            from: Name::new("feedforward").unwrap(),
            to: bad,
            outcome: swap_outcome::ROLLED_BACK,
            rollback_tick: 4022,
            ..Default::default()
        };
        s.n_swaps = 1;
        assert_eq!(judge_swap(&s, bad, 4000), SwapSeen::Switched);
        // a refusal at the boundary (a scheduled swap's gate) is no switch
        s.swaps[0].outcome = swap_outcome::REFUSED;
        assert_eq!(judge_swap(&s, bad, 4000), SwapSeen::Refused);
    }
}
