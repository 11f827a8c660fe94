"""Loop-closure constraints on disk: `products/stereo/loop_closures.csv`.

One row per proposed closure between the left cameras of pairs i and j (the stereo stage writes it, the SLAM stages
read it). Columns, in this order, after one header line:

    i,j,stamp_i_s,stamp_j_s,tx,ty,tz,qx,qy,qz,qw,cov_00,...,cov_55,n_inliers,accepted,reason

* `tx..qw`: cam_i_T_cam_j (maps points in camera j to camera i), translation in m, unit quaternion (x, y, z, w).
* `cov_00..cov_55`: the 6x6 covariance, row-major, in GTSAM Pose3 tangent order (rotation rad, then translation m),
  in camera j's frame.
* `n_inliers`: matches that support the estimate; `accepted`: 1 if the stereo stage kept it, 0 if it rejected it;
  `reason`: free text without commas (why it was rejected, or `ok`).

Lines starting with `#` are comments. The reader reports `file:line` for every malformed row.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from core.measurements import RelativePoseConstraint
from core.atomic import atomic_open
from core.errors import SensorDataError

COV_COLUMNS = [f"cov_{r}{c}" for r in range(6) for c in range(6)]
COLUMNS = ["i", "j", "stamp_i_s", "stamp_j_s", "tx", "ty", "tz", "qx", "qy", "qz", "qw", *COV_COLUMNS,
           "n_inliers", "accepted", "reason"]


@dataclass
class LoopClosureRow:
    """One row of loop_closures.csv: the constraint, its pair times, and the stereo stage's verdict."""

    constraint: RelativePoseConstraint
    stamp_i_s: float = float("nan")
    stamp_j_s: float = float("nan")
    accepted: bool = True
    reason: str = "ok"


def write_loop_closures_csv(path: str | os.PathLike, rows: list[LoopClosureRow]) -> None:
    """Write `rows` atomically to `path` (see the module docstring for the columns)."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(",".join(COLUMNS) + "\n")
        for row in rows:
            c = row.constraint
            T = np.asarray(c.cam_i_T_cam_j, dtype=float)
            cov = np.asarray(c.covariance, dtype=float)
            if T.shape != (4, 4) or cov.shape != (6, 6):
                raise ValueError(f"closure {c.i}-{c.j}: cam_i_T_cam_j must be (4, 4) and covariance (6, 6), "
                                 f"got {T.shape} and {cov.shape}")
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            reason = str(row.reason).replace(",", ";").replace("\n", " ") or "ok"
            vals = [str(int(c.i)), str(int(c.j)), f"{row.stamp_i_s:.6f}", f"{row.stamp_j_s:.6f}",
                    *(f"{v:.9g}" for v in T[:3, 3]), *(f"{v:.12g}" for v in q),
                    *(f"{v:.9g}" for v in cov.ravel()), str(int(c.n_inliers)), "1" if row.accepted else "0", reason]
            f.write(",".join(vals) + "\n")


def read_loop_closures_csv(path: str | os.PathLike, source: str = "visual") -> list[LoopClosureRow]:
    """Read loop_closures.csv; every malformed row raises SensorDataError naming `file:line` and the problem."""
    try:
        lines = open(path, encoding="utf-8").read().splitlines()
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such loop-closure file") from None
    rows: list[LoopClosureRow] = []
    header_seen = False
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if not header_seen:
            header_seen = True
            if parts != COLUMNS:
                if parts and parts[0] == "i":
                    missing = [c for c in COLUMNS if c not in parts]
                    extra = [c for c in parts if c not in COLUMNS]
                    raise SensorDataError(f"{path}:{lineno}: header does not match: missing {missing}, "
                                          f"unexpected {extra} (expected {len(COLUMNS)} columns i,j,...,reason)")
                raise SensorDataError(f"{path}:{lineno}: expected the header line 'i,j,stamp_i_s,...,reason'")
            continue
        if len(parts) != len(COLUMNS):
            raise SensorDataError(f"{path}:{lineno}: has {len(parts)} columns, expected {len(COLUMNS)} "
                                  "(i,j,stamp_i_s,stamp_j_s,tx,ty,tz,qx,qy,qz,qw,cov_00..cov_55,n_inliers,accepted,"
                                  "reason)")
        try:
            i, j = int(parts[0]), int(parts[1])
            n_inliers = int(parts[-3])
            accepted = int(parts[-2])
        except ValueError:
            raise SensorDataError(f"{path}:{lineno}: i, j, n_inliers and accepted must be integers") from None
        try:
            nums = np.array([float(v) for v in parts[2:-3]])
        except ValueError as e:
            raise SensorDataError(f"{path}:{lineno}: non-numeric value ({e})") from None
        if not np.all(np.isfinite(nums[2:])):
            raise SensorDataError(f"{path}:{lineno}: pose or covariance has NaN/inf values")
        if accepted not in (0, 1):
            raise SensorDataError(f"{path}:{lineno}: accepted must be 0 or 1, got {accepted}")
        if i < 0 or j < 0 or i == j:
            raise SensorDataError(f"{path}:{lineno}: pair indices must be distinct and >= 0, got i={i} j={j}")
        q = nums[5:9]
        qn = np.linalg.norm(q)
        if abs(qn - 1.0) > 1e-3:
            raise SensorDataError(f"{path}:{lineno}: quaternion has norm {qn:.4f}, expected 1")
        cov = nums[9:45].reshape(6, 6)
        if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
            raise SensorDataError(f"{path}:{lineno}: covariance is not symmetric")
        if np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
            raise SensorDataError(f"{path}:{lineno}: covariance is not positive definite")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q / qn).as_matrix()
        T[:3, 3] = nums[2:5]
        c = RelativePoseConstraint(i=i, j=j, cam_i_T_cam_j=T, covariance=cov, source=source, n_inliers=n_inliers)
        rows.append(LoopClosureRow(c, float(nums[0]), float(nums[1]), bool(accepted), parts[-1]))
    if not header_seen:
        raise SensorDataError(f"{path}: empty file, expected the header line 'i,j,stamp_i_s,...,reason'")
    return rows


def accepted_constraints(rows: list[LoopClosureRow]) -> list[RelativePoseConstraint]:
    """The constraints the stereo stage accepted, for `graph.solve(..., loop_closures=...)`."""
    return [r.constraint for r in rows if r.accepted]
