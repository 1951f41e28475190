"""A plain eclipse-zenoh subscriber (no project code): listens on an endpoint, decodes the
JSON `state` messages of one vehicle and prints a JSON summary when it has N or times out.

Usage: zenoh_sub.py LISTEN_ENDPOINT KEY N TIMEOUT_S
"""
import json
import sys
import time

import zenoh


def main():
    endpoint, key, n, timeout = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    got = []
    encodings = set()
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key)
        print("ready", flush=True)
        deadline = time.time() + timeout
        while len(got) < n and time.time() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            encodings.add(str(sample.encoding))
            got.append(json.loads(sample.payload.to_bytes()))
    fields = sorted(got[0].keys()) if got else []
    print(json.dumps({"count": len(got), "encodings": sorted(encodings), "fields": fields,
                      "estimators": sorted({m.get("estimator") for m in got}),
                      "seq_first": got[0]["seq"] if got else None, "seq_last": got[-1]["seq"] if got else None}),
          flush=True)


if __name__ == "__main__":
    main()
