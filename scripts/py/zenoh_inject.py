"""An independent eclipse-zenoh client (no project code) that tries to put payloads on keys and
to read keys, and says what happened: the tests' outsider, forger and eavesdropper.

Usage: zenoh_inject.py --connect ENDPOINT [--config FILE.json5] [--mode client|peer]
                       [--put KEY PAYLOAD]... [--read KEYEXPR --seconds S]
Prints one JSON object: puts tried, put errors, and the keys and count of what it read.
"""
import argparse
import json
import time

import zenoh


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--config")
    ap.add_argument("--mode", default="client")
    ap.add_argument("--put", nargs=2, action="append", default=[], metavar=("KEY", "PAYLOAD"))
    ap.add_argument("--read")
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args()
    conf = zenoh.Config.from_file(a.config) if a.config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(a.mode))
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    out = {"puts": 0, "put_errors": [], "received": 0, "received_keys": [], "open_error": None}
    try:
        session = zenoh.open(conf)
    except Exception as e:  # refused (TLS, credentials): say so
        out["open_error"] = str(e)
        print(json.dumps(out), flush=True)
        return
    keys = set()

    def on_sample(s):  # a callback, not a FIFO: a full FIFO would stall the session's close
        out["received"] += 1
        keys.add(str(s.key_expr))

    with session:
        # Remote only: what comes through the router, not its own puts looped back locally.
        sub = (
            session.declare_subscriber(a.read, on_sample, allowed_origin=zenoh.Locality.REMOTE)
            if a.read
            else None
        )
        time.sleep(0.5)
        for key, payload in a.put:
            try:
                session.put(key, payload.encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
                out["puts"] += 1
            except Exception as e:
                out["put_errors"].append(str(e))
            time.sleep(0.05)
        time.sleep(a.seconds if sub is not None else 0.5)
        if sub is not None:
            sub.undeclare()
        out["received_keys"] = sorted(keys)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
