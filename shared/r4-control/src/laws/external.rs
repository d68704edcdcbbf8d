//! `law = "external"`: a controller written by its user, a program of its own (Rust with
//! `r4-client`, Python with the `r4_client` package); `r4-controller --name NAME` executes it
//! with the contract of `r4_client::env`. It is not a law of this process: nothing is built.

use r4_model::Robot;
use serde::Deserialize;

use super::{LawParams, ParamError, check};
use crate::{Controller, Gain, GainBounds, Tunable};

pub const NAME: &str = "external";

/// The program to run and the parameters handed to it.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalParams {
    /// The program and its arguments (`["python3", "-m", "r4_client.examples.pd"]`); a
    /// bare program name is looked up in PATH.
    pub command: Vec<String>,
    /// Anything the program wants (gains, file names), handed over as JSON in
    /// `R4_PARAMS_JSON`.
    #[serde(default)]
    pub params: serde_json::Map<String, serde_json::Value>,
    /// Bounds of live changes of the gains the program declares (`key = [min, max]`),
    /// handed over as `R4_TUNABLE_JSON`; the program refuses a key it does not have.
    #[serde(default)]
    pub tunable: GainBounds,
}

/// The program declares its gains itself, at its start: none here.
impl Tunable for ExternalParams {
    fn gains(&self) -> &'static [Gain] {
        &[]
    }
    fn bounds(&self) -> GainBounds {
        GainBounds::default()
    }
    fn gain(&self, _i: usize) -> f64 {
        f64::NAN
    }
    fn set_gain(&mut self, _i: usize, _value: f64) {}
}

impl LawParams for ExternalParams {
    /// A program named, and the `[tunable]` bounds: which keys exist is the program's to say
    /// (at its start); here, bounds in order and a `[params]` value of the key within them.
    fn validate(&self) -> Result<(), ParamError> {
        let bad = |message: String| ParamError::new("command", message);
        match self.command.first() {
            None => {
                return Err(bad(
                    "must name a program: command = [\"PROGRAM\", \"ARG\", ...]".into(),
                ));
            }
            Some(p) if p.trim().is_empty() => {
                return Err(bad("the program (its first entry) is empty".into()));
            }
            _ => {}
        }
        if let Some(i) = self.command.iter().position(|a| a.contains('\0')) {
            return Err(bad(format!("entry {i} contains a NUL byte")));
        }
        for (k, lo, hi) in self.tunable.iter() {
            let key = format!("tunable.{k}");
            let ok = lo.is_finite() && hi.is_finite() && lo <= hi;
            check(&key, lo, ok, "[min, max] with min ≤ max, both finite")?;
            if let Some(v) = self.params.get(k).and_then(|v| v.as_f64()) {
                check(
                    &format!("params.{k}"),
                    v,
                    (lo..=hi).contains(&v),
                    &format!("must be within its live bounds tunable.{k} = [{lo}, {hi}]"),
                )?;
            }
        }
        Ok(())
    }

    fn build(&self, _robot: Robot, _dt: f64) -> Option<Box<dyn Controller>> {
        None
    }

    fn clone_box(&self) -> Box<dyn LawParams> {
        Box::new(self.clone())
    }
}
