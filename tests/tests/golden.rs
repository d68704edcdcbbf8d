//! The golden test: the multi-process stack in lockstep computes exactly what the in-process
//! simulation computes, and twice the same.

use r4_system_tests::*;

fn hash(v: &serde_json::Value) -> String {
    v["trace_sha256"]
        .as_str()
        .expect("trace_sha256")
        .to_string()
}

fn golden(scenario: &str, controller: &str, extra: &[&str]) {
    let mut sim_args = vec!["sim", "--scenario", scenario, "--controller", controller];
    sim_args.extend_from_slice(extra);
    let sim = r4_json(&sim_args);
    for _ in 0..2 {
        let ns = unique_namespace("golden");
        let mut args = vec![
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            &ns,
            "--scenario",
            scenario,
            "--controller",
            controller,
        ];
        args.extend_from_slice(extra);
        let run = r4_json(&args);
        assert_eq!(
            hash(&run),
            hash(&sim),
            "{scenario} / {controller} {extra:?}: r4 run differs from r4 sim"
        );
        assert_eq!(run["ticks"], sim["ticks"]);
        assert_eq!(run["rmse_m"], sim["rmse_m"]);
        assert_eq!(run["m_hat_final_kg"], sim["m_hat_final_kg"]);
        assert_eq!(run["missed_ticks"], 0);
        assert_eq!(run["rejected_commands"], 0);
        assert_eq!(run["lost_samples"], 0);
        assert!(
            run["wall_s"].as_f64().unwrap() > 0.0 && run["ticks_per_s"].as_f64().unwrap() > 0.0
        );
        let left = namespace_resources(&ns);
        assert!(
            left.is_empty(),
            "r4 run left iceoryx2 resources behind: {left:?}"
        );
    }
}

#[test]
fn lockstep_stack_equals_in_process_paper_20g_feedforward() {
    golden("paper-20g-200g", "feedforward", &[]);
}

#[test]
fn lockstep_stack_equals_in_process_paper_20g_adaptive() {
    golden("paper-20g-200g", "adaptive", &[]);
}

#[test]
fn lockstep_stack_equals_in_process_paper_30g_feedforward() {
    golden("paper-30g-unloaded", "feedforward", &[]);
}

#[test]
fn lockstep_stack_equals_in_process_paper_30g_adaptive() {
    golden("paper-30g-unloaded", "adaptive", &[]);
}

#[test]
fn lockstep_stack_equals_in_process_with_a_scheduled_swap() {
    // Feedforward → adaptive in the middle of move 2 of the first cycle.
    golden(
        "paper-20g-200g",
        "feedforward",
        &["--swap-to", "adaptive", "--swap-at-tick", "1500"],
    );
}

#[test]
fn lockstep_stack_equals_in_process_swapping_to_the_friction_adaptive_law_in_the_alternating_cell()
{
    golden(
        "pick-place-alternating",
        "adaptive",
        &[
            "--cycles",
            "2",
            "--swap-to",
            "adaptive-friction",
            "--swap-at-tick",
            "2500",
        ],
    );
}
