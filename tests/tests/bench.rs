//! `r4 bench --quick` runs and reports every figure (behaviour only: figures present and
//! finite; their values are for BENCHMARKS.md, never asserted here).

use r4_system_tests::*;

fn finite(v: &serde_json::Value, path: &str) {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    let f = x.as_f64().unwrap_or_else(|| panic!("{path} missing: {v}"));
    assert!(f.is_finite() && f > 0.0, "{path} = {f}");
}

#[test]
fn bench_quick_reports_every_figure() {
    let dir = TempDir::new("bench-plot");
    let plot_dir = dir.join("figures");
    let v = r4_json(&["bench", "--quick", "--plot", plot_dir.to_str().unwrap()]);
    for c in ["feedforward", "adaptive", "adaptive-friction"] {
        finite(&v, &format!("inprocess.ticks_per_s.{c}.median"));
        finite(&v, &format!("inprocess.ns_per_tick.controller.{c}"));
    }
    for p in ["plant_rk4", "fk", "trajectory"] {
        finite(&v, &format!("inprocess.ns_per_tick.{p}"));
    }
    for t in ["iox-block", "iox-poll-20us", "iox-poll-100us", "uds"] {
        finite(&v, &format!("pingpong.{t}.rt_per_s.median"));
        finite(&v, &format!("pingpong.{t}.last.p50_ns"));
    }
    finite(&v, "stack_lockstep.steady_ticks_per_s.median");
    finite(&v, "stack_lockstep_bare.steady_ticks_per_s.median");
    finite(&v, "goal_stack_overhead.best_round_trip_us");
    // Real-time figures: present (a section that could not run on this shared machine says
    // why instead of inventing numbers).
    for s in ["stack_realtime", "swap", "stack_lockstep_with_logger"] {
        let sec = &v[s];
        assert!(sec.is_object(), "{s} missing: {v}");
        if sec.get("error").is_none() && sec.get("skipped").is_none() {
            match s {
                "stack_realtime" => {
                    assert!(sec["ticks"].as_u64() > Some(0));
                    assert!(sec["jitter_ns"]["p99"].is_u64() && sec["latency_ns"]["p50"].is_u64());
                }
                "swap" => assert!(
                    sec["request_to_switch_ms"].is_object()
                        || sec["request_to_switch_ms"].is_null()
                ),
                _ => finite(&v, "stack_lockstep_with_logger.steady_ticks_per_s.median"),
            }
        } else {
            println!("{s}: {}", sec);
        }
    }
    // cyclictest beside the driver whenever it is installed (CI installs rt-tests).
    let ct = &v["stack_realtime"]["cyclictest"];
    let installed = std::process::Command::new("cyclictest")
        .arg("--help")
        .output()
        .is_ok();
    if installed && v["stack_realtime"].get("error").is_none() {
        assert_eq!(
            ct["available"], true,
            "cyclictest is installed but did not run: {ct}"
        );
        assert_eq!(
            ct["samples"], v["stack_realtime"]["ticks"],
            "cyclictest ran as many loops as the driver ticks"
        );
        finite(&v, "stack_realtime.cyclictest.p99_ns");
        finite(&v, "goal_realtime.jitter_p99_to_cyclictest_p99");
    } else {
        println!("cyclictest: {ct}");
    }
    // The latency figure: a real PNG with the distributions drawn.
    if v["stack_realtime"].get("error").is_some() {
        return;
    }
    let png =
        std::fs::read(plot_dir.join("latency.png")).expect("r4 bench --plot wrote latency.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        png.len() > 20_000,
        "latency.png is nearly empty: {} bytes",
        png.len()
    );
    println!("bench --quick took {} s", v["elapsed_s"]);
}
