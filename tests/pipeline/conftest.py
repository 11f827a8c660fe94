"""Fixtures of the pipeline tests that run whole jobs: a loopback Dask cluster and a digest of a products folder."""

import hashlib
import json
import subprocess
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
    from pipeline.runner import start_loopback_cluster, stop_loopback_cluster

    try:
        _, procs = start_loopback_cluster(tmp_path, 2)
    except RuntimeError as e:
        pytest.fail(str(e))
    try:
        yield LoopbackCluster(tmp_path / "scheduler.json", procs[1])
    finally:
        stop_loopback_cluster(procs)