"""Killing `seafloor process` at any point and running it again gives the products of an uninterrupted run."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

def _process(dive: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", "-q", "process", str(dive), "--out", str(out),
                             "--workers", "1", *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


def _kill_when(proc: subprocess.Popen, ready, timeout_s: float = 600) -> bool:
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout_s:
        if ready():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.02)
    return False


def _n_files(folder: Path) -> int:
    return sum(1 for _ in folder.glob("*")) if folder.is_dir() else 0


@pytest.mark.slow
def test_killed_runs_resume_to_identical_products(tiny_dive, tmp_path, products_digest):
    ref = tmp_path / "ref"
    p = _process(tiny_dive, ref)
    assert p.wait(timeout=900) == 0, p.stderr.read().decode()
    expected = products_digest(ref)
    assert "nav/slam.tum" in expected and "meshing/model.ply" in expected

    out = tmp_path / "killed"
    # Kill points: between stages, in the middle of per-pair stages, during fusion.
    kill_points = [
        lambda: (out / "reports" / "dead_reckoning.json").exists(),
        lambda: _n_files(out / "stereo" / "pairs") >= 5,
        lambda: _n_files(out / "meshing" / "pairs") >= 5,
        lambda: (out / "reports" / "fuse.json").exists(),
    ]
    killed = 0
    for ready in kill_points:
        p = _process(tiny_dive, out)
        killed += _kill_when(p, ready)
        # No half-written file under a final name: every temporary is dot-prefixed and ends in .tmp<suffix>.
        for f in out.rglob("*"):
            assert ".tmp" not in f.name or f.name.startswith("."), f
    assert killed >= 3
    p = _process(tiny_dive, out)
    assert p.wait(timeout=900) == 0, p.stderr.read().decode()
    got = products_digest(out)
    assert got.keys() == expected.keys()
    differ = [k for k in expected if got[k] != expected[k]]
    assert not differ, f"products differ from the uninterrupted run: {differ[:10]}"
