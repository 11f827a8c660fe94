"""`seafloor process` on a separate Dask cluster, with and without a worker killed mid-stage, against a local run.

Run by hand (it asserts nothing):
    .venv/bin/seafloor simulate --preset tiny /tmp/bench-tiny
    .venv/bin/python benchmarks/bench_cluster.py --dive /tmp/bench-tiny

Three runs of the same dive, each into its own products folder under it: a local cluster (products-cluster-local),
a loopback cluster of one scheduler and one `dask worker --nworkers 2 --nthreads 1` (products-cluster-plain), and a
fresh loopback cluster on which one worker process is killed with SIGKILL in the middle of stereo_pairs and, once its
nanny has started a new one, in the middle of texture (products-cluster-killed). It prints each run's wall time, when
each kill happened, and how many products (files outside reports/, logs/, .cache/, report*, and no .key files) differ
from the local run's, byte for byte. The local run is a local cluster of --workers workers (2; 1 is a serial run,
whose items run in the driver under one BLAS thread, as on a worker).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


VOLATILE = ("reports/", "logs/", ".cache/", "report.html", "report/")  # as tests/pipeline/conftest.py


def _digest(products: Path) -> dict[str, str]:
    out = {}
    for p in sorted(products.rglob("*")):
        rel = p.relative_to(products).as_posix()
        if p.is_file() and not rel.startswith(VOLATILE) and rel not in VOLATILE and not rel.endswith(".key"):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _process(dive: Path, out: Path, *extra: str) -> subprocess.Popen:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", "-q", "process", str(dive), "--out", str(out),
                             *extra], stdout=subprocess.DEVNULL, stderr=open(out.parent / f"{out.name}.stderr", "wb"))


def _kill_points(dive_obj) -> list[tuple]:
    """(stage, its done items, items to wait for, its task name prefix): a kill once that many items are done
    (an item's key file is written last) and the stage's report is not."""
    from pipeline.dive import CELL_SUFFIXES

    return [("stereo_pairs", lambda: len(list(dive_obj.path("pairs", make_parent=False).glob("*.npz.key"))), 4,
             "_pair_task"),
            ("texture", lambda: len(list(dive_obj.path("cells", make_parent=False).glob(
                f"*{CELL_SUFFIXES['colour']}.key"))), 1, "_texture_cell_item")]


def _run_killing(dive: Path, out: Path, address: str, n_workers: int) -> tuple[int, float, list[dict]]:
    """The run on `address`, killing a busy worker process at each kill point: (exit code, wall s, the kills)."""
    from dask.distributed import Client

    from pipeline.dive import Dive

    d = Dive(dive, out)
    kills = []
    with Client(address, timeout="30s") as client:
        client.wait_for_workers(n_workers, timeout=120)
        t0 = time.perf_counter()
        p = _process(dive, out, "--scheduler", address)
        for stage, done, at, prefix in _kill_points(d):
            report = d.stage_report(stage)
            while p.poll() is None:
                if done() >= at and not report.exists():
                    busy = {a: [k for k in keys if str(k).startswith(prefix)]
                            for a, keys in client.processing().items()}
                    busy = {a: keys for a, keys in busy.items() if keys}
                    if busy:
                        addr = next(iter(busy))
                        pid = client.run(os.getpid, workers=[addr])[addr]
                        os.kill(pid, signal.SIGKILL)
                        kills.append({"stage": stage, "address": addr, "at_s": time.perf_counter() - t0, "pid": pid,
                                      "tasks": len(busy[addr]), "n_done": done(),
                                      "report_then": report.exists()})
                        break
                time.sleep(0.02)
            while p.poll() is None and kills:  # the nanny's new worker, and the dead one dropped
                workers = client.scheduler_info()["workers"]
                if len(workers) == n_workers and kills[-1]["address"] not in workers:
                    break
                time.sleep(0.2)
        rc = p.wait()
    return rc, time.perf_counter() - t0, kills


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dive", required=True, type=Path, help="an existing (simulated) dive")
    ap.add_argument("--workers", type=int, default=2, help="workers of the local run and of each loopback cluster")
    args = ap.parse_args()
    from pipeline.runner import start_loopback_cluster, stop_loopback_cluster

    dive = args.dive.resolve()
    outs = {k: dive / f"products-cluster-{k}" for k in ("local", "plain", "killed")}
    walls, rcs, kills = {}, {}, []

    t0 = time.perf_counter()
    rcs["local"] = _process(dive, outs["local"], "--workers", str(args.workers)).wait()
    walls["local"] = time.perf_counter() - t0

    address, procs = start_loopback_cluster(dive, args.workers)
    try:
        t0 = time.perf_counter()
        rcs["plain"] = _process(dive, outs["plain"], "--scheduler", address).wait()
        walls["plain"] = time.perf_counter() - t0
    finally:
        stop_loopback_cluster(procs)
    address, procs = start_loopback_cluster(dive, args.workers)  # a fresh one: no worker restarted yet
    try:
        rcs["killed"], walls["killed"], kills = _run_killing(dive, outs["killed"], address, args.workers)
    finally:
        stop_loopback_cluster(procs)

    from pipeline.dive import CELL_SUFFIXES, Dive

    d = Dive(dive, outs["local"])
    n_items = {"stereo_pairs": len(list(d.path("pairs", make_parent=False).glob("*.npz"))),
               "texture": len(list(d.path("cells", make_parent=False).glob(f"*{CELL_SUFFIXES['colour']}")))}
    ref = _digest(outs["local"])
    print(f"\n{dive}: {os.cpu_count()} cores, {args.workers} workers in each run")
    print(f"{'run':8s} {'exit':>4s} {'wall s':>8s} {'files':>6s} {'differ':>6s} {'missing':>7s} {'extra':>5s}  folder")
    differing = {}
    for k, out in outs.items():
        got = _digest(out)
        differ = sorted(f for f in ref.keys() & got.keys() if ref[f] != got[f])
        missing, extra = sorted(ref.keys() - got.keys()), sorted(got.keys() - ref.keys())
        differing[k] = differ + [f"{f} (missing)" for f in missing] + [f"{f} (extra)" for f in extra]
        print(f"{k:8s} {rcs[k]:4d} {walls[k]:8.1f} {len(got):6d} {len(differ):6d} {len(missing):7d} {len(extra):5d}  "
              f"{out.name}")
    print(f"\n{'kill':12s} {'at s':>6s} {'items done':>10s} {'report':>6s} {'tasks held':>10s} {'pid':>8s}")
    for kl in kills:
        print(f"{kl['stage']:12s} {kl['at_s']:6.1f} {kl['n_done']:>4d} of {n_items[kl['stage']]:<3d} "
              f"{'yes' if kl['report_then'] else 'no':>6s} {kl['tasks']:10d} {kl['pid']:8d}")
    if len(kills) < 2:
        print(f"only {len(kills)} of the 2 kills happened")
    for k, files in differing.items():
        for f in files[:8]:
            print(f"{k}: differs from local: {f}")


if __name__ == "__main__":
    main()
