"""What a gyro sample is, seen from the accelerometer: instantaneous rate or interval mean.

Usage: python gyro_timing.py SENSOR.csv TRACE.csv [--min-rate-deg-s 300] [--magnetometer]

TRACE.csv is `onboard eval SENSOR.csv --estimator NAME --trace TRACE.csv` of the same file. Over
the samples turning faster than the threshold, the accelerometer's residual against the
filter's attitude, f − Cᵀ(−g), is regressed on −(ω × f̂): the coefficient is how far (in
samples) the accelerometer leads the filter's attitude. About 0 when the filter integrates the
gyro samples as what they are; about +0.5 when it takes interval means for instantaneous rates.
The standard error is from 0.25 s blocks (the residuals are correlated in time). Linear
acceleration that correlates with ω × f biases the estimate: trust it on rotations about the
sensor, not on translations.

With --magnetometer: how far the magnetometer leads the filter's attitude. Its field carried to
the navigation frame by the trace's attitude, high-passed over 0.1 s (the filter's slow errors
and the field itself go), is regressed on the same high-pass of C (ω × m) dt; no linear
acceleration spoils it, but a magnetometer has delays of its own, so the figure is that delay
plus the gyro's half sample (or not), not the gyro's alone.
"""

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("trace_csv")
    ap.add_argument("--min-rate-deg-s", type=float, default=300.0)
    ap.add_argument("--magnetometer", action="store_true")
    a = ap.parse_args()
    d = np.genfromtxt(a.sensor_csv, delimiter=",", names=True)
    tr = np.genfromtxt(a.trace_csv, delimiter=",", names=True, dtype=None, encoding=None)
    if len(tr) != len(d):
        raise SystemExit(f"{a.trace_csv}: {len(tr)} rows, {a.sensor_csv}: {len(d)}; one estimator's trace of that file expected")
    if a.magnetometer:
        magnetometer_lead(d, tr, a.sensor_csv, a.min_rate_deg_s)
        return
    roll, pitch = np.radians(tr["roll_deg"]), np.radians(tr["pitch_deg"])
    g = 9.81
    f_hat = g * np.stack([np.sin(pitch), -np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch)], 1)
    f = np.stack([d[f"acc_{x}_m_s2"] for x in "xyz"], 1)
    w = np.stack([d[f"gyr_{x}_rad_s"] for x in "xyz"], 1)
    dt = float(np.median(np.diff(d["t_s"])))
    sel = np.linalg.norm(w, axis=1) > np.radians(a.min_rate_deg_s)
    sel &= np.isfinite(f_hat).all(1) & np.isfinite(f).all(1)
    x = -np.cross(w, f_hat)[sel] * dt
    e = (f - f_hat)[sel]
    report(a.sensor_csv, "accelerometer", e, x, dt, a.min_rate_deg_s)


def report(name: str, sensor: str, e: np.ndarray, x: np.ndarray, dt: float, min_rate_deg_s: float) -> None:
    """Regresses the residuals e on x (the change one sample of lead makes) and prints the lead
    in samples with its standard error from 0.25 s blocks (the residuals are correlated)."""
    if len(x) < 100:
        raise SystemExit(f"only {len(x)} samples above {min_rate_deg_s} °/s: nothing to measure")
    tau = float((e * x).sum() / (x * x).sum())
    se = block_se(e, x, tau, max(1, int(round(0.25 / dt))))
    print(f"{name}: {len(x)} samples above {min_rate_deg_s:.0f} °/s; "
          f"{sensor} leads the attitude by {tau:+.2f} samples (standard error {se:.2f})")


def block_se(e: np.ndarray, x: np.ndarray, tau: float, b: int) -> float:
    """Standard error of the regression coefficient from blocks of b samples."""
    k = len(x) // b
    num = np.array([(e[j * b:(j + 1) * b] * x[j * b:(j + 1) * b]).sum() for j in range(k)])
    den = np.array([(x[j * b:(j + 1) * b] ** 2).sum() for j in range(k)])
    return float(np.sqrt(((num - tau * den) ** 2).sum()) / den.sum())


def magnetometer_lead(d, tr, name: str, min_rate_deg_s: float) -> None:
    r, p, y = (np.radians(tr[k].astype(float)) for k in ("roll_deg", "pitch_deg", "yaw_deg"))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    c = np.empty((len(r), 3, 3))
    c[:, 0] = np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], 1)
    c[:, 1] = np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], 1)
    c[:, 2] = np.stack([-sp, sr * cp, cr * cp], 1)
    if "mag_x_uT" not in d.dtype.names:
        raise SystemExit(f"{name}: no magnetometer columns")
    m = np.stack([d[f"mag_{x}_uT"] for x in "xyz"], 1)
    w = np.stack([d[f"gyr_{x}_rad_s"] for x in "xyz"], 1)
    dt = float(np.median(np.diff(d["t_s"])))
    h = max(1, int(round(0.05 / dt)))
    kernel = np.ones(2 * h + 1) / (2 * h + 1)

    def high_pass(v: np.ndarray) -> np.ndarray:
        return v - np.stack([np.convolve(v[:, i], kernel, mode="same") for i in range(3)], 1)

    e = high_pass(np.einsum("kij,kj->ki", c, m))
    x = -high_pass(dt * np.einsum("kij,kj->ki", c, np.cross(w, m)))
    sel = (np.linalg.norm(w, axis=1) > np.radians(min_rate_deg_s)) & np.isfinite(e).all(1) & np.isfinite(x).all(1)
    sel[:h] = False
    sel[-h:] = False
    report(name, "magnetometer", e[sel], x[sel], dt, min_rate_deg_s)


if __name__ == "__main__":
    main()
