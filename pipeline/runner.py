"""Running the stages of a dive: config layers, logging to the products folder, the Dask client."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from typing import Any

from pipeline.config import load_config
from pipeline.dive import Dive

logger = logging.getLogger(__name__)


# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_malloc_tuned = False  # set once _tune_malloc has changed this process's thresholds


def _prepare_worker_process() -> None:
    """One OpenCV thread (Dask's worker threads are the parallelism; OpenCV's pool would put two threads on every core
    of a full local cluster), and malloc thresholds that keep large buffers on the heap.

    glibc serves allocations above its mmap threshold (128 kB, raised dynamically unless any MALLOC_ setting such as
    the nanny's MALLOC_TRIM_THRESHOLD_ is present) with fresh mmaps that the kernel faults in and zeroes on every use.
    Each stereo pair allocates hundreds of MB of pyramid levels and image buffers that way (docs/performance.md
    has what the thresholds save)."""
    import cv2

    cv2.setNumThreads(1)
    _tune_malloc()


def _tune_malloc() -> None:
    import ctypes

    global _malloc_tuned
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:  # the user's own choice
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return
    # glibc's ceiling for its dynamic threshold (16 MB images fit under it), and freed buffers kept for the next item
    _malloc_tuned = bool(libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)) & bool(libc.mallopt(_M_TRIM_THRESHOLD, 256 << 20))


def _prepare_workers(client) -> None:
    from dask.distributed import WorkerPlugin

    class PrepareWorker(WorkerPlugin):
        name = "seafloor-prepare-worker"

        def setup(self, worker):
            _prepare_worker_process()

    client.register_plugin(PrepareWorker())


@contextlib.contextmanager
def dask_client(cfg: Any, scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A dask.distributed Client: on `scheduler` if given, else a local cluster of worker processes; None = serial."""
    scheduler = scheduler or cfg.run.scheduler or None
    n = workers if workers is not None else (cfg.run.workers or os.cpu_count() or 1)
    _tune_malloc()  # the driver does the bundle adjustment and the serial work
    if not scheduler and n <= 1:
        yield None
        return
    from dask.distributed import Client, LocalCluster

    # distributed configures its own loggers at INFO; the console wants only its warnings (the log file too).
    for name in list(logging.root.manager.loggerDict):
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.WARNING)

    if scheduler:
        logger.info("dask: connecting to %s", scheduler)
        with Client(scheduler, timeout="30s") as client:
            _prepare_workers(client)
            yield client
        return
    # Separate worker processes (spawned, not forked: OpenCV threads and fork deadlock), one thread each.
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                      memory_limit=cfg.run.memory_limit_per_worker, silence_logs=logging.WARNING) as cluster, \
            Client(cluster) as client:
        logger.info("dask: local cluster with %d worker processes", n)
        _prepare_workers(client)
        yield client


def remove_stale_temporaries(products) -> int:
    """Delete the temporaries (see core/atomic.py) that a killed run left; they never hold a final product."""
    n = 0
    for p in products.rglob(".*.tmp*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def process_dive(dive_path: str, *, out: str | None = None, preset: str = "default", overrides: list[str] = (),
                 start: str | None = None, stop: str | None = None, force: bool = False,
                 scheduler: str | None = None, workers: int | None = None) -> list[dict]:
    from pipeline.logs import add_log_file
    from pipeline.stages import all_stages, run_stages, select

    dive = Dive(dive_path, out)
    dive.products.mkdir(parents=True, exist_ok=True)
    log_path = add_log_file(dive.logs_dir)
    removed = remove_stale_temporaries(dive.products)
    if removed:
        logger.info("removed %d temporary files left by an interrupted run", removed)
    cfg = load_config(preset, dive.root, list(overrides))
    stages = select(all_stages(), start, stop)
    logger.info("seafloor process %s -> %s (%d stages; log %s)", dive.root, dive.products, len(stages), log_path)
    t0 = time.perf_counter()
    with dask_client(cfg, scheduler, workers) as client:
        summaries = run_stages(dive, cfg, stages, force=force, client=client)
    logger.info("all stages done in %.1f s; products in %s", time.perf_counter() - t0, dive.products)
    return summaries


def start_loopback_cluster(folder: str | os.PathLike, n_workers: int = 2, timeout_s: float = 60.0
                           ) -> tuple[str, list]:
    """A Dask scheduler and one `dask worker --nworkers n_workers --nthreads 1` (a nanny and a worker process
    each), as separate processes on loopback: what `--scheduler` is given on a real cluster, for the cluster
    benchmarks and tests. Returns (the scheduler's address, the processes: scheduler first, then the worker
    command); stop them with stop_loopback_cluster. The scheduler file is written in `folder`."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    sched_file = Path(folder) / "scheduler.json"
    sched_file.unlink(missing_ok=True)
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    t0 = time.monotonic()
    while not (sched_file.exists() and sched_file.stat().st_size):
        if time.monotonic() - t0 > timeout_s or procs[0].poll() is not None:
            stop_loopback_cluster(procs)
            raise RuntimeError(f"the dask scheduler did not start within {timeout_s:.0f} s")
        time.sleep(0.1)
    procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                   str(sched_file), "--nworkers", str(n_workers), "--nthreads", "1",
                                   "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
    return json.loads(sched_file.read_text())["address"], procs


def stop_loopback_cluster(procs: list) -> None:
    """Stop the processes of start_loopback_cluster: terminate, then kill what has not stopped within 20 s."""
    import subprocess

    for p in reversed(procs):
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
