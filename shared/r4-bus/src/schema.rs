//! The bus as a foreign language must mirror it, computed from the Rust definitions
//! ([`crate::layout`]: `offset_of!`, `size_of`; [`crate::services`]: names and QoS): what
//! `r4 schema --json` prints and what a cell's bridge answers at `r4/<cell>/schema`. The
//! Python package's test compares its ctypes mirrors with it field by field.

use crate::layout::{self, MsgDef};
use crate::services::{self, CLAIM_QOS, CLAIM_SUFFIX_PREFIX, Event, Namespace, control_qos, role};
use crate::{ControlRequest, ControlResponse, command_flags, driver_flags, gripper, segment};
use serde_json::{Value, json};

/// The whole schema of a namespace.
pub fn schema(ns: &Namespace) -> Value {
    let topics = services::topics();
    let named: Vec<(MsgDef, Option<&str>)> = layout::all()
        .into_iter()
        .map(|def| {
            let name = match def.name {
                "ControlRequest" => Some(services::type_name_of::<ControlRequest>()),
                "ControlResponse" => Some(services::type_name_of::<ControlResponse>()),
                "ParamRequest" => Some(services::type_name_of::<crate::ParamRequest>()),
                "ParamResponse" => Some(services::type_name_of::<crate::ParamResponse>()),
                n => topics.iter().find(|t| t.def.name == n).map(|t| t.type_name),
            };
            (def, name)
        })
        .collect();
    json!({
        "schema": "r4.bus.schema.v1",
        "namespace": ns.as_str(),
        "types": named.iter().map(|(d, n)| type_json(d, *n)).collect::<Vec<_>>(),
        "topics": topics.iter().map(|t| topic_json(ns, t)).collect::<Vec<_>>(),
        "events": Event::ALL.iter().map(|e| json!({
            "suffix": e.suffix,
            "service": ns.service(e.suffix),
            "max_notifiers": e.qos.max_notifiers,
            "max_listeners": e.qos.max_listeners,
            "max_nodes": e.qos.max_nodes,
        })).collect::<Vec<_>>(),
        "control": {
            "suffix": services::CONTROL_SUFFIX,
            "service": ns.service(services::CONTROL_SUFFIX),
            "request": "ControlRequest",
            "response": "ControlResponse",
            "max_servers": control_qos::MAX_SERVERS,
            "max_clients": control_qos::MAX_CLIENTS,
            "max_nodes": control_qos::MAX_NODES,
            "max_active_requests_per_client": control_qos::MAX_ACTIVE_REQUESTS_PER_CLIENT,
            "max_response_buffer_size": control_qos::MAX_RESPONSE_BUFFER,
            "safe_overflow": true,
        },
        "params": {
            "service": format!("{}/{}{{name}}", ns.as_str(), crate::param::PARAM_SUFFIX_PREFIX),
            "request": "ParamRequest",
            "response": "ParamResponse",
            "max_servers": services::param_qos::MAX_SERVERS,
            "max_clients": services::param_qos::MAX_CLIENTS,
            "max_nodes": services::param_qos::MAX_NODES,
            "max_active_requests_per_client": services::param_qos::MAX_ACTIVE_REQUESTS_PER_CLIENT,
            "max_response_buffer_size": services::param_qos::MAX_RESPONSE_BUFFER,
            "safe_overflow": true,
        },
        "roles": {
            "node": "{namespace}/{role}",
            "claim_service": format!("{{namespace}}/{CLAIM_SUFFIX_PREFIX}{{role}}"),
            "claim": {
                "max_notifiers": CLAIM_QOS.max_notifiers,
                "max_listeners": CLAIM_QOS.max_listeners,
                "max_nodes": CLAIM_QOS.max_nodes,
            },
            "driver": role::DRIVER,
            "trajgen": role::TRAJGEN,
            "logger": role::LOGGER,
            "controller": format!("{}{{name}}", role::CONTROLLER_PREFIX),
        },
        "constants": constants(),
    })
}

fn type_json(d: &MsgDef, type_name: Option<&str>) -> Value {
    json!({
        "name": d.name,
        "type_name": type_name,
        "size": d.size,
        "align": d.align,
        "fields": d.fields.iter().map(|f| json!({
            "name": f.name,
            "offset": f.offset,
            "size": f.size,
            "type": f.type_name(),
            "array_len": f.len,
        })).collect::<Vec<_>>(),
    })
}

fn topic_json(ns: &Namespace, t: &services::TopicSpec) -> Value {
    let q = t.qos;
    json!({
        "type": t.def.name,
        "suffix": t.suffix,
        "service": ns.service(t.suffix),
        "history_size": q.history_size,
        "subscriber_max_buffer_size": q.subscriber_max_buffer_size,
        "subscriber_max_borrowed_samples": services::SUBSCRIBER_MAX_BORROWED,
        "max_publishers": q.max_publishers,
        "max_subscribers": q.max_subscribers,
        "max_nodes": q.max_nodes,
        "safe_overflow": true,
        "ready_event": t.ready.map(|e| e.suffix),
    })
}

fn constants() -> Value {
    json!({
        "N_JOINTS": crate::N_JOINTS,
        "N_DOF": crate::N_DOF,
        "MAX_ESTIMATES": crate::MAX_ESTIMATES,
        "MAX_CONTROLLERS": crate::MAX_CONTROLLERS,
        "NAME_LEN": crate::NAME_LEN,
        "TICKS_PER_LOG": crate::TICKS_PER_LOG,
        "LOG_COMMANDS": crate::LOG_COMMANDS,
        "driver_flags": {
            "HOLD": driver_flags::HOLD,
            "LOCKSTEP": driver_flags::LOCKSTEP,
            "BLENDING": driver_flags::BLENDING,
            "DRIVER_TORQUE_PREV": driver_flags::DRIVER_TORQUE_PREV,
        },
        "command_flags": {
            "ACTIVE": command_flags::ACTIVE,
            "REFERENCE_HELD": command_flags::REFERENCE_HELD,
        },
        "gripper": {"NONE": gripper::NONE, "PICK": gripper::PICK, "PLACE": gripper::PLACE},
        "segment": {"APPROACH": segment::APPROACH, "HOLD": segment::HOLD},
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_and_the_control_payloads_have_a_versioned_type_name() {
        let v = schema(&Namespace::new("lab").unwrap());
        let types = v["types"].as_array().unwrap();
        for t in types {
            let name = t["name"].as_str().unwrap();
            let nested_only = matches!(name, "ControllerEntry" | "SwapRecord" | "TickRecord");
            let tn = t["type_name"].as_str();
            assert_eq!(tn.is_none(), nested_only, "{name}: {tn:?}");
            if let Some(tn) = tn {
                assert!(tn.starts_with(&format!("r4.{name}.v")), "{name}: {tn}");
            }
        }
        assert_eq!(v["topics"][0]["service"], "lab/state");
        assert_eq!(v["topics"][0]["ready_event"], "state_ready");
        assert_eq!(v["constants"]["driver_flags"]["LOCKSTEP"], 2);
        // Every topic's type is described.
        for t in v["topics"].as_array().unwrap() {
            assert!(types.iter().any(|d| d["name"] == t["type"]), "{t}");
        }
    }
}
