//! `r4 param list|get|set`: a running controller's live gains, through its parameter service
//! (`{ns}/params/{name}`, answered between two ticks by the controller itself), or with
//! `--remote CELL` through the cell's r4-bridge (which forwards the same requests to the same
//! services, when its allow-list lets this client operate the cell).

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use clap::{Args, Subcommand};
use r4_bus::param::{MAX_RAMP_TICKS, op, param_refusal};
use r4_bus::{Bus, DriverStatus, Name, ParamClient, ParamRequest, ParamResponse, controller_state};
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

/// A controller answers between two ticks: well within this, unless no driver ticks it.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);

/// Whoever answers the controllers' parameter requests: their services on this machine
/// ([`Local`]), or a remote cell's bridge ([`RemoteParams`]).
pub trait ParamService {
    /// Controller `controller`'s answer to `req`.
    fn request(&mut self, controller: &str, req: ParamRequest) -> anyhow::Result<ParamResponse>;
    /// The controllers running, by name.
    fn controllers(&mut self) -> anyhow::Result<Vec<String>>;
    /// Where they run, for a sentence: `namespace r4`, `cell c1`.
    fn place(&self) -> String;
}

/// The parameter services of the local stack.
pub struct Local {
    bus: Bus,
    clients: BTreeMap<String, ParamClient>,
}

impl ParamService for Local {
    fn request(&mut self, controller: &str, req: ParamRequest) -> anyhow::Result<ParamResponse> {
        if !self.clients.contains_key(controller) {
            let c = self.bus.param_client(controller)?;
            self.clients.insert(controller.to_string(), c);
        }
        let c = self.clients.get_mut(controller).expect("inserted above");
        Ok(c.request(req, ANSWER_TIMEOUT)?)
    }

    /// The live nodes `controller/NAME` of the namespace.
    fn controllers(&mut self) -> anyhow::Result<Vec<String>> {
        let prefix = r4_bus::services::role::CONTROLLER_PREFIX;
        let mut names: Vec<String> = self
            .bus
            .nodes_with_prefix(prefix)?
            .into_iter()
            .filter(|n| n.alive)
            .filter_map(|n| n.role.strip_prefix(prefix).map(str::to_string))
            .collect();
        names.sort();
        names.dedup();
        Ok(names)
    }

    fn place(&self) -> String {
        format!("namespace {}", self.bus.namespace())
    }
}

/// The parameter services of a remote cell, through its bridge.
pub struct RemoteParams {
    remote: Remote,
}

/// The bridge forwards a request and waits up to 2 s for the controller: a little more here.
const REMOTE_TIMEOUT: Duration = Duration::from_secs(4);

impl ParamService for RemoteParams {
    fn request(&mut self, controller: &str, req: ParamRequest) -> anyhow::Result<ParamResponse> {
        Ok(self
            .remote
            .control()
            .param(controller, &req, REMOTE_TIMEOUT)?)
    }

    /// The controllers the cell's driver knows and has not lost (its status, from the bridge).
    fn controllers(&mut self) -> anyhow::Result<Vec<String>> {
        let r = &self.remote;
        let mut driver = Stream::<DriverStatus>::remote(&r.session, &r.keys, 4)?;
        // The driver's status comes 100 times a second.
        let deadline = std::time::Instant::now() + Duration::from_millis(2500);
        let mut st = None;
        while st.is_none() && std::time::Instant::now() < deadline {
            driver.drain(|s| st = Some(*s))?;
            std::thread::sleep(Duration::from_millis(20));
        }
        let st = st.ok_or_else(|| {
            anyhow!(
                "cell {}: no driver status came in 2.5 s (is the driver running there?)",
                r.keys.cell()
            )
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

/// The parameter services of a stack, from a tool (`r4 param`, `r4 foxglove`): local unless
/// told otherwise.
pub struct Params<S: ParamService = Local> {
    service: S,
    origin: Name,
}

/// One gain as a controller describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct GainInfo {
    pub controller: String,
    pub key: String,
    pub unit: String,
    pub value: f64,
    pub target: f64,
    pub min: f64,
    pub max: f64,
    pub configured: f64,
}

impl GainInfo {
    fn from(controller: &str, r: &ParamResponse) -> GainInfo {
        GainInfo {
            controller: controller.to_string(),
            key: r.key.as_str().to_string(),
            unit: r.unit.as_str().to_string(),
            value: r.value,
            target: r.target,
            min: r.min,
            max: r.max,
            configured: r.configured,
        }
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "controller": self.controller, "key": self.key, "unit": self.unit,
            "value": self.value, "target": self.target, "min": self.min, "max": self.max,
            "configured": self.configured,
        })
    }
}

/// A change as the controller made it.
#[derive(Clone, Debug, PartialEq)]
pub struct Applied {
    pub old: f64,
    pub new: f64,
    pub tick: u64,
    /// The controller's last tick when it took the request.
    pub taken_tick: u64,
    pub ramp_ticks: u64,
}

impl Params<Local> {
    /// Opens the bus of `namespace` as a tool; changes are recorded as made by `origin`.
    pub fn open(namespace: &str, origin: &str) -> anyhow::Result<Params<Local>> {
        crate::ops::act_as_stack_owner()?;
        let bus = Bus::open(namespace, &format!("tool-params-{}", std::process::id()))?;
        let local = Local {
            bus,
            clients: BTreeMap::new(),
        };
        Params::with(local, origin)
    }
}

impl Params<RemoteParams> {
    /// A remote cell's, once its bridge is reachable.
    pub fn remote(mut remote: Remote, origin: &str) -> anyhow::Result<Params<RemoteParams>> {
        remote.reach(crate::remote::REACH_TIMEOUT)?;
        Params::with(RemoteParams { remote }, origin)
    }
}

impl<S: ParamService> Params<S> {
    /// Changes are recorded as made by `origin`.
    fn with(service: S, origin: &str) -> anyhow::Result<Params<S>> {
        Ok(Params {
            service,
            origin: Name::new(origin).context("an origin is 1 to 32 bytes")?,
        })
    }

    /// The controllers running, by name.
    pub fn controllers(&mut self) -> anyhow::Result<Vec<String>> {
        self.service.controllers()
    }

    /// A refusal as a sentence; an unknown key lists the keys there are.
    fn refused(&mut self, controller: &str, key: &str, r: &ParamResponse) -> String {
        let mut s = refusal(controller, key, r);
        if r.refusal == param_refusal::UNKNOWN_KEY
            && let Ok(gains) = self.list(controller)
        {
            let keys: Vec<&str> = gains.iter().map(|g| g.key.as_str()).collect();
            s.push_str(&format!(" (its gains: {})", keys.join(", ")));
        }
        s
    }

    fn ask(&mut self, controller: &str, req: ParamRequest) -> anyhow::Result<ParamResponse> {
        if Name::new(controller).is_none() {
            bail!("`{controller}` is not a controller name");
        }
        self.service.request(controller, req)
    }

    /// Every gain of `controller`, in the law's order.
    pub fn list(&mut self, controller: &str) -> anyhow::Result<Vec<GainInfo>> {
        let mut out = Vec::new();
        let mut index = 0;
        loop {
            let r = self.ask(
                controller,
                ParamRequest {
                    op: op::LIST,
                    index,
                    ..Default::default()
                },
            )?;
            if r.ok == 0 {
                return match r.refusal {
                    param_refusal::UNKNOWN_KEY if index >= r.count => Ok(out),
                    _ => Err(anyhow!(refusal(controller, "", &r))),
                };
            }
            out.push(GainInfo::from(controller, &r));
            index += 1;
        }
    }

    pub fn get(&mut self, controller: &str, key: &str) -> anyhow::Result<GainInfo> {
        let r = self.ask(controller, keyed(op::GET, key)?)?;
        if r.ok == 0 {
            bail!(self.refused(controller, key, &r));
        }
        Ok(GainInfo::from(controller, &r))
    }

    /// Changes `controller.key` to `value` at the next tick, ramped over `ramp_ticks`.
    pub fn set(
        &mut self,
        controller: &str,
        key: &str,
        value: f64,
        ramp_ticks: u64,
    ) -> anyhow::Result<Applied> {
        let mut req = keyed(op::SET, key)?;
        req.value = value;
        req.ramp_ticks = ramp_ticks;
        req.origin = self.origin;
        let r = self.ask(controller, req)?;
        if r.ok == 0 {
            bail!(self.refused(controller, key, &r));
        }
        Ok(Applied {
            old: r.old,
            new: r.target,
            tick: r.applied_tick,
            taken_tick: r.taken_tick,
            ramp_ticks: r.ramp_ticks,
        })
    }
}

fn keyed(op: u64, key: &str) -> anyhow::Result<ParamRequest> {
    Ok(ParamRequest {
        op,
        key: Name::new(key)
            .with_context(|| format!("`{key}` is not a gain key (1 to 32 bytes)"))?,
        ..Default::default()
    })
}

/// A refusal as a sentence: what was refused, why, the bounds when known, and that nothing
/// changed.
fn refusal(controller: &str, key: &str, r: &ParamResponse) -> String {
    let what = if key.is_empty() {
        format!("controller {controller}")
    } else {
        format!("{controller}.{key}")
    };
    let mut s = format!(
        "{what}: refused ({}): {}",
        param_refusal::label(r.refusal),
        r.message()
    );
    if r.refusal == param_refusal::OUT_OF_BOUNDS && !r.key.is_none() {
        s.push_str(&format!(
            " (bounds [{}, {}] {})",
            r.min,
            r.max,
            r.unit.as_str()
        ));
    }
    if r.op == op::SET {
        s.push_str("; nothing changed");
    }
    s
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
        Some(r) => run(a.cmd, a.json, Params::remote(r, "r4 param --remote")?),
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
                    p.service.place()
                );
            }
            let mut all = Vec::new();
            let mut errors = Vec::new();
            for n in &names {
                match p.list(n) {
                    Ok(g) => all.extend(g),
                    // a listing of every controller goes on past one that serves none
                    Err(e) => errors.push(e),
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
