"""Benchmark of the stereo bundle adjustment, whole against in windows, on synthetic lawnmower surveys of growing size.

Each (size, mode) runs in its own process, so that its peak memory (ru_maxrss, GTSAM's allocations included) is its
own. The survey is stereo.synthetic's (true correspondences as the links: neighbours up to 2 pairs apart and pairs of
different legs sharing 30 landmarks); the start is the truth with a random-walk drift, as a pose graph leaves it.
Prints per run: poses, tracks, windows, wall time, time per pose, peak memory and the aligned ATE against the truth.

Run by hand:  nice -n 19 .venv/bin/python benchmarks/bench_bundle.py --sizes 200 1000 3000 --window 400 --overlap 80
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np


def survey_problem(n_poses: int, seed: int = 0):
    """(survey, links, start) with about n_poses poses: legs of 8 m at 0.3 m steps, 1 m apart, and a cross leg."""
    from core.frames import make_pose, rot_z
    from core.trajectory import Trajectory
    from stereo.bundle import Link
    from stereo.synthetic import make_survey

    n_legs = max(2, round(n_poses / 28))
    s = make_survey(seed=seed, n_legs=n_legs)
    n = len(s.pairs)
    centres = s.truth.world_T_x[:, :2, 3]
    links = []
    for i in range(n):
        near = np.flatnonzero(np.linalg.norm(centres[i + 1:] - centres[i], axis=1) < 1.5) + i + 1
        for j in near.tolist():
            common, a, b = np.intersect1d(s.landmark_ids[i], s.landmark_ids[j], return_indices=True)
            if (j - i <= 2 and len(common) >= 10) or (j - i > 10 and len(common) >= 30):
                links.append(Link(i, j, a, b))
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(scale=0.003, size=(n, 3)), axis=0)
    T = np.array([s.truth.world_T_x[k] @ make_pose(rot_z(np.radians(rng.normal(scale=0.2))),
                                                   walk[k] + rng.normal(scale=0.005, size=3)) for k in range(n)])
    cov = np.tile(np.diag([np.radians(0.3) ** 2] * 3 + [0.02 ** 2] * 3), (n, 1, 1))
    return s, links, Trajectory(s.truth.stamp_s, T, cov)


def ate_aligned(traj, truth) -> float:
    A, B = traj.world_T_x[:, :3, 3], truth.world_T_x[:, :3, 3]
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return float(np.sqrt(np.mean(np.sum(((A - ca) @ R.T + cb - B) ** 2, axis=1))))


def one_run(n_poses: int, mode: str, window: int, overlap: int) -> dict:
    from stereo.bundle import bundle_adjust
    from stereo.config import BundleConfig

    s, links, start = survey_problem(n_poses)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    cfg = replace(BundleConfig(), window_pairs=0 if mode == "whole" else window, overlap_pairs=overlap)
    t = time.perf_counter()
    res = bundle_adjust(start, lambda k: s.pairs[k], links, s.rect, cfg)
    wall = time.perf_counter() - t
    return {"poses": len(start), "tracks": res.n_tracks, "windows": len(res.windows) or 1, "wall_s": wall,
            "ms_per_pose": 1000 * wall / len(start),
            "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            "peak_gb_before_bundle": rss_before, "ate_mm": 1000 * ate_aligned(res.trajectory, s.truth),
            "ate_start_mm": 1000 * ate_aligned(start, s.truth)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[200, 1000, 3000])
    ap.add_argument("--window", type=int, default=400, help="stereo.bundle.window_pairs of the windowed runs")
    ap.add_argument("--overlap", type=int, default=80, help="stereo.bundle.overlap_pairs of the windowed runs")
    ap.add_argument("--one", nargs=2, metavar=("SIZE", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one_run(int(args.one[0]), args.one[1], args.window, args.overlap)))
        return
    print(f"{'poses':>6} {'mode':>8} {'tracks':>7} {'windows':>7} {'wall s':>7} {'ms/pose':>8} {'peak GB':>8} "
          f"{'(before)':>8} {'ATE mm':>7} {'start':>6}")
    for size in args.sizes:
        for mode in ("whole", "windows"):
            out = subprocess.run([sys.executable, __file__, "--window", str(args.window), "--overlap",
                                  str(args.overlap), "--one", str(size), mode], capture_output=True, text=True,
                                 check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{r['poses']:>6} {mode:>8} {r['tracks']:>7} {r['windows']:>7} {r['wall_s']:>7.1f} "
                  f"{r['ms_per_pose']:>8.1f} {r['peak_gb']:>8.2f} {r['peak_gb_before_bundle']:>8.2f} "
                  f"{r['ate_mm']:>7.2f} {r['ate_start_mm']:>6.1f}", flush=True)


if __name__ == "__main__":
    main()
