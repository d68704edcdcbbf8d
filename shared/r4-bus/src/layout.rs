//! The layout of every sample type, described once and measured by the compiler: each field's
//! name, element type, array length, `offset_of!` and `size_of`. Three readers derive from it:
//! the log's `ros2msg` schemas (r4-log), `r4 schema --json` (the definition foreign languages
//! check their mirrors against: the Python package's test compares every field), and the tests
//! below, which prove each description covers its struct with no gap.
//!
//! [`msg_def!`] takes field names and Rust types; a projection closure of each declared type
//! must compile, so a description cannot name a field the struct lacks or give it another type.
//! A field the struct has and the description omits leaves a gap, which the tests find.

use std::mem::{align_of, offset_of, size_of};

use crate::control::{ControlRequest, ControlResponse};
use crate::samples::{
    Command, ControllerEntry, DriverStatus, LoggerStatus, NAME_LEN, Name, Reference, State,
    SwapRecord, TickLog, TickRecord, Truth,
};

/// An element type that is not itself a structure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prim {
    U8,
    U64,
    F64,
}

impl Prim {
    /// The name `r4 schema` prints (`u8`, `u64`, `f64`).
    pub fn name(self) -> &'static str {
        match self {
            Prim::U8 => "u8",
            Prim::U64 => "u64",
            Prim::F64 => "f64",
        }
    }

    pub fn size(self) -> usize {
        match self {
            Prim::U8 => 1,
            Prim::U64 | Prim::F64 => 8,
        }
    }
}

/// What a field holds: a primitive, or a nested structure.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    Prim(Prim),
    Msg(fn() -> MsgDef),
}

/// One field of a structure, with its place in the Rust struct.
#[derive(Clone, Debug)]
pub struct Field {
    pub name: &'static str,
    pub kind: Kind,
    /// Fixed array length; `None` for a single value.
    pub len: Option<usize>,
    /// `offset_of!` in the Rust struct.
    pub offset: usize,
    /// `size_of` of the field's Rust type.
    pub size: usize,
}

impl Field {
    /// The element type's name: a primitive's, or the nested structure's.
    pub fn type_name(&self) -> &'static str {
        match self.kind {
            Kind::Prim(p) => p.name(),
            Kind::Msg(d) => d().name,
        }
    }
}

/// A structure: its short name (`State`), Rust size and alignment, and its fields in order.
#[derive(Clone, Debug)]
pub struct MsgDef {
    pub name: &'static str,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<Field>,
}

/// How a Rust field type is described: element kind and array length.
pub trait FieldType {
    const KIND: Kind;
    const LEN: Option<usize>;
}

impl FieldType for u64 {
    const KIND: Kind = Kind::Prim(Prim::U64);
    const LEN: Option<usize> = None;
}
impl FieldType for f64 {
    const KIND: Kind = Kind::Prim(Prim::F64);
    const LEN: Option<usize> = None;
}
impl FieldType for u8 {
    const KIND: Kind = Kind::Prim(Prim::U8);
    const LEN: Option<usize> = None;
}
/// A controller name travels as its 32 zero-padded UTF-8 bytes.
impl FieldType for Name {
    const KIND: Kind = Kind::Prim(Prim::U8);
    const LEN: Option<usize> = Some(NAME_LEN);
}
/// Arrays of scalars or of structures (no arrays of arrays: no sample has one).
impl<T: FieldType, const N: usize> FieldType for [T; N] {
    const KIND: Kind = T::KIND;
    const LEN: Option<usize> = Some(N);
}

/// Describes a `#[repr(C)]` structure once:
/// `msg_def!(fn_name, Type, "Name", { field: RustType, ... })`; the structure can then be a
/// field of another (`impl FieldType`).
macro_rules! msg_def {
    ($fn_name:ident, $ty:ty, $name:literal, { $($field:ident : $fty:ty),* $(,)? }) => {
        #[doc = concat!("The description of `", stringify!($ty), "`.")]
        pub fn $fn_name() -> MsgDef {
            // Each declared type must be the struct field's type, or this does not compile.
            $( let _: fn(&$ty) -> &$fty = |s| &s.$field; )*
            MsgDef {
                name: $name,
                size: size_of::<$ty>(),
                align: align_of::<$ty>(),
                fields: vec![$(Field {
                    name: stringify!($field),
                    kind: <$fty as FieldType>::KIND,
                    len: <$fty as FieldType>::LEN,
                    offset: offset_of!($ty, $field),
                    size: size_of::<$fty>(),
                }),*],
            }
        }

        impl FieldType for $ty {
            const KIND: Kind = Kind::Msg($fn_name);
            const LEN: Option<usize> = None;
        }
    };
}

msg_def!(state, State, "State", {
    tick: u64, t: f64, q: [f64; 4], q_dot: [f64; 4], x: [f64; 3], x_dot: [f64; 3],
    torque_prev: [f64; 4], active: Name, active_since: u64, next_active: Name, switch_tick: u64,
    driver_flags: u64, driver_epoch: u64,
});

msg_def!(reference, Reference, "Reference", {
    tick: u64, t: f64, x_d: [f64; 3], x_dot_d: [f64; 3], x_ddot_d: [f64; 3], q_d: [f64; 4],
    q_dot_d: [f64; 4], q_ddot_d: [f64; 4], segment: u64, cycle: u64, gripper: u64,
    plan_epoch: u64, plan_end_tick: u64,
});

msg_def!(command, Command, "Command", {
    tick: u64, t: f64, torque: [f64; 4], controller: Name, estimates: [f64; 12],
    n_estimates: u64, flags: u64, compute_ns: u64, gripper: u64,
});

msg_def!(truth, Truth, "Truth", {
    tick: u64, t: f64, x: [f64; 3], x_dot: [f64; 3], q: [f64; 4], m_tot: f64, i_tot: f64,
    payload: f64,
});

msg_def!(controller_entry, ControllerEntry, "ControllerEntry", {
    name: Name, state: u64, consecutive_valid: u64, last_tick: u64, rejected: u64,
    last_reject: u64,
});

msg_def!(driver_status, DriverStatus, "DriverStatus", {
    tick: u64, t: f64, mode: u64, active: Name, fallback: u64, missed_ticks: u64,
    rejected_commands: u64, saturated_commands: u64, jitter_p50_ns: u64, jitter_p99_ns: u64,
    jitter_p999_ns: u64, jitter_max_ns: u64, latency_p50_ns: u64, latency_p99_ns: u64,
    latency_p999_ns: u64, latency_max_ns: u64, overruns: u64, driver_epoch: u64,
    last_swap_tick: u64, last_swap_from: Name, last_swap_to: Name, last_swap_step_nm: f64,
    max_tracking_step_nm: f64, last_loss_to_hold_ticks: u64, backend: u64, bus_slaves: u64,
    bus_cycles: u64, bus_wkc_errors: u64, bus_faults: u64, fault_kind: u64, fault_slave: u64,
    fault_code: u64, fault_tick: u64, safety_state: u64, safety_kind: u64,
    safety_joint: u64, safety_value: f64, safety_limit: f64, safety_tick: u64,
    safety_category: u64, safety_stops: u64, n_swaps: u64, swaps_refused: u64, rollbacks: u64,
    swaps: [SwapRecord; 8], n_controllers: u64,
    controllers: [ControllerEntry; 8],
});

msg_def!(swap_record, SwapRecord, "SwapRecord", {
    tick: u64, from: Name, to: Name, outcome: u64, reason: u64, figure: f64, bound: f64,
    joint: u64, shadow_max_diff_nm: f64, shadow_joint: u64, shadow_ticks: u64,
    rollback_tick: u64,
});

msg_def!(logger_status, LoggerStatus, "LoggerStatus", {
    tick: u64, t: f64, started_tick: u64, samples_written: u64, lost_state: u64,
    lost_reference: u64, lost_command: u64, lost_truth: u64, lost_driver_status: u64,
    lost_total: u64, skipped: u64, bytes_written: u64, file_index: u64, file_name_hash: u64,
    writer_backlog: u64, logger_epoch: u64,
});

msg_def!(tick_record, TickRecord, "TickRecord", {
    state: State, truth: Truth, has_truth: u64,
});

msg_def!(tick_log, TickLog, "TickLog", {
    n: u64, n_commands: u64, records: [TickRecord; crate::samples::TICKS_PER_LOG],
    commands: [Command; crate::samples::LOG_COMMANDS],
});

msg_def!(control_request, ControlRequest, "ControlRequest", {
    kind: u64, name: Name, blend_ticks: u64, payload_kg: f64, force: u64, deadline_ns: u64,
    timeout_ns: u64, category: u64,
});

msg_def!(control_response, ControlResponse, "ControlResponse", {
    ok: u64, refusal: u64, kind: u64, switch_tick: u64, torque_step_max_abs: f64,
    torque_step: [f64; 4], message: [u8; crate::control::MESSAGE_LEN], status: DriverStatus,
});

msg_def!(param_request, crate::param::ParamRequest, "ParamRequest", {
    op: u64, index: u64, key: Name, value: f64, ramp_ticks: u64, origin: Name,
});

msg_def!(param_response, crate::param::ParamResponse, "ParamResponse", {
    ok: u64, refusal: u64, op: u64, count: u64, index: u64, key: Name, unit: Name, value: f64,
    target: f64, min: f64, max: f64, configured: f64, old: f64, applied_tick: u64,
    taken_tick: u64, ramp_ticks: u64, message: [u8; crate::param::PARAM_MESSAGE_LEN],
});

msg_def!(param_event, crate::param::ParamEvent, "ParamEvent", {
    tick: u64, t: f64, controller: Name, key: Name, old: f64, new: f64, ramp_ticks: u64,
    origin: Name, seq: u64,
});

msg_def!(safety_event, crate::samples::SafetyEvent, "SafetyEvent", {
    tick: u64, t: f64, event: u64, kind: u64, kind_name: Name, joint: u64, value: f64,
    limit: f64, category: u64, stops: u64, driver_epoch: u64, text: [u8; 128],
});

/// Every structure that crosses the bus, samples first, then the nested-only ones.
pub fn all() -> Vec<MsgDef> {
    vec![
        state(),
        reference(),
        command(),
        truth(),
        driver_status(),
        logger_status(),
        tick_log(),
        param_event(),
        control_request(),
        control_response(),
        param_request(),
        param_response(),
        controller_entry(),
        swap_record(),
        tick_record(),
    ]
}

/// Every primitive (array) of a structure at its offset from the struct's start, with its
/// size; paths name nested elements (`controllers[3].name`).
pub fn flatten(def: &MsgDef) -> Vec<(String, usize, usize)> {
    fn walk(def: &MsgDef, prefix: &str, base: usize, out: &mut Vec<(String, usize, usize)>) {
        for f in &def.fields {
            let path = format!("{prefix}{}", f.name);
            match f.kind {
                Kind::Prim(_) => out.push((path, base + f.offset, f.size)),
                Kind::Msg(d) => {
                    let d = d();
                    match f.len {
                        Some(n) => {
                            for i in 0..n {
                                let at = base + f.offset + i * d.size;
                                walk(&d, &format!("{path}[{i}]."), at, out);
                            }
                        }
                        None => walk(&d, &format!("{path}."), base + f.offset, out),
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(def, "", 0, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_description_covers_its_struct_with_no_gap_and_true_sizes() {
        // and the one only a log holds
        for def in all().into_iter().chain([safety_event()]) {
            let mut end = 0;
            for (path, off, size) in flatten(&def) {
                assert_eq!(off, end, "{}: a gap or overlap before {path}", def.name);
                end = off + size;
            }
            assert_eq!(
                end, def.size,
                "{}: described {end} of {} bytes",
                def.name, def.size
            );
            for f in &def.fields {
                let elem = match f.kind {
                    Kind::Prim(p) => p.size(),
                    Kind::Msg(d) => d().size,
                };
                assert_eq!(f.size, elem * f.len.unwrap_or(1), "{}.{}", def.name, f.name);
                assert_eq!(
                    f.offset % elem.min(8),
                    0,
                    "{}.{} misaligned",
                    def.name,
                    f.name
                );
            }
            assert_eq!(def.align, 8, "{}: every sample is 8-byte aligned", def.name);
        }
    }

    #[test]
    fn a_description_names_nested_types_and_arrays() {
        let d = driver_status();
        let c = d.fields.iter().find(|f| f.name == "controllers").unwrap();
        assert_eq!((c.type_name(), c.len), ("ControllerEntry", Some(8)));
        let s = state();
        let active = s.fields.iter().find(|f| f.name == "active").unwrap();
        assert_eq!(
            (active.type_name(), active.len, active.offset),
            ("u8", Some(NAME_LEN), offset_of!(State, active))
        );
        assert_eq!(s.size, 256);
    }
}
