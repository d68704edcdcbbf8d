//! The driver's control interface: what the `r4` tool (or a scenario) asks the driver, and what
//! the driver answers.
//!
//! Both types travel over iceoryx2 request-response (service `{ns}/control`, see
//! [`crate::ipc::Bus::control_server`]), so they follow the rules of [`crate::samples`]:
//! `#[repr(C)]`, 8-byte fields only (no padding, checked at compile time), a versioned type
//! name. They are plain data and compile without iceoryx2, so the driver's core can build
//! responses without the `ipc` feature.
//!
//! On the Rust side a request is the enum [`Request`]; [`ControlRequest`] is its wire form.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

use crate::samples::{DriverStatus, N_JOINTS, Name};

/// Bytes of [`ControlResponse::message`] (UTF-8, zero padded).
pub const MESSAGE_LEN: usize = 160;

/// Codes of [`ControlRequest::kind`].
pub mod request_kind {
    /// Activate a standby controller (make before break).
    pub const SWAP: u64 = 1;
    /// Report the driver's status; changes nothing.
    pub const STATUS: u64 = 2;
    /// Enter the driver's built-in damped hold.
    pub const HOLD: u64 = 3;
    /// Change the simulated payload (simulated driver only).
    pub const SET_PAYLOAD: u64 = 4;
    /// The safety supervisor's operator stop (latched until RESET).
    pub const STOP: u64 = 5;
    /// Clear a safety stop (refused while its cause persists).
    pub const RESET: u64 = 6;

    pub fn label(code: u64) -> &'static str {
        match code {
            STOP => "stop",
            RESET => "reset",
            SWAP => "swap",
            STATUS => "status",
            HOLD => "hold",
            SET_PAYLOAD => "set-payload",
            _ => "unknown",
        }
    }
}

/// Codes of [`ControlResponse::refusal`].
pub mod refusal {
    /// Accepted.
    pub const NONE: u64 = 0;
    /// No controller of that name is connected.
    pub const UNKNOWN_CONTROLLER: u64 = 1;
    /// The candidate has not delivered enough consecutive valid commands yet.
    pub const NOT_HEALTHY: u64 = 2;
    /// The candidate is already the active controller.
    pub const ALREADY_ACTIVE: u64 = 3;
    /// The driver is in a fault state and accepts no swap.
    pub const DRIVER_FAULT: u64 = 4;
    /// The request could not be decoded (unknown kind, empty name, NaN payload...).
    pub const BAD_REQUEST: u64 = 5;
    /// This driver does not support the request (e.g. a payload change on real hardware).
    pub const UNSUPPORTED: u64 = 6;
    /// The driver's loop did not take the request in time (it is stalled, or flooded).
    pub const BUSY: u64 = 7;
    /// The shadow gate refused the candidate (its standby commands differ from the applied
    /// torque, saturated, or were rejected): `--force` skips the gate.
    pub const SHADOW_GATE: u64 = 8;
    /// The request's deadline had passed when the driver's loop took it (its client has given
    /// up): it was not carried out.
    pub const EXPIRED: u64 = 9;
    /// The controller is known but taken as lost (silent, lagging or stopped): it re-attaches
    /// in standby with its next command.
    pub const LOST: u64 = 10;
    /// The safety supervisor has stopped the robot: nothing is activated until a reset.
    pub const SAFETY_STOP: u64 = 11;
    /// A reset refused: the stop's cause persists (the message names it).
    pub const CAUSE_PERSISTS: u64 = 12;

    pub fn label(code: u64) -> &'static str {
        match code {
            SAFETY_STOP => "safety stop",
            CAUSE_PERSISTS => "reset refused: the cause persists",
            NONE => "accepted",
            UNKNOWN_CONTROLLER => "unknown controller",
            NOT_HEALTHY => "controller not healthy",
            ALREADY_ACTIVE => "controller already active",
            DRIVER_FAULT => "driver in fault",
            BAD_REQUEST => "bad request",
            UNSUPPORTED => "unsupported",
            BUSY => "driver busy",
            SHADOW_GATE => "refused by the shadow gate",
            EXPIRED => "expired before the driver took it",
            LOST => "controller lost",
            _ => "unknown refusal",
        }
    }
}

/// A control request, as the Rust code sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    /// Activate controller `name`, blending over `blend_ticks` ticks
    /// ([`Request::DEFAULT_BLEND`]: the driver's configured default).
    Swap {
        name: Name,
        blend_ticks: u64,
        /// Skip the shadow gate (the guard still watches the switch).
        force: bool,
    },
    Status,
    Hold,
    /// Set the simulated payload, kg.
    SetPayload {
        kg: f64,
    },
    /// An operator's safety stop of IEC 60204-1 category 0, 1 or 2 (None: the configured).
    Stop {
        category: Option<u8>,
    },
    /// Clear a safety stop.
    Reset,
}

impl Request {
    /// `blend_ticks` meaning "use the driver's default".
    pub const DEFAULT_BLEND: u64 = u64::MAX;
    /// `category` meaning "the configured stop category".
    pub const CONFIGURED_CATEGORY: u64 = u64::MAX;
    /// The longest blend a swap may ask for: 3 s at 10 kHz. A blend is a bumpless hand-over,
    /// not a slow motion; anything longer is a mistake (or an overflow) and is refused.
    pub const MAX_BLEND_TICKS: u64 = 30_000;

    /// Whether a swap may ask for a blend of `ticks` (other than [`Request::DEFAULT_BLEND`]):
    /// the one bound, applied by every surface that takes a swap and by the driver.
    pub fn check_blend(ticks: u64) -> Result<(), &'static str> {
        if ticks > Self::MAX_BLEND_TICKS {
            Err("the blend is too long: at most 30000 ticks (3 s)")
        } else {
            Ok(())
        }
    }
}

/// The wire form of a [`Request`], with when it stops being worth carrying out.
///
/// Every request carries a deadline: a client that gave up (timed out) must never see its
/// request carried out later, e.g. by a driver that was stopped and resumes with the request
/// still queued. `deadline_ns` is stamped by the local client ([`crate::ipc::ControlClient`])
/// from its timeout, on `CLOCK_MONOTONIC`, which every process of the machine shares; the
/// driver's loop answers a request it takes after that instant with [`refusal::EXPIRED`] and
/// does nothing. `timeout_ns` is the asker's patience, for a relay on another machine (the
/// bridge), where the asker's clock means nothing: the relay's own client stamps the deadline.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.ControlRequest.v4"))]
pub struct ControlRequest {
    /// [`request_kind`] code.
    pub kind: u64,
    /// Swap: the controller to activate.
    pub name: Name,
    /// Swap: blend length in ticks, `u64::MAX` = driver default.
    pub blend_ticks: u64,
    /// SetPayload: kg.
    pub payload_kg: f64,
    /// Swap: 1 to skip the shadow gate, else 0.
    pub force: u64,
    /// `CLOCK_MONOTONIC` ns after which the request must not be carried out (0: none stamped
    /// yet; the control server refuses such a request).
    pub deadline_ns: u64,
    /// How long the asker waits for the answer, ns (0: not said).
    pub timeout_ns: u64,
    /// Stop: the stop category 0, 1 or 2, `u64::MAX` = the configured one.
    pub category: u64,
}

impl From<Request> for ControlRequest {
    fn from(r: Request) -> Self {
        let mut w = ControlRequest::default();
        match r {
            Request::Swap {
                name,
                blend_ticks,
                force,
            } => {
                w.kind = request_kind::SWAP;
                w.name = name;
                w.blend_ticks = blend_ticks;
                w.force = force as u64;
            }
            Request::Status => w.kind = request_kind::STATUS,
            Request::Hold => w.kind = request_kind::HOLD,
            Request::SetPayload { kg } => {
                w.kind = request_kind::SET_PAYLOAD;
                w.payload_kg = kg;
            }
            Request::Stop { category } => {
                w.kind = request_kind::STOP;
                w.category = category.map_or(Request::CONFIGURED_CATEGORY, u64::from);
            }
            Request::Reset => w.kind = request_kind::RESET,
        }
        w
    }
}

impl ControlRequest {
    /// Decodes the wire form; `Err` carries the reason as a [`refusal::BAD_REQUEST`] response
    /// text. Never trusts a foreign process: unknown kinds, empty names and non-finite or
    /// negative payloads are refused.
    pub fn decode(&self) -> Result<Request, &'static str> {
        match self.kind {
            request_kind::SWAP if self.name.is_none() => Err("swap names no controller"),
            request_kind::SWAP if self.force > 1 => Err("force is 0 or 1"),
            request_kind::SWAP if self.blend_ticks != Request::DEFAULT_BLEND => {
                Request::check_blend(self.blend_ticks)?;
                self.decode_swap()
            }
            request_kind::SWAP => self.decode_swap(),
            request_kind::STATUS => Ok(Request::Status),
            request_kind::HOLD => Ok(Request::Hold),
            request_kind::SET_PAYLOAD
                if !(self.payload_kg.is_finite() && self.payload_kg >= 0.0) =>
            {
                Err("payload must be a finite mass >= 0 kg")
            }
            request_kind::SET_PAYLOAD => Ok(Request::SetPayload {
                kg: self.payload_kg,
            }),
            request_kind::STOP => match self.category {
                Request::CONFIGURED_CATEGORY => Ok(Request::Stop { category: None }),
                c @ 0..=2 => Ok(Request::Stop {
                    category: Some(c as u8),
                }),
                _ => Err("a stop's category is 0, 1 or 2"),
            },
            request_kind::RESET => Ok(Request::Reset),
            _ => Err("unknown request kind (is the tool newer than the driver?)"),
        }
    }

    fn decode_swap(&self) -> Result<Request, &'static str> {
        Ok(Request::Swap {
            name: self.name,
            blend_ticks: self.blend_ticks,
            force: self.force == 1,
        })
    }
}

/// The driver's answer to a [`ControlRequest`].
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("r4.ControlResponse.v2"))]
pub struct ControlResponse {
    /// 1 when the request was carried out, 0 when refused.
    pub ok: u64,
    /// [`refusal`] code ([`refusal::NONE`] when `ok`).
    pub refusal: u64,
    /// The [`request_kind`] this answers.
    pub kind: u64,
    /// Swap: the tick at which the new controller took over (its Command(k) applied from k on).
    pub switch_tick: u64,
    /// Swap: max |τ_after − τ_before| over the joints at the switch, N·m.
    pub torque_step_max_abs: f64,
    /// Swap: τ_after − τ_before per joint at the switch, N·m.
    pub torque_step: [f64; N_JOINTS],
    /// A short sentence for people (UTF-8, zero padded).
    pub message: [u8; MESSAGE_LEN],
    /// The driver's status right after handling the request.
    pub status: DriverStatus,
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            ok: 0,
            refusal: refusal::NONE,
            kind: 0,
            switch_tick: 0,
            torque_step_max_abs: 0.0,
            torque_step: [0.0; N_JOINTS],
            message: [0; MESSAGE_LEN],
            status: DriverStatus::default(),
        }
    }
}

impl ControlResponse {
    /// An accepted request.
    pub fn accepted(kind: u64, status: &DriverStatus, message: &str) -> Self {
        let mut r = ControlResponse {
            ok: 1,
            kind,
            status: *status,
            ..Default::default()
        };
        r.set_message(message);
        r
    }

    /// A refused request with a [`refusal`] code and a sentence saying why.
    pub fn refused(kind: u64, code: u64, status: &DriverStatus, message: &str) -> Self {
        let mut r = ControlResponse {
            ok: 0,
            refusal: code,
            kind,
            status: *status,
            ..Default::default()
        };
        r.set_message(message);
        r
    }

    pub fn is_ok(&self) -> bool {
        self.ok == 1
    }

    /// Sets the message, cut at a character boundary to fit [`MESSAGE_LEN`] bytes.
    pub fn set_message(&mut self, text: &str) {
        let mut len = text.len().min(MESSAGE_LEN);
        while !text.is_char_boundary(len) {
            len -= 1;
        }
        self.message = [0; MESSAGE_LEN];
        self.message[..len].copy_from_slice(&text.as_bytes()[..len]);
    }

    /// Sets the message from format arguments, straight into the fixed buffer (cut to fit):
    /// no allocation, so the driver can answer from its control thread.
    pub fn set_message_fmt(&mut self, args: core::fmt::Arguments<'_>) {
        struct Fill<'a> {
            buf: &'a mut [u8; MESSAGE_LEN],
            len: usize,
        }
        impl core::fmt::Write for Fill<'_> {
            fn write_str(&mut self, s: &str) -> core::fmt::Result {
                for c in s.chars() {
                    let mut b = [0u8; 4];
                    let b = c.encode_utf8(&mut b).as_bytes();
                    if self.len + b.len() > MESSAGE_LEN {
                        return Err(core::fmt::Error);
                    }
                    self.buf[self.len..self.len + b.len()].copy_from_slice(b);
                    self.len += b.len();
                }
                Ok(())
            }
        }
        self.message = [0; MESSAGE_LEN];
        let mut fill = Fill {
            buf: &mut self.message,
            len: 0,
        };
        // a message too long for the buffer is cut: that error is expected
        let _ = core::fmt::write(&mut fill, args);
    }

    /// The message as text (lossy for invalid UTF-8 received from a foreign process).
    pub fn message(&self) -> &str {
        let len = self
            .message
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(MESSAGE_LEN);
        std::str::from_utf8(&self.message[..len]).unwrap_or("<invalid utf-8>")
    }
}

// No padding anywhere: each size equals the sum of its fields.
const _: () = assert!(std::mem::size_of::<ControlRequest>() == 8 * 7 + crate::samples::NAME_LEN);
const _: () = assert!(
    std::mem::size_of::<ControlResponse>()
        == 8 * (5 + N_JOINTS) + MESSAGE_LEN + std::mem::size_of::<DriverStatus>()
);
const _: () = assert!(MESSAGE_LEN.is_multiple_of(8));

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_survive_the_wire_form() {
        let name = Name::new("adaptive").unwrap();
        for r in [
            Request::Swap {
                name,
                blend_ticks: Request::DEFAULT_BLEND,
                force: false,
            },
            Request::Swap {
                name,
                blend_ticks: 10,
                force: true,
            },
            Request::Status,
            Request::Hold,
            Request::SetPayload { kg: 0.5 },
        ] {
            assert_eq!(ControlRequest::from(r).decode(), Ok(r));
        }
    }

    #[test]
    fn undecodable_requests_are_refused() {
        assert!(
            ControlRequest {
                kind: 77,
                ..Default::default()
            }
            .decode()
            .is_err()
        );
        assert!(
            ControlRequest {
                kind: request_kind::SWAP,
                ..Default::default()
            }
            .decode()
            .is_err()
        );
        let nan = ControlRequest::from(Request::SetPayload { kg: f64::NAN });
        assert!(nan.decode().is_err());
    }

    #[test]
    fn message_is_cut_at_a_character_boundary() {
        let mut r = ControlResponse::default();
        let long = "é".repeat(100); // 200 bytes, more than MESSAGE_LEN = 160
        r.set_message(&long);
        assert_eq!(r.message(), "é".repeat(MESSAGE_LEN / 2));
        r.set_message("ok");
        assert_eq!(r.message(), "ok");
        r.set_message_fmt(format_args!("{}", "é".repeat(100)));
        assert_eq!(r.message(), "é".repeat(MESSAGE_LEN / 2));
        r.set_message_fmt(format_args!("switching at tick {}", 42));
        assert_eq!(r.message(), "switching at tick 42");
    }

    /// Issue 12, defect 5: a blend of u64::MAX − 1 ticks (or any beyond the bound) is refused
    /// on the wire, not taken for the default or wrapped to an instant switch.
    #[test]
    fn a_blend_longer_than_the_bound_is_refused() {
        let name = Name::new("adaptive").unwrap();
        let long = |blend_ticks| {
            ControlRequest::from(Request::Swap {
                name,
                blend_ticks,
                force: false,
            })
        };
        assert!(long(Request::MAX_BLEND_TICKS + 1).decode().is_err());
        assert!(long(u64::MAX - 1).decode().is_err());
        assert!(long(Request::MAX_BLEND_TICKS).decode().is_ok());
        assert!(long(Request::DEFAULT_BLEND).decode().is_ok());
    }
}
