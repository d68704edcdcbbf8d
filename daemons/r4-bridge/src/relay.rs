//! Remote control requests, answered between two drains: the driver's (`control/driver`) and
//! the controllers' parameter requests (`control/params/NAME`), forwarded to the local
//! services in their own layouts. Zenoh's access control has already decided who gets here;
//! this side refuses what r4 itself refuses (remote operation off, a malformed request, an
//! unknown controller) with a sentence, and logs every request with its outcome.

use std::collections::HashMap;
use std::time::Duration;

use r4_bus::{Bus, ControlClient, ControlRequest, ParamClient, ParamRequest, Request};
use r4_remote::stream::encoding_of;
use r4_remote::wire::{self, Wire};
use r4_remote::{Cell, Keys};
use tracing::{info, warn};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

/// Whether and how this bridge lets remote clients operate the cell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Operation {
    /// No allow-list: every control request is refused.
    Off,
    /// `--allow`: Zenoh's access control, made from the list.
    AllowList(Vec<String>),
    /// The Zenoh configuration file's own access control.
    ConfigAcl,
}

impl Operation {
    pub fn label(&self) -> String {
        match self {
            Operation::Off => "off".into(),
            Operation::AllowList(l) => format!("allowed for {}", l.join(", ")),
            Operation::ConfigAcl => "as the Zenoh configuration's access control allows".into(),
        }
    }
}

/// A request answered: the response's bytes, its type name, and what to log.
struct Answer {
    bytes: Vec<u8>,
    schema: &'static str,
    outcome: String,
}

/// Why a request was refused, as the client reads it.
#[derive(Debug)]
struct Refusal(String);

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Refusal {}

/// A local service's error, passed on as it reads ("no driver serves r4/control: …").
impl From<r4_bus::BusError> for Refusal {
    fn from(e: r4_bus::BusError) -> Refusal {
        Refusal(e.to_string())
    }
}

/// How long the local services get to answer a forwarded request.
const LOCAL_TIMEOUT: Duration = Duration::from_secs(2);

pub struct Relay {
    cell: Cell,
    operation: Operation,
    control: Option<ControlClient>,
    params: HashMap<String, ParamClient>,
    control_q: Queryable<FifoChannelHandler<Query>>,
    params_q: Queryable<FifoChannelHandler<Query>>,
    pub answered: u64,
    pub refused: u64,
}

impl Relay {
    pub fn new(
        session: &zenoh::Session,
        keys: &Keys,
        operation: Operation,
    ) -> anyhow::Result<Relay> {
        let declare = |key: String| {
            session
                .declare_queryable(&key)
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the queryable {key}: {e}"))
        };
        Ok(Relay {
            cell: keys.cell().clone(),
            operation,
            control: None,
            params: HashMap::new(),
            control_q: declare(keys.control())?,
            params_q: declare(keys.params_any())?,
            answered: 0,
            refused: 0,
        })
    }

    /// Answers every request that arrived.
    pub fn answer(&mut self, bus: &Bus) {
        while let Ok(Some(q)) = self.control_q.try_recv() {
            let r = self.control(bus, &q);
            self.reply(&q, "control", r);
        }
        while let Ok(Some(q)) = self.params_q.try_recv() {
            let r = self.param(bus, &q);
            self.reply(&q, "parameter", r);
        }
    }

    fn reply(&mut self, q: &Query, what: &str, r: Result<Answer, Refusal>) {
        let sent = match r {
            Ok(a) => {
                self.answered += 1;
                info!(cell = %self.cell, key = %q.key_expr(), "remote {what} request: {}", a.outcome);
                q.reply(q.key_expr().clone(), a.bytes)
                    .encoding(encoding_of(a.schema))
                    .wait()
            }
            Err(why) => {
                self.refused += 1;
                warn!(cell = %self.cell, key = %q.key_expr(), "remote {what} request refused: {why}");
                q.reply_err(why.0).wait()
            }
        };
        if let Err(e) = sent {
            warn!("cannot answer a remote {what} request: {e}");
        }
    }

    fn allowed(&self) -> Result<(), Refusal> {
        match self.operation {
            Operation::Off => Err(Refusal(format!(
                "remote operation is off on cell {}: start its r4-bridge with --allow SUBJECT (or a Zenoh configuration with access control) to allow it",
                self.cell
            ))),
            _ => Ok(()),
        }
    }

    fn control(&mut self, bus: &Bus, q: &Query) -> Result<Answer, Refusal> {
        self.allowed()?;
        let req: ControlRequest = payload(q)?;
        let decoded = req
            .decode()
            .map_err(|why| Refusal(format!("bad control request: {why}")))?;
        let c = match &mut self.control {
            Some(c) => c,
            None => self.control.insert(bus.control_client()?),
        };
        // the asker's patience, when it says (its clock is not ours: the local client stamps
        // the deadline the driver honours from this timeout)
        let timeout = match req.timeout_ns {
            0 => LOCAL_TIMEOUT,
            ns => Duration::from_nanos(ns).min(LOCAL_TIMEOUT),
        };
        let resp = c.request(decoded, timeout)?;
        let outcome = match decoded {
            Request::Status => "status".to_string(),
            other => format!(
                "{other:?}: {}{}",
                if resp.ok != 0 { "accepted" } else { "refused" },
                match resp.message() {
                    "" => String::new(),
                    m => format!(" ({m})"),
                }
            ),
        };
        Ok(Answer {
            bytes: wire::encode(&resp),
            schema: r4_bus::ControlResponse::type_name(),
            outcome,
        })
    }

    fn param(&mut self, bus: &Bus, q: &Query) -> Result<Answer, Refusal> {
        let name = q
            .key_expr()
            .as_str()
            .rsplit('/')
            .next()
            .unwrap_or_default()
            .to_string();
        let req: ParamRequest = payload(q)?;
        // Watching gains (list, get) changes nothing: only a change needs operate rights.
        if req.op != r4_bus::param::op::LIST && req.op != r4_bus::param::op::GET {
            self.allowed()?;
        }
        let c = match self.params.get_mut(&name) {
            Some(c) => c,
            None => {
                let c = bus.param_client(&name)?;
                self.params.entry(name.clone()).or_insert(c)
            }
        };
        let resp = c.request(req, LOCAL_TIMEOUT)?;
        let outcome = format!("{name}: op {} on {}: ok {}", req.op, req.key, resp.ok);
        Ok(Answer {
            bytes: wire::encode(&resp),
            schema: r4_bus::ParamResponse::type_name(),
            outcome,
        })
    }
}

/// The request a query carries, checked against its type.
fn payload<T: Wire>(q: &Query) -> Result<T, Refusal> {
    let got = q.encoding().map(|e| e.to_string());
    let want = encoding_of(T::type_name()).to_string();
    if got.as_deref() != Some(want.as_str()) {
        return Err(Refusal(format!(
            "expected a {} request, got {}",
            T::type_name(),
            got.unwrap_or_else(|| "none".into())
        )));
    }
    let bytes = q
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    wire::decode_one::<T>(&bytes).map_err(|e| Refusal(format!("bad request: {e}")))
}
