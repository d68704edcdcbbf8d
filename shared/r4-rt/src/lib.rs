//! Real-time plumbing for the r4 daemons (driver, controllers).
//!
//! This crate owns:
//! - monotonic time and absolute-deadline pacing ([`now_ns`], [`Pacer`]);
//! - taking real-time privileges for one control thread ([`RtSetup`] from an [`RtConfig`]) and
//!   reporting, item by item, what the OS granted or refused ([`RtReport`]);
//! - holding the CPU wake-up latency request ([`DmaLatencyGuard`]);
//! - a fixed-size latency histogram ([`LatencyHistogram`]);
//! - the control loop's liveness counter ([`Heartbeat`]) for the systemd watchdog feeder;
//! - the SIGTERM/SIGINT stop flag ([`signals`]) and the one-line failure report at exit
//!   ([`report::sentence`]);
//! - the one parser of every seconds-valued command-line flag ([`cli::seconds`]);
//! - behind the `alloc-counter` feature, a counting allocator for tests (`alloc_counter`).
//!
//! It must never:
//! - allocate, lock, log or format on the per-tick paths ([`Pacer::wait_next`],
//!   [`LatencyHistogram::record`], [`Heartbeat::beat`], [`signals::stop_requested`]);
//! - panic or exit because the OS refused a privilege: refusals are reported and the daemon
//!   decides (normally: warn once, run on);
//! - change the scheduling or affinity of any thread other than the caller;
//! - read wall-clock time: everything is `CLOCK_MONOTONIC` nanoseconds.
//!
//! Linux only; it talks to the kernel through `libc` directly.

#[cfg(feature = "alloc-counter")]
pub mod alloc_counter;
pub mod cli;
pub mod clock;
pub mod dma;
pub mod heartbeat;
pub mod histogram;
#[cfg(feature = "alloc-counter")]
mod pool;
pub mod report;
pub mod setup;
pub mod signals;

pub use clock::{Overrun, Pacer, Wake, now_ns, sleep_until_ns};
pub use dma::{DmaError, DmaLatencyGuard};
pub use heartbeat::{Heartbeat, HeartbeatWatcher};
pub use histogram::LatencyHistogram;
pub use setup::{Outcome, RtConfig, RtReport, RtSetup};

/// The OS's text for an errno value, e.g. "Operation not permitted (os error 1)".
pub(crate) fn errno_text(code: i32) -> String {
    std::io::Error::from_raw_os_error(code).to_string()
}
