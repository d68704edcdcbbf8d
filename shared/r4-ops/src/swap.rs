//! Swaps as an operator asks for them, checked once for every surface ([`SwapOrder`]), made
//! and judged: [`swap_and_wait`] asks the driver and watches its status until it has switched
//! at a tick boundary, or says why not.

use std::time::{Duration, Instant};

use r4_bus::{ControlResponse, DriverStatus, Name, Request, fallback};

use crate::Error;

/// How long the driver's control service may take to answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// Whoever answers the driver's control requests: its control service on this machine, or a
/// remote cell's bridge (`r4 --remote`).
pub trait Ask {
    fn ask(&mut self, req: Request) -> Result<ControlResponse, Error>;
}

impl Ask for r4_bus::ControlClient {
    fn ask(&mut self, req: Request) -> Result<ControlResponse, Error> {
        Ok(self.request(req, ANSWER_TIMEOUT)?)
    }
}

/// A swap as an operator asks for it, checked once for every surface that takes one: `r4 swap`'s
/// arguments ([`SwapOrder::new`]) and Foxglove's `/r4/swap` JSON ([`SwapOrder::from_json`],
/// which checks the JSON's shape and then calls `new`). The blend's bound is the bus's own
/// ([`Request::check_blend`], which the driver applies again to what arrives).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SwapOrder {
    pub name: Name,
    pub blend_ticks: Option<u64>,
    pub force: bool,
}

impl SwapOrder {
    /// The JSON fields `/r4/swap` takes.
    pub const FIELDS: [&str; 3] = ["name", "blend_ticks", "force"];

    pub fn new(name: &str, blend_ticks: Option<u64>, force: bool) -> Result<SwapOrder, Error> {
        let name = Name::new(name)
            .ok_or_else(|| refused(format!("`{name}` is not a valid controller name")))?;
        if let Some(t) = blend_ticks {
            Request::check_blend(t).map_err(|why| refused(format!("blend_ticks {t}: {why}")))?;
        }
        Ok(SwapOrder {
            name,
            blend_ticks,
            force,
        })
    }

    /// `{"name": "feedforward", "blend_ticks": 200, "force": false}`: `name` is required,
    /// `blend_ticks` a whole number of ticks, `force` true or false; any other field, or a
    /// value of another type, is refused with a sentence naming it.
    pub fn from_json(v: &serde_json::Value) -> Result<SwapOrder, Error> {
        let o = v.as_object().ok_or_else(|| {
            refused("the request is not a JSON object: {\"name\": \"feedforward\"}".into())
        })?;
        if let Some(k) = o.keys().find(|k| !Self::FIELDS.contains(&k.as_str())) {
            return Err(refused(format!(
                "unknown field `{k}` in the swap request (it takes {})",
                Self::FIELDS.join(", ")
            )));
        }
        let name = o.get("name").and_then(|n| n.as_str()).ok_or_else(|| {
            refused("the request names no controller: {\"name\": \"feedforward\"}".into())
        })?;
        let blend_ticks = match o.get("blend_ticks") {
            None | Some(serde_json::Value::Null) => None,
            Some(b) => Some(b.as_u64().ok_or_else(|| {
                refused(format!(
                    "blend_ticks must be a whole number of ticks from 0 to {}, not {b}",
                    Request::MAX_BLEND_TICKS
                ))
            })?),
        };
        let force = match o.get("force") {
            None | Some(serde_json::Value::Null) => false,
            Some(f) => f
                .as_bool()
                .ok_or_else(|| refused(format!("force must be true or false, not {f}")))?,
        };
        SwapOrder::new(name, blend_ticks, force)
    }
}

fn refused(why: String) -> Error {
    Error::Refused(why)
}

/// A swap the driver made: its status once switched, the tick it announced, and the time from
/// the request to the switch.
pub struct Swapped {
    pub to: Name,
    pub status: DriverStatus,
    pub announced_tick: u64,
    pub latency_ms: f64,
}

impl Swapped {
    /// The driver's record of this switch (its shadow gate's figures, a rollback since).
    pub fn record(&self) -> Option<r4_bus::SwapRecord> {
        swap_records(&self.status)
            .into_iter()
            .rev()
            .find(|r| r.to == self.to && r.tick >= self.announced_tick)
    }

    pub fn json(&self) -> serde_json::Value {
        let st = &self.status;
        let mut v = serde_json::json!({
            "switched": true, "to": self.to.as_str(), "from": st.last_swap_from.to_string(),
            "switch_tick": st.last_swap_tick, "announced_tick": self.announced_tick,
            "torque_step_nm": st.last_swap_step_nm,
            "active_now": st.active.to_string(), "fallback_now": fallback::label(st.fallback),
            "max_tracking_step_nm": st.max_tracking_step_nm, "request_to_switch_ms": self.latency_ms,
        });
        if let (Some(r), Some(o)) = (self.record(), v.as_object_mut()) {
            o.insert("swap".into(), swap_record_json(&r));
        }
        v
    }
}

/// The driver's newest swap decisions, oldest first.
pub fn swap_records(st: &DriverStatus) -> Vec<r4_bus::SwapRecord> {
    let n = (st.n_swaps as usize).min(r4_bus::SWAP_RECORDS);
    st.swaps[..n].to_vec()
}

/// One swap decision as `r4 run --json` and `r4 swap --json` give it.
pub fn swap_record_json(r: &r4_bus::SwapRecord) -> serde_json::Value {
    use r4_bus::{swap_outcome, swap_reason};
    let reason = match r.reason {
        swap_reason::NONE => serde_json::Value::Null,
        _ => r.reason_text().into(),
    };
    serde_json::json!({
        "tick": r.tick, "from": r.from.to_string(), "to": r.to.to_string(),
        "outcome": swap_outcome::label(r.outcome), "reason": reason,
        "figure": r.figure, "bound": r.bound,
        "shadow_max_diff_nm": (r.shadow_ticks > 0).then_some(r.shadow_max_diff_nm),
        "shadow_joint": (r.shadow_ticks > 0).then_some(r.shadow_joint),
        "shadow_ticks": r.shadow_ticks,
        "rollback_tick": (r.rollback_tick > 0).then_some(r.rollback_tick),
    })
}

/// Asks the driver to activate `name` and waits (up to `timeout`) until it has switched at a
/// tick boundary; a refusal, now or at the boundary, is an error that says why.
pub fn swap_and_wait(
    c: &mut impl Ask,
    order: SwapOrder,
    timeout: Duration,
) -> Result<Swapped, Error> {
    let t0 = Instant::now();
    let name = order.name;
    let r = c.ask(Request::Swap {
        name,
        blend_ticks: order.blend_ticks.unwrap_or(Request::DEFAULT_BLEND),
        force: order.force,
    })?;
    if r.ok == 0 {
        return Err(refused(format!("swap refused: {}", r.message())));
    }
    let at = r.switch_tick;
    // The driver switches at a tick boundary after the lead time; watch its status for it.
    let deadline = Instant::now() + timeout;
    loop {
        let s = c.ask(Request::Status)?.status;
        match judge_swap(&s, name, at) {
            SwapSeen::Switched => {
                return Ok(Swapped {
                    to: name,
                    status: s,
                    announced_tick: at,
                    latency_ms: t0.elapsed().as_secs_f64() * 1e3,
                });
            }
            SwapSeen::Refused => {
                return Err(refused(format!(
                    "the driver did not switch to {name} at tick {at} (active: {}, fallback: {}); it refused the candidate at the boundary",
                    s.active,
                    fallback::label(s.fallback)
                )));
            }
            SwapSeen::Pending => {}
        }
        if Instant::now() > deadline {
            return Err(refused(format!(
                "no switch to {name} within {} s",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// What a status says of a swap to `name` announced for tick `at`.
#[derive(Debug, PartialEq, Eq)]
enum SwapSeen {
    /// The boundary has not been reached yet.
    Pending,
    /// The driver switched to `name` at `at` or later: a driver that was late (a missed
    /// deadline under load) switches at its first tick past the boundary, and a controller
    /// that switched in may be held again by the time the status is read; both are switches.
    Switched,
    /// The boundary has passed without a switch to `name`: the driver refused the candidate.
    Refused,
}

fn judge_swap(s: &DriverStatus, name: Name, at: u64) -> SwapSeen {
    // The guard may have switched back already (a forced bad candidate within ticks): the
    // driver's record of the switch says so.
    let recorded = swap_records(s)
        .iter()
        .any(|r| r.to == name && r.tick >= at && r.outcome != r4_bus::swap_outcome::REFUSED);
    if (s.last_swap_to == name && s.last_swap_tick >= at) || recorded {
        SwapSeen::Switched
    } else if s.tick > at + 2 {
        SwapSeen::Refused
    } else {
        SwapSeen::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 27, defect 8: Foxglove's `/r4/swap` switched with the defaults when a field was
    /// bad; it now refuses what `r4 swap` refuses, through the same checks.
    #[test]
    fn a_swap_order_with_a_bad_field_is_refused_naming_it() {
        let parse = |s: &str| SwapOrder::from_json(&serde_json::from_str(s).unwrap());
        let ok = parse(r#"{"name":"feedforward","blend_ticks":200,"force":true}"#).unwrap();
        assert_eq!(ok, SwapOrder::new("feedforward", Some(200), true).unwrap());
        assert_eq!(
            parse(r#"{"name":"feedforward"}"#).unwrap().blend_ticks,
            None
        );
        for (body, says) in [
            (
                r#"{"name":"feedforward","blend_ticks":-5}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":"abc"}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":1e30}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":2.5}"#,
                "blend_ticks must be",
            ),
            (
                r#"{"name":"feedforward","blend_ticks":30001}"#,
                "at most 30000",
            ),
            (
                r#"{"name":"feedforward","force":"yes"}"#,
                "force must be true or false",
            ),
            (
                r#"{"name":"feedforward","force":1}"#,
                "force must be true or false",
            ),
            (
                r#"{"name":"feedforward","blend":5}"#,
                "unknown field `blend`",
            ),
            (r#"{"blend_ticks":5}"#, "names no controller"),
            (r#"{"name":""}"#, "not a valid controller name"),
            (r#"["feedforward"]"#, "not a JSON object"),
        ] {
            let e = parse(body).expect_err(body);
            assert!(format!("{e:#}").contains(says), "{body}: {e:#}");
        }
        // the CLI's arguments go through the same bound
        let e = SwapOrder::new("feedforward", Some(30_001), false).unwrap_err();
        assert!(e.to_string().contains("at most 30000"), "{e}");
    }

    fn status(tick: u64, last_swap_tick: u64, to: &str, active: &str, fb: u64) -> DriverStatus {
        DriverStatus {
            tick,
            last_swap_tick,
            last_swap_to: Name::new(to).unwrap_or(Name::NONE),
            active: Name::new(active).unwrap_or(Name::NONE),
            fallback: fb,
            ..Default::default()
        }
    }

    /// Issue 12, defect 8: under load the driver switched one tick late, or the new controller
    /// was held again before the status was read; `r4 swap` said "refused" both times.
    #[test]
    fn a_late_switch_or_a_hold_after_it_is_still_a_switch() {
        let ff = Name::new("feedforward").unwrap();
        let late = status(5000, 4001, "feedforward", "feedforward", fallback::NONE);
        assert_eq!(judge_swap(&late, ff, 4000), SwapSeen::Switched);
        let held = status(5000, 4000, "feedforward", "", fallback::MISSED_DEADLINES);
        assert_eq!(judge_swap(&held, ff, 4000), SwapSeen::Switched);
        let before = status(3999, 0, "", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&before, ff, 4000), SwapSeen::Pending);
        let refused = status(4010, 0, "", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&refused, ff, 4000), SwapSeen::Refused);
        // an earlier swap to the same controller is not this one
        let earlier = status(4010, 100, "feedforward", "adaptive", fallback::NONE);
        assert_eq!(judge_swap(&earlier, ff, 4000), SwapSeen::Refused);
    }

    /// A candidate forced in and rolled back by the guard before `r4 swap` read the status:
    /// the last switch is the one back, but the driver's record shows the switch.
    #[test]
    fn a_switch_the_guard_already_rolled_back_is_a_switch() {
        use r4_bus::{SwapRecord, swap_outcome};
        let bad = Name::new("ff-x20").unwrap();
        let mut s = status(4030, 4022, "feedforward", "feedforward", fallback::NONE);
        s.swaps[0] = SwapRecord {
            tick: 4000,
            from: Name::new("feedforward").unwrap(),
            to: bad,
            outcome: swap_outcome::ROLLED_BACK,
            rollback_tick: 4022,
            ..Default::default()
        };
        s.n_swaps = 1;
        assert_eq!(judge_swap(&s, bad, 4000), SwapSeen::Switched);
        // a refusal at the boundary (a scheduled swap's gate) is no switch
        s.swaps[0].outcome = swap_outcome::REFUSED;
        assert_eq!(judge_swap(&s, bad, 4000), SwapSeen::Refused);
    }
}
