//! r4's log format. The logger daemon (`daemons/r4-logger`) subscribes to every topic of a
//! stack and writes MCAP that Foxglove decodes natively; the `r4` tool reads the logs back
//! (`r4 report`, `r4 plot`). Both use this crate, so a log is written and read by one
//! definition, and no tool depends on a daemon:
//!
//! - [`format`]: the `ros2msg` schema of each sample type, generated from one description per
//!   type and checked against the Rust layout; CDR encoding and decoding; topic names;
//! - [`writer`]: MCAP files with rotation, periodic flushes and metadata records, each file
//!   locked for its one writer ([`lock`]);
//! - [`read`]: reading logs back in file (= tick) order, for `r4 report` and `r4 plot`;
//! - [`gaps`]: lost samples told from ticks the publisher never sent;
//! - [`runs`]: log times across driver runs (a restarted driver's run follows the last one);
//! - [`safety`]: the safety supervisor's stops and resets, told by the driver's statuses.

pub mod format;
pub mod gaps;
pub mod lock;
pub mod read;
pub mod runs;
pub mod safety;
pub mod writer;
