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
        // in lockstep the metrics cover the whole plan
        assert_eq!(run["plan_ticks"], sim["tracked_ticks"], "{run}");
        assert_eq!(run["plan_cut_short"], false, "{run}");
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

/// paper-20g-200g with a live gain change at `tick` (feedforward's K_p doubled, ramped over 200
/// ticks), as `scenarios/gain-step.toml` of a copy of the config folder.
fn gain_step_config(tick: u64) -> TempDir {
    let cfg = config_copy("gain-step");
    let base = std::fs::read_to_string(cfg.join("scenarios/paper-20g-200g.toml")).unwrap();
    assert!(
        !base.contains("[[events]]"),
        "paper-20g-200g.toml has events: update this test"
    );
    let event = format!(
        "\n[[events]]\ntick = {tick}\ncontroller = \"feedforward\"\nkey = \"kp\"\nvalue = 16000.0\nramp_ticks = 200\n"
    );
    std::fs::write(cfg.join("scenarios/gain-step.toml"), base + &event).unwrap();
    cfg
}

#[test]
fn a_scenario_gain_change_gives_one_trace_every_run_equal_to_in_process_and_unlike_the_run_without_it()
 {
    let cfg = gain_step_config(1500);
    let dir = cfg.path.display().to_string();
    // twice on the stack, equal to the in-process run each time
    golden("gain-step", "feedforward", &["--config-dir", &dir]);
    let with = r4_json(&[
        "sim",
        "--scenario",
        "gain-step",
        "--controller",
        "feedforward",
        "--config-dir",
        &dir,
    ]);
    let without = r4_json(&[
        "sim",
        "--scenario",
        "paper-20g-200g",
        "--controller",
        "feedforward",
        "--config-dir",
        &dir,
    ]);
    assert_ne!(
        hash(&with),
        hash(&without),
        "the gain change changed nothing"
    );
    assert_eq!(with["ticks"], without["ticks"]);
    // K_p doubled from the middle of the first cycle on: the tracking error changes
    assert_ne!(with["rmse_m"], without["rmse_m"]);
}

#[test]
fn a_scenario_gain_change_the_run_cannot_make_is_refused_before_anything_moves() {
    let cfg = gain_step_config(1500);
    let dir = cfg.path.display().to_string();
    let scenario = cfg.join("scenarios/gain-step.toml");
    let base = std::fs::read_to_string(&scenario).unwrap();
    let cases = [
        // (what to change in the event, who is named, what the refusal says)
        (
            "key = \"kp\"",
            "key = \"kq\"",
            "`kq` is not a live-tunable gain of law `feedforward`: one of kp, ki, kd",
        ),
        (
            "value = 16000.0",
            "value = 1e9",
            "out of bounds for `kp`: [0, 40000] N/m",
        ),
        (
            "controller = \"feedforward\"",
            "controller = \"nobody\"",
            "nobody is not a controller of this run (feedforward)",
        ),
        ("tick = 1500", "tick = 99999999", "past the end of this run"),
    ];
    for (from, to, says) in cases {
        std::fs::write(&scenario, base.replace(from, to)).unwrap();
        for cmd in ["sim", "run"] {
            let ns = unique_namespace("gain-bad");
            let mut args = vec![
                cmd,
                "--scenario",
                "gain-step",
                "--controller",
                "feedforward",
            ];
            args.extend(["--config-dir", &dir]);
            if cmd == "run" {
                args.extend(["--namespace", &ns]);
            }
            let out = std::process::Command::new(bin("r4"))
                .args(&args)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "r4 {cmd} with `{to}`: {err}");
            assert!(err.contains(says), "r4 {cmd} with `{to}` says:\n{err}");
        }
    }
}
