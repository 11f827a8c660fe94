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


def _one_opencv_thread() -> None:
    import cv2

    cv2.setNumThreads(1)


def _prepare_workers(client) -> None:
    """Each Dask worker thread is one unit of parallelism: OpenCV's own pool (pthreads, one thread per core) would
    put two threads on every core of a full local cluster. Dask already sets OMP/MKL/OpenBLAS to one thread."""
    from dask.distributed import WorkerPlugin

    class OneOpenCVThread(WorkerPlugin):
        name = "seafloor-one-opencv-thread"

        def setup(self, worker):
            _one_opencv_thread()

    client.register_plugin(OneOpenCVThread())


@contextlib.contextmanager
def dask_client(cfg: Any, scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A dask.distributed Client: on `scheduler` if given, else a local cluster of worker processes; None = serial."""
    scheduler = scheduler or cfg.run.scheduler or None
    n = workers if workers is not None else (cfg.run.workers or os.cpu_count() or 1)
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
    import dask

    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers. Any such setting switches off glibc's dynamic
    # mmap threshold, so every large buffer (each level of a SIFT pyramid) is a fresh mmap that the kernel must
    # fault in and zero: stereo pairs cost 12 % more in one process and 20 % more in two. The workers keep glibc's
    # defaults and the one-thread settings.
    environ = {k: v for k, v in (dask.config.get("distributed.nanny.pre-spawn-environ") or {}).items()
               if not k.startswith("MALLOC_")}
    # Separate worker processes (spawned, not forked: OpenCV threads and fork deadlock), one thread each.
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}), \
            LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                         memory_limit=cfg.run.memory_limit_per_worker, silence_logs=logging.WARNING) as cluster, \
            Client(cluster) as client:
        logger.info("dask: local cluster with %d worker processes", n)
        _prepare_workers(client)
        yield client


def remove_stale_temporaries(products) -> int:
    """Delete the temporaries (see pipeline/atomic.py) that a killed run left; they never hold a final product."""
    n = 0
    for p in products.rglob(".*.tmp*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def process_dive(dive_path: str, *, out: str | None = None, preset: str = "default", overrides: list[str] = (),
                 start: str | None = None, stop: str | None = None, force: bool = False,
                 scheduler: str | None = None, workers: int | None = None) -> list[dict]:
    from pipeline.cli import add_log_file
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
