//! `r4 stop` and `r4 reset`: the safety supervisor's operator stop and its reset, over the
//! driver's control service (or a cell's bridge, `--remote`, under the same allow-list as
//! swaps); and the supervisor's part of `r4 status`.

use anyhow::bail;
use clap::Args;
use r4_bus::{ControlResponse, DriverStatus, Request, safety_state};

use r4_ops::status::{client, safety_json, safety_text};
use r4_ops::swap::Ask;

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
            Ok(crate::remote::RemoteDriver(r.control()).ask(req)?)
        }
        None => {
            let (_bus, mut c) = client(namespace)?;
            Ok(c.ask(req)?)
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
