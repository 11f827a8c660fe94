"""Typed sensor measurements shared by the readers, the simulator and the navigation solvers.

All times are UTC epoch seconds (`stamp_s`) after the dive's clock offsets are applied. Angles are radians here;
files hold degrees. Vectors are in the frame their name says: `*_body` is vehicle body (x fwd, y stbd, z down),
`*_ned` is the dive's local NED frame (x north, y east, z down, metres from the origin).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _check_len(name: str, n: int, **arrays: np.ndarray) -> None:
    for key, a in arrays.items():
        if len(a) != n:
            raise ValueError(f"{name}.{key} has {len(a)} rows, expected {n} (one per stamp)")


@dataclass
class DvlSamples:
    """Bottom-track velocity as the DVL logs it (its own axes); dead reckoning applies body_T_dvl, rotation and lever
    arm, exactly once (the readers leave mountings to navigation)."""

    stamp_s: np.ndarray  # (N,)
    velocity_body_mps: np.ndarray  # (N, 3) DVL velocity in the DVL's axes (body axes when mounted without rotation)
    altitude_m: np.ndarray  # (N,) NaN where unknown
    valid: np.ndarray  # (N,) bool: bottom lock and no sentinel values

    def __post_init__(self) -> None:
        _check_len("DvlSamples", len(self.stamp_s), velocity_body_mps=self.velocity_body_mps,
                   altitude_m=self.altitude_m, valid=self.valid)

    def altitude_at(self, stamps: np.ndarray, *, extrapolate: bool = False) -> np.ndarray:
        """The altitude above the seabed at `stamps` (s), linear between the valid positive readings: NaN where
        there are fewer than two, and outside them unless `extrapolate` (which holds the first and last)."""
        stamps = np.asarray(stamps, float)
        alt = np.asarray(self.altitude_m, float)
        ok = np.asarray(self.valid, bool) & np.isfinite(alt) & (alt > 0)
        if ok.sum() < 2:
            return np.full(len(stamps), np.nan)
        if extrapolate:
            return np.interp(stamps, self.stamp_s[ok], alt[ok])
        return np.interp(stamps, self.stamp_s[ok], alt[ok], left=np.nan, right=np.nan)


@dataclass
class DepthSamples:
    stamp_s: np.ndarray  # (N,)
    depth_m: np.ndarray  # (N,) positive down, at the depth sensor

    def __post_init__(self) -> None:
        _check_len("DepthSamples", len(self.stamp_s), depth_m=self.depth_m)


@dataclass
class AttitudeSamples:
    """Roll, pitch and heading of the body frame: world_R_body = Rz(heading) Ry(pitch) Rx(roll)."""

    stamp_s: np.ndarray  # (N,)
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heading_rad: np.ndarray  # clockwise from true north, wrapped to [0, 2 pi)
    source: str = "unknown"  # e.g. "PHINS_COMPASS", "3DM", "RDI"

    def __post_init__(self) -> None:
        _check_len("AttitudeSamples", len(self.stamp_s), roll_rad=self.roll_rad, pitch_rad=self.pitch_rad,
                   heading_rad=self.heading_rad)


@dataclass
class UsblFixes:
    """USBL fixes of the vehicle's transponder, as the ship reports them in the local NED frame."""

    stamp_s: np.ndarray  # (N,)
    position_ned_m: np.ndarray  # (N, 3) target north, east, depth
    ship_ne_m: np.ndarray  # (N, 2) ship north, east
    slant_range_m: np.ndarray  # (N,) NaN where unknown
    bearing_rad: np.ndarray  # (N,) from the ship, clockwise from north; NaN where unknown

    def __post_init__(self) -> None:
        _check_len("UsblFixes", len(self.stamp_s), position_ned_m=self.position_ned_m, ship_ne_m=self.ship_ne_m,
                   slant_range_m=self.slant_range_m, bearing_rad=self.bearing_rad)


@dataclass
class GpsFixes:
    stamp_s: np.ndarray  # (N,)
    position_ne_m: np.ndarray  # (N, 2) local north, east of the antenna

    def __post_init__(self) -> None:
        _check_len("GpsFixes", len(self.stamp_s), position_ne_m=self.position_ne_m)


@dataclass
class ImagePairs:
    """Stereo image pairs, one row per pair, sorted by time. Names are relative to the dive's image folder."""

    stamp_s: np.ndarray  # (N,) the left image's time
    left: list[str]
    right: list[str]

    def __post_init__(self) -> None:
        _check_len("ImagePairs", len(self.stamp_s), left=np.asarray(self.left), right=np.asarray(self.right))

    def __len__(self) -> int:
        return len(self.stamp_s)


@dataclass
class ReadReport:
    """What a reader skipped or fixed, per reason, with the first few locations (file:line) for the user."""

    counts: dict[str, int] = field(default_factory=dict)
    examples: dict[str, list[str]] = field(default_factory=dict)

    def add(self, reason: str, where: str) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        ex = self.examples.setdefault(reason, [])
        if len(ex) < 5:
            ex.append(where)

    def merge(self, other: "ReadReport") -> None:
        for reason, n in other.counts.items():
            self.counts[reason] = self.counts.get(reason, 0) + n
            self.examples.setdefault(reason, []).extend(other.examples.get(reason, [])[: 5])

    def to_dict(self) -> dict:
        return {"counts": dict(self.counts), "examples": {k: list(v) for k, v in self.examples.items()}}


@dataclass
class NavMeasurements:
    """Everything the navigation stages consume, for one dive."""

    dvl: DvlSamples
    depth: DepthSamples
    attitude: AttitudeSamples
    usbl: UsblFixes | None = None
    gps: GpsFixes | None = None
    images: ImagePairs | None = None
    report: ReadReport = field(default_factory=ReadReport)


@dataclass
class RelativePoseConstraint:
    """A measured relative pose between the left cameras of two stereo pairs (a loop closure or visual odometry).

    `cam_i_T_cam_j` maps points in camera j to camera i. `covariance` is 6x6 in GTSAM Pose3 tangent order
    (rotation rad, then translation m), expressed in camera j's frame (the right-hand perturbation GTSAM uses).
    """

    i: int  # index of the first pair (row in ImagePairs / the trajectory)
    j: int
    cam_i_T_cam_j: np.ndarray  # (4, 4)
    covariance: np.ndarray  # (6, 6)
    source: str = "visual"  # visual | synthetic | visual_odometry
    n_inliers: int = 0
