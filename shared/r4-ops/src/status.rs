//! The driver's status as tools show it, and the way to its control service: a tool run by
//! root against the services' stack acts as the stack's owner first.

use r4_bus::{Bus, DriverStatus, controller_state, driver_mode, fallback};

use crate::Error;
use crate::swap::{swap_record_json, swap_records};

/// A tool's bus and the driver's control client in `namespace` (as the stack's owner when run
/// by root: [`act_as_stack_owner`]).
pub fn client(namespace: &str) -> Result<(Bus, r4_bus::ControlClient), Error> {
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
pub fn act_as_stack_owner() -> Result<(), Error> {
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
        return Err(Error::Io {
            what: format!(
                "cannot act as uid {}, the owner of {ICEORYX_ROOT} and of the running stack",
                meta.uid()
            ),
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// `r4 status --json`'s driver and controllers (Foxglove's `/r4/status` too).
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
            "last_swap_text": last_swap_text(s),
            "backend": r4_bus::backend::label(s.backend),
            "ethercat": ethercat_json(s),
            "fault": fault_json(s),
            "safety": safety_json(s),
        },
        "controllers": ctl,
    })
}

/// The sentence of the newest switch, the one `last_swap` gives (issue 27: the two disagreed):
/// the newest swap record's, or, when the driver switched since on its own (a controller
/// resumed after a hold for missed deadlines, which makes no record), that switch's.
pub fn last_swap_text(s: &DriverStatus) -> Option<String> {
    let newest = swap_records(s).last().copied();
    let recorded = |r: &r4_bus::SwapRecord| r.tick.max(r.rollback_tick) >= s.last_swap_tick;
    match newest {
        Some(r) if recorded(&r) => Some(r.sentence()),
        _ if s.last_swap_to.is_none() => newest.map(|r| r.sentence()),
        _ => Some(format!(
            "last swap: {} → {} at tick {} (the driver resumed it after a hold for missed deadlines)",
            s.last_swap_from.or_hold(),
            s.last_swap_to,
            s.last_swap_tick
        )),
    }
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

/// `driver.safety` of `r4 status --json`: the safety supervisor's state and the newest stop's
/// cause (kept after a reset; null fields before any stop). `joint` is 1-based.
pub fn safety_json(s: &DriverStatus) -> serde_json::Value {
    use r4_bus::{safety_kind, safety_state};
    let stopped = s.safety_stops > 0;
    let names_joint = matches!(
        s.safety_kind,
        safety_kind::JOINT_POSITION | safety_kind::JOINT_SPEED
    );
    let joint =
        (stopped && names_joint && s.safety_joint != u64::MAX).then_some(s.safety_joint + 1);
    serde_json::json!({
        "state": safety_state::label(s.safety_state),
        "stops": s.safety_stops,
        "kind": stopped.then(|| safety_kind::label(s.safety_kind)),
        "joint": joint,
        "value": stopped.then_some(s.safety_value).filter(|v| v.is_finite()),
        "limit": stopped.then_some(s.safety_limit).filter(|v| v.is_finite()),
        "tick": stopped.then_some(s.safety_tick),
        "category": stopped.then_some(s.safety_category),
        "text": stopped.then(|| safety_text(s)),
    })
}

/// The newest safety stop's cause, in one sentence.
pub fn safety_text(s: &DriverStatus) -> String {
    r4_bus::safety_kind::describe(
        s.safety_kind,
        s.safety_joint,
        s.safety_value,
        s.safety_limit,
    )
    .to_string()
}

#[cfg(test)]
mod last_swap_tests {
    use super::*;
    use r4_bus::{Name, SwapRecord, swap_outcome};

    fn status_with(record_tick: u64, last_swap_tick: u64) -> DriverStatus {
        let mut s = DriverStatus {
            last_swap_tick,
            last_swap_to: Name::new("adaptive").unwrap(),
            n_swaps: 1,
            ..Default::default()
        };
        s.swaps[0] = SwapRecord {
            tick: record_tick,
            from: Name::new("feedforward").unwrap(),
            to: Name::new("adaptive").unwrap(),
            outcome: swap_outcome::SWITCHED,
            ..Default::default()
        };
        s
    }

    #[test]
    fn the_text_tells_the_switch_last_swap_gives() {
        let swapped = status_with(300, 300);
        let text = last_swap_text(&swapped).unwrap();
        assert!(
            text.starts_with("last swap: feedforward → adaptive at tick 300"),
            "{text}"
        );
        // a hold and the driver's resume since: no record, but the newest switch
        let resumed = status_with(300, 900);
        let text = last_swap_text(&resumed).unwrap();
        assert!(
            text.starts_with("last swap: hold → adaptive at tick 900"),
            "{text}"
        );
        assert!(text.contains("resumed"), "{text}");
        assert_eq!(last_swap_text(&DriverStatus::default()), None);
    }
}
