//! `r4-foxglove` (also `r4 foxglove`): a running stack in Foxglove, live, over Foxglove's WebSocket protocol (served
//! by the `foxglove` crate).
//!
//! It attaches as the logger does, without touching the driver's 10 kHz topics: State, Truth
//! and the Commands come from the driver's tick log, the references from the generator's topic,
//! and the statuses and gain changes from theirs. Channels carry the MCAP log's schemas
//! (`ros2msg`, CDR bytes = the samples' own bytes), so a layout made for a log works live too;
//! the per-tick topics are decimated to `--rate-hz`. Every controller's gains are parameters
//! `NAME.KEY`, read and changed through the controllers' parameter services as `r4 param`
//! does; `/NS/swap`, `/NS/status`, `/NS/stop` and `/NS/reset` (the safety supervisor's
//! operator stop and its reset), under the stack's namespace NS as the topics are, are
//! services. `--read-only` turns parameters and services off. Clients speak either name of
//! the protocol, `foxglove.websocket.v1` or `foxglove.sdk.v1` (front.rs).
//!
//! Two threads own the bus (iceoryx2 ports stay on the thread that made them): the data thread
//! forwards samples to the channels, the operations thread answers parameter and service
//! requests, which the server's own threads hand to it through a channel.

mod front;

use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender};
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use clap::Parser;
use foxglove::websocket::service::{Service, ServiceSchema};
use foxglove::websocket::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder,
};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use r4_bus::{
    Bus, DriverStatus, LoggerStatus, ParamEvent, Reference, Request, Subscriber, TickLog,
};
use r4_log::format::{self, Sample};
use r4_log::runs::{ReferenceRuns, RunClock};

use r4_ops::params::Params;

#[derive(Parser)]
#[command(
    name = "r4-foxglove",
    version,
    about = "Serve a running r4 stack to Foxglove (WebSocket): live topics, gains as parameters, swaps"
)]
struct FoxgloveArgs {
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    namespace: String,
    /// Where to serve the WebSocket protocol, HOST:PORT (Foxglove's default connection is
    /// ws://localhost:8765).
    #[arg(long, env = "R4_FOXGLOVE_BIND", default_value = "127.0.0.1:8765")]
    bind: String,
    /// Messages per second on each per-tick topic (state, reference, command): every k-th tick
    /// of the driver's rate; 10000 sends every tick at 10 kHz. Statuses and events are all sent.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Channels only: no parameters, no services.
    #[arg(long)]
    read_only: bool,
}

/// Who a change from Foxglove is recorded as made by.
const ORIGIN: &str = "foxglove";
/// A swap waits this long for the driver's switch.
const SWAP_TIMEOUT: Duration = Duration::from_secs(5);
/// A service call waits this long for the operations thread.
const OPS_TIMEOUT: Duration = Duration::from_secs(15);

/// Where a service call's answer (JSON, or the reason of its failure) goes.
type Reply = Sender<anyhow::Result<Vec<u8>>>;

/// What the server's threads ask the operations thread.
enum Ask {
    Get(Vec<String>, GetParametersResponder),
    Set(Vec<Parameter>, AnyClient, SetParametersResponder),
    Swap(Vec<u8>, Reply),
    Status(Reply),
    Stop(Vec<u8>, Reply),
    Reset(Reply),
}

/// The parameter handler: hands every request to the operations thread.
struct Gains(std::sync::Mutex<Sender<Ask>>);

impl Gains {
    fn send(&self, a: Ask) {
        if let Ok(tx) = self.0.lock() {
            // the operations thread is gone only when the command is ending
            let _ = tx.send(a);
        }
    }
}

impl ParameterHandler for Gains {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        self.send(Ask::Get(names, responder));
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        self.send(Ask::Set(parameters, client, responder));
    }
}

fn main() -> std::process::ExitCode {
    match serve(FoxgloveArgs::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("r4-foxglove: {}", sentence(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// An error and its causes on one line.
fn sentence(e: &anyhow::Error) -> String {
    r4_rt::report::sentence(e.as_ref())
}

fn serve(a: FoxgloveArgs) -> anyhow::Result<()> {
    if !(a.rate_hz > 0.0 && a.rate_hz <= 10_000.0) {
        bail!(
            "--rate-hz {} is out of range: (0, 10000] messages per second",
            a.rate_hz
        );
    }
    let (host, port) = a
        .bind
        .rsplit_once(':')
        .and_then(|(h, p)| Some((h.trim_matches(['[', ']']), p.parse::<u16>().ok()?)))
        .with_context(|| format!("--bind {}: expected HOST:PORT, e.g. 127.0.0.1:8765", a.bind))?;
    r4_rt::signals::install().context("cannot install signal handlers")?;
    r4_ops::status::act_as_stack_owner()?;
    let (tx, rx) = mpsc::channel();
    // The crate's server on a loopback port behind our own listener, which lets clients of
    // either name of the protocol in (front.rs).
    let listener = std::net::TcpListener::bind((host, port))
        .with_context(|| format!("cannot serve the Foxglove protocol on {}", a.bind))?;
    let mut server = WebSocketServer::new().name("r4").bind("127.0.0.1", 0);
    if !a.read_only {
        server = server
            .parameter_handler(Arc::new(Gains(std::sync::Mutex::new(tx.clone()))))
            .services(services(&tx, &a.namespace));
    }
    let handle = server
        .start_blocking()
        .context("cannot start the Foxglove protocol server on 127.0.0.1")?;
    let handle = Arc::new(handle);
    let upstream = std::net::SocketAddr::from(([127, 0, 0, 1], handle.port()));
    let port = listener.local_addr()?.port();
    front::serve(listener, upstream).context("cannot start the listening thread")?;
    eprintln!(
        "r4-foxglove: namespace {} on ws://{host}:{port}{} (open it in Foxglove: Open connection → Foxglove WebSocket; subprotocols {} and {})",
        a.namespace,
        if a.read_only { ", read-only" } else { "" },
        front::WEBSOCKET_V1,
        front::SDK_V1,
    );
    let ops = {
        let (ns, handle) = (a.namespace.clone(), handle.clone());
        std::thread::Builder::new()
            .name("r4-foxglove-ops".into())
            .spawn(move || operations(&ns, rx, &handle))
            .context("cannot start the operations thread")?
    };
    drop(tx);
    let result = forward(&a, &handle);
    let _ = ops.join();
    if let Ok(h) = Arc::try_unwrap(handle) {
        h.stop().wait_blocking();
    }
    result
}

/// `/NS/swap`, `/NS/status`, `/NS/stop` and `/NS/reset` of namespace NS, JSON in and out.
fn services(tx: &Sender<Ask>, namespace: &str) -> Vec<Service> {
    let name = |s: &str| format!("/{namespace}/{s}");
    let json_schema =
        |name: &str, body: &str| Schema::new(name, "jsonschema", body.as_bytes().to_vec());
    let swap_schema = ServiceSchema::new("r4.Swap")
        .with_request(
            "json",
            json_schema(
                "r4.SwapRequest",
                r#"{"type":"object","properties":{"name":{"type":"string"},"blend_ticks":{"type":"integer","minimum":0,"maximum":30000},"force":{"type":"boolean"}},"required":["name"],"additionalProperties":false}"#,
            ),
        )
        .with_response("json", json_schema("r4.SwapResponse", r#"{"type":"object"}"#));
    let status_schema = ServiceSchema::new("r4.Status")
        .with_request(
            "json",
            json_schema("r4.StatusRequest", r#"{"type":"object"}"#),
        )
        .with_response(
            "json",
            json_schema("r4.StatusResponse", r#"{"type":"object"}"#),
        );
    // The safety supervisor's operator stop (docs/safety.md) and its reset.
    let stop_schema = ServiceSchema::new("r4.Stop")
        .with_request(
            "json",
            json_schema(
                "r4.StopRequest",
                r#"{"type":"object","properties":{"category":{"type":"integer","minimum":0,"maximum":2}},"additionalProperties":false}"#,
            ),
        )
        .with_response("json", json_schema("r4.StopResponse", r#"{"type":"object"}"#));
    let reset_schema = ServiceSchema::new("r4.Reset")
        .with_request(
            "json",
            json_schema("r4.ResetRequest", r#"{"type":"object"}"#),
        )
        .with_response(
            "json",
            json_schema("r4.ResetResponse", r#"{"type":"object"}"#),
        );
    let call = |tx: Sender<Ask>, make: fn(Vec<u8>, Reply) -> Ask| {
        let tx = std::sync::Mutex::new(tx);
        move |req: foxglove::websocket::service::Request| {
            let ask = || -> anyhow::Result<Vec<u8>> {
                let (reply, answer) = mpsc::channel();
                tx.lock()
                    .map_err(|_| anyhow!("r4-foxglove is stopping"))?
                    .send(make(req.payload().to_vec(), reply))
                    .map_err(|_| anyhow!("r4-foxglove is stopping"))?;
                answer
                    .recv_timeout(OPS_TIMEOUT)
                    .map_err(|_| anyhow!("no answer from the stack within 15 s"))?
            };
            // Foxglove shows the error's text: the whole sentence, with its causes.
            ask().map_err(|e| sentence(&e))
        }
    };
    vec![
        Service::builder(name("swap"), swap_schema)
            .blocking_handler_fn(call(tx.clone(), Ask::Swap)),
        Service::builder(name("status"), status_schema)
            .blocking_handler_fn(call(tx.clone(), |_, reply| Ask::Status(reply))),
        Service::builder(name("stop"), stop_schema)
            .blocking_handler_fn(call(tx.clone(), Ask::Stop)),
        Service::builder(name("reset"), reset_schema)
            .blocking_handler_fn(call(tx.clone(), |_, reply| Ask::Reset(reply))),
    ]
}

/// The operations thread: parameters and services, until the command ends.
fn operations(namespace: &str, rx: Receiver<Ask>, server: &foxglove::WebSocketServerHandle) {
    let opened =
        Params::open(namespace, ORIGIN).and_then(|p| Ok((p, r4_ops::status::client(namespace)?)));
    let (mut params, (_bus, mut control)) = match opened {
        Ok(x) => x,
        Err(e) => {
            eprintln!(
                "r4-foxglove: parameters and services are off: {}",
                r4_rt::report::sentence(&e)
            );
            return;
        }
    };
    while !r4_rt::signals::stop_requested() {
        let Ok(ask) = rx.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        match ask {
            Ask::Get(names, responder) => responder.respond(get(&mut params, &names)),
            Ask::Set(wanted, client, responder) => {
                let applied = set(&mut params, &wanted, &client);
                server.publish_parameter_values(applied.clone());
                responder.respond(applied);
            }
            Ask::Swap(body, reply) => {
                let _ = reply.send(swap(&mut control, &body));
            }
            Ask::Stop(body, reply) => {
                let r = stop_request(&body).and_then(|req| safety_call(&mut control, req));
                let _ = reply.send(r);
            }
            Ask::Reset(reply) => {
                let _ = reply.send(safety_call(&mut control, Request::Reset));
            }
            Ask::Status(reply) => {
                let r = r4_ops::swap::Ask::ask(&mut control, Request::Status)
                    .map(|r| {
                        r4_ops::status::status_json(&r.status)
                            .to_string()
                            .into_bytes()
                    })
                    .map_err(anyhow::Error::from);
                let _ = reply.send(r);
            }
        }
    }
}

/// Every gain of every running controller (or those named) as `NAME.KEY` parameters.
fn get(params: &mut Params, names: &[String]) -> Vec<Parameter> {
    let mut controllers = params.controllers().unwrap_or_default();
    if !names.is_empty() {
        controllers.retain(|c| {
            names
                .iter()
                .any(|n| n.split_once('.').is_some_and(|(a, _)| a == c))
        });
    }
    let mut out = Vec::new();
    for c in controllers {
        // a controller that serves no gains (an external program) simply has none
        for g in params.list(&c).unwrap_or_default() {
            let name = format!("{c}.{}", g.key);
            if names.is_empty() || names.contains(&name) {
                out.push(Parameter::float64(name, g.value));
            }
        }
    }
    out
}

/// Sets each parameter through its controller; a refusal goes to the client as an error
/// status and leaves the value as it was. Returns the values now in force.
fn set(params: &mut Params, wanted: &[Parameter], client: &AnyClient) -> Vec<Parameter> {
    let mut out = Vec::new();
    for p in wanted {
        let Some((controller, key)) = p.name.split_once('.') else {
            client.send_error(format!("{}: a gain is NAME.KEY, e.g. adaptive.kp", p.name));
            continue;
        };
        let value = match p.value {
            Some(ParameterValue::Float64(v)) => v,
            Some(ParameterValue::Integer(v)) => v as f64,
            _ => {
                client.send_error(format!("{}: a gain is a number", p.name));
                continue;
            }
        };
        if let Err(e) = params.set(controller, key, value, 0) {
            client.send_error(r4_rt::report::sentence(&e));
        }
        if let Ok(g) = params.get(controller, key) {
            out.push(Parameter::float64(p.name.clone(), g.value));
        }
    }
    out
}

/// `/r4/swap`: `{"name": "feedforward", "blend_ticks": 200, "force": false}` → the switch, as
/// `r4 swap --json`; a refusal (the shadow gate's with its figures) is the error.
fn swap(control: &mut r4_bus::ControlClient, body: &[u8]) -> anyhow::Result<Vec<u8>> {
    let req: serde_json::Value = serde_json::from_slice(body).context("the request is not JSON")?;
    let order = r4_ops::swap::SwapOrder::from_json(&req)?;
    let done = r4_ops::swap::swap_and_wait(control, order, SWAP_TIMEOUT)?;
    Ok(done.json().to_string().into_bytes())
}

/// `/r4/stop`'s request: `{}` (the configured category) or `{"category": 0|1|2}`.
fn stop_request(body: &[u8]) -> anyhow::Result<Request> {
    let req: serde_json::Value = match body {
        [] => serde_json::json!({}),
        b => serde_json::from_slice(b).context("the request is not JSON")?,
    };
    let Some(o) = req.as_object() else {
        bail!("a stop is a JSON object: {{}} or {{\"category\": 0, 1 or 2}}");
    };
    if let Some(k) = o.keys().find(|k| *k != "category") {
        bail!("a stop takes only `category`, not `{k}`");
    }
    let category = match o.get("category") {
        None | Some(serde_json::Value::Null) => None,
        Some(c) => match c.as_u64() {
            Some(c @ 0..=2) => Some(c as u8),
            _ => bail!("a stop's category is 0, 1 or 2, not {c}"),
        },
    };
    Ok(Request::Stop { category })
}

/// A stop or a reset through the driver: `{"ok", "message", "safety"}` as `r4 stop --json`
/// prints it; a refusal (a reset while the cause persists) is the error, with its sentence.
fn safety_call(control: &mut r4_bus::ControlClient, req: Request) -> anyhow::Result<Vec<u8>> {
    let r = r4_ops::swap::Ask::ask(control, req)?;
    if r.ok != 1 {
        bail!("{}", r.message());
    }
    let v = serde_json::json!({
        "ok": true,
        "message": r.message(),
        "safety": r4_ops::status::safety_json(&r.status),
    });
    Ok(v.to_string().into_bytes())
}

/// The channels, one per topic, with the MCAP log's topic names and schemas.
struct Channels {
    state: Arc<RawChannel>,
    reference: Arc<RawChannel>,
    command: Arc<RawChannel>,
    driver_status: Arc<RawChannel>,
    logger_status: Arc<RawChannel>,
    events: Arc<RawChannel>,
    /// The safety supervisor's stops and resets: on `/NS/events` beside the gain changes, with
    /// their own schema, as in the MCAP log.
    safety_events: Arc<RawChannel>,
}

impl Channels {
    fn new(ns: &str) -> anyhow::Result<Channels> {
        Ok(Channels {
            state: channel::<r4_bus::State>(ns)?,
            reference: channel::<Reference>(ns)?,
            command: channel::<r4_bus::Command>(ns)?,
            driver_status: channel::<DriverStatus>(ns)?,
            logger_status: channel::<LoggerStatus>(ns)?,
            events: channel::<ParamEvent>(ns)?,
            safety_events: channel_on::<r4_bus::SafetyEvent>(format::topic::<ParamEvent>(ns))?,
        })
    }
}

fn channel<T: Sample + r4_bus::Topic>(namespace: &str) -> anyhow::Result<Arc<RawChannel>> {
    channel_on::<T>(format::topic::<T>(namespace))
}

/// The channel of samples `T` on `topic`, with the MCAP log's schema of `T`.
fn channel_on<T: Sample>(topic: String) -> anyhow::Result<Arc<RawChannel>> {
    let def = T::def();
    ChannelBuilder::new(topic)
        .message_encoding(format::MESSAGE_ENCODING)
        .schema(Schema::new(
            format::schema_name(&def),
            format::SCHEMA_ENCODING,
            format::schema_text(&def).into_bytes(),
        ))
        .build_raw()
        .with_context(|| format!("cannot make the channel of {}", def.name))
}

/// References of a restarted driver's run held until its first States come (`forward`).
const EARLY_REFERENCES: usize = 4096;

/// The current driver run's log-time offset (`r4_log::runs`), ns.
fn run_shift(clock: &Option<RunClock>) -> u64 {
    clock.as_ref().map_or(0, |c| c.time_ns(c.current(), 0))
}

/// Sends `s` on `ch` with its tick's time `t` as the log time, shifted by `shift_ns` in a
/// restarted driver's run (as the MCAP log does).
fn send<T: Sample>(ch: &RawChannel, s: &T, t: f64, shift_ns: u64, buf: &mut Vec<u8>) {
    buf.clear();
    format::encode(s, buf);
    let log_time = Some((t * 1e9).round().max(0.0) as u64 + shift_ns);
    ch.log_with_meta(buf, PartialMetadata { log_time });
}

struct Subs {
    log: Subscriber<TickLog>,
    reference: Subscriber<Reference>,
    status: Subscriber<DriverStatus>,
    logger: Subscriber<LoggerStatus>,
    events: Subscriber<ParamEvent>,
}

impl Subs {
    fn new(bus: &Bus) -> anyhow::Result<Subs> {
        Ok(Subs {
            log: bus
                .subscriber::<TickLog>(r4_bus::services::DEEP_BUFFER / r4_bus::TICKS_PER_LOG)?,
            reference: bus.subscriber::<Reference>(r4_bus::services::DEEP_BUFFER)?,
            status: bus.subscriber::<DriverStatus>(32)?,
            logger: bus.subscriber::<LoggerStatus>(64)?,
            events: bus.subscriber::<ParamEvent>(256)?,
        })
    }
}

/// The data thread (this one): every millisecond, what came on the bus goes to the channels,
/// the per-tick topics decimated.
fn forward(a: &FoxgloveArgs, server: &foxglove::WebSocketServerHandle) -> anyhow::Result<()> {
    let ns = a.namespace.as_str();
    let bus = Bus::open(ns, &format!("tool-foxglove-{}", std::process::id()))?;
    let mut subs = Subs::new(&bus)?;
    let ch = Channels::new(ns)?;
    // every k-th tick of the driver's rate 1/Δt, Δt = t_k / k as its States say
    let mut every = 0;
    let mut dt = None;
    // stops and resets as the statuses tell them, the logger's way (r4_log::safety)
    let mut safety = r4_log::safety::SafetyWatch::default();
    // a restarted driver's run follows the last one in time, as in the MCAP log; a restarted
    // generator's References wait for their run's first States (at most a window's worth)
    let mut clock: Option<RunClock> = None;
    let mut reference_runs = ReferenceRuns::default();
    let mut early: Vec<Reference> = Vec::with_capacity(EARLY_REFERENCES);
    let mut buf = Vec::with_capacity(64 * 1024);
    while !r4_rt::signals::stop_requested() {
        subs.log.drain(|b| {
            if every == 0
                && let Some(s) = b.records().iter().map(|r| r.state).find(|s| s.tick > 0)
            {
                let hz = s.tick as f64 / s.t;
                every = (hz / a.rate_hz).round().max(1.0) as u64;
                dt = Some(1.0 / hz);
                clock = Some(RunClock::new((1e9 / hz).round() as u64));
            }
            let mut new_run = false;
            if let Some(c) = &mut clock {
                for r in b.records() {
                    new_run |= c.see(r.state.driver_epoch, r.state.tick);
                }
            }
            let shift = run_shift(&clock);
            if new_run {
                reference_runs.new_run();
                for r in early.drain(..) {
                    send(&ch.reference, &r, r.t, shift, &mut buf);
                }
            }
            for r in b
                .records()
                .iter()
                .filter(|r| r.state.tick % every.max(1) == 0)
            {
                send(&ch.state, &r.state, r.state.t, shift, &mut buf);
            }
            for c in b.commands().iter().filter(|c| c.tick % every.max(1) == 0) {
                send(&ch.command, c, c.t, shift, &mut buf);
            }
        })?;
        let shift = run_shift(&clock);
        subs.reference.drain(|r| {
            if every > 0 && r.tick % every == 0 {
                if !reference_runs.next_run(r.tick) {
                    send(&ch.reference, r, r.t, shift, &mut buf);
                } else if early.len() < EARLY_REFERENCES {
                    early.push(*r);
                }
            }
        })?;
        subs.status.drain(|s| {
            send(&ch.driver_status, s, s.t, shift, &mut buf);
            if let Some(e) = dt.and_then(|dt| safety.see(s, dt)) {
                send(&ch.safety_events, &e, e.t, shift, &mut buf);
            }
        })?;
        subs.logger
            .drain(|s| send(&ch.logger_status, s, s.t, shift, &mut buf))?;
        let mut changed = Vec::new();
        subs.events.drain(|ev| {
            send(&ch.events, ev, ev.t, shift, &mut buf);
            changed.push(Parameter::float64(
                format!("{}.{}", ev.controller, ev.key),
                ev.new,
            ));
        })?;
        if !changed.is_empty() && !a.read_only {
            // parameter subscribers see changes made elsewhere (r4 param, a scenario)
            server.publish_parameter_values(changed);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}
