"""The magnetometer's own heading, levelled with the reference attitude, in time bins.

Usage: python field_heading.py SENSOR.csv [--bin-s 5]

SENSOR.csv needs the magnetometer columns and a reference quaternion (`ref_q_enu_*` or
`ref_q_ned_*`, as in ../shared/data/README.md). Each field sample is rotated into the navigation
frame with the reference, and the heading of its horizontal part against (magnetic) north is
printed per bin with the field's norm and dip: what the best possible tilt would give a
magnetometer heading, so that a heading error the field itself carries (a sensor moved into a
different field, iron nearby) is told from one a tilt error makes. No filter is involved.
"""

import argparse

import numpy as np

from sensor_csv import columns, reference_frame, rotation_matrices


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("--bin-s", type=float, default=5.0)
    args = ap.parse_args()
    col = columns(args.sensor_csv)
    frame = reference_frame(col)
    if frame is None or "mag_x_uT" not in col:
        raise SystemExit(f"{args.sensor_csv}: needs mag_x_uT.. and ref_q_enu_* or ref_q_ned_* columns")
    names = ["t_s", "mag_x_uT", "mag_y_uT", "mag_z_uT"] + [f"ref_q_{frame}_{c}" for c in "wxyz"]
    d = np.genfromtxt(args.sensor_csv, delimiter=",", skip_header=1, usecols=[col[n] for n in names])
    t, m, q = d[:, 0], d[:, 1:4], d[:, 4:8]
    ok = np.isfinite(q).all(axis=1) & np.isfinite(m).all(axis=1)
    t, m, q = t[ok], m[ok], q[ok] / np.linalg.norm(q[ok], axis=1)[:, None]
    mn = np.einsum("nij,nj->ni", rotation_matrices(q), m)
    if frame == "enu":
        north, east, down = mn[:, 1], mn[:, 0], -mn[:, 2]
    else:
        north, east, down = mn[:, 0], mn[:, 1], mn[:, 2]
    heading = np.degrees(np.arctan2(east, north))
    dip = np.degrees(np.arctan2(down, np.hypot(north, east)))
    norm = np.linalg.norm(m, axis=1)
    print("t_s   heading_deg (sd)   dip_deg  norm_uT")
    t0 = t[0]
    while t0 < t[-1]:
        b = (t >= t0) & (t < t0 + args.bin_s)
        if b.sum() > 10:
            print(f"{t0:6.1f} {np.median(heading[b]):+7.2f} ({np.std(heading[b]):4.2f})  "
                  f"{np.median(dip[b]):6.1f}  {np.median(norm[b]):6.1f}")
        t0 += args.bin_s


if __name__ == "__main__":
    main()
