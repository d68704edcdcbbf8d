//! The tick protocol of r4 as pure state machines, shared by the daemons and the in-process
//! simulation so that both compute bit-identical traces:
//!
//! - [`DriverCore`]: samples the robot into State(k), checks and applies Command(k), owns the
//!   active controller, swaps (make before break, blended), and the safety fallback (hold).
//! - [`ControllerHost`]: runs one [`r4_control::Controller`] on State(k) and Reference(k),
//!   knows whether it is active from the State, and calls `activate`/`deactivate`.
//! - [`ReferenceWindow`]: the controller side's buffer of references published ahead.
//! - [`tuning`]: live gain changes of a controller, applied at tick boundaries, ramped.
//! - [`swapcheck`]: the shadow gate before a swap and the guard (rollback) after it.
//! - [`supervisor`]: the safety supervisor's judgement of a tick (limits with braking
//!   distance, latched stops, categories, reset); not yet wired into [`DriverCore`].
//! - [`requests`]: the control requests the driver loop answers, each before its deadline.
//! - [`sim`]: the whole experiment in one process, the reference the stack is compared with.
//! - [`trajgen`]: the trajectory generator's state machine (holds, re-plans, restarts).
//!
//! Pure: no IPC, no clock, no threads, no files. Nothing here allocates per tick.

pub mod driver;
pub mod host;
pub mod jobs;
pub mod requests;
pub mod sim;
pub mod supervisor;
pub mod swapcheck;
pub mod trajgen;
pub mod tuning;

pub use driver::{DriverCore, DriverOptions, Offer, SwapRefusal, judge};
pub use host::{ControllerHost, ReferenceHold, ReferenceWindow};
