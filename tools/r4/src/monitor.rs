//! `r4 monitor [--plain]`: watch a running stack live.
//!
//! It only subscribes (no control request, no listener on the driver's events): attaching and
//! detaching leaves the stack as it was, and a slow terminal only makes the monitor's own
//! queues overflow. Shown: tick rate, the driver's tick jitter and state→command latency,
//! missed ticks, the controllers and their health, the tracking error and its running RMSE
//! (from State and Reference, over the moves since attaching), the active controller's M̂_tot,
//! the applied torques, and the logger's lost samples. `--plain` prints one key=value line a
//! second instead, for scripts and journald.
//!
//! `--remote CELL` watches a cell through its r4-bridge instead: the same samples over Zenoh
//! (r4_remote::Stream), one code path, plus the link. The bridge's liveliness, and whether
//! anything arrives, say whether the cell is reachable; while it is not, the screen says so
//! and keeps the last values, and when the link is back the monitor goes on by itself.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use clap::Args;
use r4_bus::{
    Bus, Command, DriverStatus, LoggerStatus, Name, Reference, State, TickLog, controller_state,
    driver_mode, fallback,
};
use r4_remote::{LinkState, Stream};
use r4_stack::ReferenceWindow;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Chart, Dataset, GraphType, LegendPosition, Paragraph, Row, Table,
};

#[derive(Args)]
pub struct MonitorArgs {
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    /// One status line per second on stdout instead of the terminal UI.
    #[arg(long)]
    pub plain: bool,
    /// Detach after this many seconds (default: on q, Ctrl-C or SIGTERM).
    #[arg(long, value_parser = r4_rt::cli::seconds)]
    pub duration_s: Option<f64>,
    #[command(flatten)]
    pub remote: r4_remote::RemoteArgs,
}

/// Torque history shown: the last 2 s, one point every 10 ticks.
const TORQUE_WINDOW_S: f64 = 2.0;
const TORQUE_DECIMATION: u64 = 10;

/// Everything the screen shows, computed from the bus by [`Feed`].
#[derive(Clone, Debug, Default)]
pub struct Model {
    pub namespace: String,
    pub driver: Option<DriverStatus>,
    pub state: Option<State>,
    /// Driver ticks per second of wall time, over the last second.
    pub tick_rate: Option<f64>,
    /// Newest tracking error x_d − x, m.
    pub error: Option<[f64; 3]>,
    /// Running RMSE per axis and eq. 10's total over the moves since attaching, m.
    pub rmse: Option<[f64; 4]>,
    pub tracked_ticks: u64,
    /// The active controller's M̂_tot, kg.
    pub m_hat: Option<f64>,
    /// (t, Γ_i) per motor, N·m.
    pub torques: [Vec<(f64, f64)>; 4],
    pub logger: Option<LoggerStatus>,
    /// Seconds since the newest logger status (a logger that stopped goes stale).
    pub logger_age_s: Option<f64>,
    /// Watching a remote cell: the cell and its link (None: the local bus).
    pub link: Option<LinkView>,
}

/// A remote cell's link as the monitor sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkView {
    pub cell: String,
    /// Waiting (nothing seen yet), Connected, or Disconnected: the bridge's liveliness token is
    /// gone, or nothing came from the cell for a while ([`judge_link`]).
    pub state: LinkState,
    /// Seconds in that state; disconnected: since the newest sample or bridge status.
    pub for_s: f64,
    /// Disconnections seen since attaching.
    pub drops: u64,
    /// Connected, but no sample for this many seconds (> 1): the bridge is up and the stack
    /// says nothing (no driver running there).
    pub quiet_s: Option<f64>,
    /// Zenoh sessions opened afresh because the old one was stuck.
    pub reopened: u64,
}

/// Nothing from the cell for this long, s, and the link is taken for lost: the driver's status
/// alone comes 100 times a second.
const SILENCE_S: f64 = 1.0;
/// The bridge's own status comes once a second, even when the stack says nothing: without it
/// for this long, s, the bridge is not reachable either.
const BRIDGE_SILENCE_S: f64 = 2.0;
/// Samples that come back after this long a silence, s, start a new rate window, and no rate
/// is shown for `SETTLE_S` after: what a stall held back comes first, late (stale samples,
/// then a jump to the present), and the ticks lost meanwhile are not a second's ticks.
const STALL_S: f64 = 0.5;
const SETTLE_S: f64 = 0.5;
/// A real-time driver keeps its period: a remote rate above this many times the nominal one
/// (ticks per second of driver time) is the link catching up, not the driver.
const CATCH_UP: f64 = 1.5;
/// The bridge's token back for this long, s, and still nothing from the cell since before it
/// went: the session is stuck, and a fresh one is opened ([`Feed::revive`]). So it is, too,
/// after `STUCK_S` of nothing while the token never went.
const REOPEN_S: f64 = 2.0;
const STUCK_S: f64 = 10.0;

/// Whether a remote session is stuck ([`REOPEN_S`]), from the bridge's liveliness (`alive`,
/// for `token_s`) and the seconds since anything came from the cell.
fn stuck(alive: LinkState, token_s: f64, silence_s: Option<f64>) -> bool {
    alive == LinkState::Connected
        && silence_s.is_some_and(|s| (token_s > REOPEN_S && token_s < s) || s > STUCK_S)
}

/// What the monitor makes of a cell's link from the bridge's liveliness (`alive`) and the
/// seconds since the newest sample and since the newest bridge status (None: none yet).
pub fn judge_link(alive: LinkState, sample_s: Option<f64>, bridge_s: Option<f64>) -> LinkState {
    let heard = sample_s.is_some() || bridge_s.is_some();
    let silent = |s: Option<f64>, limit: f64| s.is_none_or(|s| s > limit);
    if alive == LinkState::Disconnected
        || (heard && silent(sample_s, SILENCE_S) && silent(bridge_s, BRIDGE_SILENCE_S))
    {
        LinkState::Disconnected
    } else if alive == LinkState::Waiting && !heard {
        LinkState::Waiting
    } else {
        LinkState::Connected
    }
}

/// Ticks per second of wall time over the last second, from (arrival, newest tick) pairs.
#[derive(Default)]
struct Rate {
    points: VecDeque<(Instant, u64)>,
}

impl Rate {
    fn see(&mut self, now: Instant, tick: u64) -> Option<f64> {
        self.points.push_back((now, tick));
        while self.points.len() > 2
            && self
                .points
                .front()
                .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.points.pop_front();
        }
        let (a, b) = (self.points.front()?, self.points.back()?);
        let dt = b.0.duration_since(a.0).as_secs_f64();
        (dt > 0.2).then(|| b.1.saturating_sub(a.1) as f64 / dt)
    }

    fn clear(&mut self) {
        self.points.clear();
    }
}

/// The link state of a remote cell, from what [`judge_link`] says at each update.
struct LinkJudge {
    cell: String,
    state: LinkState,
    since: Instant,
    drops: u64,
}

impl LinkJudge {
    fn new(cell: String, now: Instant) -> LinkJudge {
        LinkJudge {
            cell,
            state: LinkState::Waiting,
            since: now,
            drops: 0,
        }
    }

    /// The link at `now`, given the bridge's liveliness and when the newest sample and bridge
    /// status arrived.
    fn see(
        &mut self,
        now: Instant,
        alive: LinkState,
        sample: Option<Instant>,
        bridge: Option<Instant>,
    ) -> LinkView {
        let age = |t: Option<Instant>| t.map(|t| now.duration_since(t).as_secs_f64());
        let state = judge_link(alive, age(sample), age(bridge));
        if state != self.state {
            self.since = if state == LinkState::Disconnected {
                self.drops += 1;
                sample.max(bridge).unwrap_or(now)
            } else {
                now
            };
            self.state = state;
        }
        LinkView {
            cell: self.cell.clone(),
            state,
            for_s: now.duration_since(self.since).as_secs_f64(),
            drops: self.drops,
            quiet_s: age(sample).filter(|&s| state == LinkState::Connected && s > SILENCE_S),
            reopened: 0,
        }
    }
}

/// A remote cell: its session (which the streams read through), the bridge's liveliness and
/// status, and when the newest sample arrived.
struct Watch {
    remote: crate::remote::Remote,
    bridge: crate::remote::BridgeStatus,
    sample_at: Option<Instant>,
    /// No rate before this, after a stall.
    settle_until: Option<Instant>,
    judge: LinkJudge,
    /// Sessions opened afresh, and when last.
    reopened: u64,
    reopened_at: Option<Instant>,
}

/// The monitor's subscriptions and running sums.
struct Feed {
    /// State and Commands from the driver's tick log: a monitor never reads the 10 kHz topics
    /// themselves, so attaching and leaving costs the driver and the controllers nothing.
    log: Stream<TickLog>,
    refs: Stream<Reference>,
    statuses: Stream<DriverStatus>,
    loggers: Stream<LoggerStatus>,
    window: ReferenceWindow,
    newest_command: HashMap<Name, Command>,
    sum_sq: [f64; 3],
    torques: [VecDeque<(f64, f64)>; 4],
    rates: Rate,
    epoch: u64,
    logger_at: Option<Instant>,
    model: Model,
    /// A remote cell (None: the local bus). After the streams: they go first.
    watch: Option<Watch>,
    _bus: Option<Bus>,
}

/// A stream's Zenoh subscription, to be dropped elsewhere (a local one is dropped here).
fn remote_part<T: r4_remote::stream::Remote>(
    s: Stream<T>,
) -> Option<r4_remote::stream::RemoteSub<T>> {
    match s {
        Stream::Remote(r) => Some(r),
        Stream::Local(_) => None,
    }
}

/// The four subscriptions of a monitor, local or remote.
type Streams = (
    Stream<TickLog>,
    Stream<Reference>,
    Stream<DriverStatus>,
    Stream<LoggerStatus>,
);

impl Feed {
    fn local(bus: Bus, namespace: &str) -> anyhow::Result<Feed> {
        // A monitor drains ten times a second: 256 samples of 16 ticks are 0.4 s of slack.
        let streams = (
            bus.subscriber::<TickLog>(256)?.into(),
            bus.subscriber::<Reference>(8192)?.into(),
            bus.subscriber::<DriverStatus>(16)?.into(),
            bus.subscriber::<LoggerStatus>(16)?.into(),
        );
        Ok(Feed::new(streams, namespace, None, Some(bus)))
    }

    /// A remote cell's subscriptions.
    fn remote_streams(remote: &crate::remote::Remote) -> anyhow::Result<Streams> {
        let (s, k) = (&remote.session, &remote.keys);
        // Counted in messages: a tick log per 16 ticks (0.4 s in 256), a batch of references
        // per bridge drain (2 ms: 2 s in 1024).
        Ok((
            Stream::remote(s, k, 256)?,
            Stream::remote(s, k, 1024)?,
            Stream::remote(s, k, 16)?,
            Stream::remote(s, k, 16)?,
        ))
    }

    fn remote(remote: crate::remote::Remote) -> anyhow::Result<Feed> {
        let streams = Feed::remote_streams(&remote)?;
        let k = &remote.keys;
        let watch = Watch {
            bridge: remote.bridge_status()?,
            sample_at: None,
            settle_until: None,
            reopened: 0,
            reopened_at: None,
            judge: LinkJudge::new(k.cell().to_string(), Instant::now()),
            remote,
        };
        Ok(Feed::new(streams, "", Some(watch), None))
    }

    fn new(streams: Streams, namespace: &str, watch: Option<Watch>, bus: Option<Bus>) -> Feed {
        let (log, refs, statuses, loggers) = streams;
        Feed {
            log,
            refs,
            statuses,
            loggers,
            window: ReferenceWindow::new(16_384),
            newest_command: HashMap::new(),
            sum_sq: [0.0; 3],
            torques: Default::default(),
            rates: Rate::default(),
            epoch: 0,
            logger_at: None,
            model: Model {
                namespace: namespace.to_string(),
                ..Default::default()
            },
            watch,
            _bus: bus,
        }
    }

    fn update(&mut self) -> anyhow::Result<()> {
        let window = &mut self.window;
        let mut arrived = self.refs.drain(|r| window.insert(r))?;
        let newest = &mut self.newest_command;
        let mut states = Vec::new();
        arrived += self.log.drain(|b| {
            states.extend(b.records().iter().map(|r| r.state));
            for c in b.commands() {
                newest.insert(c.controller, *c);
            }
        })?;
        for s in &states {
            self.state(s);
        }
        let m = &mut self.model;
        arrived += self.statuses.drain(|s| m.driver = Some(*s))?;
        let mut got_logger = false;
        arrived += self.loggers.drain(|s| {
            m.logger = Some(*s);
            got_logger = true;
        })?;
        if got_logger {
            self.logger_at = Some(Instant::now());
        }
        self.model.logger_age_s = self.logger_at.map(|t| t.elapsed().as_secs_f64());
        self.watch_link(arrived);
        self.revive();
        if let Some(s) = self.model.state {
            self.model.tick_rate = self.tick_rate(&s);
            self.model.m_hat = self
                .newest_command
                .get(&s.active)
                .filter(|c| c.n_estimates > 0)
                .map(|c| c.estimates[0]);
        }
        for (i, q) in self.torques.iter().enumerate() {
            self.model.torques[i] = q.iter().copied().collect();
        }
        Ok(())
    }

    /// Ticks per second of wall time, newest tick `s`. Remote, none while the cell is out of
    /// reach or its samples settle after a stall, nor one that a real-time driver cannot
    /// have: the link catching up on what it held back.
    fn tick_rate(&mut self, s: &State) -> Option<f64> {
        let now = Instant::now();
        let Some(w) = &self.watch else {
            return self.rates.see(now, s.tick);
        };
        let settled = w.settle_until.is_none_or(|t| now >= t);
        if w.judge.state != LinkState::Connected || !settled {
            self.rates.clear();
            return None;
        }
        let rate = self.rates.see(now, s.tick);
        let realtime = self
            .model
            .driver
            .is_some_and(|d| d.mode == driver_mode::REALTIME);
        let nominal = (s.t > 0.0).then(|| s.tick as f64 / s.t);
        if realtime && rate.zip(nominal).is_some_and(|(r, n)| r > CATCH_UP * n) {
            // a new window from the present
            self.rates.clear();
            self.rates.see(now, s.tick);
            return None;
        }
        rate
    }

    /// Remote: the link's state into the model. Samples that come back after a stall start a
    /// new rate window, once settled ([`STALL_S`]).
    fn watch_link(&mut self, arrived: usize) {
        let Some(w) = &mut self.watch else {
            return;
        };
        let now = Instant::now();
        if arrived > 0 {
            if w.sample_at
                .is_some_and(|t| now.duration_since(t).as_secs_f64() > STALL_S)
            {
                self.rates.clear();
                w.settle_until = Some(now + Duration::from_secs_f64(SETTLE_S));
            }
            w.sample_at = Some(now);
        }
        w.remote.link.poll();
        w.bridge.poll();
        let alive = w.remote.link.state();
        let view = w.judge.see(now, alive, w.sample_at, w.bridge.at);
        self.model.link = Some(LinkView {
            reopened: w.reopened,
            ..view
        });
    }

    /// Zenoh sometimes comes back from a dropped link half-way: the bridge's token is seen
    /// again but nothing is routed to this session (the bridge logs "Received LinkStateList
    /// from unknown link", or "Unable to push non droppable network message"), and it stays
    /// so. A fresh session (a new Zenoh id) gets a fresh route; the old one is closed aside,
    /// as closing it may wait on its link. One that cannot be opened is tried again later.
    fn revive(&mut self) {
        let Some(w) = &mut self.watch else {
            return;
        };
        let silence_s = w
            .sample_at
            .max(w.bridge.at)
            .map(|t| t.elapsed().as_secs_f64());
        let link = &w.remote.link;
        let stuck = w.judge.state == LinkState::Disconnected
            && stuck(link.state(), link.for_s(), silence_s)
            && w.reopened_at
                .is_none_or(|t| t.elapsed().as_secs_f64() > REOPEN_S);
        if !stuck {
            return;
        }
        w.reopened_at = Some(Instant::now());
        let opened = w.remote.reopen().and_then(|r| {
            let streams = Feed::remote_streams(&r)?;
            Ok((streams, r.bridge_status()?, r))
        });
        let Ok(((log, refs, statuses, loggers), bridge, fresh)) = opened else {
            return;
        };
        let old = (
            remote_part(std::mem::replace(&mut self.log, log)),
            remote_part(std::mem::replace(&mut self.refs, refs)),
            remote_part(std::mem::replace(&mut self.statuses, statuses)),
            remote_part(std::mem::replace(&mut self.loggers, loggers)),
            std::mem::replace(&mut w.bridge, bridge),
            std::mem::replace(&mut w.remote, fresh),
        );
        std::thread::spawn(move || drop(old));
        w.reopened += 1;
    }

    fn state(&mut self, s: &State) {
        if s.driver_epoch != self.epoch {
            // A new driver run: its errors are a new story.
            self.epoch = s.driver_epoch;
            self.sum_sq = [0.0; 3];
            self.model.tracked_ticks = 0;
            self.model.rmse = None;
            self.torques = Default::default();
            self.newest_command.clear();
        }
        self.model.state = Some(*s);
        if s.tick.is_multiple_of(TORQUE_DECIMATION) {
            for (i, q) in self.torques.iter_mut().enumerate() {
                q.push_back((s.t, s.torque_prev[i]));
                while q.front().is_some_and(|p| p.0 < s.t - TORQUE_WINDOW_S) {
                    q.pop_front();
                }
            }
        }
        let Some(r) = self.window.get(s.tick) else {
            return;
        };
        let err = [r.x_d[0] - s.x[0], r.x_d[1] - s.x[1], r.x_d[2] - s.x[2]];
        // Only a move's error is a tracking error (issue 27: `err_mm=0.000` while the plan had
        // not started): before the plan, in the approach and the holds it is "-", as the
        // run's metrics count it (r4_metrics::is_tracked).
        let tracked = r4_metrics::is_tracked(r);
        self.model.error = tracked.then_some(err);
        if tracked {
            for (sum, e) in self.sum_sq.iter_mut().zip(err) {
                *sum += e * e;
            }
            self.model.tracked_ticks += 1;
            let n = self.model.tracked_ticks as f64;
            let r = [
                (self.sum_sq[0] / n).sqrt(),
                (self.sum_sq[1] / n).sqrt(),
                (self.sum_sq[2] / n).sqrt(),
            ];
            self.model.rmse = Some([
                r[0],
                r[1],
                r[2],
                (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt(),
            ]);
        }
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn mm(v: f64) -> String {
    format!("{:.3}", v * 1e3)
}

fn controllers(d: &DriverStatus) -> &[r4_bus::ControllerEntry] {
    &d.controllers[..(d.n_controllers as usize).min(d.controllers.len())]
}

/// The one-line form (`--plain`): key=value pairs.
/// The safety supervisor's fields of a `--plain` line: `safety=STATE`, and `stop=KIND@TICK`
/// while stopped.
fn plain_safety(d: &DriverStatus) -> Vec<String> {
    let mut out = vec![format!(
        "safety={}",
        r4_bus::safety_state::label(d.safety_state)
    )];
    if d.safety_state != r4_bus::safety_state::OK {
        let kind = r4_bus::safety_kind::label(d.safety_kind);
        out.push(format!("stop={kind}@{}", d.safety_tick));
    }
    out
}

pub fn plain_line(m: &Model) -> String {
    let mut out = match &m.link {
        None => vec![format!("ns={}", m.namespace)],
        Some(l) => link_fields(l),
    };
    match (&m.driver, &m.state) {
        (None, None) => out.push("driver=waiting".into()),
        _ => {
            if let Some(s) = &m.state {
                out.push(format!("tick={}", s.tick));
                out.push(format!("active={}", s.active));
            }
            out.push(format!(
                "rate={}",
                m.tick_rate.map_or("-".into(), |r| format!("{r:.0}"))
            ));
            if let Some(d) = &m.driver {
                out.push(format!("mode={}", driver_mode::label(d.mode)));
                out.push(format!(
                    "fallback={}",
                    fallback::label(d.fallback).replace(' ', "_")
                ));
                out.extend(plain_safety(d));
                let standby: Vec<&str> = controllers(d)
                    .iter()
                    .filter(|c| c.state == controller_state::STANDBY)
                    .map(|c| c.name.as_str())
                    .collect();
                out.push(format!(
                    "standby={}",
                    if standby.is_empty() {
                        "-".into()
                    } else {
                        standby.join(",")
                    }
                ));
                out.push(format!("missed={}", d.missed_ticks));
                out.push(format!("overruns={}", d.overruns));
                out.push(format!(
                    "jitter_us_p50={} p99={} max={}",
                    us(d.jitter_p50_ns),
                    us(d.jitter_p99_ns),
                    us(d.jitter_max_ns)
                ));
                out.push(format!(
                    "latency_us_p50={} p99={} max={}",
                    us(d.latency_p50_ns),
                    us(d.latency_p99_ns),
                    us(d.latency_max_ns)
                ));
            }
        }
    }
    if let Some(r) = &m.rmse {
        out.push(format!(
            "rmse_mm={},{},{},{}",
            mm(r[0]),
            mm(r[1]),
            mm(r[2]),
            mm(r[3])
        ));
    }
    match (&m.error, &m.state) {
        (Some(e), _) => out.push(format!("err_mm={},{},{}", mm(e[0]), mm(e[1]), mm(e[2]))),
        // the robot is known, but it is not in one of the plan's moves
        (None, Some(_)) => out.push("err_mm=-".into()),
        (None, None) => {}
    }
    if let Some(h) = m.m_hat {
        out.push(format!("m_hat_kg={h:.4}"));
    }
    match &m.logger {
        Some(l) if m.logger_age_s.is_none_or(|a| a < 2.0) => out.push(format!(
            "logger_lost={} logger_written={}",
            l.lost_total, l.samples_written
        )),
        _ => out.push("logger=none".into()),
    }
    out.join(" ")
}

fn link_label(s: LinkState) -> &'static str {
    match s {
        LinkState::Waiting => "waiting",
        LinkState::Connected => "connected",
        LinkState::Disconnected => "disconnected",
    }
}

/// `--plain`'s fields of a remote cell's link: `link=` waiting, connected or disconnected
/// (with `link_down_s=`), the drops so far, and `quiet_s=` when connected to a silent stack.
fn link_fields(l: &LinkView) -> Vec<String> {
    let mut out = vec![
        format!("cell={}", l.cell),
        format!("link={}", link_label(l.state)),
    ];
    if l.state == LinkState::Disconnected {
        out.push(format!("link_down_s={:.1}", l.for_s));
    }
    out.push(format!("link_drops={}", l.drops));
    if let Some(q) = l.quiet_s {
        out.push(format!("quiet_s={q:.1}"));
    }
    if l.reopened > 0 {
        out.push(format!("link_reopened={}", l.reopened));
    }
    out
}

/// The header's account of a remote cell and its link.
fn link_spans(l: &LinkView) -> Vec<Span<'static>> {
    let (text, colour) = match (l.state, l.quiet_s) {
        (LinkState::Waiting, _) => (
            format!("waiting for cell {}'s bridge… ({:.0} s)", l.cell, l.for_s),
            Color::Yellow,
        ),
        (LinkState::Connected, None) => match l.drops {
            0 => ("connected".to_string(), Color::Green),
            n => (format!("connected (dropped {n}× so far)"), Color::Green),
        },
        (LinkState::Connected, Some(q)) => (
            format!("connected, but no samples for {q:.0} s (is the stack running there?)"),
            Color::Yellow,
        ),
        (LinkState::Disconnected, _) => (
            format!("disconnected from cell {} for {:.0} s", l.cell, l.for_s),
            Color::Red,
        ),
    };
    let mut line = kv("cell ", l.cell.clone());
    line.push(Span::styled(
        text,
        Style::default().fg(colour).add_modifier(Modifier::BOLD),
    ));
    line.push(Span::raw("  "));
    line
}

fn kv<'a>(k: &'a str, v: String) -> Vec<Span<'a>> {
    vec![
        Span::styled(k, Style::default().fg(Color::Gray)),
        Span::styled(v, Style::default().add_modifier(Modifier::BOLD)),
        Span::raw("  "),
    ]
}

/// Draws the whole screen from the model.
pub fn draw(f: &mut Frame, m: &Model) {
    let [head, mid, track, chart, foot] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Min(8),
        Constraint::Length(1),
    ])
    .areas(f.area());
    draw_header(f, head, m);

    let [timing, ctl] =
        Layout::horizontal([Constraint::Length(46), Constraint::Min(40)]).areas(mid);
    let d = m.driver.unwrap_or_default();
    draw_timing(f, timing, &d);
    draw_controllers(f, ctl, &d);

    let [trk, log] = Layout::horizontal([Constraint::Length(64), Constraint::Min(30)]).areas(track);
    draw_tracking(f, trk, m);
    draw_logger(f, log, m);

    draw_torques(f, chart, m);
    draw_footer(f, foot);
}

/// The header: namespace (or cell and link), tick, active controller, rate, mode and fallback.
fn draw_header(f: &mut Frame, area: Rect, m: &Model) {
    let mut line = match &m.link {
        None => kv("namespace ", m.namespace.clone()),
        Some(l) => link_spans(l),
    };
    let linked = m
        .link
        .as_ref()
        .is_none_or(|l| l.state == LinkState::Connected);
    match (&m.state, &m.driver) {
        (None, None) if !linked => {}
        (None, None) => line.push(Span::styled(
            "waiting for the driver…",
            Style::default().fg(Color::Yellow),
        )),
        _ => {
            if let Some(s) = &m.state {
                line.extend(kv("tick ", format!("{} ({:.3} s)", s.tick, s.t)));
                line.extend(kv("active ", s.active.to_string()));
            }
            line.extend(kv(
                "rate ",
                m.tick_rate
                    .map_or("-".into(), |r| format!("{r:.0} ticks/s")),
            ));
            if let Some(d) = &m.driver {
                line.extend(kv("mode ", driver_mode::label(d.mode).into()));
                let fb = fallback::label(d.fallback);
                let style = if d.fallback == fallback::NONE {
                    Style::default().fg(Color::Green)
                } else {
                    Style::default().fg(Color::Red)
                };
                line.push(Span::styled("fallback ", Style::default().fg(Color::Gray)));
                line.push(Span::styled(fb, style.add_modifier(Modifier::BOLD)));
                if d.safety_state != r4_bus::safety_state::OK {
                    let stop = format!(
                        "  SAFETY {} at tick {}: {}",
                        r4_bus::safety_state::label(d.safety_state).to_uppercase(),
                        d.safety_tick,
                        r4_ops::status::safety_text(d)
                    );
                    let red = Style::default().fg(Color::Red).add_modifier(Modifier::BOLD);
                    line.push(Span::styled(stop, red));
                }
            }
        }
    }
    f.render_widget(
        Paragraph::new(Line::from(line)).block(Block::bordered().title(" r4 monitor ")),
        area,
    );
}

/// The timing panel: tick jitter and state→command latency, missed ticks, rejected commands.
fn draw_timing(f: &mut Frame, area: Rect, d: &DriverStatus) {
    let timing_lines = vec![
        Line::from(format!(
            "{:<15}{:>8} {:>8} {:>10}",
            "µs", "p50", "p99", "max"
        )),
        Line::from(format!(
            "{:<15}{:>8} {:>8} {:>10}",
            "tick jitter",
            us(d.jitter_p50_ns),
            us(d.jitter_p99_ns),
            us(d.jitter_max_ns)
        )),
        Line::from(format!(
            "{:<15}{:>8} {:>8} {:>10}",
            "state→command",
            us(d.latency_p50_ns),
            us(d.latency_p99_ns),
            us(d.latency_max_ns)
        )),
        Line::from(vec![
            Span::raw("missed ticks "),
            Span::styled(
                d.missed_ticks.to_string(),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!("  overruns {}", d.overruns)),
        ]),
        Line::from(format!(
            "rejected {}  saturated {}",
            d.rejected_commands, d.saturated_commands
        )),
    ];
    f.render_widget(
        Paragraph::new(timing_lines).block(Block::bordered().title(" timing ")),
        area,
    );
}

/// One controller's row of the controllers table, coloured by its state.
fn controller_row(c: &r4_bus::ControllerEntry) -> Row<'static> {
    let style = match c.state {
        controller_state::ACTIVE => Style::default()
            .fg(Color::Green)
            .add_modifier(Modifier::BOLD),
        controller_state::LOST => Style::default().fg(Color::Red),
        _ => Style::default(),
    };
    Row::new(vec![
        c.name.as_str().to_string(),
        controller_state::label(c.state).to_string(),
        c.consecutive_valid.to_string(),
        c.last_tick.to_string(),
        c.rejected.to_string(),
        r4_bus::reject_reason::label(c.last_reject).to_string(),
    ])
    .style(style)
}

/// The controllers panel: one row per controller the driver knows.
fn draw_controllers(f: &mut Frame, area: Rect, d: &DriverStatus) {
    let rows: Vec<Row> = controllers(d).iter().map(controller_row).collect();
    let table = Table::new(
        rows,
        [
            Constraint::Length(20),
            Constraint::Length(8),
            Constraint::Length(12),
            Constraint::Length(10),
            Constraint::Length(9),
            Constraint::Min(10),
        ],
    )
    .header(
        Row::new(vec![
            "controller",
            "state",
            "valid in row",
            "last tick",
            "rejected",
            "last rejection",
        ])
        .style(Style::default().fg(Color::Gray)),
    )
    .block(Block::bordered().title(" controllers (active, standby) "));
    f.render_widget(table, area);
}

/// The tracking panel: the newest error, the running RMSE and the active controller's M̂_tot.
fn draw_tracking(f: &mut Frame, area: Rect, m: &Model) {
    let e = m.error;
    let r = m.rmse;
    let cell = |v: Option<f64>| v.map_or("-".to_string(), mm);
    let tracking = vec![
        Line::from(format!(
            "{:<22}{:>9} {:>9} {:>9} {:>9}",
            "mm", "x", "y", "z", "total"
        )),
        Line::from(format!(
            "{:<22}{:>9} {:>9} {:>9}",
            "error x_d − x",
            cell(e.map(|e| e[0])),
            cell(e.map(|e| e[1])),
            cell(e.map(|e| e[2]))
        )),
        Line::from(format!(
            "{:<22}{:>9} {:>9} {:>9} {:>9}",
            format!("RMSE ({} ticks)", m.tracked_ticks),
            cell(r.map(|r| r[0])),
            cell(r.map(|r| r[1])),
            cell(r.map(|r| r[2])),
            cell(r.map(|r| r[3]))
        )),
        Line::from(kv(
            "M̂_tot ",
            m.m_hat
                .map_or("- (no estimate)".into(), |h| format!("{h:.4} kg")),
        )),
    ];
    f.render_widget(
        Paragraph::new(tracking)
            .block(Block::bordered().title(" tracking (moves since attaching) ")),
        area,
    );
}

/// The logger panel: lost samples and what was written, or that no logger is attached.
fn draw_logger(f: &mut Frame, area: Rect, m: &Model) {
    let logger = match &m.logger {
        Some(l) if m.logger_age_s.is_none_or(|a| a < 2.0) => {
            let lost_style = if l.lost_total == 0 {
                Style::default().fg(Color::Green)
            } else {
                Style::default().fg(Color::Red)
            };
            vec![
                Line::from(vec![
                    Span::raw("lost samples "),
                    Span::styled(
                        l.lost_total.to_string(),
                        lost_style.add_modifier(Modifier::BOLD),
                    ),
                ]),
                Line::from(format!(
                    "state {} ref {} cmd {} truth {}",
                    l.lost_state, l.lost_reference, l.lost_command, l.lost_truth
                )),
                Line::from(format!(
                    "{} messages, {:.1} MB, file #{}",
                    l.samples_written,
                    l.bytes_written as f64 / 1e6,
                    l.file_index
                )),
                Line::from(format!("writer backlog {}", l.writer_backlog)),
            ]
        }
        _ => vec![Line::from(Span::styled(
            "no logger attached",
            Style::default().fg(Color::Gray),
        ))],
    };
    f.render_widget(
        Paragraph::new(logger).block(Block::bordered().title(" logger ")),
        area,
    );
}

/// The footer: how to leave.
fn draw_footer(f: &mut Frame, area: Rect) {
    f.render_widget(
        Paragraph::new(Line::from(Span::styled(
            " q: detach (the stack keeps running)",
            Style::default().fg(Color::Gray),
        ))),
        area,
    );
}

/// The torque chart: Γ1..Γ4 over the last 2 s, bounds fitted to the data.
fn draw_torques(f: &mut Frame, area: Rect, m: &Model) {
    let colours = [Color::Cyan, Color::Yellow, Color::Magenta, Color::Green];
    let names = ["Γ1", "Γ2", "Γ3", "Γ4"];
    let (mut t0, mut t1, mut lo, mut hi) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in &m.torques {
        for &(t, v) in s {
            t0 = t0.min(t);
            t1 = t1.max(t);
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !t0.is_finite() {
        (t0, t1, lo, hi) = (0.0, TORQUE_WINDOW_S, -1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.1).max(0.1);
    let (lo, hi) = (lo - pad, hi + pad);
    let t1 = t1.max(t0 + 1e-3);
    let datasets: Vec<Dataset> = m
        .torques
        .iter()
        .enumerate()
        .map(|(i, s)| {
            Dataset::default()
                .name(names[i])
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(colours[i]))
                .data(s)
        })
        .collect();
    let chart = Chart::new(datasets)
        .legend_position(Some(LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)))
        .block(Block::bordered().title(" applied torques, N·m (last 2 s) "))
        .x_axis(
            Axis::default()
                .title("t [s]")
                .bounds([t0, t1])
                .labels([format!("{t0:.2}"), format!("{t1:.2}")]),
        )
        .y_axis(Axis::default().bounds([lo, hi]).labels([
            format!("{lo:.1}"),
            format!("{:.1}", (lo + hi) / 2.0),
            format!("{hi:.1}"),
        ]));
    f.render_widget(chart, area);
}

pub fn main(a: MonitorArgs) -> anyhow::Result<()> {
    r4_rt::signals::install()?;
    let mut feed = match crate::remote::Remote::of(&a.remote)? {
        Some(r) => Feed::remote(r)?,
        None => {
            let bus = Bus::open(&a.namespace, &format!("monitor-{}", std::process::id()))?;
            Feed::local(bus, &a.namespace)?
        }
    };
    let t0 = Instant::now();
    let over = |t0: Instant| {
        a.duration_s
            .is_some_and(|d| t0.elapsed().as_secs_f64() >= d)
            || r4_rt::signals::stop_requested()
    };
    if a.plain {
        let mut next = Instant::now() + Duration::from_secs(1);
        while !over(t0) {
            feed.update()?;
            if Instant::now() >= next {
                next += Duration::from_secs(1);
                println!("{}", plain_line(&feed.model));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        return Ok(());
    }
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    let mut terminal = ratatui::try_init()
        .map_err(|e| anyhow!("cannot open the terminal for the monitor ({e}); try --plain"))?;
    let result = (|| -> anyhow::Result<()> {
        while !over(t0) {
            feed.update()?;
            terminal
                .draw(|f| draw(f, &feed.model))
                .context("cannot draw the monitor")?;
            if event::poll(Duration::from_millis(100))?
                && let Event::Key(k) = event::read()?
            {
                let ctrl_c =
                    k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if k.kind == KeyEventKind::Press
                    && (ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc))
                {
                    return Ok(());
                }
            }
        }
        Ok(())
    })();
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn synthetic() -> Model {
        let mut d = DriverStatus {
            tick: 123_456,
            mode: driver_mode::REALTIME,
            missed_ticks: 7,
            jitter_p50_ns: 12_300,
            jitter_p99_ns: 45_600,
            jitter_max_ns: 1_234_000,
            latency_p99_ns: 31_000,
            n_controllers: 2,
            ..Default::default()
        };
        d.controllers[0] = r4_bus::ControllerEntry {
            name: Name::new("adaptive").unwrap(),
            state: controller_state::ACTIVE,
            consecutive_valid: 900,
            last_tick: 123_455,
            ..Default::default()
        };
        d.controllers[1] = r4_bus::ControllerEntry {
            name: Name::new("feedforward").unwrap(),
            state: controller_state::STANDBY,
            consecutive_valid: 880,
            last_tick: 123_454,
            ..Default::default()
        };
        let state = State {
            tick: 123_456,
            t: 12.3456,
            active: Name::new("adaptive").unwrap(),
            ..Default::default()
        };
        Model {
            namespace: "lab".into(),
            driver: Some(d),
            state: Some(state),
            tick_rate: Some(10_001.0),
            error: Some([0.0004, -0.0007, 0.0031]),
            rmse: Some([0.00081, 0.00093, 0.00374, 0.00393]),
            tracked_ticks: 8000,
            m_hat: Some(0.8123),
            torques: [
                vec![(12.0, 1.0), (12.3, -3.0)],
                vec![(12.0, 2.0)],
                vec![],
                vec![(12.3, 20.0)],
            ],
            logger: Some(LoggerStatus {
                lost_total: 3,
                lost_command: 3,
                samples_written: 5_000_000,
                ..Default::default()
            }),
            logger_age_s: Some(0.05),
            link: None,
        }
    }

    fn remote(state: LinkState, for_s: f64, drops: u64, quiet_s: Option<f64>) -> Model {
        Model {
            link: Some(LinkView {
                cell: "c1".into(),
                state,
                for_s,
                drops,
                quiet_s,
                reopened: 0,
            }),
            ..synthetic()
        }
    }

    fn screen(m: &Model) -> String {
        let mut t = Terminal::new(TestBackend::new(130, 40)).unwrap();
        t.draw(|f| draw(f, m)).unwrap();
        let buf = t.backend().buffer().clone();
        let w = buf.area.width as usize;
        buf.content()
            .chunks(w)
            .map(|row| row.iter().map(|c| c.symbol()).collect::<String>())
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_screen_shows_timing_controllers_tracking_estimate_and_logger() {
        let s = screen(&synthetic());
        for want in [
            "namespace lab",
            "123456",
            "10001 ticks/s",
            "realtime",
            "tick jitter",
            "45.6",
            "1234.0",
            "state→command",
            "missed ticks 7",
            "adaptive",
            "active",
            "feedforward",
            "standby",
            "RMSE (8000 ticks)",
            "3.740",
            "3.930",
            "0.8123 kg",
            "lost samples 3",
            "applied torques",
            "Γ1",
        ] {
            assert!(s.contains(want), "`{want}` missing from the screen:\n{s}");
        }
    }

    #[test]
    fn without_a_driver_or_logger_the_screen_says_so() {
        let s = screen(&Model {
            namespace: "none".into(),
            ..Default::default()
        });
        assert!(s.contains("waiting for the driver"), "{s}");
        assert!(s.contains("no logger attached"), "{s}");
        let line = plain_line(&Model {
            namespace: "none".into(),
            ..Default::default()
        });
        assert_eq!(line, "ns=none driver=waiting logger=none");
        // outside the plan's moves there is no tracking error to show (issue 27: it said 0.000)
        let line = plain_line(&Model {
            error: None,
            ..synthetic()
        });
        assert!(line.contains(" err_mm=- "), "{line}");
        let line = plain_line(&synthetic());
        assert!(
            line.contains("tick=123456")
                && line.contains("missed=7")
                && line.contains("standby=feedforward")
                && line.contains("logger_lost=3"),
            "{line}"
        );
    }

    #[test]
    fn a_remote_cell_shows_its_link_on_the_screen_and_in_plain_lines() {
        let up = remote(LinkState::Connected, 12.0, 0, None);
        let s = screen(&up);
        assert!(s.contains("cell c1  connected  tick 123456"), "{s}");
        assert!(!s.contains("namespace"), "{s}");
        let line = plain_line(&up);
        assert!(
            line.starts_with("cell=c1 link=connected link_drops=0 tick=123456 "),
            "{line}"
        );
        // Lost: said at once, with the last values seen and no rate.
        let down = Model {
            tick_rate: None,
            ..remote(LinkState::Disconnected, 3.4, 2, None)
        };
        let s = screen(&down);
        assert!(s.contains("disconnected from cell c1 for 3 s"), "{s}");
        assert!(s.contains("123456") && s.contains("rate -"), "{s}");
        let line = plain_line(&down);
        assert!(
            line.starts_with("cell=c1 link=disconnected link_down_s=3.4 link_drops=2 tick="),
            "{line}"
        );
        assert!(line.contains(" rate=- "), "{line}");
        // Back, after two drops.
        let s = screen(&remote(LinkState::Connected, 1.0, 2, None));
        assert!(s.contains("connected (dropped 2× so far)"), "{s}");
        // Connected to a bridge whose stack says nothing.
        let quiet = remote(LinkState::Connected, 9.0, 0, Some(4.2));
        assert!(screen(&quiet).contains("no samples for 4 s"));
        assert!(plain_line(&quiet).contains("link=connected link_drops=0 quiet_s=4.2 "));
        // Not reached yet: one message, not also the driver's.
        let waiting = Model {
            link: remote(LinkState::Waiting, 2.0, 0, None).link,
            ..Default::default()
        };
        let s = screen(&waiting);
        assert!(s.contains("waiting for cell c1's bridge… (2 s)"), "{s}");
        assert!(!s.contains("waiting for the driver"), "{s}");
        assert_eq!(
            plain_line(&waiting),
            "cell=c1 link=waiting link_drops=0 driver=waiting logger=none"
        );
        // Local lines are as they were.
        let local = plain_line(&synthetic());
        assert!(local.starts_with("ns=lab tick=") && !local.contains("link"));
    }

    #[test]
    fn the_link_is_lost_with_the_bridges_token_or_when_nothing_comes() {
        use LinkState::*;
        assert_eq!(judge_link(Waiting, None, None), Waiting);
        // the bridge is up, no driver there yet
        assert_eq!(judge_link(Connected, None, None), Connected);
        assert_eq!(judge_link(Connected, None, Some(0.5)), Connected);
        assert_eq!(judge_link(Waiting, Some(0.1), None), Connected);
        assert_eq!(judge_link(Connected, Some(0.05), Some(0.5)), Connected);
        assert_eq!(
            judge_link(Disconnected, Some(0.05), Some(0.5)),
            Disconnected
        );
        // nothing for over a second, the token not gone yet (its lease runs)
        assert_eq!(judge_link(Connected, Some(1.2), Some(2.1)), Disconnected);
        assert_eq!(judge_link(Connected, Some(1.2), None), Disconnected);
        // the stack says nothing, but the bridge's own status comes: connected
        assert_eq!(judge_link(Connected, Some(30.0), Some(0.8)), Connected);
    }

    #[test]
    fn a_dropped_link_is_one_drop_and_comes_back_by_itself() {
        use LinkState::*;
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut j = LinkJudge::new("c1".into(), t0);
        assert_eq!(j.see(t0, Waiting, None, None).state, Waiting);
        let v = j.see(at(1.0), Connected, Some(at(1.0)), Some(at(0.9)));
        assert_eq!((v.state, v.drops, v.quiet_s), (Connected, 0, None));
        // The newest sample at 2 s, bridge status at 1.4 s: at 3.5 s nothing came for 1.5 s
        // (and no bridge status for 2.1 s), the token still there.
        let v = j.see(at(3.5), Connected, Some(at(2.0)), Some(at(1.4)));
        assert_eq!((v.state, v.drops), (Disconnected, 1));
        assert!((v.for_s - 1.5).abs() < 1e-6, "{v:?}");
        // Then the token goes: the same drop.
        let v = j.see(at(4.0), Disconnected, Some(at(2.0)), Some(at(1.4)));
        assert_eq!((v.state, v.drops), (Disconnected, 1));
        assert!((v.for_s - 2.0).abs() < 1e-6, "{v:?}");
        // Back.
        let v = j.see(at(6.0), Connected, Some(at(6.0)), Some(at(1.4)));
        assert_eq!((v.state, v.drops, v.for_s), (Connected, 1, 0.0));
        // The stack stops, the bridge stays: connected, quiet.
        let v = j.see(at(8.0), Connected, Some(at(6.0)), Some(at(7.5)));
        assert_eq!((v.state, v.drops), (Connected, 1));
        assert!(v.quiet_s.is_some_and(|q| (q - 2.0).abs() < 1e-6), "{v:?}");
    }

    #[test]
    fn a_session_is_stuck_when_the_token_came_back_and_nothing_followed() {
        use LinkState::*;
        // A link just lost: the token, seen for minutes, not gone yet (its lease runs).
        assert!(!stuck(Connected, 300.0, Some(1.5)));
        // Gone: Zenoh reconnects by itself.
        assert!(!stuck(Disconnected, 5.0, Some(20.0)));
        // Back for a second, nothing yet: give it time.
        assert!(!stuck(Connected, 1.0, Some(6.0)));
        // Back for 2.5 s, still nothing since before it went.
        assert!(stuck(Connected, 2.5, Some(6.0)));
        // The token never went, and nothing for over 10 s.
        assert!(stuck(Connected, 300.0, Some(10.5)));
        // Nothing ever came: not a stuck session (no bridge status yet).
        assert!(!stuck(Connected, 300.0, None));
    }

    #[test]
    fn a_rate_window_begun_after_a_gap_gives_the_drivers_rate_not_the_gap() {
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut r = Rate::default();
        assert_eq!(r.see(t0, 0), None);
        let mut rate = None;
        for i in 1..=10 {
            rate = r.see(at(i as f64 * 0.1), i * 1000);
        }
        assert!(rate.is_some_and(|r| (r - 10_000.0).abs() < 1.0), "{rate:?}");
        // 3 s of nothing new (each update sees the same tick), then ticks 30 000 on: across
        // the gap that is 30 000 ticks in the last second.
        for i in 11..40 {
            r.see(at(i as f64 * 0.1), 10_000);
        }
        let across = r.see(at(4.0), 40_000);
        assert!(across.is_some_and(|r| r > 25_000.0), "{across:?}");
        r.clear();
        assert_eq!(r.see(at(4.0), 40_000), None);
        assert_eq!(r.see(at(4.1), 41_000), None);
        let rate = r.see(at(4.3), 43_000);
        assert!(rate.is_some_and(|r| (r - 10_000.0).abs() < 1.0), "{rate:?}");
    }
}
