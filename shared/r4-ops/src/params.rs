//! The tools' side of the controllers' parameter services (`{ns}/params/{name}`, answered
//! between two ticks by each controller): list, get and set gains, refusals as sentences.
//! Used by `r4 param` and the Foxglove server; a remote cell's bridge is another
//! [`ParamService`].

use std::collections::BTreeMap;
use std::time::Duration;

use r4_bus::param::{op, param_refusal};
use r4_bus::{Bus, Name, ParamClient, ParamRequest, ParamResponse};

use crate::Error;

/// A controller answers between two ticks: well within this, unless no driver ticks it.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);

/// Whoever answers the controllers' parameter requests: their services on this machine
/// ([`Local`]), or a remote cell's bridge (`r4 param --remote`).
pub trait ParamService {
    /// Controller `controller`'s answer to `req`.
    fn request(&mut self, controller: &str, req: ParamRequest) -> Result<ParamResponse, Error>;
    /// The controllers running, by name.
    fn controllers(&mut self) -> Result<Vec<String>, Error>;
    /// Where they run, for a sentence: `namespace r4`, `cell c1`.
    fn place(&self) -> String;
}

/// The parameter services of the local stack.
pub struct Local {
    bus: Bus,
    clients: BTreeMap<String, ParamClient>,
}

impl ParamService for Local {
    fn request(&mut self, controller: &str, req: ParamRequest) -> Result<ParamResponse, Error> {
        if !self.clients.contains_key(controller) {
            let c = self.bus.param_client(controller)?;
            self.clients.insert(controller.to_string(), c);
        }
        match self.clients.get_mut(controller) {
            Some(c) => Ok(c.request(req, ANSWER_TIMEOUT)?),
            None => Err(Error::Refused(format!(
                "no parameter client for {controller}"
            ))),
        }
    }

    /// The live nodes `controller/NAME` of the namespace.
    fn controllers(&mut self) -> Result<Vec<String>, Error> {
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
    pub fn open(namespace: &str, origin: &str) -> Result<Params<Local>, Error> {
        crate::status::act_as_stack_owner()?;
        let bus = Bus::open(namespace, &format!("tool-params-{}", std::process::id()))?;
        let local = Local {
            bus,
            clients: BTreeMap::new(),
        };
        Params::with(local, origin)
    }
}

impl<S: ParamService> Params<S> {
    /// The parameter services of `service`; changes are recorded as made by `origin`.
    pub fn with(service: S, origin: &str) -> Result<Params<S>, Error> {
        Ok(Params {
            service,
            origin: Name::new(origin)
                .ok_or_else(|| Error::Refused("an origin is 1 to 32 bytes".into()))?,
        })
    }

    /// Where the controllers run, for a sentence: `namespace r4`, `cell c1`.
    pub fn place(&self) -> String {
        self.service.place()
    }

    /// The controllers running, by name.
    pub fn controllers(&mut self) -> Result<Vec<String>, Error> {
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

    fn ask(&mut self, controller: &str, req: ParamRequest) -> Result<ParamResponse, Error> {
        if Name::new(controller).is_none() {
            return Err(Error::Refused(format!(
                "`{controller}` is not a controller name"
            )));
        }
        self.service.request(controller, req)
    }

    /// Every gain of `controller`, in the law's order.
    pub fn list(&mut self, controller: &str) -> Result<Vec<GainInfo>, Error> {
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
                    _ => Err(Error::Refused(refusal(controller, "", &r))),
                };
            }
            out.push(GainInfo::from(controller, &r));
            index += 1;
        }
    }

    pub fn get(&mut self, controller: &str, key: &str) -> Result<GainInfo, Error> {
        let r = self.ask(controller, keyed(op::GET, key)?)?;
        if r.ok == 0 {
            return Err(Error::Refused(self.refused(controller, key, &r)));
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
    ) -> Result<Applied, Error> {
        let mut req = keyed(op::SET, key)?;
        req.value = value;
        req.ramp_ticks = ramp_ticks;
        req.origin = self.origin;
        let r = self.ask(controller, req)?;
        if r.ok == 0 {
            return Err(Error::Refused(self.refused(controller, key, &r)));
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

fn keyed(op: u64, key: &str) -> Result<ParamRequest, Error> {
    Ok(ParamRequest {
        op,
        key: Name::new(key)
            .ok_or_else(|| Error::Refused(format!("`{key}` is not a gain key (1 to 32 bytes)")))?,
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
