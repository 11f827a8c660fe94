"""Loop-closure proposals (stereo.loops.propose) at the scale benchmark's three sizes: time, peak memory, pairs.

Run by hand (it asserts nothing):
    .venv/bin/python benchmarks/bench_loops.py [--presets dive1k dive5k dive4h] [--samples 64]

Each preset's true camera poses at the pair times (simulate_nav, no images) stand for the SLAM start, with a
position uncertainty of --sigma-m and, as after a round of closures, --samples draws of each pose's error, so that
the proposal takes its sample-based path (the one whose memory grows with the pairs in reach). Printed per size:
poses, pairs within reach of the search radius, candidates, wall time and the peak of traced memory.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["dive1k", "dive5k", "dive4h"])
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--sigma-m", type=float, default=0.3, help="horizontal position sigma of every pose")
    args = ap.parse_args()

    import simulation
    from core.trajectory import Trajectory
    from stereo.config import LoopConfig
    from stereo.loops import propose

    print(f"{'preset':8s} {'poses':>7s} {'in reach':>10s} {'candidates':>10s} {'wall s':>7s} {'s/1k poses':>10s}"
          f" {'peak MB':>8s}")
    for preset in args.presets:
        sim = simulation.simulate_nav(preset, 0)
        cams = sim.truth_cam
        n = len(cams)
        rng = np.random.default_rng(0)
        cov = np.zeros((n, 6, 6))
        cov[:, :3, :3] = np.eye(3) * 0.002 ** 2
        cov[:, 3:, 3:] = np.diag([args.sigma_m ** 2, args.sigma_m ** 2, 0.05 ** 2])
        samples = (rng.standard_normal((n, args.samples, 6)) * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))[:, None]
                   ).astype(np.float32)
        traj = Trajectory(cams.stamp_s, cams.world_T_x, cov, samples=samples)
        altitude = np.full(n, sim.config.survey.altitude_m)
        cal = sim.calibration
        half = 0.5 * altitude * min(cal.image_size[0] / cal.K_left[0, 0], cal.image_size[1] / cal.K_left[1, 1])
        tracemalloc.start()
        t0 = time.perf_counter()
        cands = propose(traj, altitude, half, LoopConfig())
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        from scipy.spatial import cKDTree

        c = cams.world_T_x[:, :2, 3]
        reach = len(cKDTree(c).query_pairs(2 * half.max() + 3.0 * 2 * args.sigma_m * 2))
        print(f"{preset:8s} {n:7d} {reach:10d} {len(cands):10d} {wall:7.2f} {1e3 * wall / n:10.3f} {peak:8.0f}")


if __name__ == "__main__":
    main()
