//! Live parameters: what `r4 param` (or the Foxglove bridge) asks a controller, what it answers,
//! and the event each change leaves behind.
//!
//! Each controller instance serves `{ns}/params/{name}` (iceoryx2 request-response,
//! [`crate::ipc::Bus::param_server`]); every applied change is published on `{ns}/events`
//! ([`ParamEvent`]), which the logger writes to the MCAP as `/r4/events`. The rules of
//! [`crate::samples`] hold: `#[repr(C)]`, 8-byte fields, versioned type names.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

use crate::samples::Name;

/// Service suffix prefix of a controller's parameter service: `params/{name}`.
pub const PARAM_SUFFIX_PREFIX: &str = "params/";
/// The longest ramp a change may ask for: 10 s at 10 kHz.
pub const MAX_RAMP_TICKS: u64 = 100_000;
/// Bytes of [`ParamResponse::message`].
pub const PARAM_MESSAGE_LEN: usize = 128;

/// ` over N ticks` for a ramp, nothing for a change made at once (0 or 1 tick), for the lines
/// that tell a change.
pub fn ramp_text(ramp_ticks: u64) -> String {
    if ramp_ticks > 1 {
        format!(" over {ramp_ticks} ticks")
    } else {
        String::new()
    }
}

/// Codes of [`ParamRequest::op`].
pub mod op {
    /// Describe gain number `index` (0, 1, ... until `index >= count`).
    pub const LIST: u64 = 1;
    /// Describe gain `key`.
    pub const GET: u64 = 2;
    /// Change gain `key` to `value`, ramped over `ramp_ticks`.
    pub const SET: u64 = 3;
}

/// Codes of [`ParamResponse::refusal`].
pub mod param_refusal {
    pub const NONE: u64 = 0;
    /// The law has no gain of that key (or the index is past the end).
    pub const UNKNOWN_KEY: u64 = 1;
    /// The value is outside the gain's bounds, or not finite.
    pub const OUT_OF_BOUNDS: u64 = 2;
    /// The request does not decode (unknown op, ramp too long, empty key).
    pub const BAD_REQUEST: u64 = 3;
    /// The controller's loop did not take the request in time (no driver ticks it): nothing
    /// was changed.
    pub const NOT_TICKING: u64 = 4;
    /// Too many requests are waiting for the controller's loop.
    pub const BUSY: u64 = 5;

    pub fn label(code: u64) -> &'static str {
        match code {
            NONE => "accepted",
            UNKNOWN_KEY => "unknown key",
            OUT_OF_BOUNDS => "out of bounds",
            BAD_REQUEST => "bad request",
            NOT_TICKING => "controller not ticking",
            BUSY => "controller busy",
            _ => "unknown refusal",
        }
    }
}

/// A request to a controller's parameter service.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.ParamRequest.v1"))]
pub struct ParamRequest {
    /// [`op`] code.
    pub op: u64,
    /// LIST: which gain.
    pub index: u64,
    /// GET, SET: the gain's key (`kp`, `m_tot.gamma`).
    pub key: Name,
    /// SET: the new value, in the gain's unit.
    pub value: f64,
    /// SET: reach `value` linearly over this many ticks (0: at the next tick).
    pub ramp_ticks: u64,
    /// Who asks (`r4 param`, `foxglove`): recorded with the change.
    pub origin: Name,
}

/// A controller's answer: the gain as it is (after the change, for SET).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.ParamResponse.v1"))]
pub struct ParamResponse {
    /// 1 when answered or carried out, 0 when refused.
    pub ok: u64,
    /// [`param_refusal`] code.
    pub refusal: u64,
    /// The [`op`] this answers.
    pub op: u64,
    /// Number of gains the controller has.
    pub count: u64,
    /// Index of the gain described.
    pub index: u64,
    pub key: Name,
    /// The gain's unit (UTF-8, zero padded).
    pub unit: Name,
    /// The value now in use (mid-ramp: the ramp's current value).
    pub value: f64,
    /// Where a ramp in progress ends (= `value` without one).
    pub target: f64,
    /// Bounds of a live change.
    pub min: f64,
    pub max: f64,
    /// The value in the controller's file.
    pub configured: f64,
    /// SET: the value before the change, and the first tick computed with the change.
    pub old: f64,
    pub applied_tick: u64,
    /// The last tick the controller had computed when it took the request.
    pub taken_tick: u64,
    pub ramp_ticks: u64,
    /// A short sentence for people (UTF-8, zero padded).
    pub message: [u8; PARAM_MESSAGE_LEN],
}

impl Default for ParamResponse {
    fn default() -> Self {
        ParamResponse {
            ok: 0,
            refusal: param_refusal::NONE,
            op: 0,
            count: 0,
            index: 0,
            key: Name::NONE,
            unit: Name::NONE,
            value: 0.0,
            target: 0.0,
            min: 0.0,
            max: 0.0,
            configured: 0.0,
            old: 0.0,
            applied_tick: 0,
            taken_tick: 0,
            ramp_ticks: 0,
            message: [0; PARAM_MESSAGE_LEN],
        }
    }
}

impl ParamResponse {
    /// A refusal with its reason (cut at a character boundary to fit).
    pub fn refused(op: u64, refusal: u64, why: &str) -> ParamResponse {
        let mut r = ParamResponse {
            op,
            refusal,
            ..Default::default()
        };
        r.set_message(why);
        r
    }

    pub fn set_message(&mut self, text: &str) {
        self.message = [0; PARAM_MESSAGE_LEN];
        let mut n = text.len().min(PARAM_MESSAGE_LEN);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        self.message[..n].copy_from_slice(&text.as_bytes()[..n]);
    }

    pub fn message(&self) -> &str {
        let n = self
            .message
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(PARAM_MESSAGE_LEN);
        std::str::from_utf8(&self.message[..n]).unwrap_or("<invalid utf-8>")
    }
}

/// One applied change of a gain: published on `{ns}/events` by the controller that made
/// it, logged in its journal, written to the MCAP as `/r4/events`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.ParamEvent.v1"))]
pub struct ParamEvent {
    /// The first tick computed with the change, and its time t_k, s.
    pub tick: u64,
    pub t: f64,
    pub controller: Name,
    pub key: Name,
    pub old: f64,
    /// The value reached (at the end of the ramp).
    pub new: f64,
    pub ramp_ticks: u64,
    /// Who asked: `r4 param`, `foxglove`, `scenario`.
    pub origin: Name,
    /// Changes this controller process has made so far, this one included.
    pub seq: u64,
}
