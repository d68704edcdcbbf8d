//! r4-logger owns r4's log format and the logger daemon.
//!
//! The daemon (`r4-logger`, `src/main.rs`) subscribes to every topic of a stack and writes MCAP
//! that Foxglove decodes natively (design.md, "Logging and monitoring"). This library holds what
//! the tools share with it, so a log is written and read by one definition:
//!
//! - [`format`]: the `ros2msg` schema of each sample type, generated from one description per
//!   type and checked against the Rust layout; CDR encoding and decoding; topic names;
//! - [`writer`]: MCAP files with rotation, periodic flushes and metadata records;
//! - [`read`]: reading logs back in file (= tick) order, for `r4 report` and `r4 plot`;
//! - [`gaps`]: lost samples told from ticks the publisher never sent.

pub mod format;
pub mod gaps;
pub mod read;
pub mod writer;
