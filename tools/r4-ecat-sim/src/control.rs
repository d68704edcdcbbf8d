//! The fault-injection commands, as the control socket takes them (one per datagram) and as the
//! command line gives them at start.
//!
//! ```text
//! drop N              the next N frames are lost (no answer)
//! fault SLAVE CODE    the drive faults: 0x603F = CODE (decimal or 0x hex), torque off
//! link-down SLAVE     the link into SLAVE fails: it and the slaves after it see no frames
//! link-up SLAVE       that link works again
//! never-op SLAVE      SLAVE refuses SAFE-OP → OP (AL status code 0x0019)
//! allow-op SLAVE      it no longer does
//! estop               the emergency stop is pressed: its circuit opens, the drive's input
//!                     (robot.toml's [ethercat] estop_input) clears
//! estop-release       it is released: the circuit closes, the input is set again
//! status              counters, the e-stop, and each slave's AL and drive state
//! ```
//!
//! SLAVE is the position on the bus, 0 = first after the master. The answer goes to the
//! sender's address: a client binds its own socket to a path to get it.

use anyhow::{Context, anyhow, bail};

use crate::segment::Segment;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    Drop(u64),
    Fault { slave: usize, code: u16 },
    LinkDown(usize),
    LinkUp(usize),
    NeverOp(usize),
    AllowOp(usize),
    Estop,
    EstopRelease,
    Status,
}

/// The usage line of the control commands (for error replies).
pub const USAGE: &str = "commands: drop N | fault SLAVE CODE | link-down SLAVE | link-up SLAVE \
                         | never-op SLAVE | allow-op SLAVE | estop | estop-release | status";

fn number(what: &str, s: Option<&str>) -> anyhow::Result<u64> {
    let s = s.with_context(|| format!("missing {what}; {USAGE}"))?;
    let parsed = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => u64::from_str_radix(hex, 16),
        None => s.parse(),
    };
    parsed.map_err(|_| anyhow!("{what} `{s}` is not a number"))
}

/// Parses one command line.
pub fn parse(line: &str) -> anyhow::Result<Request> {
    let mut w = line.split_whitespace();
    let verb = w
        .next()
        .with_context(|| format!("empty command; {USAGE}"))?;
    let slave = |w: &mut std::str::SplitWhitespace| number("SLAVE", w.next()).map(|n| n as usize);
    let r = match verb {
        "drop" => Request::Drop(number("N", w.next())?),
        "fault" => {
            let slave = slave(&mut w)?;
            let code = number("CODE", w.next())?;
            let code = u16::try_from(code).map_err(|_| anyhow!("CODE {code} is over 0xFFFF"))?;
            Request::Fault { slave, code }
        }
        "link-down" => Request::LinkDown(slave(&mut w)?),
        "link-up" => Request::LinkUp(slave(&mut w)?),
        "never-op" => Request::NeverOp(slave(&mut w)?),
        "allow-op" => Request::AllowOp(slave(&mut w)?),
        "estop" => Request::Estop,
        "estop-release" => Request::EstopRelease,
        "status" => Request::Status,
        other => bail!("unknown command `{other}`; {USAGE}"),
    };
    match w.next() {
        Some(extra) => Err(anyhow!("unexpected `{extra}` after `{verb}`; {USAGE}")),
        None => Ok(r),
    }
}

/// A request as its command line (`fault 1 0x2310`): error codes in hex, as CiA 402 and the
/// drives' manuals write them.
impl std::fmt::Display for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Request::Drop(n) => write!(f, "drop {n}"),
            Request::Fault { slave, code } => write!(f, "fault {slave} {code:#06x}"),
            Request::LinkDown(s) => write!(f, "link-down {s}"),
            Request::LinkUp(s) => write!(f, "link-up {s}"),
            Request::NeverOp(s) => write!(f, "never-op {s}"),
            Request::AllowOp(s) => write!(f, "allow-op {s}"),
            Request::Estop => write!(f, "estop"),
            Request::EstopRelease => write!(f, "estop-release"),
            Request::Status => write!(f, "status"),
        }
    }
}

impl Request {
    /// The slave the request names, if it names one.
    pub fn slave(&self) -> Option<usize> {
        match *self {
            Request::Fault { slave, .. }
            | Request::LinkDown(slave)
            | Request::LinkUp(slave)
            | Request::NeverOp(slave)
            | Request::AllowOp(slave) => Some(slave),
            Request::Drop(_) | Request::Estop | Request::EstopRelease | Request::Status => None,
        }
    }

    /// Presses or releases the emergency stop (needs an `estop_input` in robot.toml).
    pub fn is_estop(&self) -> bool {
        matches!(self, Request::Estop | Request::EstopRelease)
    }
}

/// A scheduled fault, `--at STEP:COMMAND` (`3000:link-down:2`, `3000:fault:1:0x2310`), checked
/// against a segment of `slaves` slaves at start, as `--fault` is: a slave the segment does not
/// have is refused now, not logged when the step comes.
pub fn parse_at(spec: &str, slaves: usize) -> anyhow::Result<(u64, Request)> {
    let (step, cmd) = spec
        .split_once(':')
        .with_context(|| format!("--at {spec}: expected STEP:COMMAND"))?;
    let step: u64 = step
        .parse()
        .map_err(|_| anyhow!("--at {spec}: STEP `{step}` is not a number"))?;
    let r = parse(&cmd.replace(':', " ")).with_context(|| format!("--at {spec}"))?;
    if r == Request::Status {
        bail!("--at {spec}: `status` is a question, not a fault to schedule");
    }
    if let Some(s) = r.slave().filter(|&s| s >= slaves) {
        bail!("--at {spec}: no slave {s}: the segment has slaves 0..{slaves}",);
    }
    Ok((step, r))
}

/// Carries a request out; the reply is "ok" (with the status for `status`) or the error.
pub fn apply(seg: &mut Segment, r: Request) -> anyhow::Result<String> {
    match r {
        Request::Drop(n) => seg.drop_frames(n),
        Request::Fault { slave, code } => seg.fault(slave, code)?,
        Request::LinkDown(s) => seg.set_link(s, false)?,
        Request::LinkUp(s) => seg.set_link(s, true)?,
        Request::NeverOp(s) => seg.never_op(s, true)?,
        Request::AllowOp(s) => seg.never_op(s, false)?,
        Request::Estop => seg.press_estop(true)?,
        Request::EstopRelease => seg.press_estop(false)?,
        Request::Status => return Ok(format!("ok {}", seg.status())),
    }
    Ok("ok".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_with_decimal_and_hex_numbers() {
        assert_eq!(parse("drop 3").unwrap(), Request::Drop(3));
        assert_eq!(
            parse("fault 2 0x2310").unwrap(),
            Request::Fault {
                slave: 2,
                code: 0x2310
            }
        );
        assert_eq!(parse("  link-down 1 ").unwrap(), Request::LinkDown(1));
        assert_eq!(parse("link-up 1").unwrap(), Request::LinkUp(1));
        assert_eq!(parse("never-op 0").unwrap(), Request::NeverOp(0));
        assert_eq!(parse("status").unwrap(), Request::Status);
        assert_eq!(parse("estop").unwrap(), Request::Estop);
        assert_eq!(parse(" estop-release\n").unwrap(), Request::EstopRelease);
        for r in [Request::Estop, Request::EstopRelease] {
            assert_eq!(parse(&r.to_string()).unwrap(), r);
            assert!(r.is_estop() && r.slave().is_none());
        }
        assert!(!Request::Drop(1).is_estop());
        assert!(
            parse("estop 1")
                .unwrap_err()
                .to_string()
                .contains("unexpected `1` after `estop`")
        );
    }

    #[test]
    fn scheduled_faults_are_checked_against_the_segment_at_start() {
        assert_eq!(
            parse_at("10:link-down:3", 4).unwrap(),
            (10, Request::LinkDown(3))
        );
        assert_eq!(
            parse_at("3000:fault:1:0x2310", 4).unwrap(),
            (
                3000,
                Request::Fault {
                    slave: 1,
                    code: 0x2310
                }
            )
        );
        assert_eq!(parse_at("5:drop:2", 4).unwrap(), (5, Request::Drop(2)));
        assert_eq!(parse_at("2000:estop", 4).unwrap(), (2000, Request::Estop));
        assert_eq!(
            parse_at("2500:estop-release", 4).unwrap(),
            (2500, Request::EstopRelease)
        );
        let shown = parse_at("1:fault:1:8976", 4).unwrap().1.to_string();
        assert_eq!(shown, "fault 1 0x2310", "codes in hex");
        assert_eq!(parse(&shown).unwrap().to_string(), shown);
        for (spec, why) in [
            ("10:link-down:9", "no slave 9: the segment has slaves 0..4"),
            ("10:fault:4:0x10", "no slave 4"),
            ("10:never-op:99", "no slave 99"),
            ("x:link-down:1", "STEP `x` is not a number"),
            ("10", "expected STEP:COMMAND"),
            ("10:status", "not a fault"),
            ("10:reboot:1", "unknown command"),
            ("10:estop:0", "unexpected `0` after `estop`"),
            ("e:estop", "STEP `e` is not a number"),
        ] {
            let e = format!("{:#}", parse_at(spec, 4).unwrap_err());
            assert!(e.contains(why) && e.contains(spec), "{spec}: {e}");
        }
    }

    #[test]
    fn bad_commands_say_what_is_wrong() {
        assert!(parse("").unwrap_err().to_string().contains("empty"));
        assert!(
            parse("reboot")
                .unwrap_err()
                .to_string()
                .contains("unknown command `reboot`")
        );
        assert!(parse("drop").unwrap_err().to_string().contains("missing N"));
        assert!(
            parse("drop x")
                .unwrap_err()
                .to_string()
                .contains("`x` is not a number")
        );
        assert!(
            parse("fault 1 0x10000")
                .unwrap_err()
                .to_string()
                .contains("over 0xFFFF")
        );
        assert!(
            parse("link-up 1 2")
                .unwrap_err()
                .to_string()
                .contains("unexpected `2`")
        );
    }
}
