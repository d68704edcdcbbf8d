//! The in-process reference simulation as a specification: determinism, adaptation, swaps.

mod common;
use common::*;
use r4_stack::sim::{SimSpec, Simulation, run};

#[test]
fn simulation_is_bit_identical_from_run_to_run() {
    let s = spec(robot(), "paper-20g-200g", &["adaptive", "feedforward"]);
    let a = run(&s).unwrap().report;
    let b = run(&s).unwrap().report;
    assert_eq!(a.trace_sha256, b.trace_sha256);
    assert_eq!(a, b);
    assert_eq!(a.ticks, 8001);
}

#[test]
fn standby_controllers_do_not_change_the_trace() {
    // A standby controller computes every tick but is never applied.
    let alone = run(&spec(robot(), "paper-30g-unloaded", &["feedforward"]))
        .unwrap()
        .report;
    let with_standby = run(&spec(
        robot(),
        "paper-30g-unloaded",
        &["feedforward", "adaptive"],
    ))
    .unwrap()
    .report;
    assert_eq!(alone.trace_sha256, with_standby.trace_sha256);
}

fn m_hat_after(robot: r4_config::RobotConfig, scenario: &str, m0: f64, cycles: u64) -> f64 {
    let mut s = spec(robot, scenario, &[]);
    s.controllers = vec![adaptive_from(m0)];
    s.cycles = Some(cycles);
    run(&s).unwrap().report.m_hat_last_cycle_mean_kg.unwrap()
}

#[test]
fn adaptive_estimate_moves_toward_the_true_mass_from_below_and_from_above() {
    // True M_tot: 0.825 kg loaded, 0.625 kg unloaded; exact model, so the estimate converges.
    let below = m_hat_after(ideal_robot(), "paper-20g-200g", 0.55, 6);
    assert!(
        (below - 0.825).abs() < 0.02,
        "from 0.55 kg toward 0.825 kg: {below}"
    );
    let above = m_hat_after(ideal_robot(), "paper-30g-unloaded", 0.98, 6);
    assert!(
        (above - 0.625).abs() < 0.02,
        "from 0.98 kg toward 0.625 kg: {above}"
    );
    // With the unmodelled effects it still moves the right way from both sides.
    let below = m_hat_after(robot(), "paper-20g-200g", 0.55, 6);
    assert!(below > 0.55 + 0.5 * (0.825 - 0.55), "{below}");
    let above = m_hat_after(robot(), "paper-30g-unloaded", 0.98, 6);
    assert!(above < 0.98 - 0.5 * (0.98 - 0.625), "{above}");
}

#[test]
fn projection_keeps_the_estimate_inside_its_band_when_the_truth_is_outside() {
    // 1 kg of payload: true M_tot = 1.625 kg, beyond b₁ = 1.0; the band ends at b₁ + δ₁ = 1.05.
    let robot = ideal_robot();
    let mut s = spec(robot, "paper-20g-200g", &[]);
    s.scenario.payload_kg = 1.0;
    s.controllers = vec![adaptive_from(0.9)];
    let mut sim = Simulation::new(&s).unwrap();
    let mut max: f64 = 0.0;
    while !sim.done() {
        sim.step().unwrap();
        max = max.max(sim.hosts()[0].law().estimates()[0]);
    }
    assert!(max <= 1.05 + 1e-12, "M̂ left the band: {max}");
    assert!(max > 1.0, "M̂ should press against the upper bound: {max}");
}

#[test]
fn swap_is_bumpless() {
    // Feedforward → adaptive in the middle of move 2 (a fast part of the cycle).
    let mut s = spec(robot(), "paper-20g-200g", &["feedforward", "adaptive"]);
    let k = 1500;
    s.swaps = vec![(k, "adaptive".into(), None)];
    let out = run(&s).unwrap();
    let st = out.status;
    assert_eq!(st.last_swap_tick, k);
    assert_eq!(st.missed_ticks, 0);
    assert_eq!(st.active.as_str(), "adaptive");
    assert!(st.max_tracking_step_nm > 0.0);
    assert!(
        st.last_swap_step_nm <= st.max_tracking_step_nm,
        "torque step at the switch {} N·m > largest tick-to-tick change in tracking {} N·m",
        st.last_swap_step_nm,
        st.max_tracking_step_nm
    );
    // Deterministic too.
    assert_eq!(
        run(&s).unwrap().report.trace_sha256,
        out.report.trace_sha256
    );
    // Without the blend the step is larger: the blend is what makes it bumpless.
    s.swaps = vec![(k, "adaptive".into(), Some(0))];
    let hard = run(&s).unwrap().status;
    assert!(
        hard.last_swap_step_nm > st.last_swap_step_nm,
        "{} vs {}",
        hard.last_swap_step_nm,
        st.last_swap_step_nm
    );
}

#[test]
fn payload_events_change_the_truth_but_not_the_controllers_view() {
    let mut s = spec(ideal_robot(), "paper-30g-unloaded", &[]);
    s.controllers = vec![adaptive_from(0.625)];
    s.cycles = Some(6);
    s.scenario.events.push(r4_config::ScenarioEvent {
        tick: 100,
        swap_to: None,
        blend_ticks: None,
        payload_kg: Some(0.2),
        ..Default::default()
    });
    let rep = run(&s).unwrap().report;
    assert!(
        (rep.m_hat_last_cycle_mean_kg.unwrap() - 0.825).abs() < 0.03,
        "{:?}",
        rep.m_hat_last_cycle_mean_kg
    );
}

#[test]
fn a_swap_that_cannot_happen_is_refused_before_the_run() {
    let with_swap = |tick: u64| {
        let mut s = spec(robot(), "paper-20g-200g", &["feedforward", "adaptive"]);
        s.swaps = vec![(tick, "adaptive".into(), None)];
        Simulation::new(&s).err().map(|e| e.to_string())
    };
    let past = with_swap(8001).expect("a swap after the last tick (8000) is refused");
    assert!(
        past.contains("past the end") && past.contains("0 to 8000"),
        "{past}"
    );
    let early = with_swap(5).expect("a swap before the candidate can be healthy is refused");
    assert!(
        early.contains("min_healthy_ticks = 20") && early.contains("allowed ticks 20 to 8000"),
        "{early}"
    );
    assert!(
        with_swap(20).is_none() && with_swap(8000).is_none(),
        "the bounds themselves are allowed"
    );
}

/// Moves 1 and 3 of pick-place-alternating start at the pick points and carry the payload;
/// moves 2 and 4 are empty (docs/model.md). The gripper event of a move's first tick is
/// applied at the end of that tick, after the tick's truth was sampled, so the class of a move
/// must come from the mass it carries, not from its first tick. Found by reading the code for
/// docs/model.md: the classes were swapped.
#[test]
fn in_the_alternating_cell_moves_one_and_three_are_the_loaded_ones() {
    let s = spec(robot(), "pick-place-alternating", &["adaptive"]);
    let s = SimSpec {
        cycles: Some(2),
        ..s
    };
    let out = run(&s).unwrap();
    let moves = &out.report.moves;
    assert_eq!(moves.len(), 8, "{moves:?}");
    for m in moves {
        let loaded = m.move_index == 1 || m.move_index == 3;
        assert_eq!(
            m.loaded, loaded,
            "cycle {} move {}: loaded = {}",
            m.cycle, m.move_index, m.loaded
        );
    }
}

/// Issue 27: "`loaded` is false on every move of the 200 g scenario". A move is loaded when it
/// carries a payload, not when its mass is above the lightest the run saw (a run that carries
/// 200 g throughout had every move "empty"); the unloaded scenario's moves are all empty.
#[test]
fn every_move_of_the_200_g_run_is_loaded_and_none_of_the_unloaded_one() {
    for (scenario, loaded) in [("paper-20g-200g", true), ("paper-30g-unloaded", false)] {
        let out = run(&spec(robot(), scenario, &["adaptive"])).unwrap();
        let r = &out.report;
        assert_eq!(r.moves.len(), 8, "{scenario}");
        assert!(
            r.moves.iter().all(|m| m.loaded == loaded),
            "{scenario}: {:?}",
            r.moves
        );
        // one class only: no split into loaded and empty figures
        assert!(
            r.loaded_moves.is_none() && r.empty_moves.is_none(),
            "{scenario}"
        );
    }
}
