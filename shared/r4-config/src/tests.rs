use super::*;

fn temp_dir() -> PathBuf {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    std::env::temp_dir().join(format!(
        "r4-config-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ))
}

/// A complete config folder (the shipped files) with `files` written over it.
fn write_dir(files: &[(&str, &str)]) -> PathBuf {
    let dir = temp_dir();
    let shipped: Vec<(String, &str)> = embedded_files();
    let shipped = shipped.iter().map(|(p, b)| (p.as_str(), *b));
    for (p, body) in shipped.chain(files.iter().copied()) {
        let path = dir.join(p);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, body).unwrap();
    }
    dir
}

fn err_of(r: Result<impl std::fmt::Debug, ConfigError>) -> String {
    r.expect_err("must be refused").to_string()
}

#[test]
fn shipped_configuration_loads() {
    let src = ConfigSource::builtin();
    let robot = src.robot().unwrap();
    for s in src.scenario_names() {
        src.scenario(&s, &robot).unwrap_or_else(|e| panic!("{e}"));
    }
    for c in src.controller_names() {
        src.controller(&c).unwrap_or_else(|e| panic!("{e}"));
    }
    assert_eq!(
        src.controller("feedforward").unwrap().1.law(),
        "feedforward"
    );
    assert_eq!(
        src.controller("adaptive-friction").unwrap().1.law(),
        "adaptive-friction"
    );
}

#[test]
fn unknown_keys_are_refused_with_file_and_key() {
    let body = embedded::CONTROLLERS[0]
        .1
        .replace("kp = 8000.0", "kpp = 8000.0");
    let dir = write_dir(&[("controllers/ff.toml", &body)]);
    let msg = err_of(
        ConfigSource::open(Some(dir.clone()))
            .unwrap()
            .controller("ff"),
    );
    assert!(msg.contains("ff.toml") && msg.contains("kpp"), "{msg}");
}

#[test]
fn wrong_array_lengths_are_refused() {
    let body = embedded::ROBOT.replace(
        "coulomb_nm = [1.0, 1.0, 1.0, 1.0]",
        "coulomb_nm = [1.0, 1.0, 1.0]",
    );
    let dir = write_dir(&[("robot.toml", &body)]);
    let msg = err_of(ConfigSource::open(Some(dir)).unwrap().robot());
    assert!(
        msg.contains("robot.toml") && msg.contains("coulomb_nm") && msg.contains("length"),
        "{msg}"
    );
}

#[test]
fn non_physical_values_are_refused_with_the_range() {
    let cases = [
        ("m_tot = 0.625", "m_tot = -0.625", "mass.m_tot", "> 0"),
        ("dt_s = 1e-4", "dt_s = 0.0", "limits.dt_s", "(0, 0.01]"),
        (
            "torque_nm = 127.0",
            "torque_nm = -1.0",
            "limits.torque_nm",
            "> 0",
        ),
    ];
    for (from, to, key, range) in cases {
        let dir = write_dir(&[("robot.toml", &embedded::ROBOT.replace(from, to))]);
        let msg = err_of(ConfigSource::open(Some(dir)).unwrap().robot());
        assert!(
            msg.contains("robot.toml") && msg.contains(key) && msg.contains(range),
            "{msg}"
        );
    }
}

#[test]
fn empty_projection_bounds_are_refused() {
    let body = embedded::CONTROLLERS[1]
        .1
        .replace("min = 0.525", "min = 1.5");
    let dir = write_dir(&[("controllers/a.toml", &body)]);
    let msg = err_of(ConfigSource::open(Some(dir)).unwrap().controller("a"));
    assert!(
        msg.contains("a.toml") && msg.contains("m_tot.min") && msg.contains("below `max`"),
        "{msg}"
    );
}

#[test]
fn unreachable_scenarios_are_refused_before_motion() {
    let robot = ConfigSource::builtin().robot().unwrap();
    let body = embedded::SCENARIOS[0]
        .1
        .replace("[0.1, 0.1], [-0.1, -0.1]]", "[0.7, 0.1], [-0.1, -0.1]]");
    let dir = write_dir(&[("scenarios/far.toml", &body)]);
    let msg = err_of(
        ConfigSource::open(Some(dir))
            .unwrap()
            .scenario("far", &robot),
    );
    assert!(
        msg.contains("far.toml")
            && msg.contains("cycle.corners_xy[2]")
            && msg.contains("unreachable"),
        "{msg}"
    );
    let body = embedded::SCENARIOS[0].1.replace(
        "initial_position = [-0.1, 0.1, -0.55]",
        "initial_position = [0.0, 0.0, -0.95]",
    );
    let dir = write_dir(&[("scenarios/low.toml", &body)]);
    let msg = err_of(
        ConfigSource::open(Some(dir))
            .unwrap()
            .scenario("low", &robot),
    );
    assert!(
        msg.contains("initial_position") && msg.contains("unreachable"),
        "{msg}"
    );
}

#[test]
fn unknown_names_list_the_known_ones() {
    let msg = err_of(ConfigSource::builtin().controller("pid"));
    assert!(
        msg.contains("no controllers named `pid`") && msg.contains("adaptive"),
        "{msg}"
    );
}

#[test]
fn a_directory_overrides_the_embedded_defaults() {
    let body = embedded::CONTROLLERS[0]
        .1
        .replace("kp = 8000.0", "kp = 1234.0");
    let dir = write_dir(&[("controllers/feedforward.toml", &body)]);
    match ConfigSource::open(Some(dir))
        .unwrap()
        .controller("feedforward")
        .unwrap()
        .1
    {
        ControllerConfig::Feedforward(p) => assert_eq!(p.kp, 1234.0),
        other => panic!("{other:?}"),
    }
}

/// Issue 12, defect 1: a config folder that is not there, not a folder, empty, or missing a
/// named file is an error, never a silent run of the built-in configuration.
#[test]
fn a_config_folder_that_is_not_a_complete_config_is_refused() {
    let missing = temp_dir();
    let msg = err_of(ConfigSource::open(Some(missing.clone())));
    assert!(
        msg.contains(&missing.display().to_string()) && msg.contains("cannot be opened"),
        "{msg}"
    );

    let file = temp_dir();
    std::fs::write(&file, "not a folder").unwrap();
    let msg = err_of(ConfigSource::open(Some(file)));
    assert!(msg.contains("is not a folder"), "{msg}");

    let empty = temp_dir();
    std::fs::create_dir_all(&empty).unwrap();
    let msg = err_of(ConfigSource::open(Some(empty)));
    assert!(msg.contains("holds no robot.toml"), "{msg}");
    let msg = err_of(ConfigSource::open(Some(PathBuf::from("/"))));
    assert!(msg.contains("holds no robot.toml"), "{msg}");

    // robot.toml alone: a controller or scenario it lacks is not taken from the built-ins
    let partial = temp_dir();
    std::fs::create_dir_all(&partial).unwrap();
    std::fs::write(partial.join("robot.toml"), embedded::ROBOT).unwrap();
    let src = ConfigSource::open(Some(partial.clone())).unwrap();
    let robot = src.robot().unwrap();
    let msg = err_of(src.controller("adaptive"));
    assert!(
        msg.contains("no controllers named `adaptive` in")
            && msg.contains(&partial.join("controllers").display().to_string())
            && msg.contains("known: none"),
        "{msg}"
    );
    let msg = err_of(src.scenario(DEFAULT_SCENARIO, &robot));
    assert!(msg.contains("no scenarios named"), "{msg}");
}

#[test]
fn every_file_says_where_it_came_from() {
    let dir = write_dir(&[]);
    let src = ConfigSource::open(Some(dir.clone())).unwrap();
    assert_eq!(
        src.origin("robot", ""),
        dir.join("robot.toml").display().to_string()
    );
    assert_eq!(
        src.origin("controllers", "adaptive"),
        dir.join("controllers/adaptive.toml").display().to_string()
    );
    let builtin = ConfigSource::builtin();
    assert_eq!(builtin.origin("robot", ""), "built-in config/robot.toml");
    assert_eq!(
        builtin.origin("scenarios", "paper-20g-200g"),
        "built-in config/scenarios/paper-20g-200g.toml"
    );
}

/// Issue 12: a wrong type in a controller file named neither key nor line (the tagged enum
/// loses the positions); robot.toml's errors always did.
#[test]
fn a_controller_file_with_a_wrong_type_names_the_key_and_the_line() {
    let ff = include_str!("../../../config/controllers/feedforward.toml");
    let bad = ff.replace("kp = 8000.0", "kp = \"fast\"");
    assert_ne!(bad, ff);
    let dir = write_dir(&[("controllers/bad.toml", &bad)]);
    let src = ConfigSource::open(Some(dir)).unwrap();
    let e = err_of(src.controller("bad"));
    let line = bad.lines().position(|l| l.starts_with("kp =")).unwrap() + 1;
    assert!(e.contains("bad.toml"), "{e}");
    assert!(e.contains("kp"), "{e}");
    assert!(e.contains(&format!("line {line}")), "{e}");
    // the shipped files still load through the same path
    src.controller("adaptive").unwrap();
    let unknown = ff.replace("law = \"feedforward\"", "law = \"pid\"");
    let dir = write_dir(&[("controllers/pid.toml", &unknown)]);
    let e = err_of(ConfigSource::open(Some(dir)).unwrap().controller("pid"));
    assert!(
        e.contains("law") && e.contains("feedforward, adaptive"),
        "{e}"
    );
}

/// robot.toml with one replacement made (which must match).
fn robot_with(from: &str, to: &str) -> Result<RobotConfig, ConfigError> {
    assert!(embedded::ROBOT.contains(from), "{from}");
    let body = embedded::ROBOT.replacen(from, to, 1);
    let dir = write_dir(&[("robot.toml", &body)]);
    ConfigSource::open(Some(dir)).unwrap().robot()
}

#[test]
fn the_shipped_ethercat_table_describes_four_drives_in_joint_order() {
    let r = ConfigSource::builtin().robot().unwrap();
    assert_eq!(r.driver.backend, Backend::Sim);
    let e = r
        .ethercat
        .expect("the shipped robot.toml has an [ethercat] table");
    let j = e.joints();
    assert_eq!(j.map(|d| d.slave_position), [0, 1, 2, 3]);
    assert_eq!(j[0].counts_per_rev as u64, r.plant.encoder_counts_per_rev);
    assert_eq!(e.interface.as_str(), "eth1");
    let r = robot_with("backend = \"sim\"", "backend = \"ethercat\"").unwrap();
    assert_eq!(r.driver.backend, Backend::Ethercat);
}

#[test]
fn bad_ethercat_values_are_refused_with_file_key_and_range() {
    let cases = [
        (
            "rated_torque_nm = 40.0",
            "rated_torque_nm = 0.0",
            "ethercat.joint[0].rated_torque_nm",
        ),
        (
            "direction = 1 ",
            "direction = 2 ",
            "ethercat.joint[0].direction",
        ),
        ("slave = 1\n", "slave = 0\n", "ethercat.joint[1].slave"),
        (
            "state_timeout_ms = 5000",
            "state_timeout_ms = 0",
            "ethercat.state_timeout_ms",
        ),
        (
            "watchdog_ms = 10",
            "watchdog_ms = 7000",
            "ethercat.watchdog_ms",
        ),
        (
            "torque_limit_nm = 127.0  #",
            "torque_limit_nm = 128.0  #",
            "torque_limit_nm",
        ),
        (
            "gear_ratio = 1.0 ",
            "gear_ratio = -1.0 ",
            "ethercat.joint[0].gear_ratio",
        ),
    ];
    for (from, to, key) in cases {
        let msg = err_of(robot_with(from, to));
        assert!(
            msg.contains("robot.toml") && msg.contains(key),
            "{to}: {msg}"
        );
    }
    // A torque limit the int16 set-point cannot carry: 32.767 × 0.001 × 1 N·m = 32.8 N·m.
    let msg = err_of(robot_with(
        "rated_torque_nm = 40.0   #",
        "rated_torque_nm = 0.001  #",
    ));
    assert!(
        msg.contains("ethercat.joint[0].torque_limit_nm") && msg.contains("32.767"),
        "{msg}"
    );
}

#[test]
fn interface_names_backends_and_joint_counts_are_checked() {
    let msg = err_of(robot_with(
        "interface = \"eth1\"",
        "interface = \"an-interface-name-too-long\"",
    ));
    assert!(msg.contains("interface") && msg.contains("15"), "{msg}");
    let msg = err_of(robot_with("interface = \"eth1\"", "interface = \"a/b\""));
    assert!(msg.contains("interface"), "{msg}");
    let msg = err_of(robot_with("backend = \"sim\"", "backend = \"canopen\""));
    assert!(msg.contains("backend") && msg.contains("ethercat"), "{msg}");
    // Three joints: cut the last table.
    let body = embedded::ROBOT;
    let last = body.rfind("[[ethercat.joint]]").unwrap();
    let dir = write_dir(&[("robot.toml", &body[..last])]);
    let msg = err_of(ConfigSource::open(Some(dir)).unwrap().robot());
    assert!(
        msg.contains("needs 4 [[ethercat.joint]]") && msg.contains("found 3"),
        "{msg}"
    );
    // The EtherCAT backend without its table.
    let start = body.find("\n[ethercat]\n").unwrap();
    let cut = body[..start].replacen("backend = \"sim\"", "backend = \"ethercat\"", 1);
    let dir = write_dir(&[("robot.toml", &cut)]);
    let msg = err_of(ConfigSource::open(Some(dir)).unwrap().robot());
    assert!(
        msg.contains("key `ethercat`") && msg.contains("missing"),
        "{msg}"
    );
    // Without the table, the simulator still loads (older robot.toml files).
    let dir = write_dir(&[("robot.toml", &body[..start])]);
    assert!(
        ConfigSource::open(Some(dir))
            .unwrap()
            .robot()
            .unwrap()
            .ethercat
            .is_none()
    );
}

#[test]
fn an_external_controller_names_its_program_and_hands_over_its_params() {
    let src = ConfigSource::open(None).unwrap();
    let (name, c) = src.controller("python-pd").unwrap();
    assert_eq!((name.as_str(), c.law()), ("python-pd", "external"));
    let ControllerConfig::External(x) = &c else {
        panic!("{c:?}")
    };
    assert_eq!(x.command, ["python3", "-m", "r4_client.examples.pd"]);
    assert_eq!(x.params["kp"].as_float(), Some(8000.0));
    assert!(c.build(r4_model::Robot::paper(), 1e-4).is_none());

    let bad = |body: &str| {
        let dir = write_dir(&[("controllers/ext.toml", body)]);
        err_of(ConfigSource::open(Some(dir)).unwrap().controller("ext"))
    };
    let e = bad("law = \"external\"\ncommand = []\n");
    assert!(
        e.contains("ext.toml") && e.contains("command") && e.contains("program"),
        "{e}"
    );
    let e = bad("law = \"external\"\ncommand = [\" \"]\n");
    assert!(e.contains("command") && e.contains("empty"), "{e}");
    let e = bad("law = \"external\"\n");
    assert!(e.contains("command"), "{e}");
    let e = bad("law = \"external\"\ncommand = [\"x\"]\ngains = 3\n");
    assert!(e.contains("gains") && e.contains("line 3"), "{e}");

    // [tunable]: handed to the program, which declares the keys; here bounds in order and the
    // file's own value inside them.
    let ok =
        "law = \"external\"\ncommand = [\"x\"]\n[params]\nkp = 5.0\n[tunable]\nkp = [0.0, 10.0]\n";
    let dir = write_dir(&[("controllers/ext.toml", ok)]);
    let (_, c) = ConfigSource::open(Some(dir))
        .unwrap()
        .controller("ext")
        .unwrap();
    let ControllerConfig::External(x) = c else {
        panic!("{c:?}")
    };
    assert_eq!(x.tunable.get("kp"), Some((0.0, 10.0)));
    let e = bad("law = \"external\"\ncommand = [\"x\"]\n[tunable]\nkp = [10.0, 0.0]\n");
    assert!(
        e.contains("ext.toml") && e.contains("tunable.kp") && e.contains("min ≤ max"),
        "{e}"
    );
    let e = bad(&ok.replace("kp = 5.0", "kp = 50.0"));
    assert!(e.contains("params.kp") && e.contains("[0, 10]"), "{e}");
}

/// Every shipped law's live gains: each key is a key of its controller file (so `r4 param`
/// and the file speak of the same thing), gain(i) reads the file's value, set_gain(i) writes
/// gain(i), and the file's values sit inside the default bounds.
#[test]
fn live_gains_are_the_file_keys_and_read_and_write_the_law() {
    let src = ConfigSource::builtin();
    let robot = src.robot().unwrap();
    for name in ["feedforward", "adaptive", "adaptive-friction"] {
        let (_, cfg) = src.controller(name).unwrap();
        let text: toml::Table = toml::from_str(
            embedded::CONTROLLERS
                .iter()
                .find(|(n, _)| *n == name)
                .unwrap()
                .1,
        )
        .unwrap();
        let (gains, values, _) = cfg.gains();
        assert!(!gains.is_empty(), "{name}");
        let mut law = cfg.build(robot.robot(), robot.dt()).unwrap();
        for (i, g) in gains.iter().enumerate() {
            let mut at: &toml::Value = &toml::Value::Table(text.clone());
            for part in g.key.split('.') {
                at = at
                    .get(part)
                    .unwrap_or_else(|| panic!("{name}: no key {}", g.key));
            }
            assert_eq!(at.as_float(), Some(values[i]), "{name}.{}", g.key);
            assert_eq!(law.gain(i), values[i], "{name}.{}", g.key);
            assert!(
                (g.min..=g.max).contains(&values[i]),
                "{name}.{} out of its bounds",
                g.key
            );
            law.set_gain(i, g.max);
            assert_eq!(law.gain(i), g.max, "{name}.{}", g.key);
        }
    }
}

/// Issue 27, defect 4: `[params]` and `[tunable]` obey one definition of each gain's range.
#[test]
fn a_gain_in_params_outside_its_valid_range_is_refused() {
    let dir = write_dir(&[]);
    let ff = std::fs::read_to_string(dir.join("controllers/feedforward.toml")).unwrap();
    for (from, to) in [("kp = 8000.0", "kp = 5e6"), ("kd = 40.0", "kd = -1.0")] {
        std::fs::write(
            dir.join("controllers/feedforward.toml"),
            ff.replace(from, to),
        )
        .unwrap();
        let src = ConfigSource::open(Some(dir.clone())).unwrap();
        let msg = err_of(src.controller("feedforward"));
        assert!(
            msg.contains("feedforward.toml") && msg.contains("valid range"),
            "{to}: {msg}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_tunable_table_narrows_the_bounds_and_is_checked_against_the_law() {
    let dir = write_dir(&[]);
    let ff = std::fs::read_to_string(dir.join("controllers/feedforward.toml")).unwrap();
    std::fs::write(
        dir.join("controllers/feedforward.toml"),
        format!("{ff}\n[tunable]\nkp = [7000.0, 9000.0]\n"),
    )
    .unwrap();
    let src = ConfigSource::open(Some(dir.clone())).unwrap();
    let (_, cfg) = src.controller("feedforward").unwrap();
    assert_eq!(cfg.check_gain("kp", 9000.0), Ok(0));
    assert!(
        cfg.check_gain("kp", 9001.0)
            .unwrap_err()
            .to_string()
            .contains("[7000, 9000] N/m")
    );
    assert!(
        cfg.check_gain("ki", 2000.0).is_ok(),
        "ki keeps its default bounds"
    );
    for (table, says) in [
        (
            "kq = [0.0, 1.0]",
            "`kq` is not a live-tunable gain of law `feedforward`",
        ),
        ("kp = [9000.0, 7000.0]", "min ≤ max"),
        (
            "kp = [0.0, 100.0]",
            "must be within its live bounds tunable.kp = [0, 100]",
        ),
        // issue 27, defect 4: live bounds only narrow the gain's valid range
        (
            "kp = [-100000.0, 40000.0]",
            "kp's valid range [0, 4000000] N/m",
        ),
        ("kp = [0.0, 1e300]", "kp's valid range [0, 4000000] N/m"),
    ] {
        std::fs::write(
            dir.join("controllers/feedforward.toml"),
            format!("{ff}\n[tunable]\n{table}\n"),
        )
        .unwrap();
        let src = ConfigSource::open(Some(dir.clone())).unwrap();
        let msg = err_of(src.controller("feedforward"));
        assert!(msg.contains(says), "{table}: {msg}");
        assert!(msg.contains("feedforward.toml"), "{msg}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
