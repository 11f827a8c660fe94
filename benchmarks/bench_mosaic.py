"""Time per frame of a camera-only mosaic (features, matching, alignment, exposure, blending) on a simulated dive's
left images. Prints figures; asserts nothing.

    nice .venv/bin/python benchmarks/bench_mosaic.py DIVE [--frames N] [--workers 2] [--model similarity]

DIVE: a dive folder (e.g. `seafloor simulate --preset mosaic DIVE`, 680x512). The navigation is not read; the
calibration undistorts. The load average before and after is printed: on a shared machine it says how much of the
two cores the run had.
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dive")
    ap.add_argument("--frames", type=int, default=0, help="the first N frames only (0: all)")
    ap.add_argument("--workers", type=int, default=2, help="threads for features and matching")
    ap.add_argument("--model", default="similarity")
    ap.add_argument("--n-features", type=int, default=None, help="mosaic.n_features (default: the setting's)")
    ap.add_argument("--feature-width", type=int, default=None, help="mosaic.feature_width_px")
    ap.add_argument("--save", metavar="PNG", help="write the mosaic, at most 1600 px wide, to this PNG")
    ap.add_argument("--graph", metavar="PNG", help="write the match graph figure to this PNG")
    args = ap.parse_args()

    from mosaic.build import build, output_frame, render
    from mosaic.config import MosaicConfig
    from pipeline.dive import Dive
    from pipeline.stages_mosaic import dive_frames

    dive = Dive(args.dive)
    src = dive_frames(dive)
    n = args.frames or len(src.names)
    extra = {k: v for k, v in (("n_features", args.n_features), ("feature_width_px", args.feature_width)) if v}
    cfg = MosaicConfig(model=args.model, **extra)
    h, w = src.load(0).shape[:2]
    load0 = os.getloadavg()
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    res = build(n, src.load, cfg, camera=src.camera, workers=args.workers)
    t1 = time.perf_counter()
    M, shape, _ = output_frame(res, max_px=cfg.max_mosaic_px)
    img, cov, info = render(res, src.load, M, shape, cfg, camera=src.camera)
    t2 = time.perf_counter()
    if args.save:
        import cv2
        import numpy as np

        f = min(1.0, 1600 / img.shape[1])
        small = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        u8 = np.round(np.clip(small, 0, 1) * 255).astype(np.uint8)
        cv2.imwrite(args.save, cv2.cvtColor(u8, cv2.COLOR_RGB2BGR) if u8.ndim == 3 else u8)
    if args.graph:
        from pathlib import Path

        from pipeline.stages_mosaic import write_graph_figure

        write_graph_figure(Path(args.graph), res)
    cpu = time.process_time() - cpu0
    load1 = os.getloadavg()
    ts = res.info["time_s"]
    print(f"mosaic of {n} frames at {w}x{h}, {args.workers} threads, model {cfg.model}, {cfg.n_features} features "
          f"at {cfg.feature_width_px} px: "
          f"{len(res.transforms)} placed, {len(res.links)} links ({res.info['pairs_tried']} pairs tried), "
          f"mosaic {shape[1]}x{shape[0]} px")
    print(f"  features  {ts['features']:7.1f} s  {1000 * ts['features'] / n:6.0f} ms/frame")
    print(f"  matching  {ts['matching']:7.1f} s  {1000 * ts['matching'] / n:6.0f} ms/frame "
          f"({1000 * ts['matching'] / max(1, res.info['pairs_tried']):.0f} ms/pair)")
    print(f"  alignment {ts['alignment']:7.1f} s  {1000 * ts['alignment'] / n:6.0f} ms/frame")
    print(f"  exposure  {ts['exposure']:7.1f} s  {1000 * ts['exposure'] / n:6.0f} ms/frame")
    print(f"  blending  {info['time_s']:7.1f} s  {1000 * info['time_s'] / n:6.0f} ms/frame")
    total = t2 - t0
    print(f"  total     {total:7.1f} s  {n / total:6.2f} frames/s  (CPU {cpu:.1f} s in this process, "
          f"{cpu / total:.2f} cores)")
    print(f"  load average {load0[0]:.1f} before, {load1[0]:.1f} after")


if __name__ == "__main__":
    main()
