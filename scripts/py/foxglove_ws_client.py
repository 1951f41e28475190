"""A Foxglove WebSocket client written from the protocol's specification (foxglove.sdk.v1, the
SDK's name for ws-protocol v1), not from the SDK the ground station serves with.

  collect URL OUT.json [--seconds S]
      Connects, subscribes to every channel advertised (also later ones), and keeps what comes
      until the server closes the connection or S seconds pass: the server's info, the
      advertised channels, and per topic its messages (log time, payload).
  compare OUT.json REC.mcap SCHEMA_DIR
      Checks what was received against the recording read with the Python `mcap` reader: each
      channel's topic, encoding, schema name and schema are the recording's; every message
      received is one the recording holds on that topic with the same log time and bytes;
      every Foxglove message validates against Foxglove's official JSON Schema (SCHEMA_DIR,
      the vendored copies). Prints a JSON summary.
"""

import argparse
import json
import struct
import sys
import time
from collections import Counter, defaultdict

SUBPROTOCOL = "foxglove.sdk.v1"


def collect(url, out, seconds):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    info, channels, subs = None, {}, {}
    messages = defaultdict(list)
    statuses = []
    deadline = time.monotonic() + seconds
    with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=20) as ws:
        if ws.subprotocol != SUBPROTOCOL:
            sys.exit(f"server chose subprotocol {ws.subprotocol!r}, expected {SUBPROTOCOL}")
        while time.monotonic() < deadline:
            try:
                m = ws.recv(timeout=max(0.05, deadline - time.monotonic()))
            except TimeoutError:
                break
            except ConnectionClosed:
                break
            if isinstance(m, str):
                j = json.loads(m)
                op = j.get("op")
                if op == "serverInfo":
                    info = j
                elif op == "advertise":
                    new = []
                    for c in j["channels"]:
                        channels[c["id"]] = c
                        sid = len(subs) + 1
                        subs[sid] = c["id"]
                        new.append({"id": sid, "channelId": c["id"]})
                    if new:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif op == "unadvertise":
                    pass
                elif op == "status":
                    statuses.append(j)
            else:
                # Binary: opcode 0x01 message data = u8 op, u32 subscription id, u64 log time
                # (ns), payload; all little-endian.
                if m[0] != 0x01:
                    continue
                sid, log_time = struct.unpack_from("<IQ", m, 1)
                c = channels[subs[sid]]
                messages[c["topic"]].append([log_time, m[13:].decode()])
    json.dump(
        {
            "serverInfo": info,
            "channels": list(channels.values()),
            "messages": messages,
            "statuses": statuses,
        },
        open(out, "w"),
    )


def compare(got_path, mcap_path, schema_dir):
    import jsonschema
    from mcap.reader import make_reader

    got = json.load(open(got_path))
    recorded = defaultdict(Counter)
    rec_channels = {}
    with open(mcap_path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            rec_channels[channel.topic] = (
                channel.message_encoding,
                schema.name,
                schema.encoding,
                schema.data.decode(),
            )
            recorded[channel.topic][(message.log_time, message.data.decode())] += 1
    official = {
        "foxglove.FrameTransform": json.load(open(f"{schema_dir}/FrameTransform.json")),
        "foxglove.Log": json.load(open(f"{schema_dir}/Log.json")),
    }
    summary = {
        "server_name": (got["serverInfo"] or {}).get("name"),
        "channels": len(got["channels"]),
        "channels_not_recorded": [],
        "advertised_silent": [],
        "channel_mismatches": [],
        "received": {},
        "recorded": {t: sum(c.values()) for t, c in recorded.items()},
        "not_in_recording": 0,
        "invalid": 0,
        "official_schemas": [],
    }
    by_topic = {}
    for c in got["channels"]:
        by_topic[c["topic"]] = c
        r = rec_channels.get(c["topic"])
        if r is None:
            # Advertised up front but silent (e.g. `rejected`): the recording has no such
            # channel, as it adds one with its first message.
            key = "channels_not_recorded" if got["messages"].get(c["topic"]) else "advertised_silent"
            summary[key].append(c["topic"])
            continue
        mine = (c["encoding"], c["schemaName"], c.get("schemaEncoding"), c["schema"])
        if mine != r:
            summary["channel_mismatches"].append(c["topic"])
        if c["schemaName"] in official and json.loads(c["schema"]) == official[c["schemaName"]]:
            summary["official_schemas"].append(c["topic"])
    for topic, msgs in got["messages"].items():
        summary["received"][topic] = len(msgs)
        left = Counter(recorded.get(topic, Counter()))
        name = by_topic[topic]["schemaName"]
        validator = None
        if name in official:
            validator = jsonschema.Draft7Validator(official[name])
        for log_time, payload in msgs:
            k = (log_time, payload)
            if left[k] > 0:
                left[k] -= 1
            else:
                summary["not_in_recording"] += 1
            if validator is not None and not validator.is_valid(json.loads(payload)):
                summary["invalid"] += 1
    print(json.dumps(summary))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("url")
    c.add_argument("out")
    c.add_argument("--seconds", type=float, default=600)
    k = sub.add_parser("compare")
    k.add_argument("got")
    k.add_argument("mcap")
    k.add_argument("schema_dir")
    a = ap.parse_args()
    if a.cmd == "collect":
        collect(a.url, a.out, a.seconds)
    else:
        compare(a.got, a.mcap, a.schema_dir)


if __name__ == "__main__":
    main()
