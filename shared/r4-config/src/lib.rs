//! r4's configuration: the robot (`robot.toml`), one file per controller instance
//! (`controllers/NAME.toml`, naming its law) and one per scenario (`scenarios/NAME.toml`).
//!
//! The files shipped in the repository's `config/` are embedded in every binary, so the tools
//! run from any directory with no flags; `--config-dir DIR` (a folder of the same layout) or a
//! path takes precedence. Parsing rejects unknown keys and wrong array lengths, and validation
//! rejects non-physical values and unreachable trajectories; every error names the file, the key
//! and the allowed range.

use std::path::{Path, PathBuf};

use r4_control::HoldParams;
use r4_control::laws::{Law, ParamError};
use r4_model::{Geometry, MassModel, Robot, Vector3};
use r4_plant::{Friction, PlantParams};
use r4_trajectory::{ApproachSpec, CycleSpec, Plan};
use serde::Deserialize;

mod ethercat;
mod read;
mod safety;
pub use ethercat::{
    Backend, EthercatSection, IfName, MAX_STATE_TIMEOUT_MS, MAX_WATCHDOG_MS, NameError,
};
pub use r4_control::laws::{self, DEFAULT_CONTROLLER, GainError, LawConfig as ControllerConfig};
pub use read::{MAX_CONFIG_BYTES, read_config_file};
pub use safety::{MAX_CONTROLLED_STOP_TICKS, SafetySettings};

/// The longest blend a swap may ask for (the bus's definition).
pub const MAX_BLEND_TICKS: u64 = r4_bus::Request::MAX_BLEND_TICKS;
/// The longest ramp a live gain change may ask for (the bus's definition).
pub const MAX_RAMP_TICKS: u64 = r4_bus::param::MAX_RAMP_TICKS;

/// The files of the repository's `config/` (robot.toml, every controllers/*.toml and
/// scenarios/*.toml), listed by build.rs: a new file is embedded as it is added.
mod embedded {
    include!(concat!(env!("OUT_DIR"), "/embedded.rs"));
}

/// The shipped configuration embedded in the binaries, as (path relative to a config folder,
/// text): `robot.toml`, `controllers/NAME.toml`, `scenarios/NAME.toml`. The Debian package and
/// `r4 install` install the same files of config/ as /etc/r4 (the list in tools/r4/Cargo.toml).
pub fn embedded_files() -> Vec<(String, &'static str)> {
    let mut files = vec![("robot.toml".to_string(), embedded::ROBOT)];
    for (kind, list) in [
        ("controllers", embedded::CONTROLLERS),
        ("scenarios", embedded::SCENARIOS),
    ] {
        files.extend(
            list.iter()
                .map(|(name, text)| (format!("{kind}/{name}.toml"), *text)),
        );
    }
    files
}

/// The most cycles a run may have (about 11 h of the paper's cycle): a bound on what a run
/// allocates for its per-move metrics, and on typing mistakes.
pub const MAX_CYCLES: u64 = 100_000;

/// The scenario run when none is named.
pub const DEFAULT_SCENARIO: &str = "paper-20g-200g";

/// A configuration error: which file, which key, what is wrong and what is allowed.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    pub file: String,
    pub key: Option<String>,
    pub message: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.key {
            Some(k) => write!(f, "{}: key `{}`: {}", self.file, k, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

impl std::error::Error for ConfigError {}

impl ConfigError {
    /// A law's refusal of a value, in the file it came from.
    fn of_param(file: &str, e: ParamError) -> ConfigError {
        ConfigError {
            file: file.into(),
            key: Some(e.key),
            message: e.message,
        }
    }
}

// ----- robot.toml -------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    pub torque_nm: f64,
    pub dt_s: f64,
    pub reach_margin: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    pub encoder_counts_per_rev: u64,
    pub gravity: bool,
    pub gravity_mps2: f64,
    pub elbow_mass_kg: f64,
    pub friction: Friction,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority of the control thread (1..=99); absent: normal scheduling.
    pub sched_fifo_priority: Option<u8>,
    /// CPU the control thread is pinned to; absent: no affinity.
    pub cpu: Option<usize>,
    pub lock_memory: bool,
    pub dma_latency_zero: bool,
    /// Spin this long before each deadline instead of sleeping, µs.
    pub spin_us: u64,
}

/// The shadow gate a swap goes through (`[driver.swap_gate]`): before the switch, the
/// candidate's standby commands are compared with the torque actually applied.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwapGate {
    /// Ticks compared before the switch (1000 = 100 ms at 10 kHz).
    pub window_ticks: u64,
    /// Largest |candidate − applied| on any joint over the window, N·m.
    pub max_torque_diff_nm: f64,
}

impl Default for SwapGate {
    fn default() -> Self {
        SwapGate {
            window_ticks: 1000,
            max_torque_diff_nm: 30.0,
        }
    }
}

/// The guard that watches a controller after it took over (`[driver.swap_guard]`) and switches
/// back to the previous one when a bound is crossed.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwapGuard {
    /// Ticks watched after the switch (2000 = 200 ms at 10 kHz; 0: no guard).
    pub window_ticks: u64,
    /// Largest tracking error |x_d − x| (x from the State's FK), m.
    pub max_tracking_error_m: f64,
    /// Largest torque rate |Γ(k) − Γ(k−1)|/Δt on any joint, N·m/s.
    pub max_torque_rate_nm_s: f64,
    /// Most missed deadlines of the new controller within the window.
    pub max_missed_ticks: u64,
}

impl Default for SwapGuard {
    fn default() -> Self {
        SwapGuard {
            window_ticks: 2000,
            max_tracking_error_m: 0.02,
            max_torque_rate_nm_s: 100_000.0,
            max_missed_ticks: 20,
        }
    }
}

/// Longest gate window: the driver keeps this many ticks of applied torque.
pub const MAX_GATE_WINDOW_TICKS: u64 = 10_000;

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverSettings {
    /// The robot the driver opens at start (absent: the simulator).
    #[serde(default)]
    pub backend: Backend,
    pub velocity_filter_hz: f64,
    pub min_healthy_ticks: u64,
    pub swap_lead_ticks: u64,
    pub default_blend_ticks: u64,
    pub missed_ticks_to_hold: u64,
    pub command_budget_us: u64,
    pub poll_us: u64,
    pub controller_poll_us: u64,
    pub lockstep_timeout_ms: u64,
    pub hold: HoldParams,
    pub realtime: RealtimeSettings,
    #[serde(default)]
    pub swap_gate: SwapGate,
    #[serde(default)]
    pub swap_guard: SwapGuard,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub geometry: Geometry,
    pub mass: MassModel,
    pub limits: Limits,
    pub plant: PlantSection,
    pub driver: DriverSettings,
    /// The safety supervisor's limits (docs/safety.md).
    pub safety: SafetySettings,
    /// The drives, for `[driver] backend = "ethercat"` (may be present with the simulator).
    #[serde(default)]
    pub ethercat: Option<EthercatSection>,
}

impl RobotConfig {
    pub fn robot(&self) -> Robot {
        Robot::new(self.geometry)
    }

    pub fn dt(&self) -> f64 {
        self.limits.dt_s
    }

    /// What every plan is checked against before it moves (`r4_trajectory::check`).
    pub fn plan_limits(&self) -> r4_trajectory::check::Limits {
        let s = &self.safety;
        r4_trajectory::check::Limits {
            reach_margin: self.limits.reach_margin,
            workspace_radius_m: s.workspace_radius_m,
            workspace_z_min_m: s.workspace_z_min_m,
            workspace_z_max_m: s.workspace_z_max_m,
            joint_min_rad: s.joint_min_rad,
            joint_max_rad: s.joint_max_rad,
            joint_speed_max_rad_s: s.joint_speed_max_rad_s,
            torque_nm: self.limits.torque_nm,
            mass: self.mass,
        }
    }
}

// ----- controllers/NAME.toml ---------------------------------------------------------------------

/// A controller file is TOML: the format the registry's laws are read in.
#[derive(Clone, Copy, Debug)]
pub enum Toml {}

impl laws::Format for Toml {
    type Error = toml::de::Error;
    fn parse<P: serde::de::DeserializeOwned>(text: &str) -> Result<P, toml::de::Error> {
        toml::from_str(text)
    }
}

// ----- scenarios/NAME.toml -----------------------------------------------------------------------

/// Something a scenario makes happen at a tick.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioEvent {
    /// Tick at which the event takes effect (a swap switches at this tick boundary).
    pub tick: u64,
    /// Activate this controller instance.
    pub swap_to: Option<String>,
    /// Blend over this many ticks (absent: the driver's default).
    pub blend_ticks: Option<u64>,
    /// Set the true payload (the controllers are not told), kg.
    pub payload_kg: Option<f64>,
    /// Change gain `key` of controller instance `controller` to `value` (its file's bounds
    /// apply), from this tick on, ramped over `ramp_ticks` ticks (absent: at once).
    pub controller: Option<String>,
    pub key: Option<String>,
    pub value: Option<f64>,
    pub ramp_ticks: Option<u64>,
}

/// A scenario's gain change, as a controller applies it.
#[derive(Clone, Debug, PartialEq)]
pub struct GainEvent {
    pub tick: u64,
    pub controller: String,
    pub key: String,
    pub value: f64,
    pub ramp_ticks: u64,
}

impl Scenario {
    /// The scenario's gain changes, in tick order.
    pub fn gain_events(&self) -> Vec<GainEvent> {
        let mut v: Vec<GainEvent> = self
            .events
            .iter()
            .filter_map(|e| {
                Some(GainEvent {
                    tick: e.tick,
                    controller: e.controller.clone()?,
                    key: e.key.clone()?,
                    value: e.value?,
                    ramp_ticks: e.ramp_ticks.unwrap_or(0),
                })
            })
            .collect();
        v.sort_by_key(|e| e.tick);
        v
    }

    /// Checks the gain changes aimed at controller `name` (configured as `cfg`): each key
    /// must be a gain of its law and each value within its bounds. The error names the event.
    pub fn check_gain_events(&self, name: &str, cfg: &ControllerConfig) -> Result<(), ConfigError> {
        for (i, e) in self.events.iter().enumerate() {
            let (Some(c), Some(key), Some(v)) = (&e.controller, &e.key, e.value) else {
                continue;
            };
            if c != name {
                continue;
            }
            cfg.check_gain(key, v).map_err(|e| ConfigError {
                file: format!("scenario {}", self.name),
                key: Some(format!("events[{i}].key")),
                message: format!("controller {name}: {e}"),
            })?;
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(skip)]
    pub name: String,
    pub description: String,
    /// Payload carried from the start, kg.
    pub payload_kg: f64,
    /// When present, the gripper picks this payload at each pick point and releases it at each
    /// place point; when absent the gripper events of the reference are not acted on.
    pub gripper_payload_kg: Option<f64>,
    pub initial_position: [f64; 3],
    pub cycle: CycleSpec,
    pub approach: ApproachSpec,
    /// Extra ticks run after the plan's end (holding the final point).
    #[serde(default)]
    pub settle_ticks: u64,
    #[serde(default)]
    pub events: Vec<ScenarioEvent>,
}

impl Scenario {
    /// The simulated plant of this scenario on this robot.
    pub fn plant_params(&self, robot: &RobotConfig) -> PlantParams {
        PlantParams {
            geometry: robot.geometry,
            mass: robot.mass,
            payload_kg: self.payload_kg,
            gripper_payload_kg: self.gripper_payload_kg.unwrap_or(0.0),
            friction: robot.plant.friction,
            torque_limit_nm: robot.limits.torque_nm,
            encoder_counts_per_rev: robot.plant.encoder_counts_per_rev,
            gravity: robot.plant.gravity,
            gravity_mps2: robot.plant.gravity_mps2,
            elbow_mass_kg: robot.plant.elbow_mass_kg,
            dt: robot.limits.dt_s,
            initial_position: self.initial_position,
        }
    }

    pub fn uses_gripper(&self) -> bool {
        self.gripper_payload_kg.is_some()
    }
}

// ----- loading -----------------------------------------------------------------------------------

/// Where configuration comes from: a folder laid out like the repository's `config/`, or the
/// embedded defaults.
///
/// A folder is the whole configuration: `robot.toml` must be in it, and every controller and
/// scenario is looked up in it alone. The embedded files are used only when no folder is given,
/// never to fill a gap, so a wrong `R4_CONFIG_DIR` on a control PC is an error and not a silent
/// run of the repository's defaults. `r4 install` and the Debian package write every file.
///
/// A controller file names its law among [`laws::registry`]'s ([`ConfigSource::with_laws`]
/// gives another list).
#[derive(Clone, Debug)]
pub struct ConfigSource {
    dir: Option<PathBuf>,
    laws: Vec<Law<Toml>>,
}

impl Default for ConfigSource {
    fn default() -> Self {
        ConfigSource::builtin()
    }
}

/// A loaded configuration text and where it came from (for messages).
struct Text {
    origin: String,
    body: String,
}

impl ConfigSource {
    /// The configuration embedded in the binaries.
    pub fn builtin() -> ConfigSource {
        ConfigSource {
            dir: None,
            laws: laws::registry(),
        }
    }

    /// The same files, their controllers' laws looked up in `laws` instead of the registry.
    pub fn with_laws(self, laws: Vec<Law<Toml>>) -> ConfigSource {
        ConfigSource { laws, ..self }
    }

    /// `Some(folder)`: that folder, which must exist, be a folder and hold `robot.toml`;
    /// `None`: the embedded configuration.
    pub fn open(dir: Option<PathBuf>) -> Result<ConfigSource, ConfigError> {
        let Some(dir) = dir else {
            return Ok(ConfigSource::builtin());
        };
        let shown = dir.display().to_string();
        let refuse = |message: String| {
            Err(ConfigError {
                file: shown.clone(),
                key: None,
                message,
            })
        };
        match std::fs::metadata(&dir) {
            Err(e) => return refuse(format!("the config folder cannot be opened: {e}")),
            Ok(m) if !m.is_dir() => {
                return refuse(
                    "is not a folder: a config folder holds robot.toml, controllers/ and \
                     scenarios/"
                        .into(),
                );
            }
            Ok(_) => {}
        }
        if dir.join("robot.toml").symlink_metadata().is_err() {
            return refuse(
                "holds no robot.toml: a config folder is the whole configuration (robot.toml, \
                 controllers/, scenarios/); the built-in files fill no gaps"
                    .into(),
            );
        }
        Ok(ConfigSource {
            dir: Some(dir),
            laws: laws::registry(),
        })
    }

    /// The folder, if this is not the embedded configuration.
    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    /// Where `robot.toml` (`kind` = "robot") or `kind/NAME.toml` is read from, for the line
    /// each daemon logs at start.
    pub fn origin(&self, kind: &str, name_or_path: &str) -> String {
        let rel = if kind == "robot" {
            "robot.toml".to_string()
        } else if Self::looks_like_path(name_or_path) {
            return name_or_path.to_string();
        } else {
            format!("{kind}/{name_or_path}.toml")
        };
        match &self.dir {
            Some(d) => d.join(rel).display().to_string(),
            None => format!("built-in config/{rel}"),
        }
    }

    fn looks_like_path(name_or_path: &str) -> bool {
        name_or_path.contains('/') || name_or_path.ends_with(".toml")
    }

    fn read_file(path: &Path) -> Result<Text, ConfigError> {
        let origin = path.display().to_string();
        let body = read_config_file(path)?;
        Ok(Text { origin, body })
    }

    /// Finds `NAME` (or a path) in `kind/` of the folder, or among the embedded files when
    /// there is no folder.
    fn find(
        &self,
        kind: &str,
        name_or_path: &str,
        builtin: &[(&str, &str)],
    ) -> Result<(String, Text), ConfigError> {
        if Self::looks_like_path(name_or_path) {
            let p = Path::new(name_or_path);
            let name = p
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or(name_or_path)
                .to_string();
            return Ok((name, Self::read_file(p)?));
        }
        match &self.dir {
            Some(dir) => {
                let p = dir.join(kind).join(format!("{name_or_path}.toml"));
                // Anything there (a symlink to a device too) is read, or refused by name.
                if p.symlink_metadata().is_ok() {
                    return Ok((name_or_path.to_string(), Self::read_file(&p)?));
                }
            }
            None => {
                if let Some((_, body)) = builtin.iter().find(|(n, _)| *n == name_or_path) {
                    return Ok((
                        name_or_path.to_string(),
                        Text {
                            origin: format!("built-in config/{kind}/{name_or_path}.toml"),
                            body: body.to_string(),
                        },
                    ));
                }
            }
        }
        let known = self.names(kind, builtin);
        let known = if known.is_empty() {
            "none".to_string()
        } else {
            known.join(", ")
        };
        let (file, place) = match &self.dir {
            Some(d) => (
                d.join(kind)
                    .join(format!("{name_or_path}.toml"))
                    .display()
                    .to_string(),
                format!(" in {}", d.join(kind).display()),
            ),
            None => (format!("{kind}/{name_or_path}.toml"), String::new()),
        };
        Err(ConfigError {
            file,
            key: None,
            message: format!("no {kind} named `{name_or_path}`{place} (known: {known})"),
        })
    }

    fn names(&self, kind: &str, builtin: &[(&str, &str)]) -> Vec<String> {
        let Some(dir) = &self.dir else {
            return builtin.iter().map(|(n, _)| n.to_string()).collect();
        };
        let mut v = Vec::new();
        if let Ok(rd) = std::fs::read_dir(dir.join(kind)) {
            for e in rd.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "toml")
                    && let Some(s) = p.file_stem().and_then(|s| s.to_str())
                {
                    v.push(s.to_string());
                }
            }
        }
        v.sort();
        v.dedup();
        v
    }

    pub fn scenario_names(&self) -> Vec<String> {
        self.names("scenarios", embedded::SCENARIOS)
    }

    pub fn controller_names(&self) -> Vec<String> {
        self.names("controllers", embedded::CONTROLLERS)
    }

    pub fn robot(&self) -> Result<RobotConfig, ConfigError> {
        let text = match &self.dir {
            Some(d) => Self::read_file(&d.join("robot.toml"))?,
            None => Text {
                origin: "built-in config/robot.toml".into(),
                body: embedded::ROBOT.into(),
            },
        };
        let r: RobotConfig = parse(&text)?;
        validate_robot(&r, &text.origin)?;
        safety::validate(&r.safety, &text.origin)?;
        Ok(r)
    }

    /// Loads a controller instance by name (or path). Returns the instance name and its config.
    pub fn controller(
        &self,
        name_or_path: &str,
    ) -> Result<(String, ControllerConfig), ConfigError> {
        let (name, text) = self.find("controllers", name_or_path, embedded::CONTROLLERS)?;
        let c = parse_controller(&text, &self.laws)?;
        c.validate()
            .map_err(|e| ConfigError::of_param(&text.origin, e))?;
        Ok((name, c))
    }

    /// Loads a scenario by name (or path) and checks it against the robot: every point of its
    /// plan must be reachable before any motion.
    pub fn scenario(
        &self,
        name_or_path: &str,
        robot: &RobotConfig,
    ) -> Result<Scenario, ConfigError> {
        let (name, text) = self.find("scenarios", name_or_path, embedded::SCENARIOS)?;
        let mut s: Scenario = parse(&text)?;
        s.name = name;
        validate_scenario(&s, robot, &text.origin)?;
        Ok(s)
    }
}

/// A controller file: `law` first, then the law's parameters as their own struct. The `law`
/// line is read alone, blanked (offsets and line numbers stay), and the rest parsed as the
/// law's parameters, whose errors name the key and show the line as robot.toml's do.
fn parse_controller(text: &Text, laws: &[Law<Toml>]) -> Result<ControllerConfig, ConfigError> {
    #[derive(Deserialize)]
    struct Law {
        law: Option<toml::Spanned<String>>,
    }
    let law: Law = parse(text)?;
    let allowed: Vec<&str> = laws.iter().map(|l| l.name).collect();
    let allowed = allowed.join(", ");
    let Some(law) = law.law else {
        return Err(ConfigError {
            file: text.origin.clone(),
            key: Some("law".into()),
            message: format!("missing: every controller file names its law ({allowed})"),
        });
    };
    let span = law.span();
    let line_start = text.body[..span.start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text.body[span.end..]
        .find('\n')
        .map_or(text.body.len(), |i| span.end + i);
    let mut rest = text.body.clone();
    rest.replace_range(line_start..line_end, &" ".repeat(line_end - line_start));
    let params = Text {
        origin: text.origin.clone(),
        body: rest,
    };
    let Some(l) = laws.iter().find(|l| l.name == law.get_ref()) else {
        return Err(ConfigError {
            file: text.origin.clone(),
            key: Some("law".into()),
            message: format!("`{}` is not a law: one of {allowed}", law.get_ref()),
        });
    };
    l.parse(&params.body).map_err(|e| toml_error(&params, e))
}

fn parse<T: for<'de> Deserialize<'de>>(text: &Text) -> Result<T, ConfigError> {
    toml::from_str(&text.body).map_err(|e| toml_error(text, e))
}

/// toml's message names the key and shows the line; kept, prefixed with the file.
fn toml_error(text: &Text, e: toml::de::Error) -> ConfigError {
    ConfigError {
        file: text.origin.clone(),
        key: None,
        message: e.to_string().trim_end().to_string(),
    }
}

/// Checks one value: `ok` must hold, else the error names the file, the key and the allowed
/// range (the laws' definition, [`laws::check`]).
fn check(file: &str, key: &str, value: f64, ok: bool, allowed: &str) -> Result<(), ConfigError> {
    laws::check(key, value, ok, allowed).map_err(|e| ConfigError::of_param(file, e))
}

fn positive(file: &str, key: &str, v: f64) -> Result<(), ConfigError> {
    laws::positive(key, v).map_err(|e| ConfigError::of_param(file, e))
}

fn non_negative(file: &str, key: &str, v: f64) -> Result<(), ConfigError> {
    laws::non_negative(key, v).map_err(|e| ConfigError::of_param(file, e))
}

/// robot.toml, one table after the other (each function below checks some), every error
/// naming the key and its range.
fn validate_robot(r: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    validate_model(r, f)?;
    validate_plant(r, f)?;
    validate_driver(r, f)?;
    validate_swap_checks(&r.driver, f)?;
    validate_hold_and_backend(r, f)
}

/// `[geometry]`, `[mass]`, `[limits]`.
fn validate_model(r: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    positive(f, "geometry.r_b", r.geometry.r_b)?;
    non_negative(f, "geometry.r_tp", r.geometry.r_tp)?;
    positive(f, "geometry.l", r.geometry.l)?;
    positive(f, "geometry.forearm", r.geometry.forearm)?;
    positive(f, "mass.m_tot", r.mass.m_tot)?;
    positive(f, "mass.i_tot", r.mass.i_tot)?;
    positive(f, "limits.torque_nm", r.limits.torque_nm)?;
    let dt = r.limits.dt_s;
    check(
        f,
        "limits.dt_s",
        dt,
        dt > 0.0 && dt <= 0.01,
        "must be in (0, 0.01] s",
    )?;
    let m = r.limits.reach_margin;
    check(
        f,
        "limits.reach_margin",
        m,
        (0.0..0.5).contains(&m),
        "must be in [0, 0.5)",
    )?;
    Ok(())
}

/// `[plant]`: the simulator's unmodelled effects.
fn validate_plant(r: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    non_negative(f, "plant.gravity_mps2", r.plant.gravity_mps2)?;
    non_negative(f, "plant.elbow_mass_kg", r.plant.elbow_mass_kg)?;
    let fr = &r.plant.friction;
    for i in 0..4 {
        non_negative(
            f,
            &format!("plant.friction.coulomb_nm[{i}]"),
            fr.coulomb_nm[i],
        )?;
        non_negative(
            f,
            &format!("plant.friction.viscous_nm_s_rad[{i}]"),
            fr.viscous_nm_s_rad[i],
        )?;
    }
    positive(
        f,
        "plant.friction.coulomb_smoothing_rad_s",
        fr.coulomb_smoothing_rad_s,
    )?;
    Ok(())
}

/// `[driver]`'s timings and counts, against the control period.
fn validate_driver(r: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    let dt = r.limits.dt_s;
    let d = &r.driver;
    non_negative(f, "driver.velocity_filter_hz", d.velocity_filter_hz)?;
    check(
        f,
        "driver.min_healthy_ticks",
        d.min_healthy_ticks as f64,
        d.min_healthy_ticks >= 1,
        "must be ≥ 1",
    )?;
    check(
        f,
        "driver.missed_ticks_to_hold",
        d.missed_ticks_to_hold as f64,
        d.missed_ticks_to_hold >= 1,
        "must be ≥ 1",
    )?;
    let budget = d.command_budget_us as f64 * 1e-6;
    check(
        f,
        "driver.command_budget_us",
        budget * 1e6,
        budget > 0.0 && budget < dt,
        "must be > 0 and below the control period",
    )?;
    check(
        f,
        "driver.default_blend_ticks",
        d.default_blend_ticks as f64,
        d.default_blend_ticks <= MAX_BLEND_TICKS,
        &format!("must be in 0..={MAX_BLEND_TICKS}"),
    )?;
    check(
        f,
        "driver.swap_lead_ticks",
        d.swap_lead_ticks as f64,
        d.swap_lead_ticks <= MAX_BLEND_TICKS,
        &format!("must be in 0..={MAX_BLEND_TICKS}"),
    )?;
    check(
        f,
        "driver.min_healthy_ticks",
        d.min_healthy_ticks as f64,
        d.min_healthy_ticks <= MAX_BLEND_TICKS,
        &format!("must be in 1..={MAX_BLEND_TICKS}"),
    )?;
    positive(
        f,
        "driver.lockstep_timeout_ms",
        d.lockstep_timeout_ms as f64,
    )?;
    Ok(())
}

/// `[driver.swap_gate]` and `[driver.swap_guard]`.
fn validate_swap_checks(d: &DriverSettings, f: &str) -> Result<(), ConfigError> {
    let g = &d.swap_gate;
    check(
        f,
        "driver.swap_gate.window_ticks",
        g.window_ticks as f64,
        (1..=MAX_GATE_WINDOW_TICKS).contains(&g.window_ticks),
        &format!("must be in 1..={MAX_GATE_WINDOW_TICKS}"),
    )?;
    positive(
        f,
        "driver.swap_gate.max_torque_diff_nm",
        g.max_torque_diff_nm,
    )?;
    let w = &d.swap_guard;
    check(
        f,
        "driver.swap_guard.window_ticks",
        w.window_ticks as f64,
        w.window_ticks <= 100_000,
        "must be in 0..=100000",
    )?;
    positive(
        f,
        "driver.swap_guard.max_tracking_error_m",
        w.max_tracking_error_m,
    )?;
    positive(
        f,
        "driver.swap_guard.max_torque_rate_nm_s",
        w.max_torque_rate_nm_s,
    )?;
    Ok(())
}

/// `[driver.hold]`, `[driver.realtime]` and the backend's table.
fn validate_hold_and_backend(r: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    let (d, dt) = (&r.driver, r.limits.dt_s);
    positive(f, "driver.hold.kp", d.hold.kp)?;
    non_negative(f, "driver.hold.kd", d.hold.kd)?;
    let hl = d.hold.torque_limit_nm;
    check(
        f,
        "driver.hold.torque_limit_nm",
        hl,
        hl > 0.0 && hl <= r.limits.torque_nm,
        "must be in (0, limits.torque_nm]",
    )?;
    if let Some(p) = d.realtime.sched_fifo_priority {
        check(
            f,
            "driver.realtime.sched_fifo_priority",
            p as f64,
            (1..=99).contains(&p),
            "must be in 1..=99",
        )?;
    }
    match (&r.ethercat, d.backend) {
        (Some(e), _) => ethercat::validate(e, r.limits.torque_nm, f)?,
        (None, Backend::Ethercat) => {
            return Err(ConfigError {
                file: f.into(),
                key: Some("ethercat".into()),
                message: "missing: `[driver] backend = \"ethercat\"` needs an [ethercat] table \
                          (interface and one [[ethercat.joint]] per joint)"
                    .into(),
            });
        }
        (None, Backend::Sim) => {}
    }
    let spin = d.realtime.spin_us as f64 * 1e-6;
    check(
        f,
        "driver.realtime.spin_us",
        spin * 1e6,
        spin < dt,
        "must be below the control period",
    )?;
    Ok(())
}

fn validate_gain_event(f: &str, key: &str, e: &ScenarioEvent) -> Result<(), ConfigError> {
    let missing = |what: &str| ConfigError {
        file: f.into(),
        key: Some(format!("{key}.{what}")),
        message: "missing: a gain change names `controller`, `key` and `value`".into(),
    };
    let c = e
        .controller
        .as_deref()
        .ok_or_else(|| missing("controller"))?;
    let k = e.key.as_deref().ok_or_else(|| missing("key"))?;
    let v = e.value.ok_or_else(|| missing("value"))?;
    if r4_bus::Name::new(c).is_none() || r4_bus::Name::new(k).is_none() {
        return Err(ConfigError {
            file: f.into(),
            key: Some(key.into()),
            message: "`controller` and `key` are 1 to 32 bytes".into(),
        });
    }
    check(f, &format!("{key}.value"), v, true, "must be finite")?;
    let r = e.ramp_ticks.unwrap_or(0);
    check(
        f,
        &format!("{key}.ramp_ticks"),
        r as f64,
        r <= MAX_RAMP_TICKS,
        &format!("must be in 0..={MAX_RAMP_TICKS}"),
    )
}

/// A scenario: its values, each event, and a plan every point of which the robot reaches.
fn validate_scenario(s: &Scenario, robot: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    validate_scenario_values(s, f)?;
    for (i, e) in s.events.iter().enumerate() {
        validate_event(f, &format!("events[{i}]"), e)?;
    }
    validate_reach(s, robot, f)
}

/// The payloads, `[cycle]` and `[approach]`.
fn validate_scenario_values(s: &Scenario, f: &str) -> Result<(), ConfigError> {
    non_negative(f, "payload_kg", s.payload_kg)?;
    check(
        f,
        "payload_kg",
        s.payload_kg,
        s.payload_kg <= 10.0,
        "must be ≤ 10 kg",
    )?;
    if let Some(g) = s.gripper_payload_kg {
        check(
            f,
            "gripper_payload_kg",
            g,
            (0.0..=10.0).contains(&g),
            "must be in [0, 10] kg",
        )?;
    }
    positive(f, "cycle.move_time_s", s.cycle.move_time_s)?;
    non_negative(f, "cycle.arch_height_m", s.cycle.arch_height_m)?;
    check(
        f,
        "cycle.cycles",
        s.cycle.cycles as f64,
        (1..=MAX_CYCLES).contains(&s.cycle.cycles),
        &format!("must be in 1..={MAX_CYCLES}"),
    )?;
    positive(f, "approach.max_accel_mps2", s.approach.max_accel_mps2)?;
    non_negative(f, "approach.min_time_s", s.approach.min_time_s)?;
    non_negative(f, "approach.skip_below_m", s.approach.skip_below_m)?;
    Ok(())
}

/// One event (`events[i]`, named `key`): exactly one thing, within its bounds.
fn validate_event(f: &str, key: &str, e: &ScenarioEvent) -> Result<(), ConfigError> {
    let gain = e.controller.is_some() || e.key.is_some() || e.value.is_some();
    let n = e.swap_to.is_some() as u8 + e.payload_kg.is_some() as u8 + gain as u8;
    if n != 1 {
        return Err(ConfigError {
            file: f.into(),
            key: Some(key.into()),
            message: "an event does exactly one thing: `swap_to`, `payload_kg`, or a gain \
                      change (`controller`, `key`, `value`)"
                .into(),
        });
    }
    if gain {
        validate_gain_event(f, key, e)?;
    } else if e.ramp_ticks.is_some() {
        return Err(ConfigError {
            file: f.into(),
            key: Some(format!("{key}.ramp_ticks")),
            message: "only a gain change (`controller`, `key`, `value`) is ramped".into(),
        });
    }
    if let Some(b) = e.blend_ticks {
        check(
            f,
            &format!("{key}.blend_ticks"),
            b as f64,
            b <= MAX_BLEND_TICKS,
            &format!("must be in 0..={MAX_BLEND_TICKS}"),
        )?;
    }
    if let Some(p) = e.payload_kg {
        check(
            f,
            &format!("{key}.payload_kg"),
            p,
            (0.0..=10.0).contains(&p),
            "must be in [0, 10] kg",
        )?;
    }
    Ok(())
}

/// The start and the plan from it, on this robot: reachable at every tick before any motion.
fn validate_reach(s: &Scenario, robot: &RobotConfig, f: &str) -> Result<(), ConfigError> {
    let r = robot.robot();
    let x0 = Vector3::from(s.initial_position);
    r.check_reachable(&x0, robot.limits.reach_margin)
        .map_err(|e| ConfigError {
            file: f.into(),
            key: Some("initial_position".into()),
            message: format!(
                "{e}; the workspace is about a cylinder r ≤ 0.3 m, z in [−0.60, −0.50] m"
            ),
        })?;
    Plan::new(
        r,
        robot.limits.dt_s,
        s.cycle,
        s.approach,
        x0,
        0,
        0,
        robot.limits.reach_margin,
    )
    .map_err(|e| {
        let key = match &e {
            r4_trajectory::PlanError::Unreachable { what, .. } if what.starts_with("corner") => {
                let i: usize = what
                    .split(' ')
                    .nth(1)
                    .and_then(|n| n.parse().ok())
                    .unwrap_or(1);
                format!("cycle.corners_xy[{}]", i - 1)
            }
            r4_trajectory::PlanError::Unreachable { .. } => "cycle".to_string(),
            r4_trajectory::PlanError::BadTiming(_) => "cycle.move_time_s".to_string(),
            r4_trajectory::PlanError::BadJob(_) => "cycle".to_string(),
        };
        ConfigError {
            file: f.into(),
            key: Some(key),
            message: e.to_string(),
        }
    })
    .and_then(|plan| safety::check_plan(&plan, robot, s.payload_kg, f))
}

#[cfg(test)]
mod tests;
