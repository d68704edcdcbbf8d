"""Checks an r4 log with the independent Python MCAP readers (PyPI: mcap, mcap-ros2-support).

Usage: check_mcap.py FILE.mcap NAMESPACE

Prints one JSON object. Exits 1 when a structural check fails (CRCs, decoding, log times,
consecutive State ticks); the caller compares the numbers (ticks, RMSE) with r4's own.

What it checks:
- CRCs: the whole file is read once with the stream reader and once with the seeking reader,
  both with CRC validation on (chunk CRCs, data and summary section CRCs);
- every channel decodes with the ros2msg schema by field name (mcap_ros2's DecoderFactory);
- /{ns}/state has exactly one message per driver tick, ticks consecutive, in each driver run
  (a State's driver_epoch names its run);
- every message's log_time and publish_time equal its tick x dt (100 000 ns unless a third
  argument gives dt in ns) plus its driver run's offset: 0 for the first run; a later run
  (a restarted driver, its ticks from 0 again) has one offset for all its States, and begins
  after the run before it ends. Every other message's offset is one of the runs'; it says
  which run the message belongs to. Listed as "runs", with each run's References and the
  ticks it has no Reference for;
- the logger's metadata records (the last of each name), listed as "metadata";
- /{ns}/events decoded by field name: the live gain changes (schema ParamEvent) listed as
  "events", the safety stops and resets (schema SafetyEvent, a channel of its own on the same
  topic) as "safety_events";
- the RMSE of x_d - x over the reference segments 1..=4, recomputed from decoded messages.
  As in r4, tick k counts once State(k+1) is logged (the last State only closes the one
  before it), and the Reference of the newest plan wins when two plans cover a tick.
"""

import json
import math
import sys

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

DT_NS = 100_000


def main() -> int:
    path, ns = sys.argv[1], sys.argv[2]
    dt_ns = int(sys.argv[3]) if len(sys.argv) > 3 else DT_NS
    out = {"file": path, "failures": []}
    fail = out["failures"].append

    # 1. CRCs, record by record.
    with open(path, "rb") as f:
        records = sum(1 for _ in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records)
    out["records"] = records

    # 2. Decode everything by field name. States and References are keyed by
    # (log-time offset, tick): the offset tells the driver run.
    states = {}
    refs = {}
    counts = {}
    log_time_bad = 0
    offsets = {}  # offset -> set of topics seen with it
    runs = []  # per driver epoch, in file order: [epoch, offset, first_tick, last_tick, states]
    first_fields = {}
    events = []
    safety_events = []
    finite = lambda v: v if math.isfinite(v) else None
    text = lambda b: bytes(b).rstrip(b"\0").decode()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        out["schemas"] = sorted(s.name for s in summary.schemas.values())
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            tick = msg.tick
            offset = message.log_time - tick * dt_ns
            if offset < 0 or message.publish_time != message.log_time:
                log_time_bad += 1
            offsets.setdefault(offset, set()).add(topic)
            if topic == f"/{ns}/state":
                run = next((r for r in runs if r[0] == msg.driver_epoch), None)
                if run is None:
                    if runs and offset <= runs[-1][1] + runs[-1][3] * dt_ns - tick * dt_ns:
                        fail(f"driver run {msg.driver_epoch} (offset {offset} ns) does not begin after the run before it")
                    run = [msg.driver_epoch, offset, tick, tick, 0]
                    runs.append(run)
                elif offset != run[1]:
                    log_time_bad += 1
                run[2], run[3], run[4] = min(run[2], tick), max(run[3], tick), run[4] + 1
                if (offset, tick) in states:
                    fail(f"State tick {tick} appears twice")
                states[(offset, tick)] = (msg.x[0], msg.x[1], msg.x[2])
            elif topic == f"/{ns}/events" and schema.name.endswith("/SafetyEvent"):
                safety_events.append({"tick": msg.tick, "t": msg.t, "event": msg.event, "kind": text(msg.kind_name),
                                      "joint": msg.joint, "value": finite(msg.value), "limit": finite(msg.limit),
                                      "category": msg.category, "stops": msg.stops, "text": text(msg.text)})
            elif topic == f"/{ns}/events":
                events.append({"tick": msg.tick, "t": msg.t, "controller": text(msg.controller), "key": text(msg.key),
                               "old": msg.old, "new": msg.new, "ramp_ticks": msg.ramp_ticks, "origin": text(msg.origin)})
            elif topic == f"/{ns}/reference":
                old = refs.get((offset, tick))
                if old is None or msg.plan_epoch >= old[0]:
                    refs[(offset, tick)] = (msg.plan_epoch, msg.segment, (msg.x_d[0], msg.x_d[1], msg.x_d[2]))
            if topic not in first_fields:
                # Fields by name, nested ones too: what Foxglove shows.
                if topic.endswith("/state"):
                    first_fields[topic] = {"tick": msg.tick, "q": list(msg.q), "active": bytes(msg.active).rstrip(b"\0").decode()}
                elif topic.endswith("/reference"):
                    first_fields[topic] = {"tick": msg.tick, "x_d": list(msg.x_d), "segment": msg.segment}
                elif topic.endswith("/command"):
                    first_fields[topic] = {"tick": msg.tick, "controller": bytes(msg.controller).rstrip(b"\0").decode(), "n_estimates": msg.n_estimates}
                elif topic.endswith("/truth"):
                    first_fields[topic] = {"tick": msg.tick, "m_tot": msg.m_tot}
                elif topic.endswith("/driver_status"):
                    first_fields[topic] = {"tick": msg.tick, "n_controllers": msg.n_controllers, "controllers0_name": bytes(msg.controllers[0].name).rstrip(b"\0").decode()}
                elif topic.endswith("/logger_status"):
                    first_fields[topic] = {"tick": msg.tick, "lost_total": msg.lost_total}
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    out["messages"] = counts
    out["events"] = events
    out["safety_events"] = safety_events
    out["fields"] = first_fields
    out["runs"] = [{"driver_epoch": r[0], "offset_ns": r[1], "first_tick": r[2], "last_tick": r[3], "states": r[4],
                    "references": sum(1 for (o, _) in refs if o == r[1]),
                    "ticks_without_reference": sum(1 for k in range(r[2], r[3] + 1) if (r[1], k) not in refs)}
                   for r in runs]
    if runs and runs[0][1] != 0:
        fail(f"the first driver run's log times are shifted by {runs[0][1]} ns")
    run_offsets = {r[1] for r in runs}
    strays = {o: sorted(t) for o, t in offsets.items() if o not in run_offsets}
    log_time_bad += sum(1 for _ in strays)
    out["log_time_mismatches"] = log_time_bad
    if log_time_bad:
        fail(f"{log_time_bad} messages (or offsets) whose log or publish time is not tick x {dt_ns} ns plus a driver run's offset: {strays}")
    for suffix in ["state", "reference", "command", "truth", "driver_status"]:
        if f"/{ns}/{suffix}" not in counts:
            fail(f"no message on /{ns}/{suffix}")

    # 3. One State per tick, consecutive, in each run.
    out["state_messages"] = counts.get(f"/{ns}/state", 0)
    out["first_tick"] = runs[0][2] if runs else None
    out["last_tick"] = runs[-1][3] if runs else None
    consecutive = bool(runs) and all(r[3] - r[2] + 1 == r[4] for r in runs)
    consecutive = consecutive and sum(r[4] for r in runs) == out["state_messages"]
    out["consecutive"] = consecutive
    if not consecutive:
        fail("State ticks are not one per tick and consecutive")

    # 4. RMSE over the moves, from the decoded messages (each run's last State closes the
    # tick before it).
    sum_sq = [0.0, 0.0, 0.0]
    n = 0
    closed = [(r[1], k) for r in runs for k in range(r[2], r[3])]
    for k in closed:
        if k not in states:
            continue
        r = refs.get(k)
        if r is None or not 1 <= r[1] <= 4:
            continue
        x = states[k]
        for i in range(3):
            e = r[2][i] - x[i]
            sum_sq[i] += e * e
        n += 1
    rmse = [math.sqrt(s / n) if n else 0.0 for s in sum_sq]
    out["tracked_ticks"] = n
    out["rmse_m"] = {"x": rmse[0], "y": rmse[1], "z": rmse[2], "total": math.sqrt(sum(v * v for v in rmse))}
    print(json.dumps(out))
    return 1 if out["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
