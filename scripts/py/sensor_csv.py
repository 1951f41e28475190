"""What the analysis scripts share about a sensor CSV (../shared/data/README.md): its columns,
the frame of its reference quaternion, and the rotation that quaternion stands for."""

import numpy as np


def columns(path: str) -> dict:
    """Each column's index, by name, from the header line."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    return {n: i for i, n in enumerate(header)}


def reference_frame(col: dict):
    """"enu" or "ned" for the reference quaternion's columns, None without one."""
    return "enu" if "ref_q_enu_w" in col else "ned" if "ref_q_ned_w" in col else None


def columns_with_reference(path: str):
    """The columns and the reference's frame of a file that must have a reference; exits
    naming the file and the columns it lacks otherwise."""
    col = columns(path)
    frame = reference_frame(col)
    if frame is None:
        raise SystemExit(f"{path}: needs ref_q_enu_* or ref_q_ned_* columns")
    return col, frame


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """Body-to-navigation matrices of scalar-first quaternions: one (3 × 3) for q of shape
    (4,), n of them (n × 3 × 3) for q of shape (n, 4)."""
    w, x, y, z = np.asarray(q).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
