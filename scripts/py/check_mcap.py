"""Open an MCAP recording with the independent Python `mcap` reader and report what is in it.

Usage: check_mcap.py FILE.mcap [--truncated]
Prints one JSON object: channels (topic -> count), schemas per channel, decode failures,
annotations, events (kind, text), the configurations (TOML) of config messages, per-topic
sequence gaps, the last log_time, whether a summary was found, and the count of messages on
each derived Foxglove channel (`…/foxglove/…`; those are not checked for stamp_ns/seq).
With --truncated the file is read linearly and reading stops at the first damaged record.
"""
import json
import sys

from mcap.reader import make_reader, NonSeekingReader


def main():
    path = sys.argv[1]
    truncated = "--truncated" in sys.argv
    out = {"channels": {}, "schemas": {}, "decode_failures": 0, "annotations": [], "gaps": {},
           "last_log_time": 0, "summary": False, "metadata": {}, "read_error": None,
           "events": [], "configs": [], "foxglove": {}}
    last_seq = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True) if truncated else make_reader(f)
        if not truncated:
            summary = reader.get_summary()
            out["summary"] = summary is not None
            for m in reader.iter_metadata():
                out["metadata"][m.name] = dict(m.metadata)
        try:
            # A truncated file is read as a stream, in file order, up to the damage.
            messages = reader.iter_messages(log_time_order=False) if truncated else reader.iter_messages()
            for schema, channel, message in messages:
                topic = channel.topic
                out["channels"][topic] = out["channels"].get(topic, 0) + 1
                if schema is None or not schema.data:
                    out["schemas"][topic] = None
                else:
                    s = json.loads(schema.data)
                    out["schemas"][topic] = {"name": schema.name, "encoding": schema.encoding,
                                             "has_properties": "properties" in s}
                if "/foxglove/" in topic:
                    # Foxglove's messages (derived from ours): their own shape, checked by
                    # check_foxglove.py.
                    out["foxglove"][topic] = out["foxglove"].get(topic, 0) + 1
                    continue
                try:
                    msg = json.loads(message.data)
                    assert "stamp_ns" in msg and "seq" in msg
                except Exception:
                    out["decode_failures"] += 1
                    continue
                if msg["seq"] != last_seq.get(topic, -1) + 1:
                    out["gaps"][topic] = out["gaps"].get(topic, 0) + 1
                last_seq[topic] = msg["seq"]
                if topic.endswith("/annotation"):
                    out["annotations"].append(msg)
                if topic.endswith("/event"):
                    out["events"].append({"kind": msg.get("kind"), "text": msg.get("text"),
                                          "stamp_ns": msg["stamp_ns"]})
                if topic.endswith("/config"):
                    out["configs"].append(msg.get("config_toml", ""))
                out["last_log_time"] = max(out["last_log_time"], message.log_time)
        except Exception as e:  # a truncated file ends with a damaged record
            out["read_error"] = f"{type(e).__name__}: {e}"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
