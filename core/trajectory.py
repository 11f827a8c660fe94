"""Trajectories: stamped poses with optional 6x6 covariances, and TUM text I/O.

A `Trajectory` holds `world_T_x` poses (x is whatever the producer says: the body or the left camera). Covariances
are in the tangent space of GTSAM's Pose3 (rotation first, then translation, in the pose's own frame), 6x6 each.
TUM rows are `stamp tx ty tz qx qy qz qw` (evo, TUM RGB-D benchmark).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from core.atomic import atomic_open
from core.errors import SensorDataError


@dataclass
class Trajectory:
    stamp_s: np.ndarray  # (N,) UTC epoch s
    world_T_x: np.ndarray  # (N, 4, 4)
    covariance: np.ndarray | None = None  # (N, 6, 6) Pose3 tangent (rot, trans), or None
    ids: np.ndarray | None = None  # (N,) integer pose ids (ACFR pose files), or None
    meta: dict = field(default_factory=dict)
    samples: np.ndarray | None = None
    """(N, K, 6) K draws of each pose's tangent error from the joint posterior, or None: the sample covariance of
    any two poses' draws approximates their joint covariance (the marginals above lack the correlation)."""

    def __post_init__(self) -> None:
        self.stamp_s = np.asarray(self.stamp_s, dtype=float)
        self.world_T_x = np.asarray(self.world_T_x, dtype=float)
        n = len(self.stamp_s)
        if self.world_T_x.shape != (n, 4, 4):
            raise ValueError(f"world_T_x must have shape ({n}, 4, 4), got {self.world_T_x.shape}")
        if self.covariance is not None and np.shape(self.covariance) != (n, 6, 6):
            raise ValueError(f"covariance must have shape ({n}, 6, 6), got {np.shape(self.covariance)}")
        if self.samples is not None and (np.ndim(self.samples) != 3 or np.shape(self.samples)[0] != n
                                         or np.shape(self.samples)[2] != 6):
            raise ValueError(f"samples must have shape ({n}, K, 6), got {np.shape(self.samples)}")

    def __len__(self) -> int:
        return len(self.stamp_s)

    @property
    def positions_xyz(self) -> np.ndarray:
        return self.world_T_x[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        return self.world_T_x[:, :3, :3]

    @property
    def quat_xyzw(self) -> np.ndarray:
        return Rotation.from_matrix(self.rotations).as_quat()

    @classmethod
    def from_positions_quats(cls, stamp_s: np.ndarray, positions_xyz: np.ndarray, quat_xyzw: np.ndarray,
                             **kwargs) -> "Trajectory":
        T = np.tile(np.eye(4), (len(stamp_s), 1, 1))
        T[:, :3, :3] = Rotation.from_quat(np.asarray(quat_xyzw)).as_matrix()
        T[:, :3, 3] = positions_xyz
        return cls(np.asarray(stamp_s, dtype=float), T, **kwargs)

    def transformed(self, x_T_y: np.ndarray) -> "Trajectory":
        """Poses world_T_y = world_T_x @ x_T_y (e.g. body -> left camera). Covariances and samples
        are dropped unless x_T_y = I."""
        same = np.allclose(x_T_y, np.eye(4))
        return Trajectory(self.stamp_s.copy(), self.world_T_x @ x_T_y, self.covariance if same else None, self.ids,
                          dict(self.meta), self.samples if same else None)

    def rows_at(self, stamps: np.ndarray, tol_s: float) -> np.ndarray:
        """The row of the pose nearest each stamp (the later on a tie), -1 where none lies within tol_s."""
        stamps = np.asarray(stamps, float)
        order = np.argsort(self.stamp_s)
        ts = self.stamp_s[order]
        if not len(ts):
            return np.full(len(stamps), -1)
        j = np.clip(np.searchsorted(ts, stamps), 0, len(ts) - 1)
        j = np.where((j > 0) & (np.abs(ts[j - 1] - stamps) < np.abs(ts[j] - stamps)), j - 1, j)
        return np.where(np.abs(ts[j] - stamps) <= tol_s, order[j], -1)

    def subset(self, index: np.ndarray) -> "Trajectory":
        cov = None if self.covariance is None else self.covariance[index]
        ids = None if self.ids is None else self.ids[index]
        smp = None if self.samples is None else self.samples[index]
        return Trajectory(self.stamp_s[index], self.world_T_x[index], cov, ids, dict(self.meta), smp)


def write_tum(path: str | os.PathLike, traj: Trajectory) -> None:
    """Write `stamp tx ty tz qx qy qz qw` rows (atomically)."""
    q = traj.quat_xyzw
    p = traj.positions_xyz
    with atomic_open(path, "w") as f:
        f.write("# stamp_s tx ty tz qx qy qz qw  (world = local NED of the dive origin, m)\n")
        for t, (x, y, z), (qx, qy, qz, qw) in zip(traj.stamp_s, p, q):
            f.write(f"{t:.6f} {x:.6f} {y:.6f} {z:.6f} {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}\n")


def read_tum(path: str | os.PathLike) -> Trajectory:
    """Read a TUM trajectory; '#' comments and blank lines are skipped, anything else malformed is an error naming
    file:line (a wrong value count, a non-number, a non-finite value, a quaternion whose norm is not 1)."""
    from core.formats.textio import parse_float, read_text

    rows = []
    text = read_text(path, SensorDataError, "TUM trajectory file", controls=False)
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise SensorDataError(f"{path}:{lineno}: has {len(parts)} values, expected 8 (stamp tx ty tz qx qy qz qw)")
        row = [parse_float(v) for v in parts]
        if None in row:
            raise SensorDataError(f"{path}:{lineno}: non-numeric value in {s[:80]!r}")
        if not all(np.isfinite(row)):
            raise SensorDataError(f"{path}:{lineno}: non-finite value in {s[:80]!r}")
        norm = float(np.linalg.norm(row[4:8]))
        if abs(norm - 1) > 1e-3:
            raise SensorDataError(f"{path}:{lineno}: quaternion has norm {norm:.4g}, expected 1")
        rows.append(row)
    if not rows:
        raise SensorDataError(f"{path}: no poses")
    a = np.asarray(rows)
    norms = np.linalg.norm(a[:, 4:8], axis=1)
    return Trajectory.from_positions_quats(a[:, 0], a[:, 1:4], a[:, 4:8] / norms[:, None])
