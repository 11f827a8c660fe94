"""Simulator speed: navigation per preset, rendering pairs/s per resolution, and the whole demo dive written.

    python benchmarks/bench_simulate.py            # navigation + rendering figures
    python benchmarks/bench_simulate.py --demo     # also write the full demo dive (against its time target)
    python benchmarks/bench_simulate.py --figures  # also print the truth figures (epipolar, sub-pixel, drift)

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def bench_nav() -> None:
    import simulation

    for preset in ("tiny", "demo", "survey", "nav4h"):
        t = time.perf_counter()
        sim = simulation.simulate_nav(preset, 0)
        dt = time.perf_counter() - t
        hours = (sim.truth_body.stamp_s[-1] - sim.truth_body.stamp_s[0]) / 3600
        print(f"simulate_nav {preset:<7} {dt:6.2f} s   {hours:5.2f} h of dive, {len(sim.truth_body):>7} body poses, "
              f"{len(sim.truth_cam):>6} pairs, {len(sim.nav.dvl.stamp_s):>6} DVL, terrain {sim.terrain.shape}")


def bench_render(n_pairs: int = 6) -> None:
    import simulation
    from simulation.render import make_renderer, render_pair

    for preset, res in (("tiny", "340x256"), ("demo", "680x512"), ("demo", "1360x1024")):
        w, h = (int(v) for v in res.split("x"))
        sim = simulation.simulate_nav(preset, 0, {"camera": {"width_px": w, "height_px": h}})
        t = time.perf_counter()
        r = make_renderer(sim)
        setup = time.perf_counter() - t
        idx = np.linspace(0, len(sim.images) - 1, n_pairs + 1).round().astype(int)
        render_pair(sim, int(idx[0]), r)  # warm-up
        t, c = time.perf_counter(), time.process_time()
        for i in idx[1:]:
            render_pair(sim, int(i), r)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        print(f"render {res:>9} ({preset}): {n_pairs / wall:5.2f} pairs/s wall, {wall / n_pairs:5.2f} s/pair "
              f"({cpu / n_pairs:5.2f} s CPU/pair), renderer setup {setup:4.1f} s, mesh {sim.terrain.shape}")


def bench_demo(workers: int) -> None:
    import simulation

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        simulation.write_dive(os.path.join(d, "demo"), "demo", 0, workers=workers, progress=False)
        wall = time.perf_counter() - t
        n = len(simulation.simulate_nav("demo", 0).images)
        size = sum(f.stat().st_size for f in os.scandir(os.path.join(d, "demo", "i20240512_031500_cv")))
        print(f"write_dive demo ({workers} workers): {wall:6.1f} s for {n} pairs ({n / wall:4.2f} pairs/s overall), "
              f"images {size / 1e6:.0f} MB")


def figures() -> None:
    """The must-show figures, measured (the tests assert bands around these)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "simulation"))
    import simulation
    from test_nav import crossovers, first_order_deviation_drift, reference_dead_reckoning  # type: ignore

    sim = simulation.simulate_nav("tiny", 4, {"noise": {"enabled": False}})
    t, p = reference_dead_reckoning(sim)
    print(f"noise-free DR, tiny: max error {1000 * np.linalg.norm(p - sim.motion.position(t), axis=1).max():.3f} mm")
    for label, ov in (("deviation only 2 deg", {"noise": {"dvl_sigma_mps": 0, "dvl_scale_error": 0,
                                                          "roll_pitch_sigma_deg": 0, "heading_sigma_deg": 0}}),
                      ("deviation only 4 deg", {"noise": {"dvl_sigma_mps": 0, "dvl_scale_error": 0,
                                                          "roll_pitch_sigma_deg": 0, "heading_sigma_deg": 0,
                                                          "compass_deviation_deg": 4.0}}),
                      ("default noise", {}), ("default, no deviation", {"noise": {"compass_deviation_deg": 0}})):
        sim = simulation.simulate_nav("demo", 2, ov)
        t, p = reference_dead_reckoning(sim)
        truth = sim.motion.position(t)
        err = (p - truth)[:, :2]
        pred = first_order_deviation_drift(sim, t)
        i, j = crossovers(sim, t, truth)
        mis = np.linalg.norm(err[j] - err[i], axis=1)
        mp = np.linalg.norm(pred[j] - pred[i], axis=1)
        travel = np.sum(np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1))
        print(f"demo DR, {label:<22}: final drift {np.linalg.norm(err[-1]):.3f} m over {travel:.0f} m "
              f"(predicted by the deviation {np.linalg.norm(pred[-1]):.3f} m); {len(i)} crossovers, misclosure "
              f"median {np.median(mis):.3f} m, max {mis.max():.3f} m (deviation predicts {np.median(mp):.3f} / "
              f"{mp.max():.3f} m)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", action="store_true", help="also write the whole demo dive")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figures", action="store_true")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    bench_nav()
    bench_render()
    if args.demo:
        bench_demo(args.workers)
    if args.figures:
        figures()


if __name__ == "__main__":
    main()
