//! `r4 plot FILE.mcap... --out DIR`: the paper's figures from logs, as PNG.
//!
//! Per scenario (the logs of one scenario share a figure, one line per log and controller):
//! `tracking-error-SCENARIO.png` (x_d − x per axis over time; paper figs. 4 and 6),
//! `torques-SCENARIO.png` (the four motor torques applied; figs. 5 and 7) and
//! `m-hat-SCENARIO.png` (the active controller's M̂_tot against K_ffc and the true mass;
//! figs. 8 and 9) when a log has an estimate. The series are `r4_analysis::plot`'s (ticks from
//! the same assembly as `r4 report`); the drawing is here, the CLI's alone with `r4 bench`'s
//! latency figure, so that the library computes and plotters stays out of it.
//!
//! Rendering is headless: plotters' bitmap backend with the ab_glyph rasteriser and DejaVu Sans
//! bundled in the binary (assets/, with its licence), so no system font library is needed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail};
use clap::Args;
use plotters::prelude::*;

use r4_analysis::logs::group;
use r4_analysis::plot::{Series, load};

#[derive(Args)]
pub struct PlotArgs {
    /// Logs written by r4-logger (or `r4 run --log`); rotated parts of one run are joined.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Folder for the PNG files (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// K_ffc drawn in the M̂_tot figure, kg (default: the feedforward controller's, 0.825 kg in
    /// the shipped configuration).
    #[arg(long)]
    pub k_ffc: Option<f64>,
}

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// A colour per controller law (the registry's order), so a law keeps its colour across
/// figures; other labels take the rest in turn.
fn colour(label: &str, i: usize) -> RGBColor {
    const LAWS: [RGBColor; 3] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    const OTHERS: [RGBColor; 4] = [
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
    ];
    let first = label.split(" → ").next().unwrap_or(label);
    r4_config::laws::names()
        .iter()
        .position(|n| *n == first)
        .and_then(|l| LAWS.get(l).copied())
        .unwrap_or(OTHERS[i % OTHERS.len()])
}

fn err<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> anyhow::Error + '_ {
    move |e| anyhow!("Drawing {} failed: {e:?}.", path.display())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// The figure's title on the left of a top band and the legend (one entry per curve) on its
/// right, so no legend hides a curve. When both do not fit on one line, the legend gets a
/// second line of the band.
fn title_band<'a>(
    root: &Area<'a>,
    path: &Path,
    title: &str,
    legend: &[(String, ShapeStyle)],
) -> anyhow::Result<Area<'a>> {
    let e = err(path);
    let title_style = TextStyle::from((FAMILY, 28)).color(&BLACK);
    let style = TextStyle::from((FAMILY, 19)).color(&BLACK);
    let (w, _) = root.dim_in_pixel();
    let (title_w, _) = root.estimate_text_size(title, &title_style).map_err(&e)?;
    let mut legend_w = 0;
    for (label, _) in legend {
        let (tw, _) = root.estimate_text_size(label, &style).map_err(&e)?;
        legend_w += (tw as f64 * 1.1) as i32 + 68;
    }
    let one_line = 24 + (title_w as f64 * 1.1) as i32 + 40 + legend_w + 40 <= w as i32;
    let (band, body) = root.split_vertically(if one_line { 64 } else { 100 });
    band.draw_text(title, &title_style, (24, 18)).map_err(&e)?;
    let y = if one_line { 22 } else { 62 };
    // The estimate runs a little short with this rasteriser: leave room at the edge.
    let mut x = w as i32 - 40;
    for (label, line) in legend.iter().rev() {
        let (tw, _) = band.estimate_text_size(label, &style).map_err(&e)?;
        x -= (tw as f64 * 1.1) as i32;
        band.draw_text(label, &style, (x, y)).map_err(&e)?;
        x -= 40;
        band.draw(&PathElement::new(
            vec![(x, y + 11), (x + 32, y + 11)],
            *line,
        ))
        .map_err(&e)?;
        x -= 28;
    }
    Ok(body)
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    (lo, hi.max(lo + 1e-9))
}

fn padded((lo, hi): (f64, f64)) -> (f64, f64) {
    let pad = ((hi - lo) * 0.08).max(1e-6);
    (lo - pad, hi + pad)
}

/// One curve: its points and line style.
type Curve = (Vec<(f64, f64)>, ShapeStyle);

/// Stacked panels sharing the time axis: `panels[i]` is (y label, curves); one legend on top.
fn stacked(
    path: &Path,
    title: &str,
    legend: &[(String, ShapeStyle)],
    panels: &[(String, Vec<Curve>)],
    height_per_panel: u32,
) -> anyhow::Result<()> {
    let e = err(path);
    let h = 64 + 30 + height_per_panel * panels.len() as u32;
    let root = BitMapBackend::new(path, (1400, h)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let body = title_band(&root, path, title, legend)?;
    let (t0, t1) = range(
        panels
            .iter()
            .flat_map(|p| p.1.iter().flat_map(|c| c.0.iter().map(|q| q.0))),
    );
    let areas = body.split_evenly((panels.len(), 1));
    for (i, (area, (ylabel, curves))) in areas.iter().zip(panels).enumerate() {
        let (y0, y1) = padded(range(curves.iter().flat_map(|c| c.0.iter().map(|q| q.1))));
        let last = i + 1 == panels.len();
        let mut chart = ChartBuilder::on(area)
            .margin_left(15)
            .margin_right(30)
            .margin_top(6)
            .margin_bottom(if last { 10 } else { 2 })
            .x_label_area_size(if last { 60 } else { 30 })
            .y_label_area_size(100)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(&e)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(ylabel.as_str())
            .label_style((FAMILY, 17))
            .axis_desc_style((FAMILY, 20))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(208, 208, 208))
            .y_labels(6)
            .x_labels(12);
        if last {
            mesh.x_desc("t [s]");
        }
        mesh.draw().map_err(&e)?;
        for (pts, style) in curves {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), *style))
                .map_err(&e)?;
        }
    }
    root.present().map_err(&e)?;
    Ok(())
}

fn m_hat_figure(path: &Path, scenario: &str, logs: &[&Series], k_ffc: f64) -> anyhow::Result<()> {
    let e = err(path);
    let root = BitMapBackend::new(path, (1400, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let grey = RGBColor(70, 70, 70).stroke_width(2);
    // The true mass is a wide pale band, so K_ffc's dashed line stays visible on top of it.
    let truth_style = RGBColor(150, 210, 150).stroke_width(7);
    let truth = logs.iter().map(|s| &s.m_true).find(|m| !m.is_empty());
    let mut legend: Vec<(String, ShapeStyle)> = logs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            (
                format!("estimate, {}", s.label),
                colour(&s.label, i).stroke_width(3),
            )
        })
        .collect();
    legend.push((format!("K_ffc = {k_ffc} kg"), grey));
    if truth.is_some() {
        legend.push(("true M_tot".into(), truth_style));
    }
    let body = title_band(
        &root,
        path,
        &format!("Moving mass estimate, {scenario}"),
        &legend,
    )?;
    let (t0, t1) = range(logs.iter().flat_map(|s| s.t.iter().copied()));
    let values = logs
        .iter()
        .flat_map(|s| s.m_hat.iter().chain(s.m_true.iter()).map(|p| p.1))
        .chain([k_ffc]);
    let (y0, y1) = padded(range(values));
    let mut chart = ChartBuilder::on(&body)
        .margin_left(15)
        .margin_right(30)
        .margin_top(6)
        .margin_bottom(10)
        .x_label_area_size(60)
        .y_label_area_size(100)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("M_tot [kg]")
        .label_style((FAMILY, 17))
        .axis_desc_style((FAMILY, 20))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(208, 208, 208))
        .x_labels(12)
        .draw()
        .map_err(&e)?;
    if let Some(truth) = truth {
        chart
            .draw_series(LineSeries::new(truth.iter().copied(), truth_style))
            .map_err(&e)?;
    }
    chart
        .draw_series(DashedLineSeries::new(
            vec![(t0, k_ffc), (t1, k_ffc)],
            14,
            8,
            grey,
        ))
        .map_err(&e)?;
    for (i, s) in logs.iter().enumerate() {
        chart
            .draw_series(LineSeries::new(
                s.m_hat.iter().copied(),
                colour(&s.label, i).stroke_width(2),
            ))
            .map_err(&e)?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

fn default_k_ffc() -> anyhow::Result<f64> {
    let (_, c) = r4_config::ConfigSource::builtin().controller("feedforward")?;
    let (gains, values, _) = c.gains();
    match gains.iter().position(|g| g.key == "k_ffc") {
        Some(i) => Ok(values[i]),
        None => bail!("the shipped `feedforward` controller has no gain k_ffc: give --k-ffc"),
    }
}

pub fn main(a: PlotArgs) -> anyhow::Result<()> {
    // A font registered twice is only replaced: harmless.
    plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
        .map_err(|_| anyhow!("the bundled DejaVu Sans font does not load"))?;
    let k_ffc = match a.k_ffc {
        Some(k) => k,
        None => default_k_ffc()?,
    };
    std::fs::create_dir_all(&a.out)
        .map_err(|e| anyhow!("Cannot create the figure folder {}: {e}.", a.out.display()))?;
    let mut by_scenario: BTreeMap<String, Vec<Series>> = BTreeMap::new();
    for set in group(&a.files)? {
        let (scenario, s) = load(&set)?;
        by_scenario.entry(scenario).or_default().push(s);
    }
    for (scenario, logs) in &by_scenario {
        let legend: Vec<(String, ShapeStyle)> = logs
            .iter()
            .enumerate()
            .map(|(i, s)| (s.label.clone(), colour(&s.label, i).stroke_width(3)))
            .collect();
        let curves = |f: &dyn Fn(&Series) -> Vec<f64>| -> Vec<Curve> {
            logs.iter()
                .enumerate()
                .map(|(i, s)| {
                    (
                        s.t.iter().copied().zip(f(s)).collect(),
                        colour(&s.label, i).stroke_width(2),
                    )
                })
                .collect()
        };
        let panels: Vec<_> = ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(i, ax)| (format!("{ax}_d − {ax} [mm]"), curves(&|s| s.e[i].clone())))
            .collect();
        let p = a.out.join(format!("tracking-error-{scenario}.png"));
        stacked(
            &p,
            &format!("Tracking error, {scenario}"),
            &legend,
            &panels,
            290,
        )?;
        println!("{}", p.display());
        let panels: Vec<_> = (0..4)
            .map(|i| {
                (
                    format!("Γ{} [N·m]", i + 1),
                    curves(&|s| s.torque[i].clone()),
                )
            })
            .collect();
        let p = a.out.join(format!("torques-{scenario}.png"));
        stacked(
            &p,
            &format!("Motor torques applied, {scenario}"),
            &legend,
            &panels,
            240,
        )?;
        println!("{}", p.display());
        let estimating: Vec<&Series> = logs.iter().filter(|s| !s.m_hat.is_empty()).collect();
        if !estimating.is_empty() {
            let p = a.out.join(format!("m-hat-{scenario}.png"));
            m_hat_figure(&p, scenario, &estimating, k_ffc)?;
            println!("{}", p.display());
        }
    }
    Ok(())
}

/// A latency distribution: its label and histogram as (bucket upper value in ns, count), lowest
/// first.
pub type Distribution = (String, Vec<(u64, u64)>);

/// Complementary cumulative distribution on log–log axes: for each latency x, the fraction of
/// samples at or above x. The tails, where real-time stacks differ, get most of the figure.
pub fn latency_figure(path: &Path, title: &str, series: &[Distribution]) -> anyhow::Result<()> {
    plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
        .map_err(|_| anyhow!("the bundled DejaVu Sans font does not load"))?;
    let e = err(path);
    let curves = ccdf_curves(series);
    if curves.is_empty() {
        bail!("{}: no latency samples to draw", path.display());
    }
    let root = BitMapBackend::new(path, (1400, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let legend: Vec<(String, ShapeStyle)> = series
        .iter()
        .zip(curves.iter())
        .map(|((label, h), c)| {
            (
                format!("{label} (n = {})", h.iter().map(|b| b.1).sum::<u64>()),
                c.1,
            )
        })
        .collect();
    let body = title_band(&root, path, title, &legend)?;
    ccdf_chart(&body, path, &curves)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// One CCDF curve per distribution with samples: (latency µs, fraction at or above it).
fn ccdf_curves(series: &[Distribution]) -> Vec<Curve> {
    let palette = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
    ];
    series
        .iter()
        .enumerate()
        .filter(|(_, (_, h))| h.iter().any(|b| b.1 > 0))
        .map(|(i, (_, h))| {
            let total: u64 = h.iter().map(|b| b.1).sum();
            let mut at_or_above = total;
            let pts = h
                .iter()
                .map(|&(ns, c)| {
                    let p = ((ns.max(1)) as f64 / 1e3, at_or_above as f64 / total as f64);
                    at_or_above -= c;
                    p
                })
                .collect();
            (pts, palette[i % palette.len()].stroke_width(3))
        })
        .collect()
}

/// Draws the curves on log–log axes fitted to them, each as a staircase.
fn ccdf_chart(body: &Area, path: &Path, curves: &[Curve]) -> anyhow::Result<()> {
    let e = err(path);
    let xs = curves.iter().flat_map(|c| c.0.iter().map(|p| p.0));
    let (x_lo, x_hi) = xs.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    });
    let y_lo = curves
        .iter()
        .flat_map(|c| c.0.iter().map(|p| p.1))
        .fold(1.0f64, f64::min);
    let mut chart = ChartBuilder::on(body)
        .margin_left(15)
        .margin_right(40)
        .margin_top(6)
        .margin_bottom(10)
        .x_label_area_size(60)
        .y_label_area_size(110)
        .build_cartesian_2d(
            (x_lo * 0.8..x_hi * 1.25).log_scale(),
            (y_lo * 0.5..1.5).log_scale(),
        )
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("latency [µs] (log)")
        .y_desc("fraction of samples ≥ latency (log)")
        .label_style((FAMILY, 17))
        .axis_desc_style((FAMILY, 20))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(208, 208, 208))
        .y_label_formatter(&|y| format!("{y:.0e}"))
        .x_label_formatter(&|x| match *x {
            x if x >= 10.0 => format!("{x:.0}"),
            x if x >= 1.0 => format!("{x:.1}"),
            x if x >= 0.1 => format!("{x:.2}"),
            x => format!("{x:.3}"),
        })
        .draw()
        .map_err(&e)?;
    for (pts, style) in curves {
        chart
            .draw_series(LineSeries::new(stairs(pts), *style))
            .map_err(&e)?;
    }
    Ok(())
}

/// A staircase through the points: the fraction holds from one bucket's top to the next.
fn stairs(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut stairs = Vec::with_capacity(pts.len() * 2);
    for (i, &(x, y)) in pts.iter().enumerate() {
        if i > 0 {
            stairs.push((x, pts[i - 1].1));
        }
        stairs.push((x, y));
    }
    stairs
}
