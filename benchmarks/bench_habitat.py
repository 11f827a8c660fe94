"""Time per image of the habitat stage on a processed dive, beside stereo_pairs' time per pair. Prints figures;
asserts nothing.

    nice .venv/bin/python benchmarks/bench_habitat.py DIVE [--out PRODUCTS] [--labels CSV] [--workers N]

The stages up to bundle_adjust run first when they are not fresh (their time is not counted). The habitat stage then
runs twice: from scratch (its per-image products removed: images read, statistics and RootSIFT) and again with a
changed classifier setting (the per-image products kept: the whole-dive part alone).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dive")
    ap.add_argument("--out", help="products folder (default DIVE/products)")
    ap.add_argument("--labels", help="labels CSV (default: the dive's labels.csv, if any)")
    ap.add_argument("--workers", type=int, default=None, help="Dask workers (default: one per core; 1 = serial)")
    args = ap.parse_args()

    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.runner import dask_client
    from pipeline.stages import all_stages, run_stages, select

    dive = Dive(args.dive, args.out)
    extra = [f"habitat.labels_csv={os.path.abspath(args.labels)}"] if args.labels else []
    cfg = load_config("default", dive.root, extra)
    with dask_client(cfg, None, args.workers) as client:
        run_stages(dive, cfg, select(all_stages(), None, "bundle_adjust"), client=client)
        shutil.rmtree(dive.path("habitat_images", make_parent=False), ignore_errors=True)
        habitat = select(all_stages(), "habitat", "habitat")
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        run_stages(dive, cfg, habitat, client=client, force=True)
        cold = time.perf_counter() - t0
        first = dive.load_report("habitat")
        svm_c = cfg.habitat.svm_c
        cfg2 = load_config("default", dive.root, [*extra, f"habitat.svm_c={svm_c * 1.5 + 1}"])
        t0 = time.perf_counter()
        run_stages(dive, cfg2, habitat, client=client)
        warm = time.perf_counter() - t0
        load1 = os.getloadavg()
    res = first["result"]
    n = res["n_images"]
    t = res["timings_s"]
    pairs = dive.load_report("stereo_pairs") or {}
    workers = args.workers or cfg.run.workers or os.cpu_count()
    print(f"dive {dive.root.name}: {n} images, {res['n_labelled']} labelled; {os.cpu_count()} cores, "
          f"{workers} worker(s); load average {load0[0]:.2f} before, {load1[0]:.2f} after")
    print(f"habitat from scratch: {cold:.1f} s = {1000 * cold / n:.1f} ms per image")
    print(f"  per-image part (read, resize, statistics, RootSIFT; wall): {t['images']:.1f} s = "
          f"{1000 * t['images'] / n:.1f} ms per image (workers: statistics {1000 * t['worker_statistics'] / n:.1f}, "
          f"descriptors {1000 * t['worker_descriptors'] / n:.1f} ms per image)")
    print(f"  whole-dive part (vocabulary, topics, clusters): {t['model']:.1f} s = {1000 * t['model'] / n:.1f} ms "
          f"per image; classifiers (cross-validation, fit, maps, figures): {t['classify']:.1f} s")
    print(f"habitat again with a changed classifier setting (images kept): {warm:.1f} s = "
          f"{1000 * warm / n:.1f} ms per image")
    if pairs.get("wall_time_s") and (pairs.get("result") or {}).get("n_processed"):
        pr = pairs["result"]
        print(f"stereo_pairs (its last run, from its report): {pairs['wall_time_s']:.1f} s for {pr['n_processed']} "
              f"pairs = {1000 * pairs['wall_time_s'] / pr['n_processed']:.1f} ms per pair")


if __name__ == "__main__":
    main()
