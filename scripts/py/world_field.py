"""Adds a magnetic field fixed in the world to a sensor CSV's magnetometer columns.

Usage: python world_field.py SENSOR.csv OUT.csv --from-s 70 --to-s 100 --ramp-s 2 --ned-ut -8 12 -6

The field (NED, µT) is on from FROM to TO and ramps in before and out after over RAMP seconds
(a raised cosine); each sample gets it rotated into body axes with the row's reference
quaternion (`ref_q_enu_*` or `ref_q_ned_*`, as in ../shared/data/README.md; rows without one
use the last one seen). That is what a sensor carried near a steel structure, or into another
room, senses: the field turns and changes its norm while the body does not turn. Every other
cell is copied as it is, so `onboard eval OUT.csv` scores the same reference.
"""

import argparse
import math

import numpy as np

from sensor_csv import reference_frame, rotation_matrices


def share(t: float, start: float, end: float, ramp: float) -> float:
    outside = max(start - t, t - end)
    if outside <= 0.0:
        return 1.0
    if outside < ramp:
        return 0.5 + 0.5 * math.cos(math.pi * outside / ramp)
    return 0.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("out_csv")
    ap.add_argument("--from-s", type=float, required=True)
    ap.add_argument("--to-s", type=float, required=True)
    ap.add_argument("--ramp-s", type=float, default=2.0)
    ap.add_argument("--ned-ut", type=float, nargs=3, required=True, metavar=("N", "E", "D"))
    args = ap.parse_args()
    if not args.ramp_s > 0.0 or not args.to_s >= args.from_s:
        raise SystemExit("expected --ramp-s > 0 and --to-s ≥ --from-s")
    with open(args.sensor_csv) as f:
        lines = f.read().splitlines()
    header = lines[0].split(",")
    col = {n: i for i, n in enumerate(header)}
    frame = reference_frame(col)
    mag = ["mag_x_uT", "mag_y_uT", "mag_z_uT"]
    if frame is None or any(m not in col for m in mag):
        raise SystemExit(f"{args.sensor_csv}: needs {', '.join(mag)} and ref_q_enu_* or ref_q_ned_* columns")
    n, e, d = args.ned_ut
    shift_nav = np.array([e, n, -d]) if frame == "enu" else np.array([n, e, d])
    qcols = [col[f"ref_q_{frame}_{c}"] for c in "wxyz"]
    out, last = [lines[0]], None
    for number, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        try:
            q = np.array([float(cells[i]) if cells[i] not in ("", "nan") else math.nan for i in qcols])
            t = float(cells[col["t_s"]])
        except (ValueError, IndexError) as err:
            raise SystemExit(f"{args.sensor_csv}:{number}: {err}")
        if np.isfinite(q).all() and np.linalg.norm(q) > 0:
            last = q / np.linalg.norm(q)
        k = share(t, args.from_s, args.to_s, args.ramp_s)
        if k > 0.0 and last is not None and cells[col["mag_x_uT"]] != "":
            add = rotation_matrices(last).T @ (k * shift_nav)
            for j, m in enumerate(mag):
                cells[col[m]] = f"{float(cells[col[m]]) + add[j]:.4f}"
        out.append(",".join(cells))
    with open(args.out_csv, "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
