"""A real Dask scheduler and workers as separate processes on loopback run per-item work like a serial run."""

import os

import numpy as np

from pipeline.config import load_config
from pipeline.dive import Dive
from pipeline.stages import Context


def test_map_on_separate_scheduler_and_workers_matches_serial(tmp_path, loopback_cluster):
    import json

    from dask.distributed import Client

    from core.frames import rpy_to_matrix_batch

    (tmp_path / "dive.yaml").write_text("origin: {latitude_deg: 0, longitude_deg: 0}\n")
    ctx = Context(Dive(tmp_path), load_config("default"))
    rng = np.random.default_rng(0)
    items = [rng.normal(size=(50, 3)) for _ in range(12)]
    rotations = rpy_to_matrix_batch(*rng.normal(size=(3, 4)))
    serial = ctx.map(_rotate_all, items, rotations)
    address = loopback_cluster.address
    assert address.startswith("tcp://127.0.0.1:")
    with Client(address, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)
        workers = client.scheduler_info()["workers"]
        assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1") for w in workers)
        ctx.client = client
        distributed = ctx.map(_rotate_all, items, rotations)
        pids = set(client.run(os.getpid).values())
        # seafloor's plugin prepares workers started by hand too
        from pipeline.runner import _prepare_workers

        _prepare_workers(client)
        assert set(client.run(_worker_settings).values()) == {(True, "1", 1)}
    assert os.getpid() not in pids and len(pids) == 2  # the work ran in the two worker processes
    assert len(distributed) == len(serial) == len(items)
    for a, b in zip(serial, distributed):
        np.testing.assert_array_equal(a, b)


def _rotate_all(points, rotations):
    from core.frames import rpy_to_matrix_batch  # imported on the worker: nothing is shared but arguments

    return np.einsum("kij,nj->kni", rotations, points) + rpy_to_matrix_batch(*points[:3].T).sum()


def _worker_settings():
    import cv2

    from pipeline import runner

    return runner._malloc_tuned, os.environ.get("OMP_NUM_THREADS"), cv2.getNumThreads()


def test_local_cluster_workers_are_prepared():
    """The local cluster's workers: malloc thresholds that keep large buffers on the heap (fresh mmaps cost 15-20 %
    on stereo pairs), one thread for OpenMP/BLAS and for OpenCV."""
    from pipeline.runner import dask_client

    with dask_client(load_config("default"), workers=2) as client:
        assert set(client.run(_worker_settings).values()) == {(True, "1", 1)}


def test_process_on_loopback_cluster_matches_serial(tiny_dive, tmp_path, loopback_cluster):
    """Up to pair_meshes on two workers of a separate scheduler: the bundle adjustment runs in a worker, the pair
    surfaces are started ahead while it runs, and every product is the serial run's."""
    import json

    from pipeline.runner import process_dive

    serial, cluster = tmp_path / "serial", tmp_path / "cluster"
    process_dive(str(tiny_dive), out=str(serial), stop="pair_meshes", workers=1)
    address = loopback_cluster.address
    process_dive(str(tiny_dive), out=str(cluster), stop="pair_meshes", scheduler=address)

    def result(products, stage):
        return json.loads((products / "reports" / f"{stage}.json").read_text())["result"]

    n_pairs = result(serial, "pair_meshes")["n_pairs"]
    assert n_pairs > 20
    assert result(serial, "pair_meshes")["n_surfaces_made_ahead"] == 0
    assert result(cluster, "pair_meshes")["n_surfaces_made_ahead"] == n_pairs
    assert (cluster / "nav/slam.tum").read_bytes() == (serial / "nav/slam.tum").read_bytes()
    plys = sorted(p.name for p in (serial / "meshing/pairs").glob("*.ply"))
    assert len(plys) == n_pairs
    for name in plys:
        assert (cluster / "meshing/pairs" / name).read_bytes() == (serial / "meshing/pairs" / name).read_bytes()
    for p in sorted((serial / "meshing/surfaces").glob("*.npz")):
        with np.load(p) as a, np.load(cluster / "meshing/surfaces" / p.name) as b:
            for k in ("points_cam_m", "triangles"):
                np.testing.assert_array_equal(a[k], b[k])


def test_a_long_shared_list_goes_to_the_workers_once(tmp_path, loopback_cluster):
    """A stage's list of 26,000 pair files, shared by every task of a map: pickled into each task it made 3,000
    tasks 12.5 GB on the scheduler and the workers; scattered once, each task carries a reference."""
    import time

    from dask.distributed import Client, Event, Future

    (tmp_path / "dive.yaml").write_text("origin: {latitude_deg: 0, longitude_deg: 0}\n")
    ctx = Context(Dive(tmp_path), load_config("default"))
    files = [f"/dive/products/stereo/pairs/PR_20240512_{k:06d}_500_LC16.npz" for k in range(26_000)]
    with Client(loopback_cluster.address, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)
        ctx.client = client
        shared = ctx._shared([files, ctx.cfg.stereo, 3])
        assert isinstance(shared[0], Future) and client.gather(shared[0]) == files
        assert shared[1] is ctx.cfg.stereo and shared[2] == 3  # small arguments go in the tasks
        del shared
        go = Event("go")  # the tasks wait for it, so that the scheduler still holds them when measured
        # the same list scattered again right after the first future was let go, as consecutive maps do: under the
        # same (hashed) key the release overtook it and the tasks failed for "lost dependencies"
        shared = ctx._shared([files, ctx.cfg.stereo])
        futures = client.map(_name_length, list(range(0, 26_000, 1_000)), *[[a] * 26 for a in shared], pure=False)
        sizes: list[int] = []
        for _ in range(300):  # the graph reaches the scheduler a moment after map returns
            sizes = client.run_on_scheduler(_task_bytes)
            if len(sizes) >= len(futures):
                break
            time.sleep(0.1)
        go.set()
        distributed = client.gather(futures)
        del shared
    assert distributed == [len(files[k]) for k in range(0, 26_000, 1_000)]
    assert len(sizes) >= len(futures) and max(sizes) < 20_000, sizes  # the list pickles to 1.7 MB


def _name_length(k, files, cfg):
    from dask.distributed import Event

    Event("go").wait(timeout=60)
    return len(files[k])


def _task_bytes(dask_scheduler):
    import pickle

    return [len(pickle.dumps(ts.run_spec)) for ts in dask_scheduler.tasks.values() if ts.run_spec is not None]
