//! Command-line values every binary shares: a duration in seconds. One parser for every
//! seconds-valued flag (`--timeout-s`, `--flush-s`, `--duration-s`, ...), so no flag of any
//! binary takes a negative, non-finite or absurd duration and panics later in `Duration` or
//! waits forever.

/// The longest duration a flag may give: one year (31 536 000 s). Far beyond any run, soak
/// or timeout, and small enough that `Instant::now() + d` can never overflow.
pub const MAX_SECONDS: f64 = 365.0 * 24.0 * 3600.0;

/// Why a flag's value is not a duration (clap shows it after the flag's name).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct NotADuration(String);

fn parse(text: &str) -> Result<f64, NotADuration> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| NotADuration(format!("`{text}` is not a number of seconds")))?;
    if !v.is_finite() {
        return Err(NotADuration(format!(
            "`{text}` is not a finite number of seconds"
        )));
    }
    if v > MAX_SECONDS {
        return Err(NotADuration(format!(
            "{text} s is longer than the longest duration a flag takes ({MAX_SECONDS} s, one year)"
        )));
    }
    Ok(v)
}

/// A duration in seconds, 0 allowed: finite, `0 ≤ s ≤ MAX_SECONDS`. A clap `value_parser`.
pub fn seconds(text: &str) -> Result<f64, NotADuration> {
    let v = parse(text)?;
    if v < 0.0 {
        return Err(NotADuration(format!(
            "{v} s is negative: a duration is 0 s or more"
        )));
    }
    Ok(v)
}

/// A duration in seconds that must be more than 0: finite, `0 < s ≤ MAX_SECONDS`. A clap
/// `value_parser`.
pub fn positive_seconds(text: &str) -> Result<f64, NotADuration> {
    let v = parse(text)?;
    if v <= 0.0 {
        return Err(NotADuration(format!(
            "{v} s is not more than 0: this duration must be positive"
        )));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_what_is_not_a_duration() {
        for bad in [
            "-1", "nan", "NaN", "inf", "-inf", "1e30", "abc", "", "31536001",
        ] {
            assert!(seconds(bad).is_err(), "{bad} accepted");
            assert!(positive_seconds(bad).is_err(), "{bad} accepted");
        }
        assert!(positive_seconds("0").is_err());
        assert!(positive_seconds("-0").is_err());
        assert!(
            seconds("-0.5")
                .unwrap_err()
                .to_string()
                .contains("negative")
        );
    }

    #[test]
    fn accepts_durations() {
        assert_eq!(seconds("0").unwrap(), 0.0);
        assert_eq!(seconds("2.5").unwrap(), 2.5);
        assert_eq!(seconds("600").unwrap(), 600.0);
        assert_eq!(positive_seconds("1e-3").unwrap(), 1e-3);
        assert_eq!(seconds("31536000").unwrap(), MAX_SECONDS);
        let d = std::time::Duration::from_secs_f64(MAX_SECONDS);
        assert!(std::time::Instant::now().checked_add(d).is_some());
    }
}
