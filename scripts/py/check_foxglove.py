"""Validate a recording's Foxglove channels with the independent Python `mcap` reader and
`jsonschema`: every message on a channel whose schema is `foxglove.*` against Foxglove's
official JSON Schema (the copies of @foxglove/schemas 1.6.4 in SCHEMA_DIR), and the schema
embedded in the recording equal to that official one; `spinatt.Consistency` against ours (in
SCHEMA_DIR too), its error recomputed here from the state and reference of the same stamp, its
band from the state's σ, its NIS and μ from the state's.

Usage: check_foxglove.py FILE.mcap SCHEMA_DIR [--layout LAYOUT.json]
Prints one JSON object: per channel the schema name, messages, invalid messages (and the first
error), whether the embedded schema is the official one; the frames the transforms name; the
log levels seen; with --layout, every message path, topic and frame the Foxglove layout names
that the recording does not have ("unresolved").
"""
import copy
import json
import os
import sys

import jsonschema
from mcap.reader import make_reader


def merge(dst, src):
    """Every field any message of a topic had (a plot path resolves if one message has it)."""
    for k, v in src.items():
        if k not in dst:
            dst[k] = copy.deepcopy(v)
        elif isinstance(dst[k], dict) and isinstance(v, dict):
            merge(dst[k], v)


def stamp(t):
    return t["sec"] * 1_000_000_000 + t["nsec"]


def wrap(a):
    """To (-180, 180], as the recorder."""
    w = (a + 180.0) % 360.0 - 180.0
    return 180.0 if w == -180.0 else w


def check_consistency(cons, states, refs):
    """Mismatches of the derived consistency messages against this script's own figures."""
    bad, errors = 0, 0
    for (base, t), c in cons.items():
        m = states.get((base, t))
        if m is None:
            bad += 1
            continue
        r = refs.get((base, t))
        want = None
        if r is not None:
            want = [wrap(m[a] - r[a]) for a in ("roll_deg", "pitch_deg", "yaw_deg")]
        got = c.get("error_deg")
        if (want is None) != (got is None):
            bad += 1
        elif want is not None:
            errors += 1
            if max(abs(a - b) for a, b in zip(want, [got["roll"], got["pitch"], got["yaw"]])) > 1e-9:
                bad += 1
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            b = 1.96 * m["attitude_sigma_deg"][i]
            hi = c.get("band_95_deg", {}).get(f"{axis}_hi")
            if (0.0 < b <= 5.0) != (hi is not None) or (hi is not None and abs(hi - b) > 1e-9):
                bad += 1
        n = c.get("nis")
        if n is not None and (m["measurement"] == "none" or n["dof"] != m["dof"]
                              or abs(n["nis_dof"] - m["nis_dof"]) > 1e-9
                              or not n["chi2_95_lo_dof"] < 1.0 < n["chi2_95_hi_dof"]):
            bad += 1
        if abs(c["mu"] - m["mu"]) > 1e-12:
            bad += 1
    return {"messages": len(cons), "with_error": errors, "mismatches": bad}


def resolve(path, first):
    """`topic.field[i].field`: the topic is everything before the first dot."""
    topic, _, rest = path.partition(".")
    if topic not in first:
        return False
    v = first[topic]
    for part in rest.replace("]", "").split("."):
        name, _, index = part.partition("[")
        if name:
            if not isinstance(v, dict) or name not in v:
                return False
            v = v[name]
        if index:
            if not isinstance(v, list) or int(index) >= len(v):
                return False
            v = v[int(index)]
    return True


def check_layout(layout_path, first, frames):
    with open(layout_path) as f:
        layout = json.load(f)
    names, unresolved = 0, []
    for panel_id, cfg in layout["configById"].items():
        for p in cfg.get("paths", []):
            names += 1
            if not resolve(p["value"], first):
                unresolved.append(f"{panel_id}: {p['value']}")
        if "topicToRender" in cfg:
            names += 1
            if cfg["topicToRender"] not in first:
                unresolved.append(f"{panel_id}: topic {cfg['topicToRender']}")
        for t in cfg.get("topics", {}):
            names += 1
            if t not in first:
                unresolved.append(f"{panel_id}: topic {t}")
        for fr in [cfg.get("followTf")] + [k[len("frame:"):] for k in cfg.get("transforms", {})]:
            if fr:
                names += 1
                if fr not in frames:
                    unresolved.append(f"{panel_id}: frame {fr}")
    # Every panel the configuration defines is placed in the layout tree, and only those.
    placed = set()
    def walk(node):
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])
    walk(layout["layout"])
    if placed != set(layout["configById"]):
        unresolved.append(f"panels placed {sorted(placed)} vs configured {sorted(layout['configById'])}")
    return {"names": names, "unresolved": unresolved}


def main():
    path, schema_dir = sys.argv[1], sys.argv[2]
    layout = sys.argv[sys.argv.index("--layout") + 1] if "--layout" in sys.argv else None
    first = {}
    states, refs, bodies, cons = {}, {}, {}, {}
    official = {}
    for name in os.listdir(schema_dir):
        if name.endswith(".json"):
            with open(os.path.join(schema_dir, name)) as f:
                s = json.load(f)
            official[s["title"]] = s
    out = {"channels": {}, "frames": [], "log_levels": []}
    frames, levels = set(), set()
    validators = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            msg = json.loads(message.data)
            merge(first.setdefault(channel.topic, {}), msg)
            base = channel.topic.rsplit("/", 1)[0]
            if channel.topic.endswith("/state"):
                states[(base, msg["stamp_ns"])] = msg
            if channel.topic.endswith("/reference"):
                refs[(base, msg["stamp_ns"])] = msg
            if schema is None or "/foxglove/" not in channel.topic:
                continue
            c = out["channels"].setdefault(channel.topic, {
                "schema": schema.name, "messages": 0, "invalid": 0, "first_error": None,
                "official_schema": json.loads(schema.data) == official.get(schema.name),
            })
            if schema.name not in validators:
                validators[schema.name] = jsonschema.Draft7Validator(official[schema.name])
            c["messages"] += 1
            errors = list(validators[schema.name].iter_errors(msg))
            if errors:
                c["invalid"] += 1
                c["first_error"] = c["first_error"] or errors[0].message
            if schema.name == "foxglove.FrameTransform":
                frames.add((msg["parent_frame_id"], msg["child_frame_id"]))
                if msg["child_frame_id"].endswith("/body"):
                    q = msg["rotation"]
                    bodies[(channel.topic.rsplit("/", 2)[0], stamp(msg["timestamp"]))] = [q["w"], q["x"], q["y"], q["z"]]
                q = msg["rotation"]
                norm = (q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2) ** 0.5
                if abs(norm - 1.0) > 1e-6:
                    c["invalid"] += 1
                    c["first_error"] = c["first_error"] or f"rotation norm {norm}"
            if schema.name == "spinatt.Consistency":
                cons[(channel.topic.rsplit("/", 2)[0], stamp(msg["timestamp"]))] = msg
            if schema.name == "foxglove.Log":
                levels.add(msg["level"])
    # The body's transform is the state's attitude, message for message.
    out["body_transforms"] = len(bodies)
    out["body_mismatches"] = sum(
        1 for k, q in bodies.items()
        if k not in states or max(abs(a - b) for a, b in zip(q, states[k]["q_ned_from_body"])) > 1e-12)
    out["states"] = len(states)
    out["consistency"] = check_consistency(cons, states, refs)
    out["frames"] = sorted([list(p) for p in frames])
    out["log_levels"] = sorted(levels)
    if layout:
        out["layout"] = check_layout(layout, first, {f for p in frames for f in p})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
