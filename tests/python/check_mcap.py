"""Checks an r4 log with the independent Python MCAP readers (PyPI: mcap, mcap-ros2-support).

Usage: check_mcap.py FILE.mcap NAMESPACE

Prints one JSON object. Exits 1 when a structural check fails (CRCs, decoding, log times,
consecutive State ticks); the caller compares the numbers (ticks, RMSE) with r4's own.

What it checks:
- CRCs: the whole file is read once with the stream reader and once with the seeking reader,
  both with CRC validation on (chunk CRCs, data and summary section CRCs);
- every channel decodes with the ros2msg schema by field name (mcap_ros2's DecoderFactory);
- /{ns}/state has exactly one message per driver tick, ticks consecutive;
- every message's log_time and publish_time equal its tick x dt (100 000 ns unless a third
  argument gives dt in ns);
- /{ns}/events (live gain changes) decoded by field name, listed as "events";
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

    # 2. Decode everything by field name.
    states = {}
    refs = {}
    counts = {}
    log_time_bad = 0
    first_fields = {}
    events = []
    text = lambda b: bytes(b).rstrip(b"\0").decode()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        out["schemas"] = sorted(s.name for s in summary.schemas.values())
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            tick = msg.tick
            if message.log_time != tick * dt_ns or message.publish_time != tick * dt_ns:
                log_time_bad += 1
            if topic == f"/{ns}/state":
                if tick in states:
                    fail(f"State tick {tick} appears twice")
                states[tick] = (msg.x[0], msg.x[1], msg.x[2])
            elif topic == f"/{ns}/events":
                events.append({"tick": msg.tick, "t": msg.t, "controller": text(msg.controller), "key": text(msg.key),
                               "old": msg.old, "new": msg.new, "ramp_ticks": msg.ramp_ticks, "origin": text(msg.origin)})
            elif topic == f"/{ns}/reference":
                old = refs.get(tick)
                if old is None or msg.plan_epoch >= old[0]:
                    refs[tick] = (msg.plan_epoch, msg.segment, (msg.x_d[0], msg.x_d[1], msg.x_d[2]))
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
    out["messages"] = counts
    out["events"] = events
    out["fields"] = first_fields
    out["log_time_mismatches"] = log_time_bad
    if log_time_bad:
        fail(f"{log_time_bad} messages whose log or publish time is not tick x {dt_ns} ns")
    for suffix in ["state", "reference", "command", "truth", "driver_status"]:
        if f"/{ns}/{suffix}" not in counts:
            fail(f"no message on /{ns}/{suffix}")

    # 3. One State per tick, consecutive.
    ticks = sorted(states)
    out["state_messages"] = counts.get(f"/{ns}/state", 0)
    out["first_tick"] = ticks[0] if ticks else None
    out["last_tick"] = ticks[-1] if ticks else None
    consecutive = bool(ticks) and ticks[-1] - ticks[0] + 1 == len(ticks) == out["state_messages"]
    out["consecutive"] = consecutive
    if not consecutive:
        fail("State ticks are not one per tick and consecutive")

    # 4. RMSE over the moves, from the decoded messages.
    sum_sq = [0.0, 0.0, 0.0]
    n = 0
    for k in ticks[:-1]:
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
