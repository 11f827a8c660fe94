"""The stereo stages end to end on the simulated tiny dive (a square loop that overlaps itself), against its truth."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _drifted_nav(truth):
    """A navigation-only trajectory like dead reckoning's: 3 deg heading error and 2% scale about the start."""
    from core.frames import rot_z
    from core.trajectory import Trajectory

    T = truth.world_T_x.copy()
    p0 = T[0, :3, 3].copy()
    R = rot_z(np.radians(3.0))
    for k in range(len(T)):
        T[k, :3, 3] = p0 + 1.02 * (R @ (T[k, :3, 3] - p0))
        T[k, :3, :3] = R @ T[k, :3, :3]
    return Trajectory(truth.stamp_s, T)


@pytest.mark.slow
def test_stereo_stages_on_tiny_dive(tiny_dive, tmp_path):
    from core.trajectory import read_tum, write_tum
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import all_stages, run_stages
    from pipeline.pair_products import read_pair_product

    dive = Dive(tiny_dive, tmp_path / "products")
    truth = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    write_tum(dive.product("nav/slam_initial.tum"), _drifted_nav(truth))
    cfg = load_config("default", tiny_dive)
    names = ("colour_model", "stereo_pairs", "loop_closures", "bundle_adjust")
    stages = [s for s in all_stages() if s.name in names]
    assert [s.name for s in stages] == list(names)
    run_stages(dive, cfg, stages)
    out = dive.products
    # per-pair product contract
    pairs = sorted((out / "stereo" / "pairs").glob("*.npz"))
    assert len(pairs) == len(truth)
    sp = read_pair_product(pairs[0])
    assert sp.points_cam_m.shape[1] == 3 and sp.points_cov_m2.shape[1:] == (3, 3) and len(sp) > 500
    assert sp.descriptors.dtype == np.float32 and sp.descriptors.shape[1] == 128
    # the stereo points agree with the true terrain depth below the camera (~2 m altitude)
    assert 1.5 < np.median(sp.points_cam_m[:, 2]) < 2.6
    lc = json.loads((out / "reports" / "loop_closures.json").read_text())["result"]
    assert lc["n_accepted"] >= 10
    assert lc["truth"]["closures_correct_fraction"] >= 0.99
    assert lc["registration_error_median_m"]["slam_pose_graph"] < 0.02
    ba = json.loads((out / "reports" / "bundle_adjust.json").read_text())["result"]
    assert ba["truth"]["slam"]["ate_aligned_m"] < 0.006
    assert ba["truth"]["slam"]["ate_aligned_m"] < 0.5 * ba["truth"]["slam_pose_graph"]["ate_aligned_m"]
    slam = read_tum(out / "nav" / "slam.tum")
    assert len(slam) == len(truth)
    # resumable: after an interrupted run (no report, one pair product missing) only that pair is redone
    pairs[3].unlink()
    (out / "reports" / "stereo_pairs.json").unlink()
    run_stages(dive, cfg, [s for s in stages if s.name == "stereo_pairs"])
    assert pairs[3].exists()
    rep = json.loads((out / "reports" / "stereo_pairs.json").read_text())["result"]
    assert rep["n_processed"] == 1
    # pair products remade behind the loop closures' back: a clear error, not an IndexError deep in the bundle
    from core.errors import StageError
    from pipeline.pair_products import write_pair_product

    with np.load(out / "stereo" / "pose_graph.npz") as z:
        i = int(z["closure_ij"][0][0])
    sp = read_pair_product(pairs[i])
    keep = np.arange(len(sp)) < 10
    sp = type(sp)(sp.points_cam_m[keep], sp.points_cov_m2[keep], sp.uv_left_px[keep], sp.descriptors[keep],
                  sp.stamp_s, sp.feature_scale, sp.uv_rect_left_px[keep], sp.uv_rect_right_px[keep])
    write_pair_product(pairs[i], sp)
    with pytest.raises(StageError, match="run again from loop_closures"):
        run_stages(dive, cfg, [s for s in stages if s.name == "bundle_adjust"], force=True)

