//! A misbehaving peer for the system tests. Not part of the product.
//!
//! - `wrong-layout`: opens `{ns}/state` with a State of another layout and version, and must be
//!   refused (exit 3 with iceoryx2's refusal explained), leaving the stack alone.
//! - `bad-commands NAME`: follows the driver's State and sends, as controller NAME, commands
//!   with NaN, infinity, stale and future ticks and over-limit torques, then reports.

use std::time::Duration;

use clap::{Parser, Subcommand};
use iceoryx2::prelude::ZeroCopySend;
use r4_bus::{Bus, Command, Event, Name, State};

#[derive(Parser)]
struct Args {
    #[arg(long, env = "R4_NAMESPACE")]
    namespace: String,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    WrongLayout,
    BadCommands {
        name: String,
        #[arg(long, default_value_t = 200)]
        rounds: u64,
    },
    /// As the active controller of a lockstep driver: every tick one bad command (NaN, inf,
    /// stale, future, over-limit in turn), then a valid one; checks what the driver applied.
    BadActive {
        name: String,
        #[arg(long, default_value_t = 500)]
        ticks: u64,
    },
}

/// What an out-of-date process would have: State with one field fewer, an older version.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("r4.State.v0")]
struct OldState {
    tick: u64,
    t: f64,
    q: [f64; 4],
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    match a.cmd {
        Cmd::WrongLayout => {
            let node = iceoryx2::prelude::NodeBuilder::new()
                .create::<iceoryx2::prelude::ipc::Service>()
                .expect("node");
            let name = format!("{}/state", a.namespace);
            let svc = node
                .service_builder(&name.as_str().try_into().expect("service name"))
                .publish_subscribe::<OldState>()
                .open();
            match svc {
                Ok(_) => {
                    println!("opened {name} with an incompatible layout: NOT refused");
                    std::process::ExitCode::from(0)
                }
                Err(e) => {
                    println!("refused: {e:?}");
                    std::process::ExitCode::from(3)
                }
            }
        }
        Cmd::BadCommands { name, rounds } => {
            let bus = Bus::open(&a.namespace, &format!("controller/{name}")).expect("bus");
            let mut states = bus.waiter::<State>(64, Duration::ZERO).expect("state");
            let mut cmds = bus.publisher::<Command>().expect("commands");
            let ready = bus.notifier(Event::COMMAND_READY).expect("notifier");
            let n = Name::new(&name).expect("name");
            let mut sent = 0;
            let mut k_last = 0;
            while sent < rounds {
                let Ok(Some(s)) = states.next(Duration::from_secs(2)) else {
                    break;
                };
                let k = s.tick;
                k_last = k;
                let kind = sent % 5;
                let c = |tick: u64, torque: [f64; 4]| Command {
                    tick,
                    t: s.t,
                    torque,
                    controller: n,
                    ..Default::default()
                };
                let cmd = match kind {
                    0 => c(k, [f64::NAN, 0.0, 0.0, 0.0]),
                    1 => c(k, [0.0, f64::INFINITY, 0.0, 0.0]),
                    2 => c(k.saturating_sub(500), [0.0; 4]),
                    3 => c(k + 1000, [0.0; 4]),
                    _ => c(k, [1e6, -1e6, 0.0, 0.0]),
                };
                cmds.send(&cmd).expect("send");
                ready.notify().expect("notify");
                sent += 1;
            }
            println!("{{\"sent\": {sent}, \"last_tick\": {k_last}}}");
            std::process::ExitCode::SUCCESS
        }
        Cmd::BadActive { name, ticks } => bad_active(&a.namespace, &name, ticks),
    }
}

fn bad_active(namespace: &str, name: &str, ticks: u64) -> std::process::ExitCode {
    let bus = Bus::open(namespace, &format!("controller/{name}")).expect("bus");
    let mut states = bus
        .waiter::<State>(64, Duration::from_micros(50))
        .expect("state");
    let mut cmds = bus.publisher::<Command>().expect("commands");
    let ready = bus.notifier(Event::COMMAND_READY).expect("notifier");
    let mut control = bus.control_client().expect("control");
    let n = Name::new(name).expect("name");
    let (mut bad, mut nonfinite_applied, mut saturated_applied, mut max_abs) =
        (0u64, 0u64, 0u64, 0.0f64);
    let mut over_limit_ticks = Vec::new();
    while let Ok(Some(s)) = states.next(Duration::from_secs(10)) {
        // What the driver applied over the previous tick.
        if s.torque_prev.iter().any(|t| !t.is_finite()) {
            nonfinite_applied += 1;
        }
        max_abs = s.torque_prev.iter().fold(max_abs, |m, t| m.max(t.abs()));
        if over_limit_ticks.contains(&(s.tick.wrapping_sub(1)))
            && s.torque_prev[0] == 127.0
            && s.torque_prev[1] == -127.0
        {
            saturated_applied += 1;
        }
        let k = s.tick;
        if k >= ticks {
            break;
        }
        let c = |tick: u64, torque: [f64; 4]| Command {
            tick,
            t: s.t,
            torque,
            controller: n,
            ..Default::default()
        };
        let good = c(k, [0.0; 4]);
        let (first, then_good) = match k % 5 {
            0 => (c(k, [f64::NAN, 0.0, 0.0, 0.0]), true),
            1 => (c(k, [0.0, f64::INFINITY, 0.0, f64::NEG_INFINITY]), true),
            2 => (c(k.saturating_sub(500), [1.0; 4]), true),
            3 => (c(k + 1000, [1.0; 4]), true),
            _ => {
                over_limit_ticks.push(k);
                (c(k, [1e6, -1e6, 0.0, 0.0]), false)
            }
        };
        cmds.send(&first).expect("send");
        bad += 1;
        if then_good {
            cmds.send(&good).expect("send");
        }
        ready.notify().expect("notify");
    }
    let st = control
        .request(r4_bus::Request::Status, Duration::from_secs(2))
        .map(|r| r.status)
        .unwrap_or_default();
    println!(
        "{{\"bad_sent\": {bad}, \"nonfinite_applied\": {nonfinite_applied}, \"saturated_applied\": {saturated_applied}, \"over_limit_sent\": {}, \"max_abs_applied\": {max_abs}, \"rejected\": {}, \"saturated\": {}, \"missed\": {}}}",
        over_limit_ticks.len(),
        st.rejected_commands,
        st.saturated_commands,
        st.missed_ticks
    );
    std::process::ExitCode::SUCCESS
}
