//! Gains a law lets an operator change while it runs (live parameters).
//!
//! Each law declares its tunable gains as a static table of [`Gain`]s: the key as written in
//! `controllers/NAME.toml`, the unit, and default bounds. A controller file may narrow or widen
//! the bounds in a `[tunable]` table (`kp = [0.0, 20000.0]`), read into [`GainBounds`]. The law
//! reads and writes its gains by index ([`crate::Controller::gain`],
//! [`crate::Controller::set_gain`]); when and how a change is applied (at a tick boundary,
//! ramped) is the host's business, not the law's.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// One tunable gain of a law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gain {
    /// Key as in the controller file (`kp`, `m_tot.gamma`).
    pub key: &'static str,
    pub unit: &'static str,
    /// Default bounds of a live change, when the controller file's `[tunable]` table does not
    /// give them.
    pub min: f64,
    pub max: f64,
}

impl Gain {
    pub const fn new(key: &'static str, unit: &'static str, min: f64, max: f64) -> Gain {
        Gain {
            key,
            unit,
            min,
            max,
        }
    }
}

/// A law's parameters seen as live-tunable gains, by index into [`Tunable::gains`].
pub trait Tunable {
    fn gains(&self) -> &'static [Gain];
    /// The controller file's `[tunable]` bounds.
    fn bounds(&self) -> GainBounds;
    fn gain(&self, i: usize) -> f64;
    fn set_gain(&mut self, i: usize, value: f64);
}

/// A law with no live-tunable gains.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoGains;

impl Tunable for NoGains {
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

/// Longest gain key, bytes (a key travels in a fixed-size bus sample).
pub const MAX_KEY_LEN: usize = 32;
/// Most gains a law may declare.
pub const MAX_GAINS: usize = 12;

/// Bounds from a controller file's `[tunable]` table: `key = [min, max]`. Fixed size and
/// `Copy`, like the law parameters that carry it; which keys are allowed is checked against
/// the law's [`Gain`] table when the file is loaded.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GainBounds {
    entries: [([u8; MAX_KEY_LEN], f64, f64); MAX_GAINS],
    len: usize,
}

impl GainBounds {
    /// The configured bounds of `key`, if the file gave them.
    pub fn get(&self, key: &str) -> Option<(f64, f64)> {
        self.iter()
            .find(|(k, _, _)| *k == key)
            .map(|(_, a, b)| (a, b))
    }

    /// Every configured entry, in file order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, f64, f64)> {
        self.entries[..self.len].iter().map(|(k, a, b)| {
            let n = k.iter().position(|&c| c == 0).unwrap_or(MAX_KEY_LEN);
            (std::str::from_utf8(&k[..n]).unwrap_or(""), *a, *b)
        })
    }

    /// Adds `key = [min, max]`; refuses a key too long, a repeated key, or a full table.
    pub fn insert(&mut self, key: &str, min: f64, max: f64) -> Result<(), GainBoundsError> {
        if key.is_empty() || key.len() > MAX_KEY_LEN {
            return Err(GainBoundsError::BadKey(key.to_string()));
        }
        if self.get(key).is_some() {
            return Err(GainBoundsError::Twice(key.to_string()));
        }
        if self.len == MAX_GAINS {
            return Err(GainBoundsError::Full);
        }
        let mut k = [0u8; MAX_KEY_LEN];
        k[..key.len()].copy_from_slice(key.as_bytes());
        self.entries[self.len] = (k, min, max);
        self.len += 1;
        Ok(())
    }

    /// The bounds of `gain`: the file's, or the law's defaults.
    pub fn of(&self, gain: &Gain) -> (f64, f64) {
        self.get(gain.key).unwrap_or((gain.min, gain.max))
    }
}

/// Why a `[tunable]` entry is refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GainBoundsError {
    #[error("`{0}` is not a gain key (1 to {MAX_KEY_LEN} bytes)")]
    BadKey(String),
    #[error("`{0}` is given twice")]
    Twice(String),
    #[error("at most {MAX_GAINS} gains")]
    Full,
}

impl<'de> Deserialize<'de> for GainBounds {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let table = std::collections::BTreeMap::<String, [f64; 2]>::deserialize(d)?;
        let mut b = GainBounds::default();
        for (k, [min, max]) in table {
            b.insert(&k, min, max).map_err(serde::de::Error::custom)?;
        }
        Ok(b)
    }
}

impl Serialize for GainBounds {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.iter().map(|(k, a, b)| (k, [a, b])))
    }
}

/// Where in `gains` a key is.
pub fn index_of(gains: &[Gain], key: &str) -> Option<usize> {
    gains.iter().position(|g| g.key == key)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_from_a_table_override_the_defaults_and_refuse_repeats() {
        let b: GainBounds = serde_json::from_str(r#"{"kp": [0.0, 100.0]}"#).unwrap();
        let kp = Gain {
            key: "kp",
            unit: "N/m",
            min: 0.0,
            max: 5.0,
        };
        let kd = Gain { key: "kd", ..kp };
        assert_eq!(b.of(&kp), (0.0, 100.0));
        assert_eq!(b.of(&kd), (0.0, 5.0));
        let mut b = b;
        assert_eq!(
            b.insert("kp", 1.0, 2.0).unwrap_err().to_string(),
            "`kp` is given twice"
        );
        assert!(b.insert(&"k".repeat(33), 1.0, 2.0).is_err());
        assert_eq!(index_of(&[kp, kd], "kd"), Some(1));
    }
}
