"""Causal VQF against this project's estimator on simulated runs, seed by seed.

Usage: python vqf_sim.py SCENARIO [--seeds 6-25] [--estimator aukf-rbf]
                         [--onboard target/release/onboard]
Needs PyPI `vqf==2.1.2` (not in requirements.txt: no test uses it; `.venv/bin/pip install
vqf==2.1.2`) and numpy.

For each seed, `onboard simulate --scenario SCENARIO --seed N` writes the run (a built-in name
or a scenario TOML, as `onboard simulate` takes it), `onboard eval RUN --estimator E --trace`
scores the estimator, and VQF 9D (`vqf_split.VqfRun`: defaults, nothing carried: the
simulator's samples are instantaneous) runs over the same samples. Roll / pitch / yaw RMS over
the whole run (°). VQF's heading is toward magnetic north (it knows no declination), so its yaw
is given with its own median offset taken out; the estimator's is given as `compare` gives it
and with its median offset taken out too, so that the two compare alike. Prints each seed and
the medians, and on how many seeds the estimator's yaw (offset out) is the smaller.
"""

import argparse
import csv
import os
import subprocess
import tempfile

import numpy as np

from vqf_split import VqfRun


def seeds(spec: str) -> list:
    a, _, b = spec.partition("-")
    return list(range(int(a), int(b or a) + 1))


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


def offset_out_deg(yaw_err_deg: np.ndarray) -> np.ndarray:
    """The yaw error less its median, wrapped to ±180°."""
    y = yaw_err_deg - np.median(yaw_err_deg)
    return (y + 180.0) % 360.0 - 180.0


def onboard(*cmd: str) -> None:
    """Runs an `onboard` command quietly; exits with its message if it fails."""
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}\n{done.stderr.strip()}")


def estimator_errors(trace: str) -> np.ndarray:
    """Roll / pitch / yaw error columns (°) of an `eval --trace` file of one estimator (its
    label: the name, or NAME:STEM with a configuration file)."""
    with open(trace) as f:
        rows = list(csv.DictReader(f))
    if not rows or len({r["estimator"] for r in rows}) != 1:
        raise SystemExit(f"{trace}: expected the rows of one estimator")
    return np.array([[float(r[f"{a}_err_deg"]) for a in ("roll", "pitch", "yaw")] for r in rows])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario")
    ap.add_argument("--seeds", default="6-25")
    ap.add_argument("--estimator", default="aukf-rbf")
    ap.add_argument("--onboard", default="target/release/onboard")
    args = ap.parse_args()
    if not os.access(args.onboard, os.X_OK):
        raise SystemExit(f"{args.onboard}: not an executable (cargo build --release -p onboard)")
    table = []
    with tempfile.TemporaryDirectory() as tmp:
        run_csv, trace = os.path.join(tmp, "run.csv"), os.path.join(tmp, "trace.csv")
        for seed in seeds(args.seeds):
            onboard(args.onboard, "simulate", "--scenario", args.scenario, "--seed", str(seed),
                    "--out", run_csv)
            onboard(args.onboard, "eval", run_csv, "--estimator", args.estimator, "--trace", trace)
            ours = estimator_errors(trace)
            vqf = np.degrees(VqfRun(run_csv).e)
            row = [rms(ours[:, 0]), rms(ours[:, 1]), rms(ours[:, 2]), rms(offset_out_deg(ours[:, 2])),
                   rms(vqf[:, 0]), rms(vqf[:, 1]), rms(offset_out_deg(vqf[:, 2]))]
            table.append(row)
            print(f"seed {seed:3d}: {args.estimator} {row[0]:.3f} / {row[1]:.3f} / {row[2]:.3f} "
                  f"(yaw offset out {row[3]:.3f}) | VQF {row[4]:.3f} / {row[5]:.3f} / "
                  f"{row[6]:.3f} (yaw offset out)", flush=True)
    m = np.median(np.array(table), 0)
    better = sum(r[3] < r[6] for r in table)
    print(f"{args.scenario}, median of {len(table)} seeds: {args.estimator} {m[0]:.3f} / {m[1]:.3f} / "
          f"{m[2]:.3f} (yaw offset out {m[3]:.3f}) | VQF {m[4]:.3f} / {m[5]:.3f} / {m[6]:.3f}; "
          f"{args.estimator}'s yaw (offset out) smaller on {better} of {len(table)} seeds")


if __name__ == "__main__":
    main()
