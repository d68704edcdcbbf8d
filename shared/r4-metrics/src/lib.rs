//! Metrics of a run, computed the same way wherever the ticks come from: the in-process
//! simulation, the multi-process stack, or a log file.
//!
//! Over the tracked part of a run (the moves of the cycles, not the approach nor the final
//! hold), per axis: RMSE and peak-to-peak of the tracking error x_d − x (x measured), the total
//! RMSE of paper eq. 10, the peak motor torque, and the active controller's M̂_tot. Per move and
//! per move class (loaded / empty) the same figures, and after each gripper event how long M̂_tot
//! takes to come back within 10 % of the true mass.
//!
//! [`TraceHash`] is the run's fingerprint: SHA-256 over, for every tick k in order, k (u64 LE),
//! the four applied torques (f64 LE) and the four measured joint positions (f64 LE).

use r4_bus::{Reference, State, segment};
use serde::Serialize;
use sha2::{Digest, Sha256};

/// SHA-256 over (k, applied torque, measured q) of every tick.
#[derive(Clone, Default)]
pub struct TraceHash {
    h: Sha256,
    ticks: u64,
}

impl TraceHash {
    pub fn new() -> TraceHash {
        TraceHash::default()
    }

    /// Records tick `k`. Ticks must come in order from 0.
    #[inline]
    pub fn record(&mut self, k: u64, applied: &[f64; 4], q: &[f64; 4]) {
        let mut buf = [0u8; 72];
        buf[..8].copy_from_slice(&k.to_le_bytes());
        for i in 0..4 {
            buf[8 + 8 * i..16 + 8 * i].copy_from_slice(&applied[i].to_le_bytes());
            buf[40 + 8 * i..48 + 8 * i].copy_from_slice(&q[i].to_le_bytes());
        }
        self.h.update(buf);
        self.ticks += 1;
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    pub fn hex(&self) -> String {
        let d = self.h.clone().finalize();
        d.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Running error statistics of one stretch of ticks.
#[derive(Clone, Copy, Debug, Default)]
struct ErrStats {
    n: u64,
    sum_sq: [f64; 3],
    min: [f64; 3],
    max: [f64; 3],
    peak_torque: f64,
}

impl ErrStats {
    #[inline]
    #[allow(clippy::needless_range_loop)] // the axes index several arrays, as the equations do
    fn add(&mut self, e: &[f64; 3], torque: &[f64; 4]) {
        for i in 0..3 {
            if self.n == 0 {
                self.min[i] = e[i];
                self.max[i] = e[i];
            }
            self.sum_sq[i] += e[i] * e[i];
            self.min[i] = self.min[i].min(e[i]);
            self.max[i] = self.max[i].max(e[i]);
        }
        for t in torque {
            self.peak_torque = self.peak_torque.max(t.abs());
        }
        self.n += 1;
    }

    fn merge(&mut self, o: &ErrStats) {
        if o.n == 0 {
            return;
        }
        for i in 0..3 {
            self.sum_sq[i] += o.sum_sq[i];
            self.min[i] = if self.n == 0 {
                o.min[i]
            } else {
                self.min[i].min(o.min[i])
            };
            self.max[i] = if self.n == 0 {
                o.max[i]
            } else {
                self.max[i].max(o.max[i])
            };
        }
        self.peak_torque = self.peak_torque.max(o.peak_torque);
        self.n += o.n;
    }

    fn rmse(&self) -> Axes {
        let r = |i: usize| {
            if self.n == 0 {
                0.0
            } else {
                (self.sum_sq[i] / self.n as f64).sqrt()
            }
        };
        let (x, y, z) = (r(0), r(1), r(2));
        // paper eq. 10
        Axes {
            x,
            y,
            z,
            total: Some((x * x + y * y + z * z).sqrt()),
        }
    }

    fn p2p(&self) -> Axes {
        Axes {
            x: self.max[0] - self.min[0],
            y: self.max[1] - self.min[1],
            z: self.max[2] - self.min[2],
            total: None,
        }
    }
}

/// Per-axis figures, m.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Axes {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub total: Option<f64>,
}

/// Figures of one move of a cycle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MoveMetrics {
    pub cycle: u64,
    /// 1..=4 within the cycle.
    pub move_index: u64,
    /// Whether the payload was carried during this move (true mass above the empty one).
    pub loaded: bool,
    pub rmse_m: Axes,
    pub p2p_m: Axes,
    pub peak_torque_nm: f64,
}

/// Figures of one class of moves (all loaded, or all empty ones).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClassMetrics {
    pub moves: u64,
    pub rmse_m: Axes,
    pub p2p_m: Axes,
    pub peak_torque_nm: f64,
}

/// How long M̂_tot took to come back within 10 % of the true mass after a gripper event.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Recovery {
    pub tick: u64,
    pub event: &'static str,
    pub true_mass_kg: f64,
    /// Milliseconds until M̂ entered the ±10 % band for good (until the next event); `None`:
    /// it never did.
    pub recovery_ms: Option<f64>,
}

/// The result of a run, as printed by `r4 sim --json` and friends.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub scenario: String,
    pub controller: String,
    pub ticks: u64,
    pub rmse_m: Axes,
    pub p2p_m: Axes,
    /// The largest tracking error |x_d − x| of a tracked tick, m.
    pub max_error_m: f64,
    pub peak_torque_nm: f64,
    pub peak_accel_mps2: f64,
    pub m_hat_final_kg: Option<f64>,
    pub m_hat_last_cycle_mean_kg: Option<f64>,
    pub trace_sha256: String,
    pub tracked_ticks: u64,
    pub moves: Vec<MoveMetrics>,
    pub loaded_moves: Option<ClassMetrics>,
    pub empty_moves: Option<ClassMetrics>,
    pub recoveries: Vec<Recovery>,
}

/// One tick as the metrics see it.
#[derive(Clone, Copy, Debug)]
pub struct TickSample<'a> {
    pub state: &'a State,
    pub reference: &'a Reference,
    /// Torque applied over [t_k, t_k+1).
    pub applied: &'a [f64; 4],
    /// M̂_tot of the active controller, if it estimates one.
    pub m_hat: Option<f64>,
    /// The true moving mass (simulation only).
    pub m_true: Option<f64>,
    /// The payload carried (simulation only), kg: a move that carries one is a loaded move.
    pub payload_kg: Option<f64>,
}

/// Accumulates a run tick by tick. Allocation-free per tick once built with the number of moves
/// the plan will have.
pub struct Metrics {
    trace: TraceHash,
    total: ErrStats,
    current: ErrStats,
    current_move: Option<(u64, u64, bool)>,
    moves: Vec<MoveMetrics>,
    move_stats: Vec<ErrStats>,
    m_hat_last: Option<f64>,
    last_cycle_sum: f64,
    last_cycle_n: u64,
    recoveries: Vec<Recovery>,
    band_entry: Option<u64>,
    prev_m_true: Option<f64>,
    dt: f64,
    last_cycle_index: u64,
    max_error: f64,
}

impl Metrics {
    /// `cycles`: the plan's number of cycles (for the last-cycle mean); `dt`: the control period.
    pub fn new(cycles: u64, dt: f64) -> Metrics {
        // Room for the moves up front, up to a bound: `cycles` may come from a damaged log.
        let n_moves = cycles.clamp(1, 4096) as usize * 4;
        Metrics {
            trace: TraceHash::new(),
            total: ErrStats::default(),
            current: ErrStats::default(),
            current_move: None,
            moves: Vec::with_capacity(n_moves + 1),
            move_stats: Vec::with_capacity(n_moves + 1),
            m_hat_last: None,
            last_cycle_sum: 0.0,
            last_cycle_n: 0,
            recoveries: Vec::with_capacity(2 * n_moves + 2),
            band_entry: None,
            prev_m_true: None,
            dt,
            last_cycle_index: cycles.saturating_sub(1),
            max_error: 0.0,
        }
    }

    pub fn record(&mut self, s: &TickSample<'_>) {
        let k = s.state.tick;
        self.trace.record(k, s.applied, &s.state.q);
        let r = s.reference;
        self.track_recovery(s);
        self.m_hat_last = s.m_hat;
        if !is_tracked(r) {
            self.close_move();
            return;
        }
        let e = [
            r.x_d[0] - s.state.x[0],
            r.x_d[1] - s.state.x[1],
            r.x_d[2] - s.state.x[2],
        ];
        // Loaded is carrying a payload (issue 27: measured against the lightest mass seen,
        // every move of a run that carries 200 g throughout was "empty").
        let loaded = s.payload_kg.is_some_and(|p| p > 0.0);
        let key = (r.cycle, r.segment);
        if self.current_move.map(|(c, m, _)| (c, m)) != Some(key) {
            self.close_move();
        }
        // The class is the mass the move carries, i.e. at its latest tick: the gripper event
        // at a move's first tick takes effect at the end of that tick, after its truth was
        // sampled, so the first tick still has the previous move's mass.
        self.current_move = Some((key.0, key.1, loaded));
        self.current.add(&e, s.applied);
        self.total.add(&e, s.applied);
        self.max_error = self
            .max_error
            .max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
        if r.cycle == self.last_cycle_index
            && let Some(m) = s.m_hat
        {
            self.last_cycle_sum += m;
            self.last_cycle_n += 1;
        }
    }

    /// A change of the true mass (a pick, a place, a payload event) starts a new recovery;
    /// gripper marks alone do not, since a scenario may not act on them.
    fn track_recovery(&mut self, s: &TickSample<'_>) {
        let k = s.state.tick;
        let (Some(m_true), Some(m_hat)) = (s.m_true, s.m_hat) else {
            self.prev_m_true = s.m_true;
            return;
        };
        if let Some(prev) = self.prev_m_true.filter(|p| (p - m_true).abs() > 1e-12) {
            self.finish_recovery();
            self.recoveries.push(Recovery {
                tick: k,
                event: if m_true > prev { "pick" } else { "place" },
                true_mass_kg: m_true,
                recovery_ms: None,
            });
            self.band_entry = None;
        }
        self.prev_m_true = Some(m_true);
        if self.recoveries.is_empty() {
            return;
        }
        let inside = (m_hat - m_true).abs() <= 0.1 * m_true;
        match (inside, self.band_entry) {
            (true, None) => self.band_entry = Some(k),
            (false, Some(_)) => self.band_entry = None,
            _ => {}
        }
    }

    fn finish_recovery(&mut self) {
        if let Some(last) = self.recoveries.last_mut() {
            last.recovery_ms = self
                .band_entry
                .map(|e| (e - last.tick) as f64 * self.dt * 1e3);
        }
    }

    fn close_move(&mut self) {
        if let Some((cycle, move_index, loaded)) = self.current_move.take() {
            let st = std::mem::take(&mut self.current);
            self.moves.push(MoveMetrics {
                cycle,
                move_index,
                loaded,
                rmse_m: st.rmse(),
                p2p_m: st.p2p(),
                peak_torque_nm: st.peak_torque,
            });
            self.move_stats.push(st);
        }
    }

    /// Finishes the run.
    pub fn finish(mut self, scenario: &str, controller: &str, peak_accel: f64) -> Report {
        self.close_move();
        self.finish_recovery();
        let class = |want: bool, moves: &[MoveMetrics], stats: &[ErrStats]| {
            let mut acc = ErrStats::default();
            let mut n = 0;
            for (m, st) in moves.iter().zip(stats) {
                if m.loaded == want {
                    acc.merge(st);
                    n += 1;
                }
            }
            (n > 0).then(|| ClassMetrics {
                moves: n,
                rmse_m: acc.rmse(),
                p2p_m: acc.p2p(),
                peak_torque_nm: acc.peak_torque,
            })
        };
        let any_loaded = self.moves.iter().any(|m| m.loaded);
        let any_empty = self.moves.iter().any(|m| !m.loaded);
        let (loaded, empty) = if any_loaded && any_empty {
            (
                class(true, &self.moves, &self.move_stats),
                class(false, &self.moves, &self.move_stats),
            )
        } else {
            (None, None)
        };
        Report {
            scenario: scenario.to_string(),
            controller: controller.to_string(),
            ticks: self.trace.ticks(),
            rmse_m: self.total.rmse(),
            p2p_m: self.total.p2p(),
            max_error_m: self.max_error,
            peak_torque_nm: self.total.peak_torque,
            peak_accel_mps2: peak_accel,
            m_hat_final_kg: self.m_hat_last,
            m_hat_last_cycle_mean_kg: (self.last_cycle_n > 0)
                .then(|| self.last_cycle_sum / self.last_cycle_n as f64),
            trace_sha256: self.trace.hex(),
            tracked_ticks: self.total.n,
            moves: self.moves,
            loaded_moves: loaded,
            empty_moves: empty,
            recoveries: self.recoveries,
        }
    }
}

// The tracked part is segments 1..=4; approach and hold must lie outside.
/// Whether the tracking metrics count tick `r.tick`: the paper's moves (segments 1–4), not the
/// approach nor the holds.
pub fn is_tracked(r: &Reference) -> bool {
    (1..=4).contains(&r.segment)
}

const _: () = assert!(segment::APPROACH == 0 && segment::HOLD > 4);

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(k: u64, seg: u64, cycle: u64, err: [f64; 3]) -> (State, Reference) {
        let s = State {
            tick: k,
            x: [0.0; 3],
            ..Default::default()
        };
        let r = Reference {
            tick: k,
            x_d: err,
            segment: seg,
            cycle,
            ..Default::default()
        };
        (s, r)
    }

    #[test]
    fn rmse_and_peak_to_peak_over_the_tracked_part_only() {
        let mut m = Metrics::new(1, 1e-4);
        let data = [
            (segment::APPROACH, [9.0, 9.0, 9.0]),
            (1, [1.0, 0.0, -2.0]),
            (1, [-1.0, 0.0, 2.0]),
            (2, [1.0, 3.0, 0.0]),
            (2, [-1.0, -3.0, 0.0]),
            (segment::HOLD, [9.0, 9.0, 9.0]),
        ];
        for (k, (seg, e)) in data.iter().enumerate() {
            let (s, r) = tick(k as u64, *seg, 0, *e);
            m.record(&TickSample {
                state: &s,
                reference: &r,
                applied: &[0.0, -7.0, 1.0, 0.0],
                m_hat: None,
                m_true: None,
                payload_kg: None,
            });
        }
        let rep = m.finish("s", "c", 1.0);
        assert_eq!(rep.ticks, 6);
        assert_eq!(rep.tracked_ticks, 4);
        assert_eq!(rep.rmse_m.x, 1.0);
        assert!((rep.rmse_m.y - (18.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert_eq!(rep.rmse_m.z, 2.0f64.sqrt());
        let total = (1.0 + 4.5 + 2.0f64).sqrt();
        assert!((rep.rmse_m.total.unwrap() - total).abs() < 1e-12);
        assert_eq!((rep.p2p_m.x, rep.p2p_m.y, rep.p2p_m.z), (2.0, 6.0, 4.0));
        assert_eq!(rep.peak_torque_nm, 7.0);
        assert_eq!(rep.moves.len(), 2);
        assert_eq!(rep.moves[1].p2p_m.y, 6.0);
        assert!(rep.m_hat_final_kg.is_none());
    }

    #[test]
    fn trace_hash_is_sha256_of_the_specified_bytes() {
        let mut t = TraceHash::new();
        t.record(0, &[1.0, 2.0, 3.0, 4.0], &[0.5, 0.25, 0.125, 0.0625]);
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&0u64.to_le_bytes());
        for v in [1.0f64, 2.0, 3.0, 4.0, 0.5, 0.25, 0.125, 0.0625] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let expect: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(t.hex(), expect);
    }

    #[test]
    fn recovery_is_measured_from_each_gripper_event() {
        let mut m = Metrics::new(1, 1e-3);
        // Empty 0.6 kg; the true mass is 0.8 kg from tick 1; M̂ enters ±10 % at tick 4.
        let m_hat = [0.6, 0.6, 0.65, 0.7, 0.75, 0.79, 0.8];
        for (k, mh) in m_hat.iter().enumerate() {
            let (s, mut r) = tick(k as u64, 1, 0, [0.0; 3]);
            r.gripper = if k == 1 {
                r4_bus::gripper::PICK
            } else {
                r4_bus::gripper::NONE
            };
            let m_true = if k >= 1 { 0.8 } else { 0.6 };
            m.record(&TickSample {
                state: &s,
                reference: &r,
                applied: &[0.0; 4],
                m_hat: Some(*mh),
                m_true: Some(m_true),
                payload_kg: Some(m_true - 0.6),
            });
        }
        let rep = m.finish("s", "c", 1.0);
        assert_eq!(rep.recoveries.len(), 1);
        assert_eq!(rep.recoveries[0].event, "pick");
        assert_eq!(rep.recoveries[0].true_mass_kg, 0.8);
        assert!((rep.recoveries[0].recovery_ms.unwrap() - 3.0).abs() < 1e-9);
        assert_eq!(
            rep.m_hat_last_cycle_mean_kg,
            Some(m_hat.iter().sum::<f64>() / 7.0)
        );
    }
}
