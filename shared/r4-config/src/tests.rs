use super::*;

fn write_dir(files: &[(&str, &str)]) -> PathBuf {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "r4-config-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    for (p, body) in files {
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
    let src = ConfigSource::default();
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
    let msg = err_of(ConfigSource::new(Some(dir.clone())).controller("ff"));
    assert!(msg.contains("ff.toml") && msg.contains("kpp"), "{msg}");
}

#[test]
fn wrong_array_lengths_are_refused() {
    let body = embedded::ROBOT.replace(
        "coulomb_nm = [1.0, 1.0, 1.0, 1.0]",
        "coulomb_nm = [1.0, 1.0, 1.0]",
    );
    let dir = write_dir(&[("robot.toml", &body)]);
    let msg = err_of(ConfigSource::new(Some(dir)).robot());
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
        let msg = err_of(ConfigSource::new(Some(dir)).robot());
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
    let msg = err_of(ConfigSource::new(Some(dir)).controller("a"));
    assert!(
        msg.contains("a.toml") && msg.contains("m_tot.min") && msg.contains("below `max`"),
        "{msg}"
    );
}

#[test]
fn unreachable_scenarios_are_refused_before_motion() {
    let robot = ConfigSource::default().robot().unwrap();
    let body = embedded::SCENARIOS[0]
        .1
        .replace("[0.1, 0.1], [-0.1, -0.1]]", "[0.7, 0.1], [-0.1, -0.1]]");
    let dir = write_dir(&[("scenarios/far.toml", &body)]);
    let msg = err_of(ConfigSource::new(Some(dir)).scenario("far", &robot));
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
    let msg = err_of(ConfigSource::new(Some(dir)).scenario("low", &robot));
    assert!(
        msg.contains("initial_position") && msg.contains("unreachable"),
        "{msg}"
    );
}

#[test]
fn unknown_names_list_the_known_ones() {
    let msg = err_of(ConfigSource::default().controller("pid"));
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
    match ConfigSource::new(Some(dir))
        .controller("feedforward")
        .unwrap()
        .1
    {
        ControllerConfig::Feedforward(p) => assert_eq!(p.kp, 1234.0),
        other => panic!("{other:?}"),
    }
}
