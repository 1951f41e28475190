"""What a gyro sample is, seen from the accelerometer: instantaneous rate or interval mean.

Usage: python gyro_timing.py SENSOR.csv TRACE.csv [--min-rate-deg-s 300]

TRACE.csv is `onboard eval SENSOR.csv --estimator NAME --trace TRACE.csv` of the same file. Over
the samples turning faster than the threshold, the accelerometer's residual against the
filter's attitude, f − Cᵀ(−g), is regressed on −(ω × f̂): the coefficient is how far (in
samples) the accelerometer leads the filter's attitude. About 0 when the filter integrates the
gyro samples as what they are; about +0.5 when it takes interval means for instantaneous rates.
The standard error is from 0.25 s blocks (the residuals are correlated in time). Linear
acceleration that correlates with ω × f biases the estimate: trust it on rotations about the
sensor, not on translations.
"""

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("trace_csv")
    ap.add_argument("--min-rate-deg-s", type=float, default=300.0)
    a = ap.parse_args()
    d = np.genfromtxt(a.sensor_csv, delimiter=",", names=True)
    tr = np.genfromtxt(a.trace_csv, delimiter=",", names=True, dtype=None, encoding=None)
    if len(tr) != len(d):
        raise SystemExit(f"{a.trace_csv}: {len(tr)} rows, {a.sensor_csv}: {len(d)}; one estimator's trace of that file expected")
    roll, pitch = np.radians(tr["roll_deg"]), np.radians(tr["pitch_deg"])
    g = 9.81
    f_hat = g * np.stack([np.sin(pitch), -np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch)], 1)
    f = np.stack([d[f"acc_{x}_m_s2"] for x in "xyz"], 1)
    w = np.stack([d[f"gyr_{x}_rad_s"] for x in "xyz"], 1)
    dt = float(np.median(np.diff(d["t_s"])))
    sel = np.linalg.norm(w, axis=1) > np.radians(a.min_rate_deg_s)
    sel &= np.isfinite(f_hat).all(1) & np.isfinite(f).all(1)
    x = -np.cross(w, f_hat)[sel]
    e = (f - f_hat)[sel]
    if len(x) < 100:
        raise SystemExit(f"only {len(x)} samples above {a.min_rate_deg_s} °/s: nothing to measure")
    tau = (e * x).sum() / (x * x).sum()
    b = max(1, int(round(0.25 / dt)))
    k = len(x) // b
    num = np.array([(e[j * b:(j + 1) * b] * x[j * b:(j + 1) * b]).sum() for j in range(k)])
    den = np.array([(x[j * b:(j + 1) * b] ** 2).sum() for j in range(k)])
    se = np.sqrt(((num - tau * den) ** 2).sum()) / den.sum()
    print(f"{a.sensor_csv}: {len(x)} samples above {a.min_rate_deg_s:.0f} °/s; "
          f"accelerometer leads the attitude by {tau / dt:+.2f} samples (standard error {se / dt:.2f})")


if __name__ == "__main__":
    main()
