//! The friction-adaptive law (beyond the paper): its friction estimates converge toward the
//! simulator's true coefficients from below and from above, and stay inside their bands.

mod common;
use common::*;
use r4_control::AdaptiveFrictionParams;
use r4_stack::sim::Simulation;

/// Runs adaptive-friction with all friction estimates starting at (viscous, coulomb); returns
/// the final estimates and the extreme values seen per parameter.
fn run_from(viscous0: f64, coulomb0: f64, cycles: u64) -> (Vec<f64>, Vec<(f64, f64)>) {
    let (n, mut c) = controller("adaptive-friction");
    let p = c.params_mut::<AdaptiveFrictionParams>().unwrap();
    let f = p.0.friction.as_mut().unwrap();
    f.viscous.initial = viscous0;
    f.coulomb.initial = coulomb0;
    let mut s = spec(robot(), "paper-20g-200g", &[]);
    s.controllers = vec![(n, c)];
    s.cycles = Some(cycles);
    let mut sim = Simulation::new(&s).unwrap();
    let mut extremes = vec![(f64::INFINITY, f64::NEG_INFINITY); 10];
    while !sim.done() {
        sim.step().unwrap();
        for (i, v) in sim.hosts()[0].law().estimates().iter().enumerate() {
            extremes[i] = (extremes[i].0.min(*v), extremes[i].1.max(*v));
        }
    }
    (sim.hosts()[0].law().estimates().to_vec(), extremes)
}

#[test]
fn friction_estimates_converge_toward_the_truth_from_below_and_above_within_their_bounds() {
    let truth = robot().plant.friction;
    let (_, c) = controller("adaptive-friction");
    let f = c
        .params::<AdaptiveFrictionParams>()
        .unwrap()
        .0
        .friction
        .unwrap();
    for (v0, c0) in [(0.0, 0.0), (0.18, 2.8)] {
        let (est, ext) = run_from(v0, c0, 20);
        println!("from ({v0}, {c0}): {est:?}");
        for j in 0..4 {
            let (fv, fc) = (est[2 + j], est[6 + j]);
            let (tv, tc) = (truth.viscous_nm_s_rad[j], truth.coulomb_nm[j]);
            // Closer to the truth than the start, by at least half the way.
            assert!(
                (fc - tc).abs() < 0.5 * (c0 - tc).abs(),
                "Coulomb {j}: {c0} → {fc}, true {tc}"
            );
            assert!(
                (fv - tv).abs() < (v0 - tv).abs(),
                "viscous {j}: {v0} → {fv}, true {tv}"
            );
            for (i, b) in [(2 + j, f.viscous), (6 + j, f.coulomb)] {
                assert!(
                    ext[i].0 >= b.min - b.delta && ext[i].1 <= b.max + b.delta,
                    "estimate {i} left its band: {:?}",
                    ext[i]
                );
            }
        }
    }
}
