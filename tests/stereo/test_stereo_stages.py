"""The stereo stages end to end on the simulated tiny dive (a square loop that overlaps itself), against its truth.

The stages never read truth/ (only `evaluate` does): the test compares their products with it, with the functions
evaluate uses (navigation.metrics, pipeline.evaluate)."""

from __future__ import annotations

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
    from core.formats.constraints import read_loop_closures_csv
    from core.trajectory import read_tum, write_tum
    from navigation import metrics
    from pipeline import evaluate
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import all_stages, run_stages
    from pipeline.pair_products import read_pair_product

    dive = Dive(tiny_dive, tmp_path / "products")
    truth = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    write_tum(dive.trajectory("slam_initial"), _drifted_nav(truth))
    cfg = load_config("default", tiny_dive)
    names = ("stereo_pairs", "colour_model", "loop_closures", "bundle_adjust")
    stages = [s for s in all_stages() if s.name in names]
    assert [s.name for s in stages] == list(names)
    run_stages(dive, cfg, stages)
    # per-pair product contract
    pairs = [dive.pair_product(p.stem) for p in sorted(dive.image_dir.glob("*LC16.tif"))]
    assert len(pairs) == len(truth) and all(p.exists() for p in pairs)
    sp = read_pair_product(pairs[0])
    assert sp.points_cam_m.shape[1] == 3 and sp.points_cov_m2.shape[1:] == (3, 3) and len(sp) > 500
    assert sp.descriptors.dtype == np.float32 and sp.descriptors.shape[1] == 128
    # the stereo points agree with the true terrain depth below the camera (~2 m altitude)
    assert 1.5 < np.median(sp.points_cam_m[:, 2]) < 2.6
    lc = dive.load_report("loop_closures")["result"]
    assert lc["n_accepted"] >= 10
    assert lc["registration_error_median_m"]["slam_pose_graph"] < 0.02
    rows = read_loop_closures_csv(dive.path("loop_closures"))
    # footprint_m only sets which crossovers count as true ones, not whether a closure is correct
    closures = evaluate.loop_closure_truth(rows, truth, footprint_m=1.0, min_gap=cfg.stereo.loops.min_index_gap)
    assert closures["closures_correct_share"] >= 0.99
    ba = dive.load_report("bundle_adjust")["result"]
    assert "truth" not in lc and "truth" not in ba
    slam = read_tum(dive.trajectory("slam"))
    assert len(slam) == len(truth)
    ate_slam = metrics.ate_m(slam, truth, align=True)
    assert ate_slam < 0.006
    # the bundle adjustment's starting point: the navigation graph solved with the accepted closures (the graph's
    # factors are the bundle's navigation), which the bundle's stereo tracks improve on
    from navigation.graph import NavGraph

    start = NavGraph(dive.nav, dive.body_T_sensors, cfg.nav).solve([r.constraint for r in rows if r.accepted]).camera
    assert ate_slam < 0.5 * metrics.ate_m(start, truth, align=True)
    # resumable: after an interrupted run (no report, one pair product missing) only that pair is redone
    pairs[3].unlink()
    dive.stage_report("stereo_pairs").unlink()
    run_stages(dive, cfg, [s for s in stages if s.name == "stereo_pairs"])
    assert pairs[3].exists()
    rep = dive.load_report("stereo_pairs")["result"]
    assert rep["n_processed"] == 1
    # pair products remade behind the loop closures' back: a clear error, not an IndexError deep in the bundle
    from core.errors import StageError
    from pipeline.pair_products import write_pair_product

    with np.load(dive.path("pose_graph")) as z:
        i = int(z["closure_ij"][0][0])
    sp = read_pair_product(pairs[i])
    keep = np.arange(len(sp)) < 10
    sp = type(sp)(sp.points_cam_m[keep], sp.points_cov_m2[keep], sp.uv_left_px[keep], sp.descriptors[keep],
                  sp.stamp_s, sp.feature_scale, sp.uv_rect_left_px[keep], sp.uv_rect_right_px[keep])
    write_pair_product(pairs[i], sp)
    with pytest.raises(StageError, match="run again from loop_closures"):
        run_stages(dive, cfg, [s for s in stages if s.name == "bundle_adjust"], force=True)

