//! r4-ecat-sim: an emulated EtherCAT segment for tests and demos. CiA 402 drives in cyclic
//! synchronous torque mode, each behind an emulated EtherCAT slave controller, answer real
//! EtherCAT frames on a raw socket; their motors are the joints of one simulated R4
//! (`r4_plant::SimPlant`), stepped once per process-data frame so lockstep runs stay
//! deterministic.
//!
//! - [`esc`]: one ESC's registers, sync managers, FMMUs, SII interface, AL state machine and
//!   watchdog; [`sii`]: its EEPROM image; [`drive`]: the CiA 402 application.
//! - [`frame`]: EtherCAT frames and datagrams; [`segment`]: the line of slaves a frame passes,
//!   with working counters, the physics step and the injected faults; [`control`]: the fault
//!   commands.
//! - [`server`]: the process (raw socket, control socket, capture). The veth pair and network
//!   namespace it runs in for tests and demos: `r4_wire::VirtualWire`.

pub mod control;
pub mod drive;
pub mod esc;
pub mod frame;
pub mod pcap;
pub mod rawsock;
pub mod segment;
pub mod server;
pub mod sii;

pub use segment::{Segment, Verdict};
