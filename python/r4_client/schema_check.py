"""Compares r4_client's mirrors with the bus's one definition, in Rust.

    r4 schema --json > schema.json
    python3 -m r4_client.schema_check schema.json

checks every ctypes mirror of :mod:`r4_client.samples` (size, alignment, iceoryx2 type name,
each field's name, offset, size, element type and array length), every topic's service suffix
and QoS, every event, the parameter and control services, the role spellings and the
constants of :mod:`r4_client.services` against the JSON that ``r4 schema --json`` prints. It
prints one line per difference, naming the type and field, and exits 1 on any: a Rust field
changed without its Python mirror is caught here before iceoryx2 refuses the service at run
time (or, worse, a same-size change goes through and the numbers are read from the wrong
bytes).
"""

import ctypes
import json
import sys
from typing import Any, Dict, List, Optional, Sequence

from . import samples, services

SCHEMA = "r4.bus.schema.v1"


def _compare_types(rust: List[Dict[str, Any]], out: List[str], notes: List[str]) -> None:
    by_name = {t["name"]: t for t in rust}
    for name, py in samples.MIRRORS.items():
        t = by_name.get(name)
        if t is None:
            out.append(f"{name}: mirrored in Python, absent from the Rust schema")
            continue
        for what, ours in (
            ("type_name", py.type_name()),
            ("size", ctypes.sizeof(py)),
            ("align", ctypes.alignment(py)),
        ):
            if t.get(what) != ours:
                out.append(f"{name}: {what} is {t.get(what)!r} in Rust, {ours!r} in Python")
        ours_fields = samples.layout(py)
        theirs = t.get("fields", [])
        ours_names = [f[0] for f in ours_fields]
        theirs_names = [f.get("name") for f in theirs]
        for f in theirs_names:
            if f not in ours_names:
                out.append(f"{name}.{f}: field of the Rust type, missing in Python")
        for f in ours_names:
            if f not in theirs_names:
                out.append(f"{name}.{f}: field in Python, absent from the Rust type")
        common = [f for f in ours_names if f in theirs_names]
        if common != [f for f in theirs_names if f in ours_names]:
            out.append(f"{name}: fields in another order: Rust {theirs_names}, Python {ours_names}")
        rust_fields = {f.get("name"): f for f in theirs}
        for fname, offset, size, elem, n in ours_fields:
            rf = rust_fields.get(fname)
            if rf is None:
                continue
            for what, ours in (
                ("offset", offset),
                ("size", size),
                ("type", elem),
                ("array_len", n),
            ):
                if rf.get(what) != ours:
                    out.append(
                        f"{name}.{fname}: {what} is {rf.get(what)!r} in Rust, {ours!r} in Python"
                    )
    for name in by_name:
        if name not in samples.MIRRORS:
            notes.append(f"{name}: not mirrored in Python (not needed by r4_client)")


def _compare_topics(rust: List[Dict[str, Any]], namespace: str, out: List[str]) -> None:
    by_type = {t.get("type"): t for t in rust}
    for name, topic in services.TOPICS.items():
        t = by_type.get(name)
        if t is None:
            out.append(f"topic {name}: in Python, absent from the Rust schema")
            continue
        q = topic.qos
        ready = topic.ready.suffix if topic.ready else None
        for what, ours in (
            ("suffix", topic.suffix),
            ("service", services.service_name(namespace, topic.suffix)),
            ("history_size", q.history_size),
            ("subscriber_max_buffer_size", q.subscriber_max_buffer_size),
            ("subscriber_max_borrowed_samples", services.SUBSCRIBER_MAX_BORROWED),
            ("max_publishers", q.max_publishers),
            ("max_subscribers", q.max_subscribers),
            ("max_nodes", q.max_nodes),
            ("safe_overflow", services.SAFE_OVERFLOW),
            ("ready_event", ready),
        ):
            if t.get(what) != ours:
                out.append(f"topic {name}: {what} is {t.get(what)!r} in Rust, {ours!r} in Python")
    for name in by_type:
        if name not in services.TOPICS:
            out.append(f"topic {name}: in the Rust schema, missing in Python")


def _compare_events(rust: List[Dict[str, Any]], namespace: str, out: List[str]) -> None:
    by_suffix = {e.get("suffix"): e for e in rust}
    for suffix, event in services.EVENTS.items():
        e = by_suffix.get(suffix)
        if e is None:
            out.append(f"event {suffix}: in Python, absent from the Rust schema")
            continue
        for what, ours in (
            ("service", services.service_name(namespace, suffix)),
            ("max_notifiers", event.qos.max_notifiers),
            ("max_listeners", event.qos.max_listeners),
            ("max_nodes", event.qos.max_nodes),
        ):
            if e.get(what) != ours:
                out.append(f"event {suffix}: {what} is {e.get(what)!r} in Rust, {ours!r} in Python")
    for suffix in by_suffix:
        if suffix not in services.EVENTS:
            out.append(f"event {suffix}: in the Rust schema, missing in Python")


def _compare_params(rust: Optional[Dict[str, Any]], namespace: str, out: List[str]) -> None:
    """The parameter service a Python controller serves: name, types and limits."""
    if rust is None:
        out.append("params: in Python, absent from the Rust schema")
        return
    q = services.PARAMS_QOS
    ours = {
        "service": services.service_name(namespace, services.param_suffix("{name}")),
        "request": samples.ParamRequest.__name__,
        "response": samples.ParamResponse.__name__,
        "max_servers": q.max_servers,
        "max_clients": q.max_clients,
        "max_nodes": q.max_nodes,
        "max_active_requests_per_client": q.max_active_requests_per_client,
        "max_response_buffer_size": q.max_response_buffer_size,
        "safe_overflow": q.safe_overflow,
    }
    _compare_tree("params", rust, ours, out)


def _compare_control(rust: Optional[Dict[str, Any]], namespace: str, out: List[str]) -> None:
    """The driver's control service :mod:`r4_client.control` asks: name, types and limits."""
    if rust is None:
        out.append("control: in Python, absent from the Rust schema")
        return
    q = services.CONTROL_QOS
    ours = {
        "suffix": services.CONTROL_SUFFIX,
        "service": services.service_name(namespace, services.CONTROL_SUFFIX),
        "request": samples.ControlRequest.__name__,
        "response": samples.ControlResponse.__name__,
        "max_servers": q.max_servers,
        "max_clients": q.max_clients,
        "max_nodes": q.max_nodes,
        "max_active_requests_per_client": q.max_active_requests_per_client,
        "max_response_buffer_size": q.max_response_buffer_size,
        "safe_overflow": q.safe_overflow,
    }
    _compare_tree("control", rust, ours, out)


def _compare_tree(what: str, rust: Any, ours: Any, out: List[str]) -> None:
    """Nested objects of plain values: every key on either side, every value equal."""
    if isinstance(rust, dict) and isinstance(ours, dict):
        for k in rust:
            if k not in ours:
                out.append(f"{what}.{k}: in the Rust schema, missing in Python")
        for k in ours:
            if k not in rust:
                out.append(f"{what}.{k}: in Python, absent from the Rust schema")
            else:
                _compare_tree(f"{what}.{k}", rust[k], ours[k], out)
    elif rust != ours:
        out.append(f"{what}: {rust!r} in Rust, {ours!r} in Python")


def differences(schema: Dict[str, Any], notes: Optional[List[str]] = None) -> List[str]:
    """Every difference between the Python mirrors and ``schema`` (the parsed JSON of
    ``r4 schema --json``), one sentence each; empty when they agree."""
    notes = [] if notes is None else notes
    out: List[str] = []
    if schema.get("schema") != SCHEMA:
        return [f"schema: {schema.get('schema')!r}, this checker reads {SCHEMA!r}"]
    namespace = schema.get("namespace", services.DEFAULT_NAMESPACE)
    _compare_types(schema.get("types", []), out, notes)
    _compare_topics(schema.get("topics", []), namespace, out)
    _compare_events(schema.get("events", []), namespace, out)
    _compare_tree("roles", schema.get("roles", {}), services.ROLES, out)
    _compare_tree("constants", schema.get("constants", {}), samples.CONSTANTS, out)
    _compare_params(schema.get("params"), namespace, out)
    _compare_control(schema.get("control"), namespace, out)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: one argument, the JSON file (``-`` for standard input)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) != 1 or argv[0] in ("-h", "--help"):
        print("usage: python3 -m r4_client.schema_check SCHEMA.json  (from `r4 schema --json`)")
        return 2
    try:
        if argv[0] == "-":
            schema = json.load(sys.stdin)
        else:
            with open(argv[0], encoding="utf-8") as f:
                schema = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        print(f"cannot read the schema {argv[0]}: {e}", file=sys.stderr)
        return 2
    notes: List[str] = []
    diffs = differences(schema, notes)
    for n in notes:
        print(f"note: {n}")
    for d in diffs:
        print(f"DIFFERENT {d}")
    if diffs:
        print(
            f"{len(diffs)} difference(s) between r4_client and the Rust bus: update "
            "python/r4_client/samples.py or services.py to match shared/r4-bus"
        )
        return 1
    print(
        f"r4_client matches the Rust bus: {len(samples.MIRRORS)} types, "
        f"{len(services.TOPICS)} topics, {len(services.EVENTS)} events, roles and constants"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
