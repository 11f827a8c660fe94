"""Benchmark of the navigation graph on a 4-hour dive: ~26,000 poses and 5,000 loop closures.

Prints: graph build, batch LM solve, all marginal covariances (bulk Bayes tree), naive gtsam.Marginals per pose
(timed on a sample, extrapolated), peak memory. Run by hand:  nice .venv/bin/python benchmarks/bench_nav_graph.py
Options: --closures N (5000), --naive-sample N (100), --preset nav4h.
"""

from __future__ import annotations

import argparse
import resource
import time

import gtsam
import numpy as np
import psutil


def rss_gb() -> float:
    return psutil.Process().memory_info().rss / 1e9


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="nav4h")
    ap.add_argument("--closures", type=int, default=5000)
    ap.add_argument("--naive-sample", type=int, default=100)
    ap.add_argument("--tol", type=float, default=None, help="NavConfig.relative_error_tol (default: the config's)")
    args = ap.parse_args()

    import simulation
    from navigation import metrics
    from navigation.config import NavConfig
    from navigation.graph import NavGraph, marginal_covariances
    from navigation.synthetic import synthetic_loop_closures

    t = time.perf_counter()
    sim = simulation.simulate_nav(args.preset, seed=0)
    print(f"simulate_nav({args.preset}): {len(sim.nav.images)} pairs, {len(sim.nav.dvl.stamp_s)} DVL samples, "
          f"{sim.truth_body.stamp_s[-1] - sim.truth_body.stamp_s[0]:.0f} s of dive in {time.perf_counter() - t:.1f} s")
    lcs, wrong = synthetic_loop_closures(sim.truth_cam, args.closures, np.random.default_rng(1), min_index_gap=100)
    print(f"synthetic loop closures: {len(lcs)} ({int(wrong.sum())} wrong)")

    cfg = NavConfig() if args.tol is None else NavConfig(relative_error_tol=args.tol)
    print(f"LM relative error tolerance {cfg.relative_error_tol}")
    t = time.perf_counter()
    g = NavGraph(sim.nav, sim.body_T_sensors, cfg, usbl_mode="descent_ascent")
    t_build = time.perf_counter() - t
    print(f"graph build (DR + nav factors): {g.n} poses, {g.graph.size()} factors in {t_build:.2f} s")

    # The pipeline's batch solve: nav-only LM (cached), least squares with all closures (3 iterations), robust LM,
    # outlier flags, final LM without the outliers, then every marginal covariance.
    # CPU time of each solver call (the machine is shared: wall time includes waiting for a core)
    cpu_log = []
    orig = g.optimise

    def timed(graph, initial, max_iterations=None, ordering=None):
        c0, w0 = time.process_time(), time.perf_counter()
        out = orig(graph, initial, max_iterations, ordering)
        cpu_log.append((graph.size(), time.perf_counter() - w0, time.process_time() - c0))
        return out

    g.optimise = timed
    t, c = time.perf_counter(), time.process_time()
    sol = g.solve(lcs)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    tm = sol.timings_s
    solve_s = sum(tm.get(k, 0.0) for k in ("nav_only_solve", "least_squares_solve", "robust_solve", "flag",
                                              "final_solve"))
    print(f"NavGraph.solve with {len(lcs)} closures: {wall:.1f} s wall, {cpu:.1f} s CPU (all threads)")
    print("  " + ", ".join(f"{k} {v:.2f} s" for k, v in tm.items()))
    print("  LM runs (factors, wall s, CPU s): " + "; ".join(f"{n} {w:.2f} {cc:.2f}" for n, w, cc in cpu_log)
          + f"; total CPU {sum(x[2] for x in cpu_log):.2f} s")
    print(f"  batch solve (nav-only + least squares + robust + flag + final): {solve_s:.2f} s; "
          f"marginal covariances of all {g.n} poses: {tm['covariances']:.2f} s")
    m = metrics.summary(sol.camera, sim.truth_cam)
    print(f"  flagged {sol.report['loop_closure_outliers']} closures (wrong {int(wrong.sum())}, "
          f"correct flags {int((sol.loop_closure_outliers & wrong).sum())}); ATE aligned {m['ate_aligned_m']:.3f} m,"
          f" unaligned {m['ate_unaligned_m']:.3f} m, inside 2-sigma {m['inside_2sigma_share']:.3f}")

    # Naive per-pose marginals (gtsam.Marginals) on a sample, against ours, on the final graph.
    graph = gtsam.NonlinearFactorGraph(g.graph)
    for cl, bad in zip(lcs, sol.loop_closure_outliers):
        if not bad:
            graph.add(g.closure_factor(cl, None))
    keys = [gtsam.symbol("x", i) for i in range(g.n)]
    est = sol.values
    t, c = time.perf_counter(), time.process_time()
    ours = marginal_covariances(graph, est, keys)
    print(f"marginal_covariances alone on the final graph: {time.perf_counter() - t:.2f} s wall, "
          f"{time.process_time() - c:.2f} s CPU")
    n = min(args.naive_sample, g.n)
    t = time.perf_counter()
    ref = gtsam.Marginals(graph, est)
    t_m0 = time.perf_counter() - t
    pick = np.random.default_rng(0).choice(g.n, n, replace=False)
    t = time.perf_counter()
    worst = 0.0
    for i in pick:
        cv = ref.marginalCovariance(keys[i])
        worst = max(worst, float(np.abs(cv - ours[keys[i]]).max() / np.abs(cv).max()))
    t_naive = (time.perf_counter() - t) / n
    print(f"naive gtsam.Marginals: setup {t_m0:.2f} s, {1000 * t_naive:.1f} ms per pose on {n} poses "
          f"-> {t_naive * g.n:.0f} s for all; max relative difference to ours {worst:.1e}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"peak memory (ru_maxrss): {peak:.2f} GB; rss now {rss_gb():.2f} GB; machine: {psutil.cpu_count()} cores")


if __name__ == "__main__":
    main()
