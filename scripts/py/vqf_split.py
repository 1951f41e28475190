"""Causal VQF's error on a sensor CSV, split by time scale as `onboard eval` splits its own.

Usage: python vqf_split.py SENSOR.csv [--carry-s C] [--block-s 1]
Needs PyPI `vqf==2.1.2` (not in requirements.txt: no test uses it) and numpy.

VQF 9D (`VQF(Ts).updateBatch`, defaults) runs over the gyro, accelerometer and magnetometer;
its output is turned on by the gyro over `--carry-s` (0.0025: its best timing against BROAD's
reference, README) and scored against the reference quaternion (`ref_q_enu_*` or `ref_q_ned_*`)
in the reference's frame over `movement` rows (every row without that column): roll / pitch /
yaw Euler (z-y-x) differences, wrapped; the RMS of their means over consecutive blocks of
`--block-s` (slow) and of the deviations within the blocks (fast), and the shares of the fast
part's variance that the specific force and the body rate explain by least squares on their
three axes within the blocks: the definitions of `onboard::eval::ErrorSplit`.
"""

import argparse

import numpy as np

try:
    from vqf import VQF
except ImportError:
    raise SystemExit("needs PyPI vqf==2.1.2 (not in requirements.txt): .venv/bin/pip install vqf==2.1.2")

from sensor_csv import columns_with_reference


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], 1)


def euler_zyx(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], 1)


def block_centred(x: np.ndarray, block: np.ndarray) -> np.ndarray:
    """x (n × 3) less the mean of its block, row by row (`block` the rows' block numbers)."""
    count = np.bincount(block)
    means = np.stack([np.bincount(block, weights=x[:, a]) / count for a in range(3)], 1)
    return x - means[block]


def explained(xc: np.ndarray, ec: np.ndarray) -> np.ndarray:
    """Share of each error axis' within-block variance that the regressor explains (both
    block-centred, n × 3)."""
    sxe = xc.T @ ec
    beta = np.linalg.solve(xc.T @ xc, sxe)
    return np.clip(np.einsum("ia,ia->a", sxe, beta) / (ec ** 2).sum(0), 0, 1)


class VqfRun:
    """Causal VQF 9D (`VQF(Ts).updateBatch`, defaults) over a sensor CSV, its output turned on
    by the gyro over `carry_s` and put in the reference's frame: the stamps `t`, gyro `gyr` and
    accelerometer `acc` of every row, the scored rows `ok` (a reference, and `movement` where
    the file has it), its and the reference's quaternions `q`, `q_ref` on them, and its roll /
    pitch / yaw (z-y-x) error `e` there (rad, wrapped)."""

    def __init__(self, path: str, carry_s: float = 0.0):
        col, frame = columns_with_reference(path)
        d = np.genfromtxt(path, delimiter=",", skip_header=1)
        self.t = d[:, col["t_s"]]
        self.gyr = np.ascontiguousarray(d[:, [col[f"gyr_{a}_rad_s"] for a in "xyz"]])
        self.acc = np.ascontiguousarray(d[:, [col[f"acc_{a}_m_s2"] for a in "xyz"]])
        mag = np.ascontiguousarray(d[:, [col[f"mag_{a}_uT"] for a in "xyz"]])
        q_ref = d[:, [col[f"ref_q_{frame}_{c}"] for c in "wxyz"]]
        q = VQF(float(np.median(np.diff(self.t)))).updateBatch(self.gyr, self.acc, mag)["quat9D"]
        if carry_s > 0:
            phi = self.gyr * carry_s
            th = np.linalg.norm(phi, axis=1, keepdims=True)
            dq = np.hstack([np.cos(th / 2), np.where(th > 0, np.sin(th / 2) / np.maximum(th, 1e-300), 0.5) * phi])
            q = qmul(q, dq)
        if frame == "ned":
            # VQF's frame is ENU: q_ned = q(ned←enu) ⊗ q_enu.
            ned_from_enu = np.array([[0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0]])
            q = qmul(np.repeat(ned_from_enu, len(q), 0), q)
        ok = np.all(np.isfinite(q_ref), 1)
        if "movement" in col:
            ok &= d[:, col["movement"]] == 1
        e = euler_zyx(q[ok]) - euler_zyx(q_ref[ok])
        self.ok, self.q, self.q_ref = ok, q[ok], q_ref[ok]
        self.e = (e + np.pi) % (2 * np.pi) - np.pi


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sensor_csv")
    ap.add_argument("--carry-s", type=float, default=0.0)
    ap.add_argument("--block-s", type=float, default=1.0)
    args = ap.parse_args()
    run = VqfRun(args.sensor_csv, args.carry_s)
    t, ok, e, q, q_ref, acc, gyr = run.t, run.ok, run.e, run.q, run.q_ref, run.acc, run.gyr
    qe = qmul(q, q_ref * np.array([1, -1, -1, -1]))
    w, z = np.abs(qe[:, 0]), np.abs(qe[:, 3])
    total = 2 * np.arccos(np.clip(w, 0, 1))
    heading = 2 * np.arctan(z / np.maximum(w, 1e-12))
    incl = 2 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0, 1))
    # Blocks as the Rust accumulator cuts them: a new one when a scored sample is block_s or
    # more after the current block's first.
    tt = t[ok]
    block = np.zeros(len(tt), dtype=int)
    start, k = tt[0], 0
    for i, ti in enumerate(tt):
        if ti - start >= args.block_s:
            start, k = ti, k + 1
        block[i] = k
    ec = block_centred(e, block)
    fast_sq = (ec ** 2).sum(0)
    slow_sq = (e ** 2).sum(0) - fast_sq
    n = len(e)
    deg = np.degrees
    print(f"{args.sensor_csv}: causal VQF 9D, output carried {args.carry_s * 1e3:.2f} ms, {n} samples")
    print("BROAD RMS total / heading / inclination: "
          + " / ".join(f"{deg(np.sqrt(np.mean(v ** 2))):.3f}" for v in (total, heading, incl)) + " °")
    f3 = lambda v: "/".join(f"{x:.3f}" for x in v)
    p3 = lambda v: "/".join(f"{100 * x:.0f}" for x in v)
    print(f"slow {f3(deg(np.sqrt(slow_sq / n)))} | fast {f3(deg(np.sqrt(fast_sq / n)))} | of the fast part, "
          f"the specific force explains {p3(explained(block_centred(acc[ok], block), ec))} %, "
          f"the rate {p3(explained(block_centred(gyr[ok], block), ec))} %")


if __name__ == "__main__":
    main()
