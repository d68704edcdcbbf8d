//! `r4 param list|get|set`: a running controller's live gains, through its parameter service
//! (`{ns}/params/{name}`, answered between two ticks by the controller itself), or with
//! `--remote CELL` through the cell's r4-bridge (which forwards the same requests to the same
//! services, when its allow-list lets this client operate the cell).

use std::time::Duration;

use anyhow::bail;
use clap::{Args, Subcommand};
use r4_bus::param::MAX_RAMP_TICKS;
use r4_bus::{DriverStatus, ParamRequest, ParamResponse, controller_state};
use r4_ops::Error;
use r4_ops::params::{GainInfo, ParamService, Params};
use r4_remote::Stream;

use crate::remote::Remote;

// `--remote` and its Zenoh options are global too: `r4 param set … --remote CELL`.
#[derive(Args)]
#[command(mut_args(|a: clap::Arg| if a.is_positional() { a } else { a.global(true) }))]
pub struct ParamArgs {
    #[command(subcommand)]
    cmd: ParamCmd,
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    namespace: String,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    remote: r4_remote::RemoteArgs,
}

impl ParamArgs {
    /// `--json` was given.
    pub fn json(&self) -> bool {
        self.json
    }
}

#[derive(Subcommand)]
enum ParamCmd {
    /// Every live gain of controller NAME (of every running controller without NAME).
    List { name: Option<String> },
    /// One gain: its value, bounds, unit and the value in the controller's file.
    Get { name: String, key: String },
    /// Change a gain at the next tick boundary, optionally ramped over N ticks.
    Set {
        name: String,
        key: String,
        /// The new value, in the gain's unit (`r4 param get` shows it).
        #[arg(allow_negative_numbers = true)]
        value: f64,
        /// Reach the value linearly over this many ticks (0: at the next tick).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(..=MAX_RAMP_TICKS))]
        ramp_ticks: u64,
    },
}

/// The parameter services of a remote cell, through its bridge.
pub struct RemoteParams {
    remote: Remote,
}

/// The bridge forwards a request and waits up to 2 s for the controller: a little more here.
const REMOTE_TIMEOUT: Duration = Duration::from_secs(4);

impl ParamService for RemoteParams {
    fn request(&mut self, controller: &str, req: ParamRequest) -> Result<ParamResponse, Error> {
        self.remote
            .control()
            .param(controller, &req, REMOTE_TIMEOUT)
            .map_err(|e| Error::Answer(Box::new(e)))
    }

    /// The controllers the cell's driver knows and has not lost (its status, from the bridge).
    fn controllers(&mut self) -> Result<Vec<String>, Error> {
        let r = &self.remote;
        let answer = |e: r4_remote::RemoteError| Error::Answer(Box::new(e));
        let mut driver = Stream::<DriverStatus>::remote(&r.session, &r.keys, 4).map_err(answer)?;
        // The driver's status comes 100 times a second.
        let deadline = std::time::Instant::now() + Duration::from_millis(2500);
        let mut st = None;
        while st.is_none() && std::time::Instant::now() < deadline {
            driver.drain(|s| st = Some(*s)).map_err(answer)?;
            std::thread::sleep(Duration::from_millis(20));
        }
        let st = st.ok_or_else(|| {
            Error::Refused(format!(
                "cell {}: no driver status came in 2.5 s (is the driver running there?)",
                r.keys.cell()
            ))
        })?;
        let n = (st.n_controllers as usize).min(st.controllers.len());
        let mut names: Vec<String> = st.controllers[..n]
            .iter()
            .filter(|c| c.state != controller_state::LOST)
            .map(|c| c.name.as_str().to_string())
            .collect();
        names.sort();
        names.dedup();
        Ok(names)
    }

    fn place(&self) -> String {
        format!("cell {}", self.remote.keys.cell())
    }
}

/// A remote cell's parameter services, once its bridge is reachable.
fn remote_params(mut remote: Remote, origin: &str) -> anyhow::Result<Params<RemoteParams>> {
    remote.reach(crate::remote::REACH_TIMEOUT)?;
    Ok(Params::with(RemoteParams { remote }, origin)?)
}

fn print_gain(g: &GainInfo) {
    let ramp = if g.target != g.value {
        format!(" (ramping to {})", g.target)
    } else {
        String::new()
    };
    println!(
        "{}.{:<24} {:>12}{ramp}  [{}, {}] {}  (file: {})",
        g.controller, g.key, g.value, g.min, g.max, g.unit, g.configured
    );
}

pub fn main(a: ParamArgs) -> anyhow::Result<()> {
    match Remote::of(&a.remote)? {
        // A change made from afar says so in the controllers' event log.
        Some(r) => run(a.cmd, a.json, remote_params(r, "r4 param --remote")?),
        None => run(a.cmd, a.json, Params::open(&a.namespace, "r4 param")?),
    }
}

/// One command, on the local stack or a remote cell.
fn run<S: ParamService>(cmd: ParamCmd, json: bool, mut p: Params<S>) -> anyhow::Result<()> {
    match cmd {
        ParamCmd::List { name } => {
            let names = match name {
                Some(n) => vec![n],
                None => p.controllers()?,
            };
            if names.is_empty() {
                bail!(
                    "no controller runs in {} (`r4 status` lists the driver's)",
                    p.place()
                );
            }
            let mut all = Vec::new();
            let mut errors = Vec::new();
            for n in &names {
                match p.list(n) {
                    Ok(g) => all.extend(g),
                    // a listing of every controller goes on past one that serves none
                    Err(e) => errors.push(anyhow::Error::from(e)),
                }
            }
            // but not past all of them: that is a failure (operating off, say), not a list
            if errors.len() == names.len() {
                return Err(errors.pop().expect("one error per controller"));
            }
            errors.iter().for_each(|e| eprintln!("r4: {e}"));
            if json {
                let v: Vec<_> = all.iter().map(GainInfo::json).collect();
                println!("{}", serde_json::json!({ "gains": v }));
            } else {
                all.iter().for_each(print_gain);
            }
        }
        ParamCmd::Get { name, key } => {
            let g = p.get(&name, &key)?;
            if json {
                println!("{}", g.json());
            } else {
                print_gain(&g);
            }
        }
        ParamCmd::Set {
            name,
            key,
            value,
            ramp_ticks,
        } => {
            let d = p.set(&name, &key, value, ramp_ticks)?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "controller": name, "key": key, "old": d.old, "new": d.new,
                        "tick": d.tick, "taken_tick": d.taken_tick, "ramp_ticks": d.ramp_ticks,
                    })
                );
            } else {
                let over = r4_bus::param::ramp_text(d.ramp_ticks);
                println!(
                    "{name}.{key}: {} -> {} from tick {}{over}",
                    d.old, d.new, d.tick
                );
            }
        }
    }
    Ok(())
}
