"""Compares two r4 logs message for message with the independent Python MCAP reader (PyPI: mcap).

Usage: compare_mcap.py A.mcap B.mcap [TOPIC_TO_SKIP ...]

Prints one JSON object: both files' metadata records, per topic the message counts of both files, and for the first
difference (in file order within a topic) its index, log time and which of channel, schema,
log time, publish time or bytes differ. Exits 1 when the files differ on any topic not skipped.
Each logger writes its own LoggerStatus, so a caller comparing two loggers skips that topic.
"""

import json
import sys

from mcap.reader import make_reader


def messages(path):
    out, meta = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (schema.name, schema.data, channel.message_encoding, message.log_time, message.publish_time, bytes(message.data))
            )
        for m in reader.iter_metadata():
            meta.setdefault(m.name, {}).update(m.metadata)
    return out, meta


def main() -> int:
    a_path, b_path, skip = sys.argv[1], sys.argv[2], set(sys.argv[3:])
    (a, meta_a), (b, meta_b) = messages(a_path), messages(b_path)
    out = {"topics": {}, "equal": True, "skipped": sorted(skip), "metadata": {"a": meta_a, "b": meta_b}}
    for topic in sorted(set(a) | set(b)):
        ma, mb = a.get(topic, []), b.get(topic, [])
        t = {"a": len(ma), "b": len(mb)}
        if topic not in skip:
            names = ["schema", "schema_data", "encoding", "log_time", "publish_time", "bytes"]
            for i, (x, y) in enumerate(zip(ma, mb)):
                if x != y:
                    t["first_difference"] = {
                        "index": i,
                        "log_time_a": x[3],
                        "log_time_b": y[3],
                        "fields": [n for n, u, v in zip(names, x, y) if u != v],
                    }
                    break
            if len(ma) != len(mb) or "first_difference" in t:
                out["equal"] = False
        out["topics"][topic] = t
    for topic, t in out["topics"].items():
        # The log times of each file: the range recorded, and the ticks missing inside it.
        for side, msgs in (("a", a.get(topic, [])), ("b", b.get(topic, []))):
            if msgs:
                t[side + "_first_log_time"], t[side + "_last_log_time"] = msgs[0][3], msgs[-1][3]
    print(json.dumps(out))
    return 0 if out["equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
