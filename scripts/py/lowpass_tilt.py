"""How far the tilt of a low-passed specific force is off, with no filter around it.

Usage: python lowpass_tilt.py SENSOR.csv [--tau-s 1 2 3] [--carry reference|gyro]
                              [--imu-delay-s D]

SENSOR.csv needs the accelerometer and gyro columns, a reference quaternion (`ref_q_enu_*` or
`ref_q_ned_*`, as in ../shared/data/README.md) and, for the score, `movement` (else every row
counts). The specific force is low-passed with two first-order stages of each τ, as the
filter's tilt low-pass (`[low_dynamic] tilt_lowpass_tau_s`), and its direction compared with
the reference's vertical. `--carry reference` keeps the low-pass in the navigation frame with
the reference attitude: what is left is the vehicle's own acceleration that the low-pass lets
through. `--carry gyro` turns it with the gyro (less its mean over the first rest, given by
`--rest-s`) as a filter must: the gyro's errors over the low-pass's memory are added, and it
is scored against the reference `--imu-delay-s` earlier (the IMU's lag behind it, as
`onboard calibrate delay` gives it: 0.00418 for BROAD's).
"""

import argparse

import numpy as np

from sensor_csv import columns_with_reference, rotation_matrices


def rotvec_matrix(phi: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(phi)
    if th < 1e-12:
        return np.eye(3)
    k = phi / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("--tau-s", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    ap.add_argument("--carry", choices=["reference", "gyro"], default="reference")
    ap.add_argument("--rest-s", type=float, nargs=2, default=[10.0, 28.0],
                    help="the window whose mean gyro is taken as its bias (--carry gyro)")
    ap.add_argument("--imu-delay-s", type=float, default=0.0)
    args = ap.parse_args()
    col, frame = columns_with_reference(args.sensor_csv)
    names = ["t_s"] + [f"acc_{a}_m_s2" for a in "xyz"] + [f"gyr_{a}_rad_s" for a in "xyz"]
    names += [f"ref_q_{frame}_{c}" for c in "wxyz"]
    has_movement = "movement" in col
    if has_movement:
        names.append("movement")
    d = np.genfromtxt(args.sensor_csv, delimiter=",", skip_header=1, usecols=[col[n] for n in names])
    t, acc, gyr, q = d[:, 0], d[:, 1:4], d[:, 4:7], d[:, 7:11].copy()
    scored = d[:, 11] == 1 if has_movement else np.ones(len(t), bool)
    # Rows without a reference take the last one (the first known one before it).
    ok = np.isfinite(q).all(axis=1)
    if not ok.any():
        raise SystemExit(f"{args.sensor_csv}: no reference attitude")
    q[: np.argmax(ok)] = q[np.argmax(ok)]
    for i in range(1, len(q)):
        if not ok[i]:
            q[i] = q[i - 1]
    q /= np.linalg.norm(q, axis=1)[:, None]
    r = rotation_matrices(q)
    up = np.array([0.0, 0.0, 1.0]) if frame == "enu" else np.array([0.0, 0.0, -1.0])
    up_body = np.einsum("nji,j->ni", r, up)
    # The vertical the IMU's samples describe: the reference's, the IMU's delay earlier.
    up_imu = np.stack([np.interp(t - args.imu_delay_s, t, up_body[:, k]) for k in range(3)], 1)
    dt = np.median(np.diff(t))
    rest = (t >= t[0] + args.rest_s[0]) & (t < t[0] + args.rest_s[1])
    bias = gyr[rest].mean(axis=0) if rest.any() else np.zeros(3)
    for tau in args.tau_s:
        a = dt / (tau + dt)
        err = np.zeros(len(t))
        if args.carry == "reference":
            f_nav = np.einsum("nij,nj->ni", r, acc)
            s1, s2 = f_nav[0].copy(), f_nav[0].copy()
            for i in range(len(t)):
                s1 += (f_nav[i] - s1) * a
                s2 += (s1 - s2) * a
                err[i] = np.degrees(np.arccos(np.clip(s2 @ up / np.linalg.norm(s2), -1, 1)))
        else:
            s1, s2 = acc[0].copy(), acc[0].copy()
            for i in range(1, len(t)):
                turn = rotvec_matrix((gyr[i] - bias) * dt).T
                s1, s2 = turn @ s1, turn @ s2
                s1 += (acc[i] - s1) * a
                s2 += (s1 - s2) * a
                err[i] = np.degrees(np.arccos(np.clip(s2 @ up_imu[i] / np.linalg.norm(s2) / np.linalg.norm(up_imu[i]), -1, 1)))
        rms = np.sqrt(np.mean(err[scored] ** 2))
        print(f"tau {tau:4.2f} s  carried by the {args.carry}: tilt of the low-pass off by {rms:.3f}° RMS")


if __name__ == "__main__":
    main()
