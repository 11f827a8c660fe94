"""Stereo throughput: per-pair features + stereo matching + triangulation, and loop-closure verification.

    python benchmarks/bench_stereo.py DIVE [--pairs 12]

DIVE is a simulated or real dive (e.g. `seafloor simulate --preset demo DIR`). Measures, on the dive's images:
  * OpenCV SIFT alone on one image (the floor), one thread (each process set up as a Dask worker is:
    pipeline.runner._prepare_worker_process);
  * process_pair (left SIFT, tracked into the right image by Lucas-Kanade or, with --method sift, SIFT on both
    images and epipolar-band matching; triangulation) on 1 core;
  * pairs/s on 2 cores: 2 spawned worker processes, each single-threaded (how the Dask stage runs), each loading
    its half of the pairs itself and starting together at a barrier;
at features of 680 px width (the default) and at full 1360x1024 (the images resized x2 when the dive is 680x512).
Then the verification time per loop-closure hypothesis (stereo.relative_pose) between pairs of the dive.
Prints figures; asserts nothing. Run it alone: it uses both cores.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

# one thread per process, as Dask workers have (they set these too): numpy's BLAS would otherwise run two threads
# in each of the two processes
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import numpy as np  # noqa: E402


def _load(dive_path: str, n: int):
    from pipeline.dive import Dive
    from stereo.preprocess import load_raw_image

    dive = Dive(dive_path)
    pairs = dive.nav.images
    # consecutive pairs from the middle of the dive: representative images, and they overlap (for verification)
    start = max(0, len(pairs) // 2 - n // 2)
    idx = np.arange(start, min(start + n, len(pairs)))
    bayer = None if str(dive.spec.images.bayer).lower() == "none" else str(dive.spec.images.bayer).lower()
    imgs = [(load_raw_image(dive.image_path(pairs.left[k]), bayer), load_raw_image(dive.image_path(pairs.right[k]),
                                                                                   None)) for k in idx]
    return dive.calibration, imgs


def _resize(imgs, calib, width: int):
    import cv2

    f = width / calib.image_size[0]
    if abs(f - 1) < 1e-9:
        return imgs, calib
    out = [(cv2.resize(a, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC),
            cv2.resize(b, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)) for a, b in imgs]
    return out, calib.scaled(f)


def _prepared(dive_path: str, n: int, width: int, max_width: int, method: str, part: int | None = None):
    """This process set up as a Dask worker is (one OpenCV thread, the malloc thresholds), its pairs loaded (every
    second one from `part` when given) at `width`, and process_pair warmed up: (imgs, calib, cfg, scale, rect)."""
    from pipeline.runner import _prepare_worker_process
    from stereo.config import FeatureConfig, MatchingConfig, StereoConfig
    from stereo.pair import feature_rectification, process_pair

    _prepare_worker_process()
    calib, imgs = _load(dive_path, n)
    imgs, calib = _resize(imgs, calib, width)
    if part is not None:
        imgs = imgs[part::2]
    cfg = StereoConfig(features=FeatureConfig(max_width_px=max_width), matching=MatchingConfig(method=method))
    s, rect = feature_rectification(calib, cfg)
    process_pair(imgs[0][0], imgs[0][1], calib, cfg, rect=rect)  # warm up
    return imgs, calib, cfg, s, rect


def _worker(dive_path: str, n: int, part: int, width: int, max_width: int, method: str, barrier, queue) -> None:
    """One of two processes: loads its half of the pairs itself (no images through pipes), waits for the other at
    the barrier, then times its pairs."""
    from stereo.pair import process_pair

    imgs, calib, cfg, _, rect = _prepared(dive_path, n, width, max_width, method, part)
    barrier.wait()
    t = time.perf_counter()
    for a, b in imgs:
        process_pair(a, b, calib, cfg, rect=rect)
    queue.put((len(imgs), time.perf_counter() - t))


def bench_pairs(dive_path: str, n: int, width: int, max_width: int, method: str) -> dict:
    from stereo.features import extract
    from stereo.pair import process_pair

    imgs, calib, cfg, s, rect = _prepared(dive_path, n, width, max_width, method)
    t = time.perf_counter()
    for a, _ in imgs:
        extract(a, cfg.features, s)
    sift = (time.perf_counter() - t) / len(imgs)
    t = time.perf_counter()
    n_pts = []
    for a, b in imgs:
        n_pts.append(len(process_pair(a, b, calib, cfg, rect=rect)))
    one = (time.perf_counter() - t) / len(imgs)
    del imgs
    ctx = mp.get_context("spawn")  # fork after OpenCV threads deadlocks
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(dive_path, n, part, width, max_width, method, barrier, queue))
             for part in (0, 1)]
    for p in procs:
        p.start()
    res = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    wall = max(r[1] for r in res)  # both started together at the barrier
    n_done = sum(r[0] for r in res)
    return {"image": f"{calib.image_size[0]}x{calib.image_size[1]}", "features_scale": s,
            "sift_one_image_s": sift, "pair_1core_s": one, "pairs_per_s_1core": 1 / one,
            "pairs_per_s_2cores": n_done / wall, "points_per_pair_median": float(np.median(n_pts))}


def bench_verify(imgs, calib, n_hyp: int = 30) -> dict:
    import cv2

    from stereo.config import StereoConfig
    from stereo.pair import process_pair
    from stereo.relative_pose import relative_pose

    cv2.setNumThreads(1)
    sps = [process_pair(a, b, calib, StereoConfig()) for a, b in imgs]
    times, acc = [], 0
    k = 0
    for d in (1, 2, 3, 4):
        for i in range(len(sps) - d):
            j = i + d
            if k >= n_hyp:
                break
            r = relative_pose(sps[i], sps[j])
            times.append(r.time_s)
            acc += r.accepted
            k += 1
    return {"hypotheses": len(times), "verify_s_median": float(np.median(times)),
            "verify_s_mean": float(np.mean(times)), "accepted": acc}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dive")
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--method", choices=["lk", "sift", "both"], default="both",
                    help="stereo.matching.method to time (default both)")
    args = ap.parse_args()
    calib, imgs = _load(args.dive, args.pairs)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; dive {args.dive}, "
          f"{len(imgs)} pairs at {calib.image_size[0]}x{calib.image_size[1]}")
    methods = ["lk", "sift"] if args.method == "both" else [args.method]
    for width in (680, 1360):
        for max_width in ((680,) if width == 680 else (680, 1360)):
            for method in methods:
                r = bench_pairs(args.dive, args.pairs, width, max_width, method)
                print(f"{method}: images {r['image']}, features at scale {r['features_scale']:.2f}: SIFT alone "
                      f"{r['sift_one_image_s'] * 1000:.0f} ms/image; features+stereo+triangulation "
                      f"{r['pair_1core_s'] * 1000:.0f} ms/pair on 1 core ({r['pairs_per_s_1core']:.2f} pairs/s), "
                      f"{r['pairs_per_s_2cores']:.2f} pairs/s on 2 cores; {r['points_per_pair_median']:.0f} "
                      "points/pair")
    v = bench_verify(imgs[: min(len(imgs), 8)], calib)
    print(f"loop-closure verification: {v['verify_s_median'] * 1000:.0f} ms median per hypothesis "
          f"({v['hypotheses']} hypotheses, {v['accepted']} accepted)")


if __name__ == "__main__":
    main()
