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
    let names = src.controller_names();
    assert!(names.iter().any(|n| n == DEFAULT_CONTROLLER), "{names:?}");
    for c in names {
        let (_, cfg) = src.controller(&c).unwrap_or_else(|e| panic!("{e}"));
        assert!(laws::names().contains(&cfg.law()), "{c}: {}", cfg.law());
    }
}

#[test]
fn unknown_keys_are_refused_with_file_and_key() {
    let body = SPRING.replace("k = 100.0", "kk = 100.0");
    let msg = err_of(spring_source(&[("controllers/s.toml", &body)]).controller("s"));
    assert!(msg.contains("s.toml") && msg.contains("kk"), "{msg}");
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
        msg.contains("no controllers named `pid`") && msg.contains(DEFAULT_CONTROLLER),
        "{msg}"
    );
}

#[test]
fn a_directory_overrides_the_embedded_defaults() {
    let path = format!("controllers/{DEFAULT_CONTROLLER}.toml");
    let body = SPRING.replace("k = 100.0", "k = 123.0");
    let (_, c) = spring_source(&[(&path, &body)])
        .controller(DEFAULT_CONTROLLER)
        .unwrap();
    assert_eq!(c.params::<SpringParams>().map(|p| p.k), Some(123.0));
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
    let msg = err_of(src.controller(DEFAULT_CONTROLLER));
    assert!(
        msg.contains(&format!("no controllers named `{DEFAULT_CONTROLLER}` in"))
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
        src.origin("controllers", DEFAULT_CONTROLLER),
        dir.join(format!("controllers/{DEFAULT_CONTROLLER}.toml"))
            .display()
            .to_string()
    );
    let builtin = ConfigSource::builtin();
    assert_eq!(builtin.origin("robot", ""), "built-in config/robot.toml");
    assert_eq!(
        builtin.origin("scenarios", "paper-20g-200g"),
        "built-in config/scenarios/paper-20g-200g.toml"
    );
}

/// Issue 12: a wrong type in a controller file named neither key nor line (the tagged enum
/// lost the positions); robot.toml's errors always did.
#[test]
fn a_controller_file_with_a_wrong_type_names_the_key_and_the_line() {
    let bad = SPRING.replace("k = 100.0", "k = \"fast\"");
    assert_ne!(bad, SPRING);
    let e = err_of(spring_source(&[("controllers/bad.toml", &bad)]).controller("bad"));
    let line = bad.lines().position(|l| l.starts_with("k =")).unwrap() + 1;
    assert!(e.contains("bad.toml"), "{e}");
    assert!(e.contains("`k`") || e.contains(" k "), "{e}");
    assert!(e.contains(&format!("line {line}")), "{e}");
    // a law the registry does not have: the message lists the ones it has
    let unknown = SPRING.replace("law = \"spring\"", "law = \"pid\"");
    let dir = write_dir(&[("controllers/pid.toml", &unknown)]);
    let e = err_of(ConfigSource::open(Some(dir)).unwrap().controller("pid"));
    let known = laws::names().join(", ");
    assert!(e.contains("law") && e.contains(&known), "{e}");
    let e = err_of(spring_source(&[("controllers/pid.toml", &unknown)]).controller("pid"));
    assert!(e.contains("one of spring") && !e.contains(&known), "{e}");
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

// ----- a law of these tests alone, added through a registry -------------------------------------

use r4_control::laws::{LawParams, positive};
use r4_control::{ControlInput, Controller, Gain, GainBounds, Tunable};
use r4_model::{KinError, Vector4};

/// A controller file of the test law.
const SPRING: &str = "law = \"spring\"\nmax_force_n = 5.0\nk = 100.0\n";

/// A spring to the reference, Γ = Hᵀ f with f = k (x_d − x) cut to ±max_force_n per axis.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpringParams {
    k: f64,
    max_force_n: f64,
    #[serde(default)]
    tunable: GainBounds,
}

const SPRING_GAINS: &[Gain] = &[Gain::new("k", "N/m", 0.0, 1000.0).up_to(1e5)];

impl Tunable for SpringParams {
    fn gains(&self) -> &'static [Gain] {
        SPRING_GAINS
    }
    fn bounds(&self) -> GainBounds {
        self.tunable
    }
    fn gain(&self, i: usize) -> f64 {
        if i == 0 { self.k } else { f64::NAN }
    }
    fn set_gain(&mut self, i: usize, v: f64) {
        if i == 0 {
            self.k = v;
        }
    }
}

impl LawParams for SpringParams {
    fn validate(&self) -> Result<(), ParamError> {
        positive("max_force_n", self.max_force_n)
    }
    fn build(&self, robot: Robot, _dt: f64) -> Option<Box<dyn Controller>> {
        Some(Box::new(Spring { robot, p: *self }))
    }
    fn clone_box(&self) -> Box<dyn LawParams> {
        Box::new(*self)
    }
}

struct Spring {
    robot: Robot,
    p: SpringParams,
}

impl Controller for Spring {
    fn law(&self) -> &'static str {
        "spring"
    }
    fn reset(&mut self) {}
    fn update(&mut self, input: &ControlInput<'_>) -> Result<Vector4<f64>, KinError> {
        let (_, h) = r4_control::measured_jacobians(&self.robot, input.state)?;
        let e = Vector3::from(input.reference.x_d) - Vector3::from(input.state.x);
        let m = self.p.max_force_n;
        Ok(h.transpose() * (e * self.p.k).map(|f| f.clamp(-m, m)))
    }
    fn tunable(&self) -> Option<&dyn Tunable> {
        Some(&self.p)
    }
    fn tunable_mut(&mut self) -> Option<&mut dyn Tunable> {
        Some(&mut self.p)
    }
}

/// A config folder (the shipped files and `files`) whose controllers name the test law alone.
fn spring_source(files: &[(&str, &str)]) -> ConfigSource {
    ConfigSource::open(Some(write_dir(files)))
        .unwrap()
        .with_laws(vec![Law::of::<SpringParams>("spring")])
}

/// A law is its parameters, its checks, its construction and one registry entry: loaded from
/// a file and refused with file, key and range, with nothing else edited.
#[test]
fn a_law_added_to_a_registry_alone_is_loaded_and_checked() {
    let (name, c) = spring_source(&[("controllers/s.toml", SPRING)])
        .controller("s")
        .unwrap();
    assert_eq!((name.as_str(), c.law()), ("s", "spring"));
    for (from, to, key, range) in [
        (
            "max_force_n = 5.0",
            "max_force_n = 0.0",
            "max_force_n",
            "must be > 0",
        ),
        (
            "k = 100.0",
            "k = -1.0",
            "k",
            "k's valid range [0, 100000] N/m",
        ),
        (
            "k = 100.0",
            "k = 2e5",
            "k",
            "k's valid range [0, 100000] N/m",
        ),
        (
            "k = 100.0",
            "k = 100.0\n[tunable]\nk = [0.0, 50.0]",
            "k",
            "within its live bounds tunable.k = [0, 50]",
        ),
        (
            "k = 100.0",
            "k = 1.0\n[tunable]\nkq = [0.0, 5.0]",
            "tunable.kq",
            "law `spring`",
        ),
    ] {
        let body = SPRING.replace(from, to);
        let msg = err_of(spring_source(&[("controllers/s.toml", &body)]).controller("s"));
        assert!(
            msg.contains("s.toml") && msg.contains(&format!("key `{key}`")) && msg.contains(range),
            "{to}: {msg}"
        );
    }
    // The shipped registry does not have it: the list is the registry's, nowhere else.
    let dir = write_dir(&[("controllers/s.toml", SPRING)]);
    let msg = err_of(ConfigSource::open(Some(dir)).unwrap().controller("s"));
    assert!(msg.contains("`spring` is not a law"), "{msg}");
}

/// The same law built from its file and run: Γ = Hᵀ k (x_d − x), and a live change of k
/// takes effect at once.
#[test]
fn a_law_added_to_a_registry_alone_is_built_and_run() {
    let (_, c) = spring_source(&[("controllers/s.toml", SPRING)])
        .controller("s")
        .unwrap();
    let (gains, values, _) = c.gains();
    assert_eq!((gains[0].key, values), ("k", vec![100.0]));
    assert_eq!(c.check_gain("k", 1000.0), Ok(0));
    assert!(
        c.check_gain("k", 1000.5).is_err(),
        "the default live bounds"
    );
    assert!(matches!(
        c.check_gain("kp", 1.0),
        Err(GainError::UnknownKey(_))
    ));

    let robot = ConfigSource::builtin().robot().unwrap();
    let mut law = c.build(robot.robot(), robot.dt()).unwrap();
    let x = Vector3::new(-0.1, 0.1, -0.55);
    let q = robot.robot().ik(&x).unwrap();
    let state = r4_bus::State {
        q: q.into(),
        x: x.into(),
        ..Default::default()
    };
    let reference = r4_bus::Reference {
        x_d: [-0.09, 0.1, -0.55],
        ..Default::default()
    };
    let (_, h) = r4_control::measured_jacobians(&robot.robot(), &state).unwrap();
    let expected = h.transpose() * Vector3::new(1.0, 0.0, 0.0);
    let input = ControlInput {
        state: &state,
        reference: &reference,
    };
    for k in [100.0, 100.0, 300.0, 300.0] {
        law.set_gain(0, k);
        let torque = law.update(&input).unwrap();
        let want = expected * (k / 100.0);
        assert!((torque - want).norm() < 1e-9, "k = {k}: {torque} ≠ {want}");
    }
    law.set_gain(0, 1e5);
    let capped = law.update(&input).unwrap();
    assert!(
        (capped - expected * 5.0).norm() < 1e-9,
        "max_force_n caps f: {capped}"
    );
}

#[test]
fn a_scenario_whose_plan_leaves_the_safety_workspace_is_refused_before_motion() {
    let robot = ConfigSource::builtin().robot().unwrap();
    // Reachable (the arms reach r = 0.3 m) but beyond [safety] workspace_radius_m = 0.22 m.
    let body = embedded::SCENARIOS[0]
        .1
        .replace("[0.1, 0.1], [-0.1, -0.1]]", "[0.17, 0.17], [-0.1, -0.1]]");
    let dir = write_dir(&[("scenarios/wide.toml", &body)]);
    let msg = err_of(
        ConfigSource::open(Some(dir))
            .unwrap()
            .scenario("wide", &robot),
    );
    assert!(
        msg.contains("wide.toml")
            && msg.contains("[safety] workspace")
            && msg.contains("workspace_radius_m = 0.22"),
        "{msg}"
    );
}
