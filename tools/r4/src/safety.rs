//! `r4 stop` and `r4 reset`: the safety supervisor's operator stop and its reset, over the
//! driver's control service (or a cell's bridge, `--remote`, under the same allow-list as
//! swaps); and the supervisor's part of `r4 status`.

use anyhow::bail;
use clap::Args;
use r4_bus::{ControlResponse, DriverStatus, Request, safety_kind, safety_state};

use crate::ops::{ask, client};

#[derive(Args)]
pub struct StopArgs {
    /// IEC 60204-1 stop category: 0 torque off at once (EtherCAT: quick stop), 1 the damped
    /// hold then torque off, 2 the damped hold (default: robot.toml's `[safety] stop_category`).
    /// While stopped, a more severe category escalates the stop.
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=2))]
    pub category: Option<u8>,
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub remote: r4_remote::RemoteArgs,
}

#[derive(Args)]
pub struct ResetArgs {
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub remote: r4_remote::RemoteArgs,
}

pub fn stop(a: StopArgs) -> anyhow::Result<()> {
    let r = request(
        &a.namespace,
        &a.remote,
        Request::Stop {
            category: a.category,
        },
    )?;
    answer(a.json, &r)
}

pub fn reset(a: ResetArgs) -> anyhow::Result<()> {
    let r = request(&a.namespace, &a.remote, Request::Reset)?;
    answer(a.json, &r)
}

fn request(
    namespace: &str,
    remote: &r4_remote::RemoteArgs,
    req: Request,
) -> anyhow::Result<ControlResponse> {
    match crate::remote::Remote::of(remote)? {
        Some(mut r) => {
            r.reach(crate::remote::REACH_TIMEOUT)?;
            ask(&mut r.control(), req)
        }
        None => {
            let (_bus, mut c) = client(namespace)?;
            ask(&mut c, req)
        }
    }
}

/// Prints the driver's answer and its safety state; a refusal is the command's failure.
fn answer(json: bool, r: &ControlResponse) -> anyhow::Result<()> {
    let message = r.message().to_string();
    if json {
        let mut v = serde_json::json!({
            "ok": r.ok == 1,
            "message": message,
            "safety": safety_json(&r.status),
        });
        if r.ok != 1 {
            v["error"] = message.clone().into();
            println!("{v}");
            return Err(crate::JsonReported(message).into());
        }
        println!("{v}");
        return Ok(());
    }
    if r.ok != 1 {
        bail!("{message}");
    }
    println!("{message}");
    print_safety(&r.status);
    Ok(())
}

/// `driver.safety` of `r4 status --json`: the supervisor's state and the newest stop's cause.
pub fn safety_json(s: &DriverStatus) -> serde_json::Value {
    let stopped = s.safety_stops > 0;
    let joint =
        (s.safety_joint != u64::MAX && joints_kind(s.safety_kind)).then_some(s.safety_joint + 1);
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

/// Whether a stop of this kind names a joint (1-based in what users read).
fn joints_kind(kind: u64) -> bool {
    matches!(kind, safety_kind::JOINT_POSITION | safety_kind::JOINT_SPEED)
}

/// The newest stop's cause, in one sentence.
pub fn safety_text(s: &DriverStatus) -> String {
    safety_kind::describe(
        s.safety_kind,
        s.safety_joint,
        s.safety_value,
        s.safety_limit,
    )
    .to_string()
}

/// The supervisor's line of `r4 status` (and of `r4 stop`/`reset`).
pub fn print_safety(s: &DriverStatus) {
    match s.safety_state {
        safety_state::OK if s.safety_stops == 0 => println!("safety   ok"),
        safety_state::OK => println!(
            "safety   ok ({} stops so far; the last at tick {}: {})",
            s.safety_stops,
            s.safety_tick,
            safety_text(s)
        ),
        state => println!(
            "SAFETY   {} (category {}) since tick {}: {}; `r4 reset` clears it",
            safety_state::label(state).to_uppercase(),
            s.safety_category,
            s.safety_tick,
            safety_text(s)
        ),
    }
}
