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
    BadCommands { name: String, #[arg(long, default_value_t = 200)] rounds: u64 },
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
            let node = iceoryx2::prelude::NodeBuilder::new().create::<iceoryx2::prelude::ipc::Service>().expect("node");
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
                let Ok(Some(s)) = states.next(Duration::from_secs(2)) else { break };
                let k = s.tick;
                k_last = k;
                let kind = sent % 5;
                let c = |tick: u64, torque: [f64; 4]| Command { tick, t: s.t, torque, controller: n, ..Default::default() };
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
    }
}
