//! `r4 report FILE.mcap...`: the metrics of `r4 sim` recomputed from logs
//! (`r4_analysis::report`), whole and per controller segment. Rotated files of one logger run
//! (same `logger_epoch`) are joined in part order. Several logs print side by side in the form
//! of the paper's tables IV and V.

use std::path::PathBuf;

use clap::Args;
use r4_analysis::logs::group;
use r4_analysis::report::{Analysis, analyse, analysis_json, gain_change_line, safety_event_line};
use r4_metrics::Report;

#[derive(Args)]
pub struct ReportArgs {
    /// Logs written by r4-logger (or `r4 run --log`); rotated parts of one run are joined.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Print JSON: one object for one log (the fields of `r4 sim --json`, plus `segments`,
    /// `gain_changes`, `safety_stops` and `safety_resets`), an array for several.
    #[arg(long)]
    pub json: bool,
}

/// Columns a string takes in a terminal: combining marks (the hat of M̂) take none.
fn width(s: &str) -> usize {
    s.chars()
        .filter(|c| !('\u{300}'..='\u{36f}').contains(c))
        .count()
}

fn mm(v: f64) -> String {
    format!("{:.3}", v * 1e3)
}

/// A table's rows: (label, one cell per column).
type Rows = Vec<(String, Vec<String>)>;

/// Prints columns side by side: a header row per entry of `head`, then one row per metric.
fn table(title: &str, head: &[(&str, Vec<String>)], cols: &[&Report]) {
    let mut rows: Rows = head
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    rows.extend(metric_rows(cols));
    print_rows(title, &rows, cols.len());
}

/// One row per metric of the reports (tracking error, torque, M̂_tot, ticks, trace).
fn metric_rows(cols: &[&Report]) -> Rows {
    let mut rows = Rows::new();
    // A column without a tracked move has no tracking figures: it says so, not 0.000.
    let add = |rows: &mut Rows, name: &str, f: &dyn Fn(&Report) -> String| {
        rows.push((name.to_string(), cols.iter().map(|r| f(r)).collect()));
    };
    let tracked = |f: fn(&Report) -> String, none: &'static str| {
        move |r: &Report| {
            if r.tracked_ticks == 0 {
                none.to_string()
            } else {
                f(r)
            }
        }
    };
    add(
        &mut rows,
        "RMSE x [mm]",
        &tracked(|r| mm(r.rmse_m.x), "no tracked moves"),
    );
    add(&mut rows, "RMSE y [mm]", &tracked(|r| mm(r.rmse_m.y), "-"));
    add(&mut rows, "RMSE z [mm]", &tracked(|r| mm(r.rmse_m.z), "-"));
    add(
        &mut rows,
        "RMSE total, eq. 10 [mm]",
        &tracked(|r| r.rmse_m.total.map_or("-".into(), mm), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak x [mm]",
        &tracked(|r| mm(r.p2p_m.x), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak y [mm]",
        &tracked(|r| mm(r.p2p_m.y), "-"),
    );
    add(
        &mut rows,
        "peak-to-peak z [mm]",
        &tracked(|r| mm(r.p2p_m.z), "-"),
    );
    add(
        &mut rows,
        "peak torque [N·m]",
        &tracked(|r| format!("{:.2}", r.peak_torque_nm), "-"),
    );
    add(&mut rows, "M̂_tot last-cycle mean [kg]", &|r| {
        r.m_hat_last_cycle_mean_kg
            .map_or("-".into(), |m| format!("{m:.4}"))
    });
    add(&mut rows, "ticks (tracked)", &|r| {
        format!("{} ({})", r.ticks, r.tracked_ticks)
    });
    add(&mut rows, "trace sha256", &|r| {
        r.trace_sha256.chars().take(16).collect()
    });
    rows
}

/// Prints the title, then the rows with labels left-aligned and `n_cols` right-aligned cells.
fn print_rows(title: &str, rows: &Rows, n_cols: usize) {
    let mut widths = vec![0; n_cols];
    for (_, vals) in rows {
        for (i, v) in vals.iter().enumerate() {
            widths[i] = widths[i].max(width(v));
        }
    }
    let label_w = rows.iter().map(|(k, _)| width(k)).max().unwrap_or(0);
    println!("{title}");
    for (k, vals) in rows {
        let cells: Vec<String> = vals
            .iter()
            .zip(&widths)
            .map(|(v, w)| format!("{}{v}", " ".repeat(w - width(v))))
            .collect();
        println!(
            "  {k}{}  {}",
            " ".repeat(label_w - width(k)),
            cells.join("  ")
        );
    }
}

pub fn main(a: ReportArgs) -> anyhow::Result<()> {
    let sets = group(&a.files)?;
    let mut all = Vec::new();
    for s in &sets {
        all.push(analyse(s)?);
    }
    if a.json {
        return print_json(&all);
    }
    let cols: Vec<&Report> = all.iter().map(|a| &a.whole).collect();
    table(
        "Tracking error x_d − x over the moves of the cycles (paper tables IV and V)",
        &overview_head(&all),
        &cols,
    );
    for a in &all {
        let notes = notes(a);
        if !notes.is_empty() {
            println!("  note on {}: {}", a.label, notes.join("; "));
        }
    }
    for a in all.iter().filter(|a| a.segments.len() > 1) {
        println!();
        segment_table(a);
    }
    for a in all.iter().filter(|a| !a.scan.gain_changes.is_empty()) {
        println!("\nGain changes in {}:", a.label);
        for e in &a.scan.gain_changes {
            println!("  {}", gain_change_line(e));
        }
    }
    for a in all.iter().filter(|a| !a.scan.safety_events.is_empty()) {
        println!("\nSafety stops and resets in {}:", a.label);
        for e in &a.scan.safety_events {
            println!("  {}", safety_event_line(e));
        }
    }
    Ok(())
}

/// Prints the analyses as JSON on one line: an object for one log, an array for several.
fn print_json(all: &[Analysis]) -> anyhow::Result<()> {
    let vals: Vec<_> = all.iter().map(analysis_json).collect();
    let out = if vals.len() == 1 {
        vals.into_iter().next().unwrap_or_default()
    } else {
        serde_json::Value::Array(vals)
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// The header rows of the overview table: log, scenario and controller (with its swap).
fn overview_head(all: &[Analysis]) -> Vec<(&'static str, Vec<String>)> {
    vec![
        ("log", all.iter().map(|a| a.label.clone()).collect()),
        (
            "scenario",
            all.iter().map(|a| a.whole.scenario.clone()).collect(),
        ),
        (
            "controller",
            all.iter()
                .map(|a| match a.swap() {
                    Some((to, at)) => format!("{} → {to} at {at}", a.whole.controller),
                    None => a.whole.controller.clone(),
                })
                .collect(),
        ),
    ]
}

/// What the reader of a log's figures should know: lost samples, gaps, a cut-off end.
fn notes(a: &Analysis) -> Vec<String> {
    let mut notes = Vec::new();
    if let Some(l) = a.scan.logger_lost().filter(|&l| l > 0) {
        notes.push(format!("the logger lost {l} samples"));
    }
    if a.state_gaps > 0 {
        notes.push(format!("{} State ticks missing", a.state_gaps));
    }
    if a.missing_references > 0 {
        notes.push(format!(
            "{} ticks without a Reference",
            a.missing_references
        ));
    }
    notes.extend(a.scan.cut_off());
    notes
}

/// Prints a log's table with one column per controller segment.
fn segment_table(a: &Analysis) {
    let cols: Vec<&Report> = a.segments.iter().map(|s| &s.report).collect();
    let head = vec![
        (
            "controller",
            a.segments.iter().map(|s| s.controller.clone()).collect(),
        ),
        (
            "ticks",
            a.segments
                .iter()
                .map(|s| format!("{}..={}", s.first_tick, s.last_tick))
                .collect(),
        ),
        (
            "holds (held ticks)",
            a.segments
                .iter()
                .map(|s| format!("{} ({})", s.holds, s.held_ticks))
                .collect(),
        ),
    ];
    table(
        &format!("{}: per controller segment", a.label),
        &head,
        &cols,
    );
}
