//! The MCAP format of r4 logs: one `ros2msg` schema per sample type and `cdr` messages, so
//! Foxglove, PlotJuggler and the Python `mcap-ros2-support` decoder read them with no plug-in.
//!
//! # Why the CDR body is the sample's own bytes
//!
//! A CDR message is the 4-byte encapsulation header `00 01 00 00` (little-endian CDR) followed
//! by the fields in order, each aligned to its own size counted from the byte after the header.
//! Every r4 sample is `#[repr(C)]` with only 8-byte fields and byte arrays whose length is a
//! multiple of 8 (`r4-bus` asserts the sizes at compile time), so every field already sits at
//! an offset that is a multiple of its alignment and there is no padding: the CDR encoding is
//! the header plus the struct's bytes, and decoding is the reverse. Fixed-size arrays carry no
//! length prefix in CDR. The test `schemas_match_the_rust_layout` walks each schema with the
//! CDR alignment rule and compares every field's offset and size with `offset_of!`.
//!
//! # One description per type
//!
//! `r4_bus::layout` describes each sample once, as field names and Rust types checked by the
//! compiler, with offsets from `offset_of!`; the schema text, the CDR walk and the test all
//! derive from that description (and so does `r4 schema --json`).

use std::collections::BTreeMap;
use std::mem::size_of;

use r4_bus::services::Topic;
use r4_bus::{
    Command, DriverStatus, LoggerStatus, ParamEvent, Reference, SafetyEvent, State, Truth,
};

#[cfg(not(target_endian = "little"))]
compile_error!(
    "r4 logs are little-endian CDR made of the samples' own bytes: a big-endian host would have to swap every field"
);

/// The ROS package the schemas belong to (`r4_msgs/msg/State`).
pub const PACKAGE: &str = "r4_msgs";
pub const SCHEMA_ENCODING: &str = "ros2msg";
pub const MESSAGE_ENCODING: &str = "cdr";
/// CDR encapsulation: representation CDR_LE, options 0.
pub const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// MCAP profile written in the header: the ROS 2 profile is what `ros2msg` + `cdr` imply.
pub const PROFILE: &str = "ros2";
/// Name of the metadata record written at the start of each file (what was logged).
pub const META_LOG: &str = "r4_log";
/// Name of the metadata record written when a file is closed (what was written and lost).
pub const META_LOGGER: &str = "r4_logger";

pub use r4_bus::layout::{
    Field, Kind, MsgDef, Prim, command, controller_entry, driver_status, logger_status,
    param_event, reference, safety_event, state, truth,
};

/// The ROS 2 name of a primitive.
pub fn ros_name(p: Prim) -> &'static str {
    match p {
        Prim::U8 => "uint8",
        Prim::U64 => "uint64",
        Prim::F64 => "float64",
    }
}

/// The full schema name of a message type (`r4_msgs/msg/State`).
pub fn schema_name(def: &MsgDef) -> String {
    format!("{PACKAGE}/msg/{}", def.name)
}

fn field_type(f: &Field) -> String {
    let base = match f.kind {
        Kind::Prim(p) => ros_name(p).to_string(),
        Kind::Msg(d) => d().name.to_string(),
    };
    match f.len {
        Some(n) => format!("{base}[{n}]"),
        None => base,
    }
}

fn push_fields(def: &MsgDef, out: &mut String) {
    for f in &def.fields {
        out.push_str(&field_type(f));
        out.push(' ');
        out.push_str(f.name);
        out.push('\n');
    }
}

fn nested(def: &MsgDef, found: &mut BTreeMap<&'static str, MsgDef>) {
    for f in &def.fields {
        if let Kind::Msg(d) = f.kind {
            let d = d();
            nested(&d, found);
            found.entry(d.name).or_insert(d);
        }
    }
}

/// The `ros2msg` schema text: the fields, then each nested type after a line of 80 `=` and
/// `MSG: r4_msgs/Type` (the layout rosbag2 writes and Foxglove and mcap-ros2-support parse).
pub fn schema_text(def: &MsgDef) -> String {
    let mut out = String::new();
    push_fields(def, &mut out);
    let mut found = BTreeMap::new();
    nested(def, &mut found);
    for d in found.values() {
        out.push_str(&"=".repeat(80));
        out.push('\n');
        out.push_str(&format!("MSG: {PACKAGE}/{}\n", d.name));
        push_fields(d, &mut out);
    }
    out
}

/// A sample type that is logged.
///
/// # Safety
///
/// Implementors are `#[repr(C)]`, have no padding, and every bit pattern is a valid value
/// (only `u64`, `f64` and byte arrays, possibly nested): [`encode`] reads their bytes and
/// [`decode`] builds them from arbitrary bytes.
pub unsafe trait Sample: Copy + Default {
    fn def() -> MsgDef;
    /// The tick the sample belongs to (its log time is tick × Δt).
    fn tick(&self) -> u64;
}

macro_rules! sample {
    ($ty:ty, $def:ident) => {
        // SAFETY: r4-bus declares these `#[repr(C)]` of u64/f64/byte arrays only and asserts
        // at compile time that their size is the sum of their fields (no padding);
        // `schemas_match_the_rust_layout` checks the field offsets.
        unsafe impl Sample for $ty {
            fn def() -> MsgDef {
                $def()
            }
            fn tick(&self) -> u64 {
                self.tick
            }
        }
    };
}
sample!(State, state);
sample!(Reference, reference);
sample!(Command, command);
sample!(Truth, truth);
sample!(DriverStatus, driver_status);
sample!(LoggerStatus, logger_status);
sample!(ParamEvent, param_event);
sample!(SafetyEvent, safety_event);

/// The MCAP topic of a sample type in a namespace: `/{namespace}/{service suffix}`.
pub fn topic<T: Topic>(namespace: &str) -> String {
    format!("/{namespace}/{}", T::SUFFIX)
}

/// Appends the CDR message of `sample` (header, then the sample's bytes) to `out`.
pub fn encode<T: Sample>(sample: &T, out: &mut Vec<u8>) {
    out.extend_from_slice(&CDR_HEADER);
    // SAFETY: `Sample` promises no padding, so all size_of::<T>() bytes are initialised.
    let bytes =
        unsafe { std::slice::from_raw_parts((sample as *const T).cast::<u8>(), size_of::<T>()) };
    out.extend_from_slice(bytes);
}

/// A message that is not the CDR of the sample its channel names.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("a {name} message must be {want} bytes, this one is {got}")]
    Length {
        name: &'static str,
        want: usize,
        got: usize,
    },
    #[error("a {name} message does not start with the little-endian CDR header 00 01 00 00")]
    Header { name: &'static str },
}

/// The sample in a CDR message written by [`encode`].
pub fn decode<T: Sample>(data: &[u8]) -> Result<T, DecodeError> {
    let want = CDR_HEADER.len() + size_of::<T>();
    if data.len() != want {
        return Err(DecodeError::Length {
            name: T::def().name,
            want,
            got: data.len(),
        });
    }
    if data[..4] != CDR_HEADER {
        return Err(DecodeError::Header {
            name: T::def().name,
        });
    }
    let mut value = T::default();
    // SAFETY: `Sample` promises every bit pattern is valid; the length was checked.
    unsafe {
        std::ptr::copy_nonoverlapping(
            data[4..].as_ptr(),
            (&mut value as *mut T).cast::<u8>(),
            size_of::<T>(),
        );
    }
    Ok(value)
}

/// Any decoded r4 message. Readers hand one at a time to a callback by reference, so the size
/// of the largest variant (DriverStatus, 848 bytes) costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum Decoded {
    State(State),
    Reference(Reference),
    Command(Command),
    Truth(Truth),
    DriverStatus(DriverStatus),
    LoggerStatus(LoggerStatus),
    /// A live gain change (`/r4/events`).
    ParamEvent(ParamEvent),
    /// A safety stop or reset (`/r4/events` too, a channel of its own schema).
    SafetyEvent(SafetyEvent),
}

/// Decodes a message by its channel's schema name; `None` for a schema r4 does not know.
pub fn decode_any(schema: &str, data: &[u8]) -> Option<Result<Decoded, DecodeError>> {
    let short = schema.strip_prefix(PACKAGE)?.strip_prefix("/msg/")?;
    Some(match short {
        "State" => decode::<State>(data).map(Decoded::State),
        "Reference" => decode::<Reference>(data).map(Decoded::Reference),
        "Command" => decode::<Command>(data).map(Decoded::Command),
        "Truth" => decode::<Truth>(data).map(Decoded::Truth),
        "DriverStatus" => decode::<DriverStatus>(data).map(Decoded::DriverStatus),
        "LoggerStatus" => decode::<LoggerStatus>(data).map(Decoded::LoggerStatus),
        "ParamEvent" => decode::<ParamEvent>(data).map(Decoded::ParamEvent),
        "SafetyEvent" => decode::<SafetyEvent>(data).map(Decoded::SafetyEvent),
        _ => return None,
    })
}

/// Every logged message type, for tests and tools.
pub fn all_defs() -> Vec<MsgDef> {
    vec![
        state(),
        reference(),
        command(),
        truth(),
        driver_status(),
        logger_status(),
        param_event(),
        safety_event(),
    ]
}

/// The CDR offset and size of every primitive (array) in a message, walking the schema with
/// CDR's rule (each primitive aligned to its size, counted from after the header); paths
/// name nested elements (`controllers[3].name`).
pub fn cdr_layout(def: &MsgDef) -> Vec<(String, usize, usize)> {
    fn walk(def: &MsgDef, prefix: &str, pos: &mut usize, out: &mut Vec<(String, usize, usize)>) {
        for f in &def.fields {
            let path = format!("{prefix}{}", f.name);
            match f.kind {
                Kind::Prim(p) => {
                    *pos = pos.div_ceil(p.size()) * p.size();
                    let size = p.size() * f.len.unwrap_or(1);
                    out.push((path, *pos, size));
                    *pos += size;
                }
                Kind::Msg(d) => {
                    let d = d();
                    match f.len {
                        Some(n) => {
                            for i in 0..n {
                                walk(&d, &format!("{path}[{i}]."), pos, out);
                            }
                        }
                        None => walk(&d, &format!("{path}."), pos, out),
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    let mut pos = 0;
    walk(def, "", &mut pos, &mut out);
    out
}

/// The same list from the Rust layout (`offset_of!`), to compare with [`cdr_layout`].
pub fn rust_layout(def: &MsgDef) -> Vec<(String, usize, usize)> {
    r4_bus::layout::flatten(def)
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_bus::Name;
    use std::mem::offset_of;

    #[test]
    fn schemas_match_the_rust_layout() {
        for def in all_defs() {
            let cdr = cdr_layout(&def);
            let rust = rust_layout(&def);
            assert_eq!(
                cdr, rust,
                "{}: the CDR walk of the schema and the Rust layout differ",
                def.name
            );
            // That the description covers the struct with no gap is r4_bus::layout's own test.
        }
    }

    #[test]
    fn schema_text_is_ros2msg_with_the_nested_type_after_the_separator() {
        let text = schema_text(&driver_status());
        assert!(
            text.starts_with("uint64 tick\nfloat64 t\nuint64 mode\nuint8[32] active\n"),
            "{text}"
        );
        assert!(
            text.contains("\nControllerEntry[8] controllers\n"),
            "{text}"
        );
        let sep = format!(
            "{}\nMSG: r4_msgs/ControllerEntry\nuint8[32] name\nuint64 state\n",
            "=".repeat(80)
        );
        assert!(text.contains(&sep), "{text}");
        assert_eq!(schema_name(&state()), "r4_msgs/msg/State");
        assert!(!schema_text(&state()).contains("MSG:"));
    }

    #[test]
    fn encoding_is_the_header_and_the_bytes_and_decodes_back() {
        let s = State {
            tick: 7,
            t: 7e-4,
            q: [1.0, -2.0, 3.5, 0.25],
            active: Name::new("adaptive").unwrap(),
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode(&s, &mut buf);
        assert_eq!(buf.len(), 4 + size_of::<State>());
        assert_eq!(buf[..4], CDR_HEADER);
        assert_eq!(buf[4..12], 7u64.to_le_bytes());
        assert_eq!(buf[12..20], 7e-4f64.to_le_bytes());
        let off = 4 + offset_of!(State, active);
        assert_eq!(&buf[off..off + 8], b"adaptive");
        assert_eq!(decode::<State>(&buf).unwrap(), s);
        assert!(decode::<State>(&buf[..100]).is_err());
        let mut d = DriverStatus {
            n_controllers: 1,
            ..Default::default()
        };
        d.controllers[0].last_tick = 99;
        buf.clear();
        encode(&d, &mut buf);
        match decode_any("r4_msgs/msg/DriverStatus", &buf) {
            Some(Ok(Decoded::DriverStatus(back))) => assert_eq!(back, d),
            other => panic!("{other:?}"),
        }
        assert!(decode_any("geometry_msgs/msg/Point", &buf).is_none());
    }

    #[test]
    fn topics_follow_the_services() {
        assert_eq!(topic::<State>("r4"), "/r4/state");
        assert_eq!(topic::<DriverStatus>("lab"), "/lab/driver_status");
        assert_eq!(topic::<LoggerStatus>("r4"), "/r4/logger_status");
    }
}
