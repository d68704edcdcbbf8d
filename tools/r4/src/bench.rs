//! `r4 bench`: every performance figure of r4, measured side by side in one run on this
//! machine. Noisy figures are repeated and given as median with min and max. Nothing here is
//! configured: every number is measured.

use std::path::{Path, PathBuf};
use std::process::{Command as Proc, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use clap::Args;
use r4_bus::Name;
use r4_child::ChildGroup;
use r4_config::{ConfigSource, RealtimeSettings, RobotConfig, Scenario};
use r4_plant::Hardware;
use r4_stack::ControllerHost;
use r4_stack::sim::{SimSpec, Simulation};
use serde_json::{Value, json};

use crate::plot::Distribution;

#[derive(Args)]
pub struct BenchArgs {
    /// A short run (under a minute here): fewer ticks, one repetition of the noisy figures.
    #[arg(long)]
    pub quick: bool,
    #[arg(long)]
    pub json: bool,
    /// Repetitions of each noisy figure (default 3, or 1 with --quick).
    #[arg(long)]
    pub runs: Option<usize>,
    /// Also draw the real-time latency distributions (r4's tick jitter and state→command
    /// latency, cyclictest's wake-up latency) as DIR/latency.png.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Only the section of users' controllers (the built-in adaptive law, the Rust and the
    /// Python examples side by side).
    #[arg(long)]
    pub controllers_only: bool,
}

/// median, min, max of a set of measurements.
pub(crate) fn stats(v: &[f64]) -> Value {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return json!(null);
    }
    json!({"median": s[s.len() / 2], "min": s[0], "max": s[s.len() - 1], "n": s.len()})
}

fn median(v: &Value) -> f64 {
    v["median"].as_f64().unwrap_or(f64::NAN)
}

fn bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    exe.parent()
        .map(Path::to_path_buf)
        .context("the r4 binary has no directory")
}

pub(crate) fn run_json(bin: &Path, args: &[&str]) -> anyhow::Result<Value> {
    let out = Proc::new(bin)
        .args(args)
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .with_context(|| bin.display().to_string())?;
    if !out.status.success() {
        bail!(
            "{} {} failed: {}",
            bin.display(),
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    serde_json::from_slice(&out.stdout)
        .with_context(|| format!("{} printed no JSON", bin.display()))
}

/// ns per call of `f`, timed over `n` calls.
fn ns_per(n: u64, mut f: impl FnMut()) -> f64 {
    for _ in 0..n / 10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed().as_nanos() as f64 / n as f64
}

fn inprocess(quick: bool, runs: usize) -> anyhow::Result<Value> {
    let src = ConfigSource::builtin();
    let robot = src.robot()?;
    let scenario = src.scenario("paper-20g-200g", &robot)?;
    let bench = InProcess {
        src,
        robot,
        scenario,
        quick,
    };
    let per_controller = bench.ticks_per_s(runs)?;
    let ns_per_tick = bench.ns_per_tick()?;
    Ok(json!({
        "scenario": "paper-20g-200g",
        "ticks_per_s": per_controller,
        "ns_per_tick": ns_per_tick,
    }))
}

/// The safety supervisor's judgement of one tick with every check passing (the longest path:
/// a violation returns at its first finding; the pose of the criterion bench
/// `safety_supervisor_tick`), in ns per tick over `runs` repetitions, and the allocations the
/// measured loops made (r4-rt's counter, r4's global allocator). The goal: no allocation, and
/// at most 1 % of the tick period.
fn supervisor(quick: bool, runs: usize) -> anyhow::Result<Value> {
    use r4_rt::alloc_counter::{count_allocations, installed};
    use r4_stack::supervisor::{Limits, SafetyState, Supervisor};
    if !installed() {
        bail!("r4's global allocator does not count: the supervisor's allocations cannot be told");
    }
    let robot = ConfigSource::builtin().robot()?;
    let mut sup = Supervisor::new(Limits::from_settings(&robot.safety));
    let state = r4_bus::State {
        q: [0.47; 4],
        q_dot: [3.0, -2.0, 1.0, -1.5],
        x: [0.05, -0.03, -0.54],
        x_dot: [1.2, -0.8, 0.1],
        ..Default::default()
    };
    let x_d = [0.051, -0.031, -0.54];
    let n = if quick { 200_000 } else { 2_000_000 };
    let (mut per_tick, mut allocations) = (Vec::new(), 0);
    for _ in 0..runs {
        let (ns, a) = count_allocations(|| {
            ns_per(n, || {
                let a = sup.tick(std::hint::black_box(&state), Some(&x_d), true);
                std::hint::black_box(a);
            })
        });
        per_tick.push(ns);
        allocations += a;
    }
    if sup.state() != SafetyState::Ok {
        bail!(
            "the measured pose tripped the supervisor: the figure would not be of its longest path"
        );
    }
    let goal_ns = robot.dt() * 1e9 * 0.01;
    let ns = stats(&per_tick);
    let met = allocations == 0 && median(&ns) <= goal_ns;
    // every judged tick counted, `ns_per`'s warm-up included
    Ok(json!({
        "ns_per_tick": ns, "ticks": n * runs as u64 * 11 / 10, "allocations": allocations,
        "goal": {"allocations": 0, "ns_per_tick_max": goal_ns, "met": met},
    }))
}

/// The in-process figures' configuration: the built-in robot and scenario, and the run length.
struct InProcess {
    src: ConfigSource,
    robot: RobotConfig,
    scenario: Scenario,
    quick: bool,
}

impl InProcess {
    /// Whole simulations with each controller, `runs` times: ticks per second.
    fn ticks_per_s(&self, runs: usize) -> anyhow::Result<serde_json::Map<String, Value>> {
        let cycles = if self.quick { 5 } else { 25 };
        let mut per_controller = serde_json::Map::new();
        for (name, cfg) in self.laws()? {
            let spec = SimSpec {
                robot: self.robot,
                scenario: self.scenario.clone(),
                controllers: vec![(name.clone(), cfg)],
                swaps: vec![],
                force_swaps: false,
                cycles: Some(cycles),
            };
            let mut rates = Vec::new();
            for _ in 0..runs {
                let mut sim = Simulation::new(&spec)?;
                let t = Instant::now();
                while !sim.done() {
                    sim.step()?;
                }
                rates.push(sim.ticks() as f64 / t.elapsed().as_secs_f64());
            }
            per_controller.insert(name, stats(&rates));
        }
        Ok(per_controller)
    }

    /// Per-piece costs (plant, forward kinematics, trajectory, controllers) in ns per call, at
    /// a pose in the middle of a move.
    fn ns_per_tick(&self) -> anyhow::Result<Value> {
        let (robot, scenario) = (&self.robot, &self.scenario);
        let n = if self.quick { 50_000 } else { 500_000 };
        let r = robot.robot();
        let mut plant = r4_plant::SimPlant::new(scenario.plant_params(robot))?;
        let plant_ns = ns_per(n, || {
            let _ = plant.write(&r4_model::Vector4::new(0.2, -0.2, 0.1, -0.1));
            let _ = std::hint::black_box(plant.read());
        });
        let state0 = r4_bus::State {
            x: scenario.initial_position,
            ..Default::default()
        };
        let plan = r4_stack::sim::plan_from(robot, scenario, &state0, 1)?;
        let k = plan.cycles_start_tick() + plan.move_ticks() / 3;
        let reference = plan.reference(k);
        let x = r4_model::Vector3::from(reference.x_d);
        let q = r4_model::Vector4::from(reference.q_d);
        let guess = x + r4_model::Vector3::new(2e-5, -1e-5, 1e-5);
        let fk_ns = ns_per(n, || {
            let _ = std::hint::black_box(r.fk(std::hint::black_box(&q), &guess));
        });
        let traj_ns = ns_per(n, || {
            let _ = std::hint::black_box(plan.reference(std::hint::black_box(k)));
        });
        let state = r4_bus::State {
            tick: k,
            x: reference.x_d,
            q: reference.q_d,
            ..Default::default()
        };
        let ctl = self.controller_ns(n, &state, &reference)?;
        Ok(json!({"plant_rk4": plant_ns, "fk": fk_ns, "trajectory": traj_ns, "controller": ctl}))
    }

    /// ns per step of each controller, `n` steps at `state` and `reference`.
    fn controller_ns(
        &self,
        n: u64,
        state: &r4_bus::State,
        reference: &r4_bus::Reference,
    ) -> anyhow::Result<serde_json::Map<String, Value>> {
        let (dt, r) = (self.robot.dt(), self.robot.robot());
        let mut ctl = serde_json::Map::new();
        for (name, cfg) in self.laws()? {
            let law = cfg
                .build(r, dt)
                .with_context(|| format!("controller `{name}` is not a built-in law"))?;
            let mut host = ControllerHost::new(Name::new(&name).unwrap_or(Name::NONE), law, r, dt);
            ctl.insert(
                name,
                json!(ns_per(n, || {
                    let _ = std::hint::black_box(host.step(state, Some(reference)));
                })),
            );
        }
        Ok(ctl)
    }

    /// The configuration's controller instances whose laws run in this process (a program of
    /// its own is measured by `r4 bench controllers`).
    fn laws(&self) -> anyhow::Result<Vec<(String, r4_config::ControllerConfig)>> {
        let (r, dt) = (self.robot.robot(), self.robot.dt());
        let mut v = Vec::new();
        for name in self.src.controller_names() {
            let (name, cfg) = self.src.controller(&name)?;
            if cfg.build(r, dt).is_some() {
                v.push((name, cfg));
            }
        }
        Ok(v)
    }
}

fn pingpong(dir: &Path, quick: bool, runs: usize, dma: bool) -> anyhow::Result<Value> {
    let n = if quick { "20000" } else { "200000" };
    let mut out = serde_json::Map::new();
    let cases: [(&str, &[&str]); 4] = [
        ("iox-block", &["iox-block"]),
        ("iox-poll-20us", &["iox-poll", "--poll-us", "20"]),
        ("iox-poll-100us", &["iox-poll", "--poll-us", "100"]),
        ("uds", &["uds"]),
    ];
    for (label, args) in cases {
        let mut rts = Vec::new();
        let mut last = Value::Null;
        for _ in 0..runs {
            let mut a: Vec<&str> = args.to_vec();
            a.extend(["-n", n, "--json"]);
            if dma {
                a.push("--dma-latency");
            }
            let v = run_json(&dir.join("r4-pingpong"), &a)?;
            rts.push(v["rt_per_s"].as_f64().unwrap_or(f64::NAN));
            last = v;
        }
        out.insert(label.into(), json!({"rt_per_s": stats(&rts), "last": last}));
    }
    Ok(Value::Object(out))
}

fn stack(dir: &Path, quick: bool, runs: usize, with_logger: bool) -> anyhow::Result<Value> {
    let cycles = if quick { "2" } else { "10" };
    let mut rates = Vec::new();
    let mut last = Value::Null;
    // with the logger: what it lost, summed over the runs, and its own CPU time per tick
    let (mut lost, mut logger_cpu_us) = (0, Vec::new());
    let tmp = std::env::temp_dir().join(format!("r4-bench-{}.mcap", std::process::id()));
    for i in 0..runs {
        let ns = format!(
            "bench{}-{i}{}",
            std::process::id(),
            if with_logger { "l" } else { "" }
        );
        let tmp_s = tmp.display().to_string();
        let mut a = vec!["run", "--json", "--namespace", &ns, "--cycles", cycles];
        if with_logger {
            a.extend(["--log", &tmp_s]);
        }
        let v = run_json(&dir.join("r4"), &a)?;
        rates.push(v["steady_ticks_per_s"].as_f64().unwrap_or(f64::NAN));
        if with_logger {
            lost += v["log"]["lost_total"]
                .as_u64()
                .context("r4 run --log reported no lost_total")?;
            let cpu_s = v["processes"]
                .as_array()
                .into_iter()
                .flatten()
                .find(|p| p["name"] == "r4-logger")
                .and_then(|p| p["cpu_s"].as_f64());
            let ticks = v["ticks"].as_f64();
            logger_cpu_us.push(cpu_s.zip(ticks).map_or(f64::NAN, |(c, t)| c / t * 1e6));
        }
        last = v;
    }
    let _ = std::fs::remove_file(&tmp);
    let mut out = json!({"steady_ticks_per_s": stats(&rates), "processes": last["processes"], "missed_ticks": last["missed_ticks"]});
    if with_logger {
        out["lost_total"] = lost.into();
        out["logger_cpu_us_per_tick"] = stats(&logger_cpu_us);
    }
    Ok(out)
}

/// The stack alone — driver, trajectory generator, controller, no `r4 run` recorder beside
/// them — in lockstep: ticks per second from the driver's own status samples (every 100
/// ticks), the first 1000 ticks (start-up, connections) excluded.
fn stack_bare(dir: &Path, quick: bool, runs: usize) -> anyhow::Result<Value> {
    let ticks = if quick { 20_000u64 } else { 100_000 };
    let mut rates = Vec::new();
    for i in 0..runs {
        let ns = format!("benchbare{}-{i}", std::process::id());
        let bus = r4_bus::Bus::open(&ns, "bench-probe")?;
        let mut statuses = bus.subscriber::<r4_bus::DriverStatus>(
            <r4_bus::DriverStatus as r4_bus::Topic>::QOS.subscriber_max_buffer_size,
        )?;
        let mut kids = ChildGroup::new(Duration::from_secs(5));
        start(
            &mut kids,
            dir,
            &ns,
            "r4-controller",
            &["--name", "adaptive"],
        )?;
        start(&mut kids, dir, &ns, "r4-trajgen", &["--cycles", "0"])?;
        start(
            &mut kids,
            dir,
            &ns,
            "r4-driver",
            &[
                "--mode",
                "lockstep",
                "--activate",
                "adaptive",
                "--ticks",
                &ticks.to_string(),
            ],
        )?;
        let (mut first, mut last) = (None, None);
        let t0 = Instant::now();
        let ended = loop {
            let now = Instant::now();
            statuses.drain(|s| {
                if s.tick >= 1000 {
                    first.get_or_insert((now, s.tick));
                    last = Some((now, s.tick));
                }
            })?;
            match kids.children()[2].try_wait() {
                Some(st) => break Ok(st),
                None if t0.elapsed() < Duration::from_secs(300) => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                None => {
                    break Err(anyhow!("the lockstep driver did not finish within 300 s"));
                }
            }
        };
        kids.stop_all();
        let st = ended?;
        if !st.success() {
            bail!("the lockstep driver exited with {st}");
        }
        match (first, last) {
            (Some((t_a, k_a)), Some((t_b, k_b))) if k_b > k_a => {
                rates.push((k_b - k_a) as f64 / t_b.duration_since(t_a).as_secs_f64())
            }
            _ => bail!("too few driver statuses to time the run"),
        }
    }
    Ok(json!({"ticks": ticks, "steady_ticks_per_s": stats(&rates)}))
}

/// [`realtime`] `runs` times: the last run's figures and histograms (for the plot), and the
/// spread of the headline figures over all runs (median, min, max).
fn realtime_repeated(
    dir: &Path,
    quick: bool,
    runs: usize,
) -> anyhow::Result<(Value, Vec<Distribution>)> {
    let mut all = Vec::new();
    let mut dists = Vec::new();
    for _ in 0..runs {
        let (v, d) = realtime(dir, quick)?;
        all.push(v);
        dists = d;
    }
    let spread =
        |f: &dyn Fn(&Value) -> Option<f64>| stats(&all.iter().filter_map(f).collect::<Vec<_>>());
    let mut last = all.last().cloned().unwrap_or(Value::Null);
    last["repeats"] = json!({
        "runs": all.len(),
        "missed_ticks": spread(&|v| v["missed_ticks"].as_f64()),
        "overruns": spread(&|v| v["overruns"].as_f64()),
        "jitter_p99_ns": spread(&|v| v["jitter_ns"]["p99"].as_f64()),
        "latency_p50_ns": spread(&|v| v["latency_ns"]["p50"].as_f64()),
        "latency_p99_ns": spread(&|v| v["latency_ns"]["p99"].as_f64()),
        "cyclictest_p99_ns": spread(&|v| v["cyclictest"]["p99_ns"].as_f64()),
        "jitter_p99_to_cyclictest_p99": spread(&|v| v["jitter_p99_to_cyclictest_p99"].as_f64()),
    });
    Ok((last, dists))
}

/// The stack in real time, then cyclictest at the same period, priority and CPU (from
/// robot.toml) for as many loops. Returns the figures and both histograms (for the plot).
fn realtime(dir: &Path, quick: bool) -> anyhow::Result<(Value, Vec<Distribution>)> {
    let robot = ConfigSource::builtin().robot()?;
    let rt = robot.driver.realtime;
    let period_us = (robot.dt() * 1e6).round() as u64;
    let (v, mut dists) = realtime_stack(dir, quick)?;
    let (ct, ct_dist) = cyclictest(&rt, period_us, &v["ticks"]);
    dists.extend(ct_dist);
    let ratio = match (v["jitter_ns"]["p99"].as_f64(), ct["p99_ns"].as_f64()) {
        (Some(ours), Some(theirs)) if theirs > 0.0 => json!(ours / theirs),
        _ => Value::Null,
    };
    Ok((
        json!({
            "ticks": v["ticks"], "missed_ticks": v["missed_ticks"], "overruns": v["overruns"],
            "jitter_ns": v["jitter_ns"], "latency_ns": v["latency_ns"], "processes": v["processes"],
            "sched_fifo_priority": rt.sched_fifo_priority, "cpu": rt.cpu, "period_us": period_us,
            "cyclictest": ct, "jitter_p99_to_cyclictest_p99": ratio,
        }),
        dists,
    ))
}

/// `r4 run` in real time: its JSON figures and the driver's histograms of tick jitter and
/// state→command latency.
fn realtime_stack(dir: &Path, quick: bool) -> anyhow::Result<(Value, Vec<Distribution>)> {
    let cycles = if quick { "1" } else { "10" };
    let ns = format!("benchrt{}", std::process::id());
    let hist = std::env::temp_dir().join(format!("r4-bench-histograms-{}.tsv", std::process::id()));
    let hist_arg = hist.display().to_string();
    let v = run_json(
        &dir.join("r4"),
        &[
            "run",
            "--json",
            "--mode",
            "realtime",
            "--namespace",
            &ns,
            "--cycles",
            cycles,
            "--histograms-out",
            &hist_arg,
        ],
    );
    let text = std::fs::read_to_string(&hist);
    let _ = std::fs::remove_file(&hist);
    let v = v?;
    let text =
        text.with_context(|| format!("the driver wrote no histograms ({})", hist.display()))?;
    let series = |name: &str| -> Vec<(u64, u64)> {
        text.lines()
            .filter_map(|l| {
                let mut f = l.split('\t');
                (f.next() == Some(name)).then_some(())?;
                Some((f.next()?.parse().ok()?, f.next()?.parse().ok()?))
            })
            .collect()
    };
    let dists = vec![
        ("r4-driver tick jitter".to_string(), series("jitter")),
        ("r4 state→command latency".to_string(), series("latency")),
    ];
    Ok((v, dists))
}

/// cyclictest at `period_us` with the priority and CPU of `rt`, for `ticks` loops: its figures
/// (or why it is not available) and, if it ran, its histogram.
fn cyclictest(
    rt: &RealtimeSettings,
    period_us: u64,
    ticks: &Value,
) -> (Value, Option<Distribution>) {
    let loops = ticks.as_u64().unwrap_or(0).to_string();
    let (period, prio) = (
        period_us.to_string(),
        rt.sched_fifo_priority.unwrap_or(80).to_string(),
    );
    let mut args = vec![
        "-m", "-p", &prio, "-i", &period, "-l", &loops, "-q", "-h", "20000",
    ];
    let cpu = rt
        .cpu
        .filter(|&c| c < std::thread::available_parallelism().map_or(1, |n| n.get()))
        .map(|c| c.to_string());
    if let Some(c) = &cpu {
        args.extend(["-a", c]);
    }
    let cyclictest = Proc::new("cyclictest")
        .args(&args)
        .stdin(Stdio::null())
        .output();
    match cyclictest {
        Ok(o) if o.status.success() => {
            let (mut ct, h) = parse_cyclictest(&String::from_utf8_lossy(&o.stdout));
            ct["command"] = format!("cyclictest {}", args.join(" ")).into();
            (ct, Some(("cyclictest wake-up latency".to_string(), h)))
        }
        Ok(o) => (
            json!({"available": false, "why": String::from_utf8_lossy(&o.stderr).trim().to_string()}),
            None,
        ),
        Err(e) => (
            json!({"available": false, "why": format!("cyclictest not found ({e}); apt-get install rt-tests")}),
            None,
        ),
    }
}

/// cyclictest -h: lines "NNNNNN count" (1 µs buckets, one count column per thread), then
/// summary lines, among them the overflows (beyond the histogram) and the maximum. Returns the
/// percentiles (each the upper end of its 1 µs bucket, as r4's own histogram reports) and the
/// histogram in ns, overflows counted at the maximum.
fn parse_cyclictest(out: &str) -> (Value, Vec<(u64, u64)>) {
    let mut hist: Vec<(u64, u64)> = Vec::new();
    let mut max_us = None;
    let mut overflows = 0;
    for l in out.lines() {
        if let Some(m) = l.strip_prefix("# Max Latencies:") {
            max_us = m
                .split_whitespace()
                .filter_map(|x| x.parse::<u64>().ok())
                .max();
        }
        if let Some(m) = l.strip_prefix("# Histogram Overflows:") {
            overflows = m
                .split_whitespace()
                .filter_map(|x| x.parse::<u64>().ok())
                .sum();
        }
        if l.starts_with('#') {
            continue;
        }
        let mut f = l.split_whitespace();
        if let Some(us) = f.next().and_then(|x| x.parse::<u64>().ok()) {
            let count: u64 = f.filter_map(|x| x.parse::<u64>().ok()).sum();
            if count > 0 {
                hist.push(((us + 1) * 1000, count));
            }
        }
    }
    if overflows > 0 {
        hist.push((max_us.unwrap_or(0) * 1000, overflows));
    }
    let total: u64 = hist.iter().map(|h| h.1).sum();
    let pct = |p: f64| {
        let want = ((p / 100.0 * total as f64).ceil() as u64).max(1);
        let mut acc = 0;
        hist.iter()
            .find(|(_, c)| {
                acc += c;
                acc >= want
            })
            .map(|h| h.0)
    };
    let v = json!({"available": true, "samples": total, "overflows": overflows, "p50_ns": pct(50.0), "p99_ns": pct(99.0), "p999_ns": pct(99.9), "max_ns": max_us.map(|m| m * 1000)});
    (v, hist)
}

/// Starts a daemon of a benchmark's stack in `group` (stopped with it, and with `r4 bench`).
fn start(
    group: &mut ChildGroup,
    dir: &Path,
    ns: &str,
    bin: &str,
    args: &[&str],
) -> anyhow::Result<()> {
    let mut cmd = r4_ops::launch::daemon_command(&dir.join(bin), args);
    cmd.env("R4_NAMESPACE", ns).env("RUST_LOG", "error");
    group
        .spawn(bin, &mut cmd)
        .map(|_| ())
        .with_context(|| bin.to_string())
}

fn status(dir: &Path, ns: &str) -> Option<Value> {
    run_json(&dir.join("r4"), &["status", "--json", "--namespace", ns]).ok()
}

fn swaps(dir: &Path, quick: bool) -> anyhow::Result<Value> {
    let mut bench = SwapBench::start(dir)?;
    let result = bench.measure(quick);
    bench.kids.stop_all();
    result
}

/// A real-time stack with two controllers (adaptive active, feedforward standing by), probed
/// with `r4 status` and `r4 swap`.
struct SwapBench<'a> {
    dir: &'a Path,
    ns: String,
    kids: ChildGroup,
}

/// The figures of a series of swaps, with and without blending.
#[derive(Default)]
struct SwapSeries {
    request_to_switch_ms: Vec<f64>,
    step_blend: Vec<f64>,
    step_hard: Vec<f64>,
    refused: usize,
}

impl<'a> SwapBench<'a> {
    /// Starts the two controllers, the trajectory generator and the real-time driver.
    fn start(dir: &'a Path) -> anyhow::Result<SwapBench<'a>> {
        let ns = format!("benchsw{}", std::process::id());
        let mut kids = ChildGroup::new(Duration::from_secs(5));
        start(
            &mut kids,
            dir,
            &ns,
            "r4-controller",
            &["--name", "adaptive"],
        )?;
        start(
            &mut kids,
            dir,
            &ns,
            "r4-controller",
            &["--name", "feedforward"],
        )?;
        start(&mut kids, dir, &ns, "r4-trajgen", &["--cycles", "0"])?;
        start(
            &mut kids,
            dir,
            &ns,
            "r4-driver",
            &["--mode", "realtime", "--activate", "adaptive"],
        )?;
        Ok(SwapBench { dir, ns, kids })
    }

    /// `r4 status --json` of the stack, if it answers.
    fn status(&self) -> Option<Value> {
        status(self.dir, &self.ns)
    }

    /// Swaps back and forth, then the death of the active controller; the figures.
    fn measure(&mut self, quick: bool) -> anyhow::Result<Value> {
        self.wait_active()?;
        let n = if quick { 2 } else { 10 };
        let s = self.swap_series(n);
        let tracking = self
            .status()
            .and_then(|s| s["driver"]["max_tracking_step_nm"].as_f64());
        let to_hold = self.death_to_hold();
        Ok(json!({
            "swaps": 2 * n - s.refused, "refused_or_failed": s.refused,
            "request_to_switch_ms": stats(&s.request_to_switch_ms),
            "torque_step_nm_blend_50": stats(&s.step_blend), "torque_step_nm_no_blend": stats(&s.step_hard),
            "max_tracking_step_nm": tracking, "death_to_hold_ticks": to_hold,
        }))
    }

    /// Waits (up to 30 s) until the driver runs with the adaptive controller.
    fn wait_active(&self) -> anyhow::Result<()> {
        let t0 = Instant::now();
        while self
            .status()
            .is_none_or(|s| s["driver"]["active_controller"] != "adaptive")
        {
            if t0.elapsed() > Duration::from_secs(30) {
                bail!("the real-time stack did not activate its controller");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }

    /// `2 n` swaps between feedforward and adaptive: the first `n` blended, the rest not.
    fn swap_series(&self, n: usize) -> SwapSeries {
        let mut s = SwapSeries::default();
        for i in 0..2 * n {
            let to = if i % 2 == 0 {
                "feedforward"
            } else {
                "adaptive"
            };
            let hard = i >= n;
            let mut a = vec!["swap", to, "--json", "--namespace", &self.ns];
            if hard {
                a.extend(["--blend-ticks", "0"]);
            }
            match run_json(&self.dir.join("r4"), &a) {
                Ok(v) => {
                    s.request_to_switch_ms
                        .push(v["request_to_switch_ms"].as_f64().unwrap_or(f64::NAN));
                    let step = v["torque_step_nm"].as_f64().unwrap_or(f64::NAN);
                    if hard {
                        s.step_hard.push(step)
                    } else {
                        s.step_blend.push(step)
                    }
                }
                Err(_) => s.refused += 1,
            }
        }
        s
    }

    /// Kills the active controller: the driver's ticks from the loss to hold, if it held
    /// within 5 s.
    fn death_to_hold(&mut self) -> Option<u64> {
        let active = self
            .status()
            .and_then(|s| s["driver"]["active_controller"].as_str().map(String::from))
            .unwrap_or_default();
        let idx = if active == "adaptive" { 0 } else { 1 };
        self.kids.children()[idx].kill();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Some(s) = self
                .status()
                .filter(|s| s["driver"]["active_controller"].is_null())
            {
                return s["driver"]["last_loss_to_hold_ticks"].as_u64();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

pub fn main(a: BenchArgs) -> anyhow::Result<()> {
    let runs = a.runs.unwrap_or(if a.quick { 1 } else { 3 }).max(1);
    let dir = bin_dir()?;
    let dma = r4_rt::DmaLatencyGuard::hold().is_ok();
    // Hold the DMA latency for the whole run (and say so) so that every figure shares it.
    let _dma = if dma {
        r4_rt::DmaLatencyGuard::hold().ok()
    } else {
        None
    };
    let t0 = Instant::now();
    if a.controllers_only {
        let v = crate::bench_controllers::measure(&dir, a.quick, runs)?;
        if a.json {
            println!("{}", json!({"runs": runs, "controllers": v}));
        } else {
            crate::bench_controllers::print(&v);
        }
        return Ok(());
    }
    let s = Sections::measure(&a, &dir, runs, dma)?;
    let goal_rt = s.goal_realtime();
    let goal_overhead = s.goal_stack_overhead();
    let machine = json!({
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "kernel": std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default().trim(),
        "dma_latency_held": dma,
    });
    let v = json!({
        "machine": machine, "quick": a.quick, "runs": runs, "elapsed_s": t0.elapsed().as_secs_f64(),
        "inprocess": s.inproc, "pingpong": s.pp, "stack_lockstep_bare": s.bare, "stack_lockstep": s.st, "stack_lockstep_with_logger": s.st_log,
        "stack_realtime": s.rt, "swap": s.sw, "ethercat": s.ecat, "controllers": s.ctl,
        "supervisor": s.sup,
        "goal_realtime": goal_rt,
        "goal_stack_overhead": goal_overhead,
        "goal_inprocess": s.goal_inprocess(),
        "goal_logger": s.goal_logger(),
    });
    if a.json {
        println!("{v}");
    } else {
        print_table(&v);
    }
    Ok(())
}

/// Issue 33's goals: the in-process simulation's rate, and the logger's cost in lockstep.
const INPROCESS_GOAL_TICKS_PER_S: f64 = 1e6;
const LOGGER_GOAL_RATE_RATIO: f64 = 0.8;
const LOGGER_GOAL_US_PER_TICK: f64 = 3.0;

/// The figures of every section of one `r4 bench` run; a failed section holds its error.
struct Sections {
    inproc: Value,
    pp: Value,
    bare: Value,
    st: Value,
    st_log: Value,
    rt: Value,
    sw: Value,
    ecat: Value,
    ctl: Value,
    sup: Value,
}

impl Sections {
    /// Measures every section in turn (and draws the latency figure if asked to).
    fn measure(a: &BenchArgs, dir: &Path, runs: usize, dma: bool) -> anyhow::Result<Sections> {
        let has_logger = dir.join("r4-logger").exists();
        // A failed section is reported as such; the others still run.
        let section =
            |r: anyhow::Result<Value>| r.unwrap_or_else(|e| json!({"error": crate::sentence(&e)}));
        let inproc = inprocess(a.quick, runs)?;
        let pp = section(pingpong(dir, a.quick, runs, dma));
        let bare = section(stack_bare(dir, a.quick, runs));
        let st = section(stack(dir, a.quick, runs, false));
        let st_log = if has_logger {
            section(stack(dir, a.quick, runs, true))
        } else {
            json!({"skipped": "r4-logger not built"})
        };
        let (rt, dists) = match realtime_repeated(dir, a.quick, runs) {
            Ok((v, d)) => (v, d),
            Err(e) => (json!({"error": crate::sentence(&e)}), Vec::new()),
        };
        plot_latency(a.plot.as_deref(), &rt, &dists)?;
        let sw = section(swaps(dir, a.quick));
        let ecat = section(crate::bench_ethercat::measure(dir, a.quick));
        let ctl = section(crate::bench_controllers::measure(dir, a.quick, runs));
        let sup = section(supervisor(a.quick, runs));
        Ok(Sections {
            inproc,
            pp,
            bare,
            st,
            st_log,
            rt,
            sw,
            ecat,
            ctl,
            sup,
        })
    }

    /// The goal: stack time per tick − in-process time per tick ≤ 2 × best round trip.
    fn goal_stack_overhead(&self) -> Value {
        let inproc_tps = median(&self.inproc["ticks_per_s"]["adaptive"]);
        // The stack itself (no recorder of r4 run beside it on these cores).
        let stack_tps = median(&self.bare["steady_ticks_per_s"]);
        let run_tps = median(&self.st["steady_ticks_per_s"]);
        let best_rt_s = ["iox-block", "iox-poll-20us", "iox-poll-100us", "uds"]
            .iter()
            .map(|k| 1.0 / median(&self.pp[*k]["rt_per_s"]))
            .fold(f64::INFINITY, f64::min);
        let overhead_s = 1.0 / stack_tps - 1.0 / inproc_tps;
        json!({"measured_on": "stack_lockstep_bare", "overhead_us_per_tick_with_r4_run_recorder": (1.0 / run_tps - 1.0 / inproc_tps) * 1e6, "overhead_us_per_tick": overhead_s * 1e6, "best_round_trip_us": best_rt_s * 1e6, "ratio_to_round_trip": overhead_s / best_rt_s, "met": overhead_s <= 2.0 * best_rt_s})
    }

    /// The in-process simulation: at least [`INPROCESS_GOAL_TICKS_PER_S`] with every law (the
    /// slowest law's median is judged).
    fn goal_inprocess(&self) -> Value {
        let per_law = self.inproc["ticks_per_s"].as_object();
        let slowest = per_law
            .into_iter()
            .flatten()
            .map(|(_, v)| median(v))
            .fold(f64::INFINITY, f64::min);
        let slowest = slowest.is_finite().then_some(slowest);
        json!({
            "slowest_law_ticks_per_s": slowest,
            "goal_ticks_per_s": INPROCESS_GOAL_TICKS_PER_S,
            "ratio_to_goal": slowest.map(|t| t / INPROCESS_GOAL_TICKS_PER_S),
            "met": slowest.map(|t| t >= INPROCESS_GOAL_TICKS_PER_S),
        })
    }

    /// The logger: lockstep under `r4 run` with it attached at ≥ [`LOGGER_GOAL_RATE_RATIO`] of
    /// the rate without it (both measured in this run), ≤ [`LOGGER_GOAL_US_PER_TICK`] µs of
    /// extra time per tick, and nothing lost.
    fn goal_logger(&self) -> Value {
        let with = median(&self.st_log["steady_ticks_per_s"]);
        let without = median(&self.st["steady_ticks_per_s"]);
        let finite = |x: f64| x.is_finite().then_some(x);
        let ratio = finite(with / without);
        let us = finite((1.0 / with - 1.0 / without) * 1e6);
        let lost = self.st_log["lost_total"].as_u64();
        let met = match (ratio, us, lost) {
            (Some(r), Some(us), Some(lost)) => {
                Some(r >= LOGGER_GOAL_RATE_RATIO && us <= LOGGER_GOAL_US_PER_TICK && lost == 0)
            }
            _ => None,
        };
        json!({
            // the logger process's own CPU time (all its threads) per tick, start-up included
            "logger_cpu_us_per_tick": self.st_log["logger_cpu_us_per_tick"]["median"],
            "rate_ratio_with_to_without": ratio,
            "goal_rate_ratio": LOGGER_GOAL_RATE_RATIO,
            "us_per_tick": us,
            "goal_us_per_tick": LOGGER_GOAL_US_PER_TICK,
            "lost_total": lost,
            "met": met,
        })
    }

    /// Real time: p99 jitter within 1.1× cyclictest's; state→command p50 within a few µs of the
    /// best ping-pong's median round trip.
    fn goal_realtime(&self) -> Value {
        let best_rt_p50_ns = ["iox-block", "iox-poll-20us", "iox-poll-100us", "uds"]
            .iter()
            .filter_map(|k| self.pp[*k]["last"]["p50_ns"].as_f64())
            .fold(f64::INFINITY, f64::min);
        // Judged on the medians over the real-time runs.
        let ratio = self.rt["repeats"]["jitter_p99_to_cyclictest_p99"]["median"].as_f64();
        let lat_p50 = self.rt["repeats"]["latency_p50_ns"]["median"].as_f64();
        json!({
            "jitter_p99_to_cyclictest_p99": ratio,
            "jitter_met": ratio.map(|r| r <= 1.1),
            "latency_p50_us": lat_p50.map(|x| x / 1e3),
            "best_round_trip_p50_us": best_rt_p50_ns.is_finite().then_some(best_rt_p50_ns / 1e3),
            "latency_p50_above_round_trip_us": lat_p50.filter(|_| best_rt_p50_ns.is_finite()).map(|x| (x - best_rt_p50_ns) / 1e3),
        })
    }
}

/// Draws the real-time latency distributions as `out`/latency.png, if asked to and the
/// real-time section has figures.
fn plot_latency(out: Option<&Path>, rt: &Value, dists: &[Distribution]) -> anyhow::Result<()> {
    if let (Some(_), Some(e)) = (out, rt.get("error")) {
        eprintln!("no latency figure: the real-time section failed ({e})");
    } else if let Some(out) = out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let p = out.join("latency.png");
        let title = format!(
            "Real time at 10 kHz on this machine ({} ticks)",
            rt["ticks"]
        );
        crate::plot::latency_figure(&p, &title, dists)?;
        eprintln!("{}", p.display());
    }
    Ok(())
}

fn print_table(v: &Value) {
    let f = |x: &Value| x.as_f64().map_or("-".into(), |x| format!("{x:.0}"));
    let m = |x: &Value| format!("{} [{} – {}]", f(&x["median"]), f(&x["min"]), f(&x["max"]));
    println!("machine: {}", v["machine"]);
    println!("in-process simulation (ticks/s, median [min – max]):");
    if let Some(per) = v["inprocess"]["ticks_per_s"].as_object() {
        for (c, rates) in per {
            println!("  {c:<20} {}", m(rates));
        }
    }
    let ns = &v["inprocess"]["ns_per_tick"];
    println!(
        "  per tick, ns: plant {} fk {} trajectory {} controllers {}",
        f(&ns["plant_rk4"]),
        f(&ns["fk"]),
        f(&ns["trajectory"]),
        ns["controller"]
    );
    println!("ping-pong between two processes (round trips/s):");
    for (k, p) in v["pingpong"].as_object().into_iter().flatten() {
        println!(
            "  {k:<16} {}  p50 {} ns p99 {} ns",
            m(&p["rt_per_s"]),
            f(&p["last"]["p50_ns"]),
            f(&p["last"]["p99_ns"])
        );
    }
    println!(
        "stack in lockstep, alone (ticks/s): {}",
        m(&v["stack_lockstep_bare"]["steady_ticks_per_s"])
    );
    println!(
        "stack in lockstep under r4 run (ticks/s): {}",
        m(&v["stack_lockstep"]["steady_ticks_per_s"])
    );
    if v["stack_lockstep_with_logger"]["steady_ticks_per_s"].is_object() {
        println!(
            "  with the logger:           {}",
            m(&v["stack_lockstep_with_logger"]["steady_ticks_per_s"])
        );
    }
    let g = &v["goal_stack_overhead"];
    println!(
        "  overhead {:.2} µs/tick vs best round trip {:.2} µs: ratio {:.2} (goal ≤ 2: {})",
        g["overhead_us_per_tick"].as_f64().unwrap_or(0.0),
        g["best_round_trip_us"].as_f64().unwrap_or(0.0),
        g["ratio_to_round_trip"].as_f64().unwrap_or(0.0),
        g["met"]
    );
    let rt = &v["stack_realtime"];
    println!(
        "stack in real time: {} ticks, missed {}, overruns {}",
        rt["ticks"], rt["missed_ticks"], rt["overruns"]
    );
    println!(
        "  jitter ns {}  state→command ns {}",
        rt["jitter_ns"], rt["latency_ns"]
    );
    println!("  cyclictest: {}", rt["cyclictest"]);
    println!("  over {} runs: {}", rt["repeats"]["runs"], rt["repeats"]);
    let g = &v["goal_realtime"];
    println!(
        "  p99 jitter / cyclictest p99: {} (goal ≤ 1.1: {}); state→command p50 {} µs vs best round trip p50 {} µs",
        g["jitter_p99_to_cyclictest_p99"],
        g["jitter_met"],
        g["latency_p50_us"],
        g["best_round_trip_p50_us"]
    );
    println!("swap: {}", v["swap"]);
    crate::bench_ethercat::print(&v["ethercat"]);
    crate::bench_controllers::print(&v["controllers"]);
    let sup = &v["supervisor"];
    println!(
        "safety supervisor, every check passing (ns/tick): {}; {} allocations in {} ticks (goal: none, ≤ {} ns: {})",
        m(&sup["ns_per_tick"]),
        sup["allocations"],
        sup["ticks"],
        f(&sup["goal"]["ns_per_tick_max"]),
        sup["goal"]["met"]
    );
    print_issue_33_goals(v);
}

/// The in-process rate and the logger's cost, each against its goal (issue 33).
fn print_issue_33_goals(v: &Value) {
    let g = &v["goal_inprocess"];
    println!(
        "in process: slowest law {} ticks/s against the goal {}: ratio {} (met: {})",
        g["slowest_law_ticks_per_s"], g["goal_ticks_per_s"], g["ratio_to_goal"], g["met"]
    );
    let g = &v["goal_logger"];
    println!(
        "logger in lockstep: {} µs/tick, with / without {} (goal ≥ {}, ≤ {} µs, nothing lost: {}); lost {}",
        g["us_per_tick"],
        g["rate_ratio_with_to_without"],
        g["goal_rate_ratio"],
        g["goal_us_per_tick"],
        g["met"],
        g["lost_total"]
    );
}
