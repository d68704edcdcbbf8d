//! `r4 bench --quick` runs every section and reports every figure. This test runs as root
//! with every tool installed (README's test command sees to both), so nothing the machine
//! lacks excuses a section: none may report an error or a skip, every figure named here is a
//! finite number, each goal is judged, and the latency figure is a real PNG with the
//! distributions drawn. The values are for BENCHMARKS.md and are never asserted here.

use r4_system_tests::*;
use serde_json::Value;

/// Every section `r4 bench` reports.
const SECTIONS: [&str; 14] = [
    "inprocess",
    "pingpong",
    "stack_lockstep_bare",
    "stack_lockstep",
    "stack_lockstep_with_logger",
    "stack_realtime",
    "swap",
    "ethercat",
    "controllers",
    "supervisor",
    "goal_realtime",
    "goal_stack_overhead",
    "goal_inprocess",
    "goal_logger",
];

/// The value at a dotted path of `v`, or Null.
fn at<'a>(v: &'a Value, path: &str) -> &'a Value {
    path.split('.').fold(v, |x, k| &x[k])
}

/// Fails unless the figure at `path` is a finite number (JSON has no NaN: serde_json writes a
/// non-finite figure as null, which fails here too).
fn finite(v: &Value, path: &str) -> f64 {
    let f = at(v, path)
        .as_f64()
        .unwrap_or_else(|| panic!("{path} is not a number: {}", at(v, path)));
    assert!(f.is_finite(), "{path} = {f}");
    f
}

/// Fails unless the figure at `path` is a finite number above zero.
fn positive(v: &Value, path: &str) {
    let f = finite(v, path);
    assert!(f > 0.0, "{path} = {f}");
}

/// Every place in `v` that says a part did not run ("error", "skipped", or a tool that was
/// not "available"), with its path.
fn not_run(v: &Value, path: &str, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let here = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                let refused = matches!(k.as_str(), "error" | "skipped")
                    || (k == "available" && x == &Value::Bool(false));
                if refused {
                    out.push(format!("{here}: {}", m.get("why").unwrap_or(x)));
                } else {
                    not_run(x, &here, out);
                }
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                not_run(x, &format!("{path}[{i}]"), out);
            }
        }
        _ => {}
    }
}

/// Checks the latency figure: a PNG that decodes, of a real size, not one flat colour.
fn check_png(file: &std::path::Path) {
    let f = std::fs::File::open(file)
        .unwrap_or_else(|e| panic!("r4 bench --plot wrote no {}: {e}", file.display()));
    let mut reader = png::Decoder::new(f)
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", file.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{} does not decode: {e}", file.display()));
    assert!(
        frame.width >= 400 && frame.height >= 300,
        "latency.png is {}×{}",
        frame.width,
        frame.height
    );
    let pixels = &buf[..frame.buffer_size()];
    let step = frame.color_type.samples() * usize::from(frame.bit_depth as u8).div_ceil(8);
    let colours: std::collections::BTreeSet<&[u8]> = pixels.chunks(step).collect();
    assert!(
        colours.len() >= 8,
        "latency.png has {} colours: nothing is drawn on it",
        colours.len()
    );
}

#[test]
fn bench_quick_reports_every_figure() {
    let dir = TempDir::new("bench-plot");
    let plot_dir = dir.join("figures");
    // The Python example is measured too: with r4_client's environment first on PATH, as a
    // user who installed the package runs it.
    let v = r4_json_with_env(
        &["bench", "--quick", "--plot", plot_dir.to_str().unwrap()],
        &[("PATH", path_with_r4_client())],
    );
    for s in SECTIONS {
        assert!(v[s].is_object(), "section {s} missing: {v}");
    }
    let mut missing = Vec::new();
    not_run(&v, "", &mut missing);
    assert!(
        missing.is_empty(),
        "parts of r4 bench did not run: {missing:#?}\n{v}"
    );

    for c in ["feedforward", "adaptive", "adaptive-friction"] {
        positive(&v, &format!("inprocess.ticks_per_s.{c}.median"));
        positive(&v, &format!("inprocess.ns_per_tick.controller.{c}"));
    }
    for p in ["plant_rk4", "fk", "trajectory"] {
        positive(&v, &format!("inprocess.ns_per_tick.{p}"));
    }
    for t in ["iox-block", "iox-poll-20us", "iox-poll-100us", "uds"] {
        positive(&v, &format!("pingpong.{t}.rt_per_s.median"));
        positive(&v, &format!("pingpong.{t}.last.p50_ns"));
    }
    for s in [
        "stack_lockstep",
        "stack_lockstep_bare",
        "stack_lockstep_with_logger",
    ] {
        positive(&v, &format!("{s}.steady_ticks_per_s.median"));
    }
    positive(&v, "stack_realtime.ticks");
    positive(&v, "stack_realtime.jitter_ns.p99");
    positive(&v, "stack_realtime.latency_ns.p50");
    // cyclictest beside the driver, as many loops as the driver ticks.
    assert_eq!(
        v["stack_realtime"]["cyclictest"]["samples"], v["stack_realtime"]["ticks"],
        "cyclictest ran as many loops as the driver ticks: {}",
        v["stack_realtime"]
    );
    positive(&v, "stack_realtime.cyclictest.p99_ns");
    positive(&v, "swap.request_to_switch_ms.median");
    // The supervisor's cost per tick, its measured loops allocation-free.
    positive(&v, "supervisor.ns_per_tick.median");
    positive(&v, "supervisor.goal.ns_per_tick_max");
    assert_eq!(v["supervisor"]["allocations"], 0, "{}", v["supervisor"]);
    assert!(v["supervisor"]["goal"]["met"].is_boolean(), "{v}");
    for g in [
        "goal_realtime.jitter_p99_to_cyclictest_p99",
        "goal_realtime.latency_p50_us",
        "goal_stack_overhead.best_round_trip_us",
        "goal_stack_overhead.overhead_us_per_tick",
        "goal_stack_overhead.ratio_to_round_trip",
    ] {
        finite(&v, g);
    }
    // issue 33: the in-process rate and the logger's cost, each judged against its goal
    for g in [
        "goal_inprocess.slowest_law_ticks_per_s",
        "goal_inprocess.ratio_to_goal",
        "goal_logger.rate_ratio_with_to_without",
        "goal_logger.us_per_tick",
        "goal_logger.logger_cpu_us_per_tick",
    ] {
        finite(&v, g);
    }
    assert!(v["goal_inprocess"]["met"].is_boolean(), "{v}");
    assert!(v["goal_logger"]["met"].is_boolean(), "{v}");
    assert!(
        v["stack_lockstep_with_logger"]["lost_total"].is_u64(),
        "the logger's losses are reported: {v}"
    );
    assert!(v["goal_realtime"]["jitter_met"].is_boolean(), "{v}");
    assert!(v["goal_stack_overhead"]["met"].is_boolean(), "{v}");

    check_png(&plot_dir.join("latency.png"));
    println!("bench --quick took {} s", v["elapsed_s"]);
}
