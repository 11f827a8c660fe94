"""End-to-end throughput of `seafloor process` (issue 7): stereo pairs per second, stage by stage, peak memory.

Run by hand (it asserts nothing):
    .venv/bin/python benchmarks/bench_process.py --preset survey --dir /tmp/bench-survey [--pairs 200]
    .venv/bin/python benchmarks/bench_process.py --dir /tmp/bench-survey --scheduler-loopback   # 2-worker cluster

It simulates the dive once (kept in --dir), then processes it into a fresh products folder and prints, per stage,
wall time, pairs per second and peak RSS of the driver and of the workers (from the stage reports).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def _loopback_cluster(tmp: Path, n_workers: int) -> tuple[str, list[subprocess.Popen]]:
    sched_file = tmp / "scheduler.json"
    sched_file.unlink(missing_ok=True)
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    while not (sched_file.exists() and sched_file.stat().st_size):
        time.sleep(0.1)
    procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                   str(sched_file), "--nworkers", str(n_workers), "--nthreads", "1",
                                   "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    return json.loads(sched_file.read_text())["address"], procs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="survey")
    ap.add_argument("--dir", default="/tmp/seafloor-bench")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler-loopback", action="store_true", help="run on a separate 2-worker Dask cluster")
    ap.add_argument("--set", dest="sim_set", action="append", default=[], help="simulation overrides")
    args = ap.parse_args()

    from pipeline.cli import configure_logging, main as cli_main
    from pipeline.runner import process_dive

    configure_logging(quiet=True)
    dive = Path(args.dir)
    if not (dive / "dive.yaml").exists():
        t = time.perf_counter()
        sim_args = ["simulate", "--preset", args.preset, str(dive)]
        for s in args.sim_set:
            sim_args += ["--set", s]
        rc = cli_main(sim_args)
        if rc:
            sys.exit(rc)
        print(f"simulated {args.preset} in {time.perf_counter() - t:.0f} s")
    out = dive / f"products-bench-{'cluster' if args.scheduler_loopback else 'local'}"
    shutil.rmtree(out, ignore_errors=True)
    procs: list[subprocess.Popen] = []
    scheduler = None
    if args.scheduler_loopback:
        scheduler, procs = _loopback_cluster(dive, args.workers)
    try:
        t0 = time.perf_counter()
        process_dive(str(dive), out=str(out), scheduler=scheduler, workers=args.workers)
        wall = time.perf_counter() - t0
    finally:
        for p in procs:
            p.terminate()
    n_pairs = None
    rows = []
    for name in json.loads(json.dumps([p.stem for p in sorted((out / "reports").glob("*.json"))])):
        r = json.loads((out / "reports" / f"{name}.json").read_text())
        rows.append((r.get("finished_utc", ""), name, r["wall_time_s"], r.get("peak_rss_mb"), r.get("result", {})))
        n_pairs = n_pairs or (r.get("result", {}).get("metrics", {}) or {}).get("n_pairs")
    rows.sort()
    from pipeline.formats.load import load_nav
    from pipeline.dive_spec import load_dive_spec

    n_pairs = len(load_nav(dive, load_dive_spec(dive / "dive.yaml")).images)
    print(f"\n{args.preset}: {n_pairs} pairs, {os.cpu_count()} cores, "
          f"{'loopback cluster' if scheduler else 'local cluster'} with {args.workers} workers")
    print(f"{'stage':16s} {'wall s':>8s} {'pairs/s':>8s} {'driver peak MB':>15s}")
    for _, name, w, rss, _res in rows:
        print(f"{name:16s} {w:8.1f} {n_pairs / w if w else float('inf'):8.1f} {rss or 0:15.0f}")
    print(f"{'total':16s} {wall:8.1f} {n_pairs / wall:8.2f}")


if __name__ == "__main__":
    main()
