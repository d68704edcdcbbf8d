//! How an r4 process says why it failed, at exit: one line, the error and its causes.

use std::error::Error;

/// An error and its causes as one sentence, "outer: cause: root cause" (anyhow's `{:#}`),
/// except that a cause whose text is already in the sentence is not repeated: the library
/// errors here quote their source ("Cannot open the log FILE: {source}.") and also give it as
/// their `source()`, so `{:#}` would print it twice.
pub fn sentence(e: &(dyn Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let t = c.to_string();
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cause = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::sentence;

    #[derive(Debug)]
    struct Quoting(std::io::Error);
    impl std::fmt::Display for Quoting {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "Cannot open the log a.mcap: {}.", self.0)
        }
    }
    impl std::error::Error for Quoting {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[derive(Debug)]
    struct Wrapping(Quoting);
    impl std::fmt::Display for Wrapping {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("r4 report")
        }
    }
    impl std::error::Error for Wrapping {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_chain_is_one_line_and_a_quoted_cause_is_not_repeated() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "not found");
        assert_eq!(
            sentence(&Quoting(io())),
            "Cannot open the log a.mcap: not found."
        );
        assert_eq!(
            sentence(&Wrapping(Quoting(io()))),
            "r4 report: Cannot open the log a.mcap: not found."
        );
    }
}
