//! A program's own live gains, served as a built-in law's are.
//!
//! [`crate::Client::serve_gains`] takes the program's table of [`Gain`]s and the values it uses
//! when the controller file's `[params]` does not give them; the file's `[tunable]` table
//! (`R4_TUNABLE_JSON`) narrows the bounds within each gain's valid range (the table's
//! `[min, limit]`: [`Gain::check_bounds`], as for a built-in law), and is refused beyond it. From then on `r4 param` and `r4 foxglove`
//! change them as they change a built-in law's gains: at a tick boundary, ramped if asked,
//! refused out of bounds, each change journaled and published on `{ns}/events` (so the MCAP
//! has it). [`crate::Client::gains`] gives the values to use at each tick.

use r4_control::{Gain, GainBounds, MAX_GAINS, Tunable};

use crate::{ClientError, Options};

/// The values of a program's gains, with their table and bounds.
#[derive(Clone, Copy, Debug)]
pub struct UserGains {
    table: &'static [Gain],
    values: [f64; MAX_GAINS],
    bounds: GainBounds,
}

impl Tunable for UserGains {
    fn gains(&self) -> &'static [Gain] {
        self.table
    }
    fn bounds(&self) -> GainBounds {
        self.bounds
    }
    fn gain(&self, i: usize) -> f64 {
        self.values[i]
    }
    fn set_gain(&mut self, i: usize, value: f64) {
        self.values[i] = value;
    }
}

impl UserGains {
    /// The gains of `table`: each from the instance's `[params]` if it has the key, else from
    /// `defaults` (in table order); bounds from `[tunable]`, else the table's. Refuses, naming
    /// the key, a table or file that does not fit: a repeated or too long key, bounds out of
    /// order, a `[tunable]` key the table lacks, a value outside its bounds.
    pub fn new(
        table: &'static [Gain],
        defaults: &[f64],
        opts: &Options,
    ) -> Result<UserGains, ClientError> {
        let bad = |key: &str, problem: String| ClientError::Param {
            key: key.into(),
            problem,
        };
        if table.len() > MAX_GAINS {
            return Err(ClientError::GainTable("at most 12 gains"));
        }
        if defaults.len() != table.len() {
            return Err(ClientError::GainTable(
                "give one default value per gain of the table",
            ));
        }
        for (i, g) in table.iter().enumerate() {
            if r4_bus::Name::new(g.key).is_none() {
                return Err(bad(g.key, "is not a gain key: 1 to 32 bytes".into()));
            }
            if table[..i].iter().any(|o| o.key == g.key) {
                return Err(bad(g.key, "is declared twice in the gain table".into()));
            }
            if !(g.min.is_finite() && g.max.is_finite() && g.min <= g.max) {
                return Err(bad(
                    g.key,
                    "has bounds out of order in the gain table".into(),
                ));
            }
        }
        for (k, lo, hi) in opts.tunable.iter() {
            let Some(i) = r4_control::index_of(table, k) else {
                let keys: Vec<&str> = table.iter().map(|g| g.key).collect();
                return Err(bad(
                    &format!("tunable.{k}"),
                    format!("is not a gain of this program: one of {}", keys.join(", ")),
                ));
            };
            table[i]
                .check_bounds(lo, hi)
                .map_err(|why| bad(&format!("tunable.{k}"), why.to_string()))?;
        }
        // a typo in the file (`kpp = 1.0`) would otherwise leave the gain at its default
        for k in opts.params.keys() {
            if r4_control::index_of(table, k).is_none() {
                let keys: Vec<&str> = table.iter().map(|g| g.key).collect();
                return Err(bad(
                    &format!("params.{k}"),
                    format!(
                        "in controllers/{}.toml is not a parameter of this program: its keys \
                         are {}",
                        opts.name,
                        keys.join(", ")
                    ),
                ));
            }
        }
        let mut values = [0.0; MAX_GAINS];
        for (i, g) in table.iter().enumerate() {
            let v = match opts.params.get(g.key) {
                Some(_) => opts.param_f64(g.key)?,
                None => defaults[i],
            };
            let (lo, hi) = opts.tunable.of(g);
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(bad(
                    g.key,
                    format!("is {v}, outside its live bounds [{lo}, {hi}] {}", g.unit),
                ));
            }
            values[i] = v;
        }
        Ok(UserGains {
            table,
            values,
            bounds: opts.tunable,
        })
    }

    /// The values now, in table order.
    pub fn values(&self) -> &[f64] {
        &self.values[..self.table.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    static TABLE: [Gain; 2] = [
        Gain::new("kp", "N/m", 0.0, 100.0),
        Gain::new("kd", "N·s/m", 0.0, 10.0),
    ];

    fn opts() -> Options {
        let robot = r4_config::ConfigSource::builtin().robot().unwrap();
        Options::new("lab", "mine", &robot)
    }

    #[test]
    fn values_come_from_params_or_defaults_and_bounds_from_tunable() {
        let mut o = opts();
        o.params.insert("kp".into(), 50.0.into());
        o.tunable.insert("kd", 0.0, 1.0).unwrap();
        let g = UserGains::new(&TABLE, &[1.0, 0.5], &o).unwrap();
        assert_eq!(g.values(), [50.0, 0.5]);
        assert_eq!(g.bounds().of(&TABLE[1]), (0.0, 1.0));
        assert_eq!(g.bounds().of(&TABLE[0]), (0.0, 100.0));
    }

    #[test]
    fn a_table_or_file_that_does_not_fit_is_refused_naming_the_key() {
        let err = |o: &Options, d: &[f64]| UserGains::new(&TABLE, d, o).unwrap_err().to_string();
        let mut o = opts();
        assert!(err(&o, &[1.0]).contains("one default value per gain"));
        assert!(err(&o, &[1.0, 20.0]).contains("`kd` is 20, outside its live bounds [0, 10]"));
        o.params.insert("kp".into(), "high".into());
        assert!(err(&o, &[1.0, 1.0]).contains("`kp` must be a finite number"));
        let mut o = opts();
        o.tunable.insert("kq", 0.0, 1.0).unwrap();
        let e = err(&o, &[1.0, 1.0]);
        assert!(
            e.contains("tunable.kq") && e.contains("one of kp, kd"),
            "{e}"
        );
        // issue 27, defect 4: a [tunable] bound may only narrow the program's own range
        let mut o = opts();
        o.tunable.insert("kp", -100_000.0, 40.0).unwrap();
        let e = err(&o, &[1.0, 1.0]);
        assert!(
            e.contains("tunable.kp") && e.contains("valid range [0, 100]"),
            "{e}"
        );
        let mut o = opts();
        o.tunable.insert("kp", 0.0, 1e300).unwrap();
        assert!(err(&o, &[1.0, 1.0]).contains("valid range [0, 100]"));
        static TWICE: [Gain; 2] = [
            Gain::new("kp", "N/m", 0.0, 1.0),
            Gain::new("kp", "N/m", 0.0, 1.0),
        ];
        let mut o = opts();
        o.params.insert("kpp".into(), 1.0.into());
        let e = err(&o, &[1.0, 1.0]);
        assert!(
            e.contains("params.kpp")
                && e.contains("controllers/mine.toml")
                && e.contains("keys are kp, kd"),
            "{e}"
        );
        let e = UserGains::new(&TWICE, &[0.0, 0.0], &opts()).unwrap_err();
        assert!(e.to_string().contains("declared twice"), "{e}");
    }
}
