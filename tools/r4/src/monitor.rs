//! `r4 monitor [--plain]`: watch a running stack live.
//!
//! It only subscribes (no control request, no listener on the driver's events): attaching and
//! detaching leaves the stack as it was, and a slow terminal only makes the monitor's own
//! queues overflow. Shown: tick rate, the driver's tick jitter and state→command latency,
//! missed ticks, the controllers and their health, the tracking error and its running RMSE
//! (from State and Reference, over the moves since attaching), the active controller's M̂_tot,
//! the applied torques, and the logger's lost samples. `--plain` prints one key=value line a
//! second instead, for scripts and journald.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use clap::Args;
use r4_bus::{
    Bus, Command, DriverStatus, LoggerStatus, Name, Reference, State, Subscriber, TickLog,
    controller_state, driver_mode, fallback,
};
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
    #[arg(long)]
    pub duration_s: Option<f64>,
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
}

/// The monitor's subscriptions and running sums.
struct Feed {
    /// State and Commands from the driver's tick log: a monitor never reads the 10 kHz topics
    /// themselves, so attaching and leaving costs the driver and the controllers nothing.
    log: Subscriber<TickLog>,
    refs: Subscriber<Reference>,
    statuses: Subscriber<DriverStatus>,
    loggers: Subscriber<LoggerStatus>,
    window: ReferenceWindow,
    newest_command: HashMap<Name, Command>,
    sum_sq: [f64; 3],
    torques: [VecDeque<(f64, f64)>; 4],
    rates: VecDeque<(Instant, u64)>,
    epoch: u64,
    logger_at: Option<Instant>,
    model: Model,
}

impl Feed {
    fn new(bus: &Bus, namespace: &str) -> anyhow::Result<Feed> {
        Ok(Feed {
            // A monitor drains ten times a second: 256 samples of 16 ticks are 0.4 s of slack.
            log: bus.subscriber::<TickLog>(256)?,
            refs: bus.subscriber::<Reference>(8192)?,
            statuses: bus.subscriber::<DriverStatus>(16)?,
            loggers: bus.subscriber::<LoggerStatus>(16)?,
            window: ReferenceWindow::new(16_384),
            newest_command: HashMap::new(),
            sum_sq: [0.0; 3],
            torques: Default::default(),
            rates: VecDeque::new(),
            epoch: 0,
            logger_at: None,
            model: Model {
                namespace: namespace.to_string(),
                ..Default::default()
            },
        })
    }

    fn update(&mut self) -> anyhow::Result<()> {
        let window = &mut self.window;
        self.refs.drain(|r| window.insert(r))?;
        let newest = &mut self.newest_command;
        let mut states = Vec::new();
        self.log.drain(|b| {
            states.extend(b.records().iter().map(|r| r.state));
            for c in b.commands() {
                newest.insert(c.controller, *c);
            }
        })?;
        for s in &states {
            self.state(s);
        }
        let m = &mut self.model;
        self.statuses.drain(|s| m.driver = Some(*s))?;
        let mut got_logger = false;
        self.loggers.drain(|s| {
            m.logger = Some(*s);
            got_logger = true;
        })?;
        if got_logger {
            self.logger_at = Some(Instant::now());
        }
        self.model.logger_age_s = self.logger_at.map(|t| t.elapsed().as_secs_f64());
        if let Some(s) = self.model.state {
            let now = Instant::now();
            self.rates.push_back((now, s.tick));
            while self.rates.len() > 2
                && self
                    .rates
                    .front()
                    .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
            {
                self.rates.pop_front();
            }
            if let (Some(a), Some(b)) = (self.rates.front(), self.rates.back()) {
                let dt = b.0.duration_since(a.0).as_secs_f64();
                self.model.tick_rate = (dt > 0.2).then(|| b.1.saturating_sub(a.1) as f64 / dt);
            }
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
        self.model.error = Some(err);
        if (1..=4).contains(&r.segment) {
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
pub fn plain_line(m: &Model) -> String {
    let mut out = vec![format!("ns={}", m.namespace)];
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
    if let Some(e) = &m.error {
        out.push(format!("err_mm={},{},{}", mm(e[0]), mm(e[1]), mm(e[2])));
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

/// The header: namespace, tick, active controller, rate, mode and fallback.
fn draw_header(f: &mut Frame, area: Rect, m: &Model) {
    let mut line = kv("namespace ", m.namespace.clone());
    match (&m.state, &m.driver) {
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
    let bus = Bus::open(&a.namespace, &format!("monitor-{}", std::process::id()))?;
    let mut feed = Feed::new(&bus, &a.namespace)?;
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
        let line = plain_line(&synthetic());
        assert!(
            line.contains("tick=123456")
                && line.contains("missed=7")
                && line.contains("standby=feedforward")
                && line.contains("logger_lost=3"),
            "{line}"
        );
    }
}
