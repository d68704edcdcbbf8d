//! The bytes on the wire: r4's samples in the bus's own `#[repr(C)]` layouts, so a remote
//! reader needs nothing but `r4 schema --json` (also queryable at `r4/<cell>/schema`).
//!
//! - Most keys carry a *batch*: one or more samples back to back, each exactly as on the bus.
//! - The tick log is *packed*: its two counts, then the valid tick records, then the valid
//!   commands (each record and command in its bus layout). A TickLog sample is a fixed
//!   39 440 bytes of which a two-controller stack fills about a third; packing keeps the
//!   bridge's bandwidth to the data.
//!
//! Every message's Zenoh encoding is `application/octet-stream` with the type name as its
//! schema (`r4.Reference.v1`, `r4.TickLog.v1+packed`), and readers check it.

use r4_bus::services::type_name_of;
use r4_bus::{
    Command, ControlRequest, ControlResponse, DriverStatus, LoggerStatus, ParamEvent, ParamRequest,
    ParamResponse, Reference, TickLog, TickRecord,
};

/// Bytes that are not what their key says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("a batch of {name} must be a multiple of {size} bytes, this one is {got}")]
    Length {
        name: &'static str,
        size: usize,
        got: usize,
    },
    #[error("expected {want}, the message says {got:?}")]
    Schema { want: String, got: Option<String> },
    #[error(
        "a packed tick log of {n} records and {n_commands} commands must be {want} bytes, this one is {got}"
    )]
    Packed {
        n: u64,
        n_commands: u64,
        want: usize,
        got: usize,
    },
}

/// A sample type that crosses the wire as its bytes.
///
/// # Safety
/// The type is `#[repr(C)]`, has no padding, and every bit pattern is a valid value (only
/// `u64`, `f64` and byte arrays, as r4-bus declares and asserts for its samples).
pub unsafe trait Wire: Copy + 'static {
    /// The bus's type name, which is also the Zenoh encoding's schema.
    fn type_name() -> &'static str;
}

macro_rules! wire {
    ($($ty:ty),*) => {$(
        // SAFETY: r4-bus's plain sample and request types: u64, f64 and byte arrays only, no
        // padding (asserted at compile time there; r4 schema's test checks the offsets).
        unsafe impl Wire for $ty {
            fn type_name() -> &'static str {
                type_name_of::<$ty>()
            }
        }
    )*};
}

wire!(
    Reference,
    DriverStatus,
    LoggerStatus,
    ParamEvent,
    ControlRequest,
    ControlResponse,
    ParamRequest,
    ParamResponse
);

/// The schema of a packed tick log.
pub fn tick_log_schema() -> String {
    format!("{}+packed", type_name_of::<TickLog>())
}

fn bytes_of<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: `T: Wire` (or a plain record/command below) has no padding, so all its bytes are
    // initialised; the slice lives as long as the borrow.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

/// # Safety
/// `T` must be a type every bit pattern of which is valid, and `b` exactly its size.
unsafe fn read<T: Copy>(b: &[u8]) -> T {
    debug_assert_eq!(b.len(), size_of::<T>());
    // SAFETY: the caller promises the length and the validity of any bit pattern.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
}

/// Appends `items` as a batch.
pub fn encode_batch<T: Wire>(items: &[T], out: &mut Vec<u8>) {
    for v in items {
        out.extend_from_slice(bytes_of(v));
    }
}

/// One sample as its own message.
pub fn encode<T: Wire>(v: &T) -> Vec<u8> {
    bytes_of(v).to_vec()
}

/// Calls `f` with every sample of a batch, in order; the number of samples.
pub fn decode_batch<T: Wire>(bytes: &[u8], mut f: impl FnMut(&T)) -> Result<usize, WireError> {
    let size = size_of::<T>();
    if !bytes.len().is_multiple_of(size) {
        return Err(WireError::Length {
            name: T::type_name(),
            size,
            got: bytes.len(),
        });
    }
    for chunk in bytes.chunks_exact(size) {
        // SAFETY: `T: Wire`; the chunk is exactly one T.
        f(&unsafe { read::<T>(chunk) });
    }
    Ok(bytes.len() / size)
}

/// Exactly one sample.
pub fn decode_one<T: Wire>(bytes: &[u8]) -> Result<T, WireError> {
    if bytes.len() != size_of::<T>() {
        return Err(WireError::Length {
            name: T::type_name(),
            size: size_of::<T>(),
            got: bytes.len(),
        });
    }
    // SAFETY: `T: Wire`; the length was checked.
    Ok(unsafe { read::<T>(bytes) })
}

/// Checks a message's schema against the type expected.
pub fn check_schema(want: &str, got: Option<&str>) -> Result<(), WireError> {
    if got == Some(want) {
        Ok(())
    } else {
        Err(WireError::Schema {
            want: want.to_string(),
            got: got.map(str::to_string),
        })
    }
}

/// Appends the packed form of `log`.
pub fn pack_tick_log(log: &TickLog, out: &mut Vec<u8>) {
    let (records, commands) = (log.records(), log.commands());
    out.extend_from_slice(&(records.len() as u64).to_le_bytes());
    out.extend_from_slice(&(commands.len() as u64).to_le_bytes());
    for r in records {
        out.extend_from_slice(bytes_of(r));
    }
    for c in commands {
        out.extend_from_slice(bytes_of(c));
    }
}

/// The tick log a packed message holds (unused entries zero, as the driver leaves them).
pub fn unpack_tick_log(bytes: &[u8]) -> Result<TickLog, WireError> {
    let count = |i: usize| {
        bytes.get(i * 8..i * 8 + 8).map_or(u64::MAX, |b| {
            u64::from_le_bytes(b.try_into().unwrap_or([0xff; 8]))
        })
    };
    let (n, n_commands) = (count(0), count(1));
    let (rs, cs) = (size_of::<TickRecord>(), size_of::<Command>());
    let fits = n as usize <= r4_bus::TICKS_PER_LOG && n_commands as usize <= r4_bus::LOG_COMMANDS;
    let want =
        16 + n.saturating_mul(rs as u64) as usize + n_commands.saturating_mul(cs as u64) as usize;
    if !fits || bytes.len() != want {
        return Err(WireError::Packed {
            n,
            n_commands,
            want,
            got: bytes.len(),
        });
    }
    let mut log = TickLog {
        n,
        n_commands,
        ..TickLog::default()
    };
    let (recs, cmds) = bytes[16..].split_at(n as usize * rs);
    for (slot, b) in log.records.iter_mut().zip(recs.chunks_exact(rs)) {
        // SAFETY: TickRecord is State, Truth and a u64: plain data; b is exactly one record.
        *slot = unsafe { read::<TickRecord>(b) };
    }
    for (slot, b) in log.commands.iter_mut().zip(cmds.chunks_exact(cs)) {
        // SAFETY: Command is plain data; b is exactly one command.
        *slot = unsafe { read::<Command>(b) };
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_packed_tick_log_round_trips_and_is_its_valid_entries_only() {
        let mut log = TickLog {
            n: 3,
            n_commands: 5,
            ..TickLog::default()
        };
        for (i, r) in log.records.iter_mut().take(3).enumerate() {
            r.state.tick = 100 + i as u64;
            r.state.q = [0.1 * i as f64; 4];
            r.has_truth = 1;
        }
        for (i, c) in log.commands.iter_mut().take(5).enumerate() {
            c.tick = 100 + i as u64 / 2;
            c.torque = [i as f64; 4];
        }
        let mut b = Vec::new();
        pack_tick_log(&log, &mut b);
        assert_eq!(
            b.len(),
            16 + 3 * size_of::<TickRecord>() + 5 * size_of::<Command>()
        );
        assert!(b.len() < size_of::<TickLog>() / 4);
        assert_eq!(unpack_tick_log(&b).unwrap(), log);
        // Truncated, padded, or counts beyond the arrays: refused with the figures.
        for bad in [&b[..b.len() - 1], &[b.as_slice(), &[0]].concat()[..]] {
            let e = unpack_tick_log(bad).unwrap_err().to_string();
            assert!(e.contains("3 records and 5 commands"), "{e}");
        }
        let mut huge = b.clone();
        huge[..8].copy_from_slice(&1000u64.to_le_bytes());
        assert!(unpack_tick_log(&huge).is_err());
        assert!(unpack_tick_log(&[1, 2]).is_err());
    }

    #[test]
    fn a_batch_is_samples_back_to_back() {
        let refs: Vec<Reference> = (0..4)
            .map(|i| Reference {
                tick: i,
                ..Reference::default()
            })
            .collect();
        let mut b = Vec::new();
        encode_batch(&refs, &mut b);
        let mut got = Vec::new();
        assert_eq!(decode_batch::<Reference>(&b, |r| got.push(*r)).unwrap(), 4);
        assert_eq!(got, refs);
        let e = decode_batch::<Reference>(&b[1..], |_| ())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("r4.Reference.v1") && e.contains("multiple of 224"),
            "{e}"
        );
        assert!(check_schema("r4.Reference.v1", Some("r4.Reference.v1")).is_ok());
        assert!(check_schema("r4.Reference.v1", Some("r4.State.v1")).is_err());
    }
}
