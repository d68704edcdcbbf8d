//! `r4 replay LOG.mcap --controller NAME`: what would NAME have commanded on these recorded
//! states? The engine is `r4_analysis::replay` (NAME's host fed the log's ticks, open loop);
//! this prints what it found. `--out` writes a copy of the log with the replayed commands as
//! `/NS/replay/command`, for Foxglove to plot beside the logged.

use std::path::PathBuf;

use clap::Args;
use r4_analysis::replay::{Diff, Figures, Law, REPLAY_SUFFIX, Replayed, check_inputs, replay};
use r4_bus::N_JOINTS;

use crate::ConfigArgs;

#[derive(Args)]
pub struct ReplayArgs {
    /// A log written by r4-logger (or `r4 run --log`); rotated parts of one run are joined.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// The controller instance to replay (controllers/NAME.toml, or a path): a built-in law.
    #[arg(long)]
    pub controller: String,
    /// Also write a copy of the log with the replayed commands as `/NS/replay/command`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of the tables.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub config: ConfigArgs,
}

pub fn main(a: ReplayArgs) -> anyhow::Result<()> {
    check_inputs(&a.files, a.out.as_deref())?;
    // the controller first: a law that cannot be replayed is refused before the log is read
    let src = r4_config::ConfigSource::open(a.config.config_dir.clone())?;
    let law = Law::load(&src, &a.controller)?;
    let r = replay(&a.files, law, a.out.as_deref())?;
    if a.json {
        println!("{}", serde_json::to_string(&r.json())?);
    } else {
        print_text(&r, &r.figures);
    }
    Ok(())
}

fn print_text(h: &Replayed, f: &Figures) {
    let active: Vec<String> = f
        .active_in_log
        .iter()
        .map(|(n, t)| format!("{n} {t}"))
        .collect();
    println!(
        "{} replayed through {} (law {}): {} ticks of scenario {}",
        h.set.label(),
        h.name,
        h.law,
        f.ticks,
        h.scan.scenario
    );
    println!("  active in the log (ticks): {}", active.join(", "));
    println!();
    println!("Replayed torque − logged applied torque [N·m]");
    println!(
        "  on every tick ({}), and where {} was active, not blending, not saturated, not \
         repeated or held by the driver ({})",
        f.applied_all.ticks, h.name, f.applied_active.ticks
    );
    println!("  joint   RMS all   max all   RMS active  max active  saturated");
    let (all, act) = (&f.applied_all, &f.applied_active);
    // no comparable tick: no figure, rather than a zero that reads as agreement
    let cell = |d: &Diff, v: f64| {
        if d.ticks == 0 {
            "-".to_string()
        } else {
            format!("{v:.4}")
        }
    };
    for j in 0..N_JOINTS {
        println!(
            "  {:>5}  {:>8}  {:>8}  {:>10}  {:>10}  {:>9}",
            j + 1,
            cell(all, all.rms(j)),
            cell(all, all.max_abs[j]),
            cell(act, act.rms(j)),
            cell(act, act.max_abs[j]),
            f.saturated[j]
        );
    }
    let own = &f.logged_command;
    if own.ticks > 0 {
        let max = own.max_abs.iter().fold(0.0_f64, |m, v| m.max(*v));
        let largest = if max == 0.0 {
            "0 N·m (bit for bit)".to_string()
        } else {
            format!("{max:.3e} N·m")
        };
        println!(
            "  against {}'s own logged commands: {} ticks, largest |Δ| {largest}",
            h.name, own.ticks
        );
    }
    print_estimates(h, f);
    for line in notes(h, f) {
        println!("  note: {line}");
    }
    if let Some(p) = &h.out {
        println!(
            "\nwrote {} (replayed commands on /{}/{REPLAY_SUFFIX})",
            p.display(),
            h.scan.namespace
        );
    }
}

/// About ten rows of the estimates over time, and the last.
fn print_estimates(h: &Replayed, f: &Figures) {
    if h.estimate_names.is_empty() || f.estimates.is_empty() {
        return;
    }
    println!("\nEstimates of {} over time", h.name);
    let widths: Vec<usize> = h.estimate_names.iter().map(|n| n.len().max(8)).collect();
    let names: Vec<String> = h
        .estimate_names
        .iter()
        .zip(&widths)
        .map(|(n, w)| format!("{n:>w$}"))
        .collect();
    println!("  {:>8}  {}", "t [s]", names.join("  "));
    let step = f.estimates.len().div_ceil(10).max(1);
    let last = f.estimates.len() - 1;
    for (i, (_, t, v)) in f.estimates.iter().enumerate() {
        if i % step == 0 || i == last {
            let cells: Vec<String> = v
                .iter()
                .zip(&widths)
                .map(|(x, w)| format!("{x:>w$.4}"))
                .collect();
            println!("  {t:>8.4}  {}", cells.join("  "));
        }
    }
}

/// What the reader of the figures should know.
fn notes(h: &Replayed, f: &Figures) -> Vec<String> {
    let mut notes = Vec::new();
    if f.applied_active.ticks == 0 {
        notes.push(format!(
            "{} was never active in the log: its commands are what it would have computed in \
             standby, beside the active controller",
            h.name
        ));
    }
    if f.no_command > 0 {
        notes.push(format!(
            "no command on {} ticks (singular pose)",
            f.no_command
        ));
    }
    if f.held_references > 0 {
        notes.push(format!(
            "{} ticks replayed with the reference held ({} because {} held it in the logged \
             run)",
            f.held_references, f.held_as_logged, h.name
        ));
    }
    if f.driver_torque > 0 {
        notes.push(format!(
            "{} ticks applied the driver's torque (a repeat after a missed deadline, or its \
             hold), not a controller's; {} of them while {} was active",
            f.driver_torque, f.driver_torque_active, h.name
        ));
    }
    if f.applied_unknown > 0 {
        notes.push(format!(
            "{} ticks without the next State: their applied torque is not known, they are \
             left out of the comparison",
            f.applied_unknown
        ));
    }
    if f.driver_restarts > 0 {
        notes.push(format!(
            "{} driver restarts (the law was reset)",
            f.driver_restarts
        ));
    }
    if h.state_gaps > 0 {
        notes.push(format!("{} State ticks missing from the log", h.state_gaps));
    }
    if f.gain_changes_applied > 0 {
        notes.push(format!(
            "{} logged gain changes of {} applied",
            f.gain_changes_applied, h.name
        ));
    }
    for (c, why) in &f.gain_changes_refused {
        notes.push(format!("gain change refused, {c}: {why}"));
    }
    // the log's own end, found by the reader as for `r4 report`
    notes.extend(h.scan.cut_off());
    notes
}
