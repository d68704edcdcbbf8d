//! Holding the CPU wake-up latency (PM QoS) request through /dev/cpu_dma_latency.
//!
//! Writing a 32-bit 0 asks the kernel to keep CPUs out of deep idle states, whose exit latency
//! (tens to hundreds of µs) would otherwise land on the first tick after every sleep. The kernel
//! keeps the request only while the file descriptor stays open, and drops it when it is closed
//! (also when the process dies): so the guard owns the open file, as cyclictest does.

use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Read, Write};

/// The PM QoS device for CPU wake-up latency.
pub const DMA_LATENCY_PATH: &str = "/dev/cpu_dma_latency";

/// Why the latency request could not be made or read back.
#[derive(Debug, thiserror::Error)]
pub enum DmaError {
    #[error(
        "{DMA_LATENCY_PATH} is not present (a kernel without PM QoS, or a container without the \
         device): CPUs may enter deep idle states and wake late."
    )]
    NotPresent(#[source] std::io::Error),
    #[error(
        "Permission to open {DMA_LATENCY_PATH} was denied ({0}): it needs root or a udev rule \
         granting this user write access."
    )]
    PermissionDenied(#[source] std::io::Error),
    #[error("Opening {DMA_LATENCY_PATH} failed: {0}.")]
    Open(#[source] std::io::Error),
    #[error("Writing {target_us} µs to {DMA_LATENCY_PATH} failed: {source}.")]
    Write {
        target_us: i32,
        source: std::io::Error,
    },
    #[error("Reading {DMA_LATENCY_PATH} failed: {0}.")]
    Read(#[source] std::io::Error),
}

/// Keeps the system-wide CPU latency target at the requested value while alive.
#[derive(Debug)]
pub struct DmaLatencyGuard {
    // Never read: it is held open because closing it releases the request.
    _file: File,
    target_us: i32,
}

impl DmaLatencyGuard {
    /// Requests a 0 µs wake-up latency (no deep C-states) and holds it until dropped.
    pub fn hold() -> Result<Self, DmaError> {
        Self::hold_us(0)
    }

    /// Requests a wake-up latency of at most `target_us` µs and holds it until dropped.
    pub fn hold_us(target_us: i32) -> Result<Self, DmaError> {
        let mut file = OpenOptions::new()
            .write(true)
            .open(DMA_LATENCY_PATH)
            .map_err(open_error)?;
        // The device takes a binary native-endian s32 in one write.
        file.write_all(&target_us.to_ne_bytes())
            .map_err(|source| DmaError::Write { target_us, source })?;
        Ok(Self {
            _file: file,
            target_us,
        })
    }

    /// The value this guard requested.
    pub fn target_us(&self) -> i32 {
        self.target_us
    }

    /// The kernel's current system-wide target (the strictest request held by anyone), in µs.
    pub fn current_system_target_us() -> Result<i32, DmaError> {
        let mut file = File::open(DMA_LATENCY_PATH).map_err(open_error)?;
        let mut buf = [0u8; 4];
        file.read_exact(&mut buf).map_err(DmaError::Read)?;
        Ok(i32::from_ne_bytes(buf))
    }
}

fn open_error(e: std::io::Error) -> DmaError {
    match e.kind() {
        ErrorKind::NotFound => DmaError::NotPresent(e),
        ErrorKind::PermissionDenied => DmaError::PermissionDenied(e),
        _ => DmaError::Open(e),
    }
}
