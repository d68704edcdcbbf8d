//! The shipped laws' controller files: each law's parameters, checks and gains (the loader's
//! own behaviour, the file named in every error, is r4-config's tests').

use super::*;

/// TOML, as r4-config reads it.
enum Toml {}

impl Format for Toml {
    type Error = toml::de::Error;
    fn parse<P: DeserializeOwned>(text: &str) -> Result<P, toml::de::Error> {
        toml::from_str(text)
    }
}

const FEEDFORWARD: &str = include_str!("../../../../config/controllers/feedforward.toml");
const ADAPTIVE: &str = include_str!("../../../../config/controllers/adaptive.toml");
const ADAPTIVE_FRICTION: &str =
    include_str!("../../../../config/controllers/adaptive-friction.toml");
const PYTHON_PD: &str = include_str!("../../../../config/controllers/python-pd.toml");

/// Why a file of these tests is refused.
#[derive(Debug, thiserror::Error)]
enum Refused {
    #[error("`{0}` is not a law")]
    NotALaw(String),
    #[error("{0}")]
    Parse(#[from] toml::de::Error),
    #[error("{0}")]
    Check(#[from] ParamError),
}

/// A controller file through the registry: its `law` line names the entry, the rest are the
/// law's parameters, then checked.
fn load(text: &str) -> Result<LawConfig, Refused> {
    let line = text
        .lines()
        .find(|l| l.starts_with("law ="))
        .expect("a law line");
    let name = line.split('"').nth(1).expect("law = \"NAME\"");
    let law = registry::<Toml>()
        .into_iter()
        .find(|l| l.name == name)
        .ok_or_else(|| Refused::NotALaw(name.to_string()))?;
    let c = law.parse(&text.replacen(line, "", 1))?;
    c.validate()?;
    Ok(c)
}

fn refusal(text: &str) -> String {
    load(text).expect_err("must be refused").to_string()
}

/// `text` with one replacement made (which must match).
fn with(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from}");
    text.replacen(from, to, 1)
}

#[test]
fn every_shipped_file_loads_as_its_law_and_the_registry_names_each_once() {
    for (text, law) in [
        (FEEDFORWARD, crate::feedforward::NAME),
        (ADAPTIVE, crate::adaptive::NAME),
        (ADAPTIVE_FRICTION, crate::adaptive::NAME_FRICTION),
        (PYTHON_PD, external::NAME),
    ] {
        let c = load(text).unwrap_or_else(|e| panic!("{law}: {e}"));
        assert_eq!(c.law(), law);
        if let Some(built) = c.build(Robot::paper(), 1e-4) {
            assert_eq!(built.law(), law, "the built law says the file's name");
        }
    }
    let mut names = names();
    let n = names.len();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), n, "{names:?}");
}

#[test]
fn empty_projection_bounds_are_refused() {
    let msg = refusal(&with(ADAPTIVE, "min = 0.525", "min = 1.5"));
    assert!(
        msg.contains("m_tot.min") && msg.contains("below `max`"),
        "{msg}"
    );
    let msg = refusal(&with(ADAPTIVE, "initial = 0.625", "initial = 2.0"));
    assert!(
        msg.contains("m_tot.initial") && msg.contains("[min − delta, max + delta]"),
        "{msg}"
    );
    let msg = refusal(&with(ADAPTIVE, "delta = 0.001", "delta = 0.006"));
    assert!(
        msg.contains("i_tot.min") && msg.contains("an inertia"),
        "{msg}"
    );
    let msg = refusal(&with(
        ADAPTIVE_FRICTION,
        "smoothing_rad_s = 0.01",
        "smoothing_rad_s = 0.0",
    ));
    assert!(
        msg.contains("friction.smoothing_rad_s") && msg.contains("> 0"),
        "{msg}"
    );
}

/// The two adaptive laws share their parameters; the `[friction]` table tells them apart.
#[test]
fn the_friction_table_belongs_to_the_friction_law_alone() {
    let msg =
        refusal(&ADAPTIVE_FRICTION.replace("law = \"adaptive-friction\"", "law = \"adaptive\""));
    assert!(
        msg.contains("key `friction`") && msg.contains("adaptive-friction"),
        "{msg}"
    );
    let msg = refusal(&ADAPTIVE.replace("law = \"adaptive\"", "law = \"adaptive-friction\""));
    assert!(msg.contains("needs a [friction] table"), "{msg}");
    let c = load(ADAPTIVE_FRICTION).unwrap();
    assert!(c.params::<crate::AdaptiveFrictionParams>().is_some());
    assert!(c.params::<crate::AdaptiveParams>().is_none());
}

#[test]
fn an_external_controller_names_its_program_and_hands_over_its_params() {
    let c = load(PYTHON_PD).unwrap();
    let x = c.params::<ExternalParams>().expect("external params");
    assert_eq!(x.command, ["python3", "-m", "r4_client.examples.pd"]);
    assert_eq!(x.params["kp"].as_f64(), Some(8000.0));
    assert!(c.build(Robot::paper(), 1e-4).is_none());

    let e = refusal("law = \"external\"\ncommand = []\n");
    assert!(e.contains("command") && e.contains("program"), "{e}");
    let e = refusal("law = \"external\"\ncommand = [\" \"]\n");
    assert!(e.contains("command") && e.contains("empty"), "{e}");
    let e = refusal("law = \"external\"\ncommand = [\"a\", \"b\\u0000\"]\n");
    assert!(e.contains("entry 1") && e.contains("NUL"), "{e}");
    let e = refusal("law = \"external\"\n");
    assert!(e.contains("command"), "{e}");
    let e = refusal("law = \"external\"\ncommand = [\"x\"]\ngains = 3\n");
    assert!(e.contains("gains") && e.contains("line 3"), "{e}");

    // [tunable]: handed to the program, which declares the keys; here bounds in order and the
    // file's own value inside them.
    let ok =
        "law = \"external\"\ncommand = [\"x\"]\n[params]\nkp = 5\n[tunable]\nkp = [0.0, 10.0]\n";
    let c = load(ok).unwrap();
    let x = c.params::<ExternalParams>().unwrap();
    assert_eq!(x.tunable.get("kp"), Some((0.0, 10.0)));
    assert_eq!(
        c.gains().0.len(),
        0,
        "the program declares its gains itself"
    );
    let e = refusal("law = \"external\"\ncommand = [\"x\"]\n[tunable]\nkp = [10.0, 0.0]\n");
    assert!(e.contains("tunable.kp") && e.contains("min ≤ max"), "{e}");
    let e = refusal(&ok.replace("kp = 5", "kp = 50"));
    assert!(e.contains("params.kp") && e.contains("[0, 10]"), "{e}");
}

/// Every shipped law's live gains: each key is a key of its controller file (so `r4 param`
/// and the file speak of the same thing), gain(i) reads the file's value, set_gain(i) writes
/// gain(i), and the file's values sit inside the default bounds.
#[test]
fn live_gains_are_the_file_keys_and_read_and_write_the_law() {
    for text in [FEEDFORWARD, ADAPTIVE, ADAPTIVE_FRICTION] {
        let cfg = load(text).unwrap();
        let name = cfg.law();
        let table: toml::Table = toml::from_str(text).unwrap();
        let (gains, values, _) = cfg.gains();
        assert!(!gains.is_empty(), "{name}");
        let mut law = cfg.build(Robot::paper(), 1e-4).unwrap();
        for (i, g) in gains.iter().enumerate() {
            let mut at: &toml::Value = &toml::Value::Table(table.clone());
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
    for (from, to) in [("kp = 8000.0", "kp = 5e6"), ("kd = 40.0", "kd = -1.0")] {
        let msg = refusal(&with(FEEDFORWARD, from, to));
        assert!(msg.contains("valid range"), "{to}: {msg}");
    }
}

#[test]
fn a_tunable_table_narrows_the_bounds_and_is_checked_against_the_law() {
    let cfg = load(&format!(
        "{FEEDFORWARD}\n[tunable]\nkp = [7000.0, 9000.0]\n"
    ))
    .unwrap();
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
        let msg = refusal(&format!("{FEEDFORWARD}\n[tunable]\n{table}\n"));
        assert!(msg.contains(says), "{table}: {msg}");
    }
}
