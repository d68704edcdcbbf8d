//! Operating a cell from afar: the driver's control requests and the controllers' parameter
//! requests, in their bus layouts, as Zenoh queries that the cell's bridge forwards to the
//! local services. Who may ask is Zenoh's access control's business (see the bridge); a
//! client not allowed sees no queryable, and is told so in those words.

use std::time::Duration;

use r4_bus::{ControlRequest, ControlResponse, ParamRequest, ParamResponse, Request};
use zenoh::Wait;
use zenoh::query::QueryTarget;

use crate::stream::encoding_of;
use crate::wire::{self, Wire, WireError};
use crate::{Keys, RemoteError};

/// Why a remote request got no answer it could use.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    #[error(
        "no answer from cell {cell} at {key} within {timeout_s} s: its bridge is not reachable, or its remote operation does not allow this client (r4-bridge --allow, or its Zenoh access control)"
    )]
    NoAnswer {
        cell: String,
        key: String,
        timeout_s: f64,
    },
    #[error("cell {cell} refused: {why}")]
    Refused { cell: String, why: String },
    #[error("cell {cell} answered with something else: {error}")]
    Garbled { cell: String, error: WireError },
    #[error(transparent)]
    Remote(#[from] RemoteError),
}

/// Sends `q` to `key` and returns the first answer.
pub fn ask<Q: Wire, A: Wire>(
    session: &zenoh::Session,
    keys: &Keys,
    key: &str,
    q: &Q,
    timeout: Duration,
) -> Result<A, AskError> {
    let replies = session
        .get(key)
        .payload(wire::encode(q))
        .encoding(encoding_of(Q::type_name()))
        .target(QueryTarget::All)
        .timeout(timeout)
        .wait()
        .map_err(|e| RemoteError::zenoh(format!("querying {key}"), e))?;
    let cell = keys.cell().to_string();
    match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) => wire::decode_one::<A>(&sample.payload().to_bytes())
                .map_err(|e| AskError::Garbled { cell, error: e }),
            Err(err) => Err(AskError::Refused {
                cell,
                why: String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
            }),
        },
        Err(_) => Err(AskError::NoAnswer {
            cell,
            key: key.to_string(),
            timeout_s: timeout.as_secs_f64(),
        }),
    }
}

/// The driver of a remote cell, as `r4 swap --remote` talks to it.
pub struct RemoteControl<'s> {
    session: &'s zenoh::Session,
    keys: Keys,
}

impl<'s> RemoteControl<'s> {
    pub fn new(session: &'s zenoh::Session, keys: &Keys) -> RemoteControl<'s> {
        RemoteControl {
            session,
            keys: keys.clone(),
        }
    }

    /// Asks the remote driver; the request says how long this side waits (`timeout_ns`), and
    /// the bridge's local request carries a deadline within it, so a request this side gave
    /// up on is not carried out later.
    pub fn request(&self, req: Request, timeout: Duration) -> Result<ControlResponse, AskError> {
        let mut wire = ControlRequest::from(req);
        wire.timeout_ns = timeout.as_nanos().min(u64::MAX as u128) as u64;
        ask(
            self.session,
            &self.keys,
            &self.keys.control(),
            &wire,
            timeout,
        )
    }

    /// Controller `name`'s parameter service.
    pub fn param(
        &self,
        name: &str,
        req: &ParamRequest,
        timeout: Duration,
    ) -> Result<ParamResponse, AskError> {
        ask(
            self.session,
            &self.keys,
            &self.keys.params(name),
            req,
            timeout,
        )
    }
}
