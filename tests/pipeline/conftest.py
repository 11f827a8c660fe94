"""Fixtures of the pipeline tests that run whole jobs: a loopback Dask cluster and a digest of a products folder."""

import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

# bookkeeping that differs between any two runs, and .key files (they hold the inputs' mtimes): not products
VOLATILE = ("reports/", "logs/", ".cache/", "report.html", "report/")


def _digest(products: Path) -> dict[str, str]:
    out = {}
    for p in sorted(Path(products).rglob("*")):
        rel = p.relative_to(products).as_posix()
        if p.is_file() and not rel.startswith(VOLATILE) and rel not in VOLATILE and not rel.endswith(".key"):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="session")
def products_digest():
    """digest(products folder) -> {relative path: sha256} of every product file, bookkeeping left out."""
    return _digest


@dataclass
class LoopbackCluster:
    scheduler_file: Path
    worker: subprocess.Popen  # `dask worker --nworkers 2`: its children are the nannies, theirs the workers

    @property
    def address(self) -> str:
        return json.loads(self.scheduler_file.read_text())["address"]


@pytest.fixture
def loopback_cluster(tmp_path):
    """A real Dask scheduler and one `dask worker --nworkers 2 --nthreads 1` (two nannies, one worker process each),
    as separate processes on loopback."""
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        for _ in range(200):
            if sched_file.exists() and sched_file.stat().st_size > 0:
                break
            time.sleep(0.1)
        else:
            pytest.fail("dask scheduler did not start")
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                       str(sched_file), "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                                       "--host", "127.0.0.1"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        yield LoopbackCluster(sched_file, procs[1])
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
