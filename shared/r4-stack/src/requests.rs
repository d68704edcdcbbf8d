//! The driver loop's side of its control requests: each is answered between two ticks, and
//! carried out only while its deadline has not passed.
//!
//! Every request reaches the loop with a deadline (`CLOCK_MONOTONIC` ns, from its client's
//! timeout: [`r4_bus::ControlRequest::deadline_ns`], cut by the driver's control thread to how
//! long it waits itself). A request the loop takes after it is answered
//! [`refusal::EXPIRED`] and changes nothing: its client has been told it failed (or has gone),
//! so carrying it out later (a driver resumed after SIGSTOP, a stalled loop) would do what the
//! operator was told had not happened. The clock is the caller's (`now_ns`): this crate reads
//! none.

use r4_bus::control::{ControlResponse, Request, refusal, request_kind};
use r4_bus::{ControlRequest, DriverStatus};
use r4_plant::Hardware;

use crate::driver::{DriverCore, SwapRefusal};
use crate::supervisor::{SafetyState, StopCategory};

impl<H: Hardware> DriverCore<H> {
    /// Answers `req`, taken at `now_ns` with deadline `deadline_ns` (both `CLOCK_MONOTONIC`
    /// ns); `st` is the status of the tick just finished. A request past its deadline is
    /// refused as expired and not carried out.
    pub fn answer(
        &mut self,
        req: Request,
        deadline_ns: u64,
        now_ns: u64,
        st: &DriverStatus,
    ) -> ControlResponse {
        if now_ns > deadline_ns {
            let kind = ControlRequest::from(req).kind;
            let mut r = ControlResponse::refused(kind, refusal::EXPIRED, st, "");
            r.set_message_fmt(format_args!(
                "expired: the driver's loop took the {} request {:.0} ms after its deadline \
                 (its client had given up); nothing was done",
                request_kind::label(kind),
                (now_ns - deadline_ns) as f64 / 1e6
            ));
            return r;
        }
        match req {
            Request::Status => ControlResponse::accepted(request_kind::STATUS, st, "ok"),
            Request::Swap {
                name,
                blend_ticks,
                force,
            } => self.answer_swap(name, blend_ticks, force, st),
            Request::Hold => {
                self.request_hold();
                ControlResponse::accepted(request_kind::HOLD, &self.status(), "holding")
            }
            Request::Stop { category } => self.answer_stop(category),
            Request::Reset => self.answer_reset(st),
            Request::SetPayload { kg } => match self.set_payload(kg) {
                Ok(()) => {
                    let mut r = ControlResponse::accepted(request_kind::SET_PAYLOAD, st, "");
                    r.set_message_fmt(format_args!("payload {kg} kg"));
                    r
                }
                Err(e) => {
                    let mut r = ControlResponse::refused(
                        request_kind::SET_PAYLOAD,
                        refusal::BAD_REQUEST,
                        st,
                        "",
                    );
                    r.set_message_fmt(format_args!("{e}"));
                    r
                }
            },
        }
    }

    fn answer_stop(&mut self, category: Option<u8>) -> ControlResponse {
        self.request_stop(category.and_then(|c| StopCategory::from_code(c as u64)));
        let st = self.status();
        let mut r = ControlResponse::accepted(request_kind::STOP, &st, "");
        r.set_message_fmt(format_args!(
            "stopped (category {}): {}; `r4 reset` clears it",
            st.safety_category,
            r4_bus::safety_kind::describe(
                st.safety_kind,
                st.safety_joint,
                st.safety_value,
                st.safety_limit
            )
        ));
        r
    }

    fn answer_reset(&mut self, st: &DriverStatus) -> ControlResponse {
        let was = self.safety();
        match self.reset_safety() {
            Ok(()) if was == SafetyState::Ok => {
                ControlResponse::accepted(request_kind::RESET, st, "not stopped: nothing to reset")
            }
            Ok(()) => ControlResponse::accepted(
                request_kind::RESET,
                &self.status(),
                "reset: holding the current pose until a controller is activated (r4 swap NAME)",
            ),
            Err(v) => {
                let code = refusal::CAUSE_PERSISTS;
                let mut r = ControlResponse::refused(request_kind::RESET, code, st, "");
                let joint = v.joint.map_or(u64::MAX, |j| j as u64);
                r.set_message_fmt(format_args!(
                    "reset refused, the cause persists: {}",
                    r4_bus::safety_kind::describe(v.kind.code(), joint, v.value, v.limit)
                ));
                r
            }
        }
    }

    fn answer_swap(
        &mut self,
        name: r4_bus::Name,
        blend_ticks: u64,
        force: bool,
        st: &DriverStatus,
    ) -> ControlResponse {
        let blend = (blend_ticks != Request::DEFAULT_BLEND).then_some(blend_ticks);
        match self.request_swap(&name, blend, force) {
            Ok(at) => {
                let mut r = ControlResponse::accepted(request_kind::SWAP, &self.status(), "");
                r.set_message_fmt(format_args!("switching to {name} at tick {at}"));
                r.switch_tick = at;
                r
            }
            Err(why) => {
                let code = match why {
                    SwapRefusal::UnknownController => refusal::UNKNOWN_CONTROLLER,
                    SwapRefusal::Lost => refusal::LOST,
                    SwapRefusal::NotHealthy { .. } => refusal::NOT_HEALTHY,
                    SwapRefusal::AlreadyActive => refusal::ALREADY_ACTIVE,
                    SwapRefusal::DriverFault => refusal::DRIVER_FAULT,
                    SwapRefusal::SafetyStop => refusal::SAFETY_STOP,
                    SwapRefusal::BlendTooLong { .. } => refusal::BAD_REQUEST,
                    SwapRefusal::ShadowGate { .. } => refusal::SHADOW_GATE,
                };
                let mut r = ControlResponse::refused(request_kind::SWAP, code, st, "");
                r.set_message_fmt(format_args!("{name}: {why}"));
                r
            }
        }
    }
}
