"""A dive we did not make: ../shared/data/acfr_sample_dive (another simulator's dive in the real ACFR layout: 12-bit
Bayer/mono TIFFs, a reef, lever arms in vehicle.yaml, garbage in the log) through init, check and process with
default settings, its products scored against its own truth/. The folder is read-only raw data: dive.yaml and the
products go to a folder the test names, and nothing is written into the dive."""

from __future__ import annotations

import json
import os

import pytest

# The acceptance figures for this dive (issue: a dive we did not make), after the rigid alignment of the trajectory
TARGETS = {"slam ate_aligned_m": 0.006, "slam_pose_graph ate_aligned_m": 0.02, "mesh_error_median_m": 0.01,
           "mesh_error_p95_m": 0.03, "bathymetry_rmse_m": 0.02}


def _listing(root):
    return sorted((str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*"))


@pytest.mark.slow
def test_the_acfr_sample_dive_with_default_settings(shared_data, tmp_path):
    sample = shared_data / "acfr_sample_dive"
    if not sample.is_dir():
        pytest.skip(f"the shared ACFR sample dive is not at {sample}")
    from pipeline.cli import main

    before = _listing(sample)
    out = tmp_path / "products"
    assert main(["-q", "init", str(sample), "--out", str(out)]) == 0
    spec = (out / "dive.yaml").read_text()
    assert "white_level: 4095" in spec and "body_T_cam_left: [0.8" in spec, spec
    assert main(["-q", "check", str(sample), "--out", str(out)]) == 0
    assert main(["-q", "process", str(sample), "--out", str(out), "--workers", str(min(2, os.cpu_count() or 1))]) == 0
    assert _listing(sample) == before, "something was written into the read-only dive"
    for product in ["nav/slam.tum", "meshing/model.ply", "meshing/model.glb", "meshing/tiles/tileset.json",
                    "ortho/orthomosaic.tif", "ortho/bathymetry.tif", "report.html"]:
        assert (out / product).exists(), product
    figures = json.loads((out / "evaluation/truth.json").read_text())["figures"]
    got = {k: figures[k] for k in TARGETS}
    assert all(got[k] < bound for k, bound in TARGETS.items()), got
    assert json.loads((out / "reports/stereo_pairs.json").read_text())["result"]["n_skipped"] == 0
