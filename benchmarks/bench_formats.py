"""Reader/writer throughput of the ACFR formats on a synthetic one-hour dive. Prints figures; asserts nothing.

    nice .venv/bin/python benchmarks/bench_formats.py [--hours 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from core.frames import BODY_R_CAM_DOWN, make_pose, rpy_to_matrix_batch
from core.measurements import (AttitudeSamples, DepthSamples, DvlSamples, ImagePairs, NavMeasurements,
                                     UsblFixes)
from core.trajectory import Trajectory
from core.formats.acfr_images import acfr_image_name
from core.formats.acfr_pose import read_stereo_pose_est, write_stereo_pose_est
from core.formats.acfr_raw import read_raw_auv, write_raw_auv
from core.geo import LocalFrame

T0 = 1715483700.0


def make(hours: float) -> NavMeasurements:
    n = int(hours * 3600)
    rng = np.random.default_rng(0)
    td = T0 + np.arange(0, n, 0.2)
    ta = T0 + np.arange(0, n, 0.1)
    tp = T0 + np.arange(0, n, 0.5)
    tu = T0 + np.arange(0, n, 10.0)
    ti = T0 + 0.05 + np.arange(0, n, 0.5)
    return NavMeasurements(
        DvlSamples(td, rng.normal(0, 0.5, (len(td), 3)), np.full(len(td), 2.0), rng.random(len(td)) > 0.01),
        DepthSamples(tp, np.full(len(tp), 50.0)),
        AttitudeSamples(ta, rng.normal(0, 0.02, len(ta)), rng.normal(0, 0.02, len(ta)),
                        np.mod(np.linspace(0, 40, len(ta)), 2 * np.pi), source="PHINS_COMPASS"),
        UsblFixes(tu, rng.normal(0, 100, (len(tu), 3)), np.zeros((len(tu), 2)), np.full(len(tu), np.nan),
                  np.full(len(tu), np.nan)),
        None, ImagePairs(ti, [acfr_image_name(t, "L") for t in ti], [acfr_image_name(t + 0.001, "R") for t in ti]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    a = ap.parse_args()
    nav = make(a.hours)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "combined.RAW.auv"
        t = time.perf_counter()
        write_raw_auv(p, nav)
        tw = time.perf_counter() - t
        n_lines = sum(1 for _ in open(p))
        t = time.perf_counter()
        got, rep = read_raw_auv(p)
        tr = time.perf_counter() - t
        print(f"RAW.auv {a.hours:g} h: {n_lines} lines, {p.stat().st_size / 1e6:.1f} MB; write {tw:.2f} s "
              f"({n_lines / tw / 1e3:.0f} k lines/s), read {tr:.2f} s ({n_lines / tr / 1e3:.0f} k lines/s); "
              f"{len(got.images)} pairs")
        n = len(nav.images)
        rng = np.random.default_rng(1)
        R = rpy_to_matrix_batch(*rng.normal(0, 0.05, (2, n)), rng.uniform(-3, 3, n)) @ BODY_R_CAM_DOWN
        T = np.stack([make_pose(R[i], rng.uniform(-500, 500, 3)) for i in range(n)])
        traj = Trajectory(nav.images.stamp_s, T, ids=np.arange(n))
        fr = LocalFrame(-33.84, 151.26)
        q = Path(d) / "stereo_pose_est.data"
        t = time.perf_counter()
        write_stereo_pose_est(q, traj, nav.images.left, nav.images.right, np.full(n, 2.0), fr)
        tw = time.perf_counter() - t
        t = time.perf_counter()
        read_stereo_pose_est(q)
        tr = time.perf_counter() - t
        print(f"stereo_pose_est V2: {n} rows; write {tw:.2f} s, read {tr:.2f} s")


if __name__ == "__main__":
    main()
