//! Controllers written by users with `r4-client`: the Rust example (`shared/r4-client/examples/
//! pd.rs`) runs as an instance of its own (`law = "external"`), executed by r4-controller.

use r4_system_tests::*;

/// A config folder with two instances of the same law, the PD with the model's feedforward:
/// `rust-pd`, the example program, and `ff-pd`, the built-in feedforward law with K_i = 0.
fn pd_config() -> TempDir {
    let dir = config_copy("client");
    let example = bin("r4-example-pd");
    std::fs::write(
        dir.join("controllers/rust-pd.toml"),
        format!(
            "law = \"external\"\ncommand = [{:?}]\n[params]\nkp = 8000.0\nkd = 40.0\n\
             k_ffc = 0.825\nk_ffj = 0.012\n",
            example.display().to_string()
        ),
    )
    .unwrap();
    let ff = std::fs::read_to_string(dir.join("controllers/feedforward.toml")).unwrap();
    assert!(ff.contains("ki = 600.0"), "{ff}");
    std::fs::write(
        dir.join("controllers/ff-pd.toml"),
        ff.replace("ki = 600.0", "ki = 0.0"),
    )
    .unwrap();
    dir
}

fn lockstep(dir: &TempDir, controller: &str, extra: &[&str]) -> serde_json::Value {
    let ns = unique_namespace("client");
    let cfg = dir.path.display().to_string();
    let mut args = vec![
        "run",
        "--mode",
        "lockstep",
        "--namespace",
        &ns,
        "--config-dir",
        &cfg,
        "--scenario",
        "paper-20g-200g",
        "--controller",
        controller,
    ];
    args.extend_from_slice(extra);
    let v = r4_json(&args);
    assert_eq!(v["missed_ticks"], 0, "{v}");
    assert_eq!(v["rejected_commands"], 0, "{v}");
    let left = namespace_resources(&ns);
    assert!(left.is_empty(), "resources left behind: {left:?}");
    v
}

/// The example is the feedforward law without its integral, computed with the same nalgebra
/// operations (adding K_i·∫e = 0 changes no bit), so through its own process, r4-client and
/// the `law = "external"` path it must give the built-in law's trace exactly.
#[test]
fn the_rust_example_runs_in_the_stack_and_computes_the_built_in_laws_trace_bit_for_bit() {
    let dir = pd_config();
    let example = lockstep(&dir, "rust-pd", &[]);
    let built_in = lockstep(&dir, "ff-pd", &[]);
    assert_eq!(example["trace_sha256"], built_in["trace_sha256"]);
    assert_eq!(example["rmse_m"], built_in["rmse_m"]);
    // And it tracks: at 20 G with the 200 g payload picked and placed, the built-in
    // feedforward law (with its integral) has a total RMSE of 3.94 mm and this one 3.93 mm;
    // 5 mm is the bound (a sign error or a missing feedforward term gives centimetres).
    let rmse = example["rmse_m"]["total"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 5e-3, "total RMSE {rmse} m");
}

/// adaptive → the example at tick 1500 → and a lockstep run that is the same twice.
#[test]
fn a_lockstep_swap_to_the_rust_example_is_deterministic_and_misses_no_tick() {
    let dir = pd_config();
    let swap = ["--swap-to", "rust-pd", "--swap-at-tick", "1500"];
    let a = lockstep(&dir, "adaptive", &swap);
    let b = lockstep(&dir, "adaptive", &swap);
    assert_eq!(a["trace_sha256"], b["trace_sha256"]);
    let to_ff = lockstep(
        &dir,
        "adaptive",
        &["--swap-to", "ff-pd", "--swap-at-tick", "1500"],
    );
    assert_eq!(a["trace_sha256"], to_ff["trace_sha256"]);
}

/// The example's own gains (declared with `Client::serve_gains`) are live parameters as a
/// built-in law's are: listed with the bounds of the file's `[tunable]`, changed after the tick
/// they were taken at (ramped if asked), refused out of bounds changing nothing, each change in
/// the program's journal and in the MCAP. In real time at the shipped 10 kHz.
#[test]
fn the_rust_example_s_gains_are_live_parameters_refused_out_of_bounds_and_logged() {
    use std::process::{Command, Stdio};
    use std::time::Duration;
    let dir = pd_config();
    let pd = dir.join("controllers/rust-pd.toml");
    let mut file = std::fs::read_to_string(&pd).unwrap();
    file.push_str("[tunable]\nkp = [0.0, 20000.0]\n");
    std::fs::write(&pd, file).unwrap();
    let ns = unique_namespace("client-gains");
    let cfg = dir.path.display().to_string();
    let common = ["--config-dir", cfg.as_str()];
    let stderr = dir.join("rust-pd.stderr");
    let mut cmd = Command::new(bin("r4-controller"));
    cmd.args(["--name", "rust-pd"])
        .args(common)
        .env("R4_NAMESPACE", &ns)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&stderr).unwrap());
    let mut example = r4_child::Child::spawn("r4-controller --name rust-pd", &mut cmd).unwrap();
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0", common[0], common[1]]);
    let mcap = dir.join("gains.mcap");
    let out = mcap.display().to_string();
    let logger = Daemon::start("r4-logger", &ns, &["--out", &out, common[0], common[1]]);
    wait_logger_attached(&ns);
    let args = ["--mode", "realtime", "--activate", "rust-pd"];
    let drv = Daemon::start("r4-driver", &ns, &[&args[..], &common[..]].concat());
    eventually(Duration::from_secs(60), || {
        status(&ns).filter(|s| s["driver"]["active_controller"] == "rust-pd")
    })
    .unwrap_or_else(|| panic!("rust-pd never became active: {:?}", status(&ns)));

    let keys = ["kp", "kd", "k_ffc", "k_ffj"];
    let made = exercise_live_gains(&ns, "rust-pd", &keys, ("kp", 20000.0));
    wait_changes_logged(&ns, &made);
    assert!(drv.stop(), "the driver stopped cleanly");
    assert!(example.stop(Duration::from_secs(10)).success());
    assert!(tg.stop() && logger.stop());
    let log = std::fs::read_to_string(&stderr).unwrap();
    check_gain_changes_recorded(&made, &log, &mcap, &ns, 100_000);
}
