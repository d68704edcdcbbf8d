//! The time series of the paper's figures from a log: per tick the tracking error x_d − x
//! (figs. 4 and 6), the motor torques applied (figs. 5 and 7), the active controller's M̂_tot
//! and the true mass (figs. 8 and 9). Ticks come from the same assembly as the report; the
//! drawing is the CLI's (`r4 plot`).

use crate::logs::{LogSet, for_each_tick, scan};
use crate::{Error, HOLD, active_label};

/// One log's time series (one figure line each).
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// The controllers active in the log, in order (`a → b`), or [`HOLD`].
    pub label: String,
    /// Time of each tick, s.
    pub t: Vec<f64>,
    /// Tracking error per axis, mm.
    pub e: [Vec<f64>; 3],
    /// Applied motor torques, N·m.
    pub torque: [Vec<f64>; 4],
    /// M̂_tot of the active controller, kg (ticks where it estimates one).
    pub m_hat: Vec<(f64, f64)>,
    /// True M_tot (simulation), kg.
    pub m_true: Vec<(f64, f64)>,
}

/// A log's scenario and its series.
pub fn load(set: &LogSet) -> Result<(String, Series), Error> {
    let sc = scan(set)?;
    let mut s = Series::default();
    let mut names: Vec<String> = Vec::new();
    for_each_tick(set, |k| {
        let t = k.state.tick as f64 * sc.dt;
        s.t.push(t);
        for i in 0..3 {
            s.e[i].push((k.reference.x_d[i] - k.state.x[i]) * 1e3);
        }
        for i in 0..4 {
            s.torque[i].push(k.applied[i]);
        }
        if let Some(c) = k.active.filter(|c| c.n_estimates > 0) {
            s.m_hat.push((t, c.estimates[0]));
        }
        if let Some(tr) = k.truth {
            s.m_true.push((t, tr.m_tot));
        }
        let name = active_label(&k.state.active);
        if names.last() != Some(&name) {
            names.push(name);
        }
    })?;
    if s.t.is_empty() {
        return Err(Error::Refused(format!(
            "{} holds no complete tick to plot.",
            set.label()
        )));
    }
    names.retain(|n| n != HOLD);
    s.label = if names.is_empty() {
        HOLD.to_string()
    } else {
        names.join(" → ")
    };
    Ok((sc.scenario, s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testlog::{self, Sample};

    /// A recorded run's series: one point per tick, the estimate where the law gives one,
    /// the true mass from the simulated plant, the label of its one controller.
    #[test]
    fn a_recorded_runs_series_has_a_point_per_tick_and_its_estimates() {
        let run = testlog::record_run("plot-run", "adaptive");
        let (scenario, s) = load(&run.log.set()).expect("load");
        assert_eq!(scenario, r4_config::DEFAULT_SCENARIO);
        assert_eq!(s.label, "adaptive");
        assert_eq!(s.t.len() as u64, run.report.ticks);
        assert!(s.e.iter().chain(&s.torque).all(|v| v.len() == s.t.len()));
        assert_eq!(s.m_hat.len(), s.t.len(), "adaptive estimates on every tick");
        assert_eq!(s.m_true.len(), s.t.len());
        assert_eq!(s.t[1] - s.t[0], testlog::DT_NS as f64 * 1e-9);
    }

    /// Holds are left out of the label; a log with no complete tick is refused.
    #[test]
    fn the_label_names_the_controllers_in_order_without_holds() {
        let mut samples = Vec::new();
        for (k, active) in ["", "a", "", "b", "b"].iter().enumerate() {
            samples.push(Sample::State(testlog::state(k as u64, active)));
        }
        let log = testlog::write("plot-label", "x", &samples);
        let (_, s) = load(&log.set()).expect("load");
        assert_eq!(s.label, "a → b");
        let empty = testlog::write("plot-empty", "x", &samples[..1]);
        let err = load(&empty.set()).unwrap_err().to_string();
        assert!(err.contains("no complete tick"), "{err}");
    }
}
