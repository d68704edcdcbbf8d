//! `r4 sim`: one scenario, computed in this process.

use anyhow::bail;
use clap::Args;
use r4_config::{ConfigSource, DEFAULT_CONTROLLER, DEFAULT_SCENARIO};
use r4_metrics::Report;
use r4_stack::sim::{SimSpec, run};

use crate::ConfigArgs;

#[derive(Args, Clone, Debug)]
pub struct ScenarioArgs {
    /// Scenario name (from the config) or path to a scenario file.
    #[arg(long, default_value = DEFAULT_SCENARIO)]
    pub scenario: String,
    /// Controller instance name (controllers/NAME.toml) or path.
    #[arg(long, default_value = DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Number of cycles (overrides the scenario's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=r4_config::MAX_CYCLES))]
    pub cycles: Option<u64>,
    /// Second controller: runs in standby from tick 0 and takes over at --swap-at-tick.
    #[arg(long, requires = "swap_at_tick")]
    pub swap_to: Option<String>,
    #[arg(long, requires = "swap_to")]
    pub swap_at_tick: Option<u64>,
    /// The swap skips the shadow gate (the guard still watches it, and may roll it back).
    #[arg(long, requires = "swap_to")]
    pub force_swap: bool,
    /// Blend from the outgoing to the incoming command over this many ticks (default: robot.toml).
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=r4_bus::Request::MAX_BLEND_TICKS))]
    pub blend_ticks: Option<u64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub config: ConfigArgs,
}

#[derive(Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub s: ScenarioArgs,
}

/// Loads everything a scenario run needs: the spec and the controller instance names.
pub fn load_spec(a: &ScenarioArgs) -> anyhow::Result<SimSpec> {
    let src = ConfigSource::open(a.config.config_dir.clone())?;
    let robot = src.robot()?;
    let scenario = src.scenario(&a.scenario, &robot)?;
    if a.cycles == Some(0) {
        bail!("--cycles must be at least 1 for a run that ends");
    }
    let mut controllers = vec![src.controller(&a.controller)?];
    let mut swaps = Vec::new();
    if let (Some(to), Some(tick)) = (&a.swap_to, a.swap_at_tick) {
        let c = src.controller(to)?;
        if c.0 == controllers[0].0 {
            bail!("--swap-to {to} names the controller that is already active");
        }
        swaps.push((tick, c.0.clone(), a.blend_ticks));
        controllers.push(c);
    }
    for e in &scenario.events {
        if let Some(to) = &e.swap_to
            && !controllers.iter().any(|(n, _)| n == to)
        {
            controllers.push(src.controller(to)?);
        }
    }
    Ok(SimSpec {
        robot,
        scenario,
        controllers,
        swaps,
        force_swaps: a.force_swap,
        cycles: a.cycles,
    })
}

pub fn main(a: SimArgs) -> anyhow::Result<()> {
    let spec = load_spec(&a.s)?;
    let out = run(&spec)?;
    let stopped = safety_verdict(&out.status);
    if a.s.json {
        let mut v = report_json(&out.report, &spec);
        if let Some(o) = v.as_object_mut() {
            insert_swaps(o, &out.status);
            insert_safety(o, &out.status);
            if let Err(e) = &stopped {
                o.insert("error".into(), e.0.clone().into());
            }
        }
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print_table(&out.report, &spec);
        for r in r4_ops::swap::swap_records(&out.status) {
            println!("{}", r.sentence());
        }
    }
    stopped.map_err(|e| e.printed(a.s.json).into())
}

/// A run the safety supervisor stopped: its results are a stop, not a scenario's figures.
/// `r4` exits with [`SafetyStopped::EXIT_CODE`] for it, after the command printed its report
/// (and, with `--json`, its JSON with `error`).
#[derive(Debug)]
pub struct SafetyStopped(pub String, pub bool);

impl SafetyStopped {
    pub const EXIT_CODE: u8 = 3;

    /// The same, saying whether the command printed its JSON (main then prints none).
    pub fn printed(mut self, json: bool) -> SafetyStopped {
        self.1 = json;
        self
    }
}

impl std::fmt::Display for SafetyStopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SafetyStopped {}

/// Err when the safety supervisor stopped the robot during the run (it stays stopped: a run
/// has nobody to reset it).
pub fn safety_verdict(st: &r4_bus::DriverStatus) -> Result<(), SafetyStopped> {
    if st.safety_stops == 0 {
        return Ok(());
    }
    Err(SafetyStopped(
        format!(
            "the safety supervisor stopped the robot at tick {} (category {}): {}",
            st.safety_tick,
            st.safety_category,
            r4_ops::status::safety_text(st)
        ),
        false,
    ))
}

/// `safety_stops`: the run's safety stop, as `r4 sim` and `r4 run` give it ([] without one;
/// a run has nobody to reset a stop, so it has at most one).
pub fn insert_safety(
    o: &mut serde_json::Map<String, serde_json::Value>,
    st: &r4_bus::DriverStatus,
) {
    let stops: Vec<serde_json::Value> = (st.safety_stops > 0)
        .then(|| {
            let s = r4_ops::status::safety_json(st);
            serde_json::json!({
                "tick": s["tick"], "kind": s["kind"], "joint": s["joint"], "value": s["value"],
                "limit": s["limit"], "category": s["category"], "text": s["text"],
            })
        })
        .into_iter()
        .collect();
    o.insert("safety_stops".into(), stops.into());
}

/// The driver's swap decisions (`swaps`: switched, refused by the shadow gate, rolled back by
/// the guard, with their figures) and their counts, as `r4 sim` and `r4 run` give them.
pub fn insert_swaps(o: &mut serde_json::Map<String, serde_json::Value>, st: &r4_bus::DriverStatus) {
    let swaps: Vec<_> = r4_ops::swap::swap_records(st)
        .iter()
        .map(r4_ops::swap::swap_record_json)
        .collect();
    o.insert("swaps".into(), swaps.into());
    o.insert("swaps_refused".into(), st.swaps_refused.into());
    o.insert("rollbacks".into(), st.rollbacks.into());
}

/// The JSON object of a run: the report without its per-move detail unless asked.
pub fn report_json(r: &Report, spec: &SimSpec) -> serde_json::Value {
    let mut v = serde_json::to_value(r).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert(
            "swap_to".into(),
            spec.swaps.first().map(|s| s.1.clone()).into(),
        );
        o.insert(
            "swap_at_tick".into(),
            spec.swaps.first().map(|s| s.0).into(),
        );
    }
    v
}

fn mm(v: f64) -> String {
    format!("{:.4}", v * 1e3)
}

pub fn print_table(r: &Report, spec: &SimSpec) {
    let swap = spec
        .swaps
        .first()
        .map(|(t, n, _)| format!(" → {n} at tick {t}"))
        .unwrap_or_default();
    println!("scenario   {}  ({})", r.scenario, spec.scenario.description);
    println!("controller {}{swap}", r.controller);
    println!(
        "ticks      {} ({} tracked), peak reference acceleration {:.1} m/s² ({:.1} G)",
        r.ticks,
        r.tracked_ticks,
        r.peak_accel_mps2,
        r.peak_accel_mps2 / 9.81
    );
    println!();
    println!("tracking error x_d − x     x        y        z     total (eq. 10)");
    println!(
        "  RMSE [mm]           {:>8} {:>8} {:>8} {:>8}",
        mm(r.rmse_m.x),
        mm(r.rmse_m.y),
        mm(r.rmse_m.z),
        mm(r.rmse_m.total.unwrap_or(0.0))
    );
    println!(
        "  peak-to-peak [mm]   {:>8} {:>8} {:>8}",
        mm(r.p2p_m.x),
        mm(r.p2p_m.y),
        mm(r.p2p_m.z)
    );
    println!();
    println!("peak torque          {:.2} N·m", r.peak_torque_nm);
    match (r.m_hat_final_kg, r.m_hat_last_cycle_mean_kg) {
        (Some(f), Some(m)) => {
            println!("M̂_tot                final {f:.4} kg, last-cycle mean {m:.4} kg")
        }
        _ => println!("M̂_tot                - (no estimate)"),
    }
    if let (Some(l), Some(e)) = (&r.loaded_moves, &r.empty_moves) {
        println!(
            "loaded moves         RMSE total {} mm over {} moves",
            mm(l.rmse_m.total.unwrap_or(0.0)),
            l.moves
        );
        println!(
            "empty moves          RMSE total {} mm over {} moves",
            mm(e.rmse_m.total.unwrap_or(0.0)),
            e.moves
        );
    }
    println!("trace sha256         {}", r.trace_sha256);
}
