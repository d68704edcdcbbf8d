//! Gains a law lets an operator change while it runs (live parameters).
//!
//! Each law declares its tunable gains as a static table of [`Gain`]s: the key as written in
//! `controllers/NAME.toml`, the unit, default bounds of a live change, and the gain's valid
//! range ([`Gain::check_value`], [`Gain::check_bounds`]): the one definition the file loader
//! applies to `[params]` and to `[tunable]`, and live tuning to every change. A controller
//! file may set the live bounds in a `[tunable]` table (`kp = [0.0, 20000.0]`, read into
//! [`GainBounds`]) anywhere within the valid range, never beyond it. The law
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
    /// give them. `min` is also the least valid value.
    pub min: f64,
    pub max: f64,
    /// The largest valid value (≥ `max`): `[min, limit]` is the gain's valid range.
    pub limit: f64,
}

impl Gain {
    /// A gain whose valid range is its default live bounds `[min, max]`.
    pub const fn new(key: &'static str, unit: &'static str, min: f64, max: f64) -> Gain {
        Gain {
            key,
            unit,
            min,
            max,
            limit: max,
        }
    }

    /// The same gain, valid up to `limit` (a file may give values and live bounds up to it).
    pub const fn up_to(self, limit: f64) -> Gain {
        Gain { limit, ..self }
    }

    /// Whether `v` is a valid value of this gain: finite, within `[min, limit]`.
    pub fn check_value(&self, v: f64) -> Result<(), GainRangeError> {
        if v.is_finite() && (self.min..=self.limit).contains(&v) {
            Ok(())
        } else {
            Err(GainRangeError::Value(*self))
        }
    }

    /// Whether `[lo, hi]` may be this gain's live bounds: finite, in order, and within the
    /// valid range (a `[tunable]` bound may only narrow it).
    pub fn check_bounds(&self, lo: f64, hi: f64) -> Result<(), GainRangeError> {
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(GainRangeError::Disorder);
        }
        if lo < self.min || hi > self.limit {
            return Err(GainRangeError::Wider {
                gain: *self,
                lo,
                hi,
            });
        }
        Ok(())
    }
}

/// Why a gain's value or live bounds are refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GainRangeError {
    #[error("must be within {}'s valid range [{}, {}] {}", .0.key, .0.min, .0.limit, .0.unit)]
    Value(Gain),
    #[error("[min, max] with min ≤ max, both finite")]
    Disorder,
    #[error(
        "[{lo:?}, {hi:?}] must lie within {}'s valid range [{}, {}] {} (live bounds may only narrow it)",
        .gain.key, .gain.min, .gain.limit, .gain.unit
    )]
    Wider { gain: Gain, lo: f64, hi: f64 },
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

    /// The bounds of `gain`: the file's, or the law's defaults; never beyond the gain's valid
    /// range (a file's bounds outside it are refused when loaded; here they are cut to it, so
    /// that no path can tune past it).
    pub fn of(&self, gain: &Gain) -> (f64, f64) {
        let (lo, hi) = self.get(gain.key).unwrap_or((gain.min, gain.max));
        let (lo, hi) = (lo.max(gain.min), hi.min(gain.limit));
        if lo <= hi {
            (lo, hi)
        } else {
            (gain.min, gain.max)
        }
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
        let kp = Gain::new("kp", "N/m", 0.0, 5.0).up_to(1000.0);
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

    /// Issue 27, defect 4: `[tunable]` bounds of `[-100000, 40000]` or `[0, 1e300]` were taken
    /// as they were; the valid range is the gain's, and live bounds may only narrow it.
    #[test]
    fn live_bounds_never_leave_the_valid_range() {
        let kp = Gain::new("kp", "N/m", 0.0, 40_000.0).up_to(4e6);
        assert!(kp.check_bounds(0.0, 20_000.0).is_ok());
        assert!(kp.check_bounds(0.0, 4e6).is_ok());
        let e = kp
            .check_bounds(-100_000.0, 40_000.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("valid range [0, 4000000]"), "{e}");
        assert!(kp.check_bounds(0.0, 1e300).is_err());
        assert!(kp.check_bounds(f64::NAN, 1.0).is_err());
        assert!(kp.check_value(-1.0).is_err() && kp.check_value(1e300).is_err());
        assert!(kp.check_value(f64::INFINITY).is_err() && kp.check_value(8000.0).is_ok());
        // bounds that reached the tuner anyway are cut to the valid range
        let mut b = GainBounds::default();
        b.insert("kp", -100_000.0, 1e300).unwrap();
        assert_eq!(b.of(&kp), (0.0, 4e6));
    }
}
