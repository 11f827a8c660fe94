"""`seafloor process --scheduler` on a separate Dask scheduler and nanny-managed workers gives a local run's products
byte for byte, also when a worker process is killed (SIGKILL) in the middle of stereo_pairs and of texture: the nanny
starts a new worker and the scheduler reruns the tasks that the dead one held."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from pipeline.dive import CELL_SUFFIXES, Dive

def _assert_same(got: dict[str, str], expected: dict[str, str]) -> None:
    assert sorted(got.keys() - expected.keys()) == [], "files that the local run did not write"
    assert sorted(expected.keys() - got.keys()) == [], "files that the local run wrote and this one did not"
    differ = [k for k in expected if got[k] != expected[k]]
    assert not differ, f"{len(differ)} of {len(expected)} products differ from the local run: {differ[:10]}"


def _process(dive: Path, out: Path, *extra: str) -> subprocess.Popen:
    # stderr to a file: a pipe nobody reads could fill with the cluster's warnings and stall the run
    err = open(out.parent / f"{out.name}.stderr", "wb")
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", "-q", "process", str(dive), "--out", str(out),
                             *extra], stdout=subprocess.DEVNULL, stderr=err)


def _stderr(out: Path) -> str:
    return (out.parent / f"{out.name}.stderr").read_text(errors="replace")[-3000:]


@pytest.fixture(scope="module")
def reference(tiny_dive, tmp_path_factory, products_digest) -> dict[str, str]:
    """The products of a serial run (--workers 1): its items run in the driver, under one BLAS thread as on a
    worker (a threaded dot product rounds differently: evaluation/truth.json's colour RMSE with a gain alone
    differed in its last digit before Context.imap's serial path held BLAS to one thread)."""
    out = tmp_path_factory.mktemp("kill") / "local"
    p = _process(tiny_dive, out, "--workers", "1")
    assert p.wait(timeout=900) == 0, _stderr(out)
    digest = products_digest(out)
    assert "meshing/model.ply" in digest and "ortho/orthomosaic.tif" in digest
    return digest


@pytest.mark.slow
def test_process_on_loopback_cluster_gives_local_products(tiny_dive, tmp_path, loopback_cluster, reference,
                                                          products_digest):
    address = loopback_cluster.address
    out = tmp_path / "cluster"
    p = _process(tiny_dive, out, "--scheduler", address)
    assert p.wait(timeout=900) == 0, _stderr(out)
    _assert_same(products_digest(out), reference)


def _worker_pids(client, gone: str | None = None, timeout_s: float = 120) -> dict[str, int]:
    """Worker address -> pid, once two workers are registered and the scheduler has dropped the worker at `gone`
    (until then it would still send it the call, to a dead process)."""
    t0 = time.monotonic()
    while True:
        workers = client.scheduler_info()["workers"]
        if len(workers) == 2 and gone not in workers:
            return client.run(os.getpid)
        assert time.monotonic() - t0 < timeout_s, f"no two workers after {timeout_s} s: {list(workers)}"
        time.sleep(0.2)


def _kill_busy_worker(client, task_prefix: str, prefer: set[int]) -> tuple[str, int, list[str]] | None:
    """SIGKILL a worker process that is running a task of `task_prefix` (a worker of `prefer` if one is): (its
    address, its pid, the tasks it held), or None when no worker runs such a task now. One thread per worker: a
    worker that holds a task is executing one."""
    busy = {a: [k for k in keys if str(k).startswith(task_prefix)] for a, keys in client.processing().items()}
    busy = {a: keys for a, keys in busy.items() if keys}
    if not busy:
        return None
    pids = client.run(os.getpid, workers=list(busy))
    addr = next((a for a in busy if pids.get(a) in prefer), next(iter(busy)))
    os.kill(pids[addr], signal.SIGKILL)
    return addr, pids[addr], busy[addr]


@pytest.mark.slow
def test_worker_killed_mid_stage_on_loopback_cluster_gives_local_products(tiny_dive, tmp_path, loopback_cluster,
                                                                          reference, products_digest):
    """One worker process is killed while stereo_pairs runs and, once the nanny has started its successor, one while
    texture runs; each kill must land inside the stage (some of its items done, not all, its report not written) on
    a worker that was running one of its tasks."""
    from dask.distributed import Client

    address, worker_cli = loopback_cluster.address, loopback_cluster.worker
    out = tmp_path / "killed"
    dive = Dive(tiny_dive, out)
    n_pairs = sum(1 for k in reference if k.startswith("stereo/pairs/"))
    n_cells = sum(1 for k in reference if k.endswith(CELL_SUFFIXES["colour"]))
    assert n_pairs > 20 and n_cells >= 3  # enough items for a kill to land between the first and the last
    # (stage, items done so far, how many to wait for, the stage's task name prefix): each kill once `at` items are
    # done. The item key is written last, after all of an item's products.
    kill_points = [
        ("stereo_pairs", lambda: list(dive.path("pairs", make_parent=False).glob("*.npz.key")), n_pairs, 4,
         "_pair_task"),
        ("texture", lambda: list(dive.path("cells", make_parent=False).glob(f"*{CELL_SUFFIXES['colour']}.key")),
         n_cells, 1, "_texture_cell_item"),
    ]
    kills = []
    with Client(address, timeout="30s") as client:
        first_pids = _worker_pids(client)
        assert all(psutil.Process(pid).ppid() == worker_cli.pid for pid in first_pids.values())  # not the nannies
        p = _process(tiny_dive, out, "--scheduler", address)
        try:
            for stage, done, n_items, at, prefix in kill_points:
                report = dive.stage_report(stage)
                if kills:  # the nanny's new worker is up before the next kill
                    pids = _worker_pids(client, gone=kills[-1]["address"])
                    assert kills[-1]["pid"] not in pids.values()
                    new = set(pids.values()) - set(first_pids.values())
                    assert len(new) == 1 and all(psutil.Process(q).ppid() == worker_cli.pid for q in new)
                else:
                    new = set()
                killed = None
                t0 = time.monotonic()
                while p.poll() is None and time.monotonic() - t0 < 600:
                    if len(done()) >= at and not report.exists():
                        killed = _kill_busy_worker(client, prefix, prefer=new)
                        if killed:
                            break
                    time.sleep(0.02)
                assert killed, f"{stage}: no worker was running a {prefix} task while the stage ran"
                # counted after the kill: the stage had started and not yet ended when its worker died
                kills.append({"stage": stage, "address": killed[0], "pid": killed[1], "tasks": killed[2],
                              "n_done": len(done()), "report_written": report.exists()})
                assert kills[-1]["pid"] not in [k["pid"] for k in kills[:-1]]
                assert at <= kills[-1]["n_done"] < n_items and not kills[-1]["report_written"], kills[-1]
            assert p.wait(timeout=900) == 0, _stderr(out)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [k["stage"] for k in kills] == ["stereo_pairs", "texture"]
    # the killed tasks were redone, not left out
    texture = json.loads(dive.stage_report("texture").read_text())["result"]
    assert texture["n_cells"] == n_cells and not texture.get("failed") and not texture["skipped"], texture
    _assert_same(products_digest(out), reference)
