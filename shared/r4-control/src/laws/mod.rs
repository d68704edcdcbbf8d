//! The registry of control laws: what `law = "..."` in a controller file may name.
//!
//! Each law owns its controller file: its parameters (a serde struct), its live-tunable gains
//! ([`Tunable`]), its checks ([`LawParams::validate`], whose errors name the key and the
//! allowed range) and how it is built ([`LawParams::build`]). [`registry`] is the one list of
//! them: a new law is its file, one line there and its `controllers/NAME.toml`. The file format
//! is the caller's ([`Format`]; r4-config reads TOML), so this crate stays pure.

use std::any::Any;
use std::fmt::Debug;

use r4_model::Robot;
use serde::de::DeserializeOwned;

use crate::{Controller, Gain, GainBounds, Tunable, index_of};

pub mod external;

pub use external::ExternalParams;

/// The shipped controller instance run when none is named (`controllers/NAME.toml`).
pub const DEFAULT_CONTROLLER: &str = "adaptive";

/// Every law this build knows, in the order messages list them.
pub fn registry<F: Format>() -> Vec<Law<F>> {
    vec![
        Law::of::<crate::FeedforwardParams>(crate::feedforward::NAME),
        Law::of::<crate::AdaptiveParams>(crate::adaptive::NAME),
        Law::of::<crate::AdaptiveFrictionParams>(crate::adaptive::NAME_FRICTION),
        Law::of::<ExternalParams>(external::NAME),
    ]
}

/// The names of the laws of [`registry`], in its order.
pub fn names() -> Vec<&'static str> {
    registry::<NoFormat>().iter().map(|l| l.name).collect()
}

/// How a controller file's text becomes a law's parameters: the loader's file format.
pub trait Format {
    type Error;
    fn parse<P: DeserializeOwned>(text: &str) -> Result<P, Self::Error>;
}

/// A format that reads nothing: the registry seen for its names alone.
enum NoFormat {}

impl Format for NoFormat {
    type Error = ();
    fn parse<P: DeserializeOwned>(_text: &str) -> Result<P, ()> {
        Err(())
    }
}

/// Reads a law's parameters from a controller file's text, in format `F`.
type ParseFn<F> = fn(&str) -> Result<Box<dyn LawParams>, <F as Format>::Error>;

/// One entry of a registry: the law's name in `law = "..."` and the reader of its parameters.
pub struct Law<F: Format> {
    pub name: &'static str,
    parse: ParseFn<F>,
}

impl<F: Format> Clone for Law<F> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<F: Format> Copy for Law<F> {}

impl<F: Format> Debug for Law<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Law").field("name", &self.name).finish()
    }
}

impl<F: Format> Law<F> {
    /// The law `name` whose parameters are `P`.
    pub fn of<P: LawParams + DeserializeOwned>(name: &'static str) -> Law<F> {
        Law {
            name,
            parse: |text| F::parse::<P>(text).map(|p| Box::new(p) as Box<dyn LawParams>),
        }
    }

    /// Reads the law's parameters from the text of a controller file (its `law` line taken
    /// out); [`LawConfig::validate`] checks them.
    pub fn parse(&self, text: &str) -> Result<LawConfig, F::Error> {
        Ok(LawConfig {
            law: self.name,
            params: (self.parse)(text)?,
        })
    }
}

/// A law's parameters as its controller file gives them.
pub trait LawParams: Tunable + Any + Debug + Send + Sync {
    /// The law's own checks of its file; every gain's value and `[tunable]` bounds are
    /// checked besides, for every law ([`LawConfig::validate`]).
    fn validate(&self) -> Result<(), ParamError> {
        Ok(())
    }

    /// The law for a robot and control period; `None` for a law that is a program of its own,
    /// not a law of this process.
    fn build(&self, robot: Robot, dt: f64) -> Option<Box<dyn Controller>>;

    fn clone_box(&self) -> Box<dyn LawParams>;
}

/// A controller file: its law and the law's parameters.
#[derive(Debug)]
pub struct LawConfig {
    law: &'static str,
    params: Box<dyn LawParams>,
}

impl Clone for LawConfig {
    fn clone(&self) -> Self {
        LawConfig {
            law: self.law,
            params: self.params.clone_box(),
        }
    }
}

impl LawConfig {
    /// The law's name, as written in the file.
    pub fn law(&self) -> &'static str {
        self.law
    }

    /// The parameters, if they are a `P`.
    pub fn params<P: LawParams>(&self) -> Option<&P> {
        (self.params.as_ref() as &dyn Any).downcast_ref()
    }

    pub fn params_mut<P: LawParams>(&mut self) -> Option<&mut P> {
        (self.params.as_mut() as &mut dyn Any).downcast_mut()
    }

    /// Builds the law for a robot and control period; `None` for a law that is a program of
    /// its own.
    pub fn build(&self, robot: Robot, dt: f64) -> Option<Box<dyn Controller>> {
        self.params.build(robot, dt)
    }

    /// The law's live-tunable gains, their values in this file, and the file's bounds.
    pub fn gains(&self) -> (&'static [Gain], Vec<f64>, GainBounds) {
        let p = self.params.as_ref();
        let g = p.gains();
        (g, (0..g.len()).map(|i| p.gain(i)).collect(), p.bounds())
    }

    /// Checks a live change of gain `key` to `value` against this file's law and bounds:
    /// `Ok(index)` or the reason it is refused.
    pub fn check_gain(&self, key: &str, value: f64) -> Result<usize, GainError> {
        let gains = self.params.gains();
        let Some(i) = index_of(gains, key) else {
            return Err(GainError::UnknownKey(unknown_gain(self.law, key, gains)));
        };
        let (min, max) = self.params.bounds().of(&gains[i]);
        if !(value.is_finite() && (min..=max).contains(&value)) {
            return Err(GainError::OutOfBounds {
                key: key.to_string(),
                value,
                min,
                max,
                unit: gains[i].unit,
            });
        }
        Ok(i)
    }

    /// The law's own checks, then every gain's value and `[tunable]` bounds against the gain's
    /// valid range, the one definition live tuning applies too ([`Gain::check_value`],
    /// [`Gain::check_bounds`]).
    pub fn validate(&self) -> Result<(), ParamError> {
        self.params.validate()?;
        let (gains, values, bounds) = self.gains();
        for (g, &v) in gains.iter().zip(&values) {
            if let Err(why) = g.check_value(v) {
                check(g.key, v, false, &why.to_string())?;
            }
        }
        for (k, lo, hi) in bounds.iter() {
            let key = format!("tunable.{k}");
            let Some(i) = index_of(gains, k) else {
                return Err(ParamError::new(key, unknown_gain(self.law, k, gains)));
            };
            if let Err(why) = gains[i].check_bounds(lo, hi) {
                return Err(ParamError::new(key, why.to_string()));
            }
            let v = values[i];
            check(
                k,
                v,
                (lo..=hi).contains(&v),
                &format!("must be within its live bounds tunable.{k} = [{lo}, {hi}]"),
            )?;
        }
        Ok(())
    }
}

/// Why a live change of a gain is refused by a controller's file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GainError {
    /// The law has no such gain (the sentence lists the ones it has).
    #[error("{0}")]
    UnknownKey(String),
    #[error("{value} is out of bounds for `{key}`: [{min}, {max}] {unit}")]
    OutOfBounds {
        key: String,
        value: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    },
}

fn unknown_gain(law: &str, key: &str, gains: &[Gain]) -> String {
    if gains.is_empty() {
        return format!("law `{law}` has no live-tunable gains (`{key}`)");
    }
    let keys: Vec<&str> = gains.iter().map(|g| g.key).collect();
    format!(
        "`{key}` is not a live-tunable gain of law `{law}`: one of {}",
        keys.join(", ")
    )
}

/// A refused value of a controller file: the key and what is wrong (the loader adds the file).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct ParamError {
    pub key: String,
    pub message: String,
}

impl ParamError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> ParamError {
        ParamError {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Checks one value: `ok` must hold (and the value be finite), else the error names the key
/// and the allowed range. The configuration's checks of every file are these.
pub fn check(key: &str, value: f64, ok: bool, allowed: &str) -> Result<(), ParamError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("{value} is out of range: {allowed}"),
        ))
    }
}

pub fn positive(key: &str, v: f64) -> Result<(), ParamError> {
    check(key, v, v > 0.0, "must be > 0")
}

pub fn non_negative(key: &str, v: f64) -> Result<(), ParamError> {
    check(key, v, v >= 0.0, "must be ≥ 0")
}

#[cfg(test)]
mod tests;
