"""The caches of the navigation and stereo stages on a copy of the tiny simulated dive: a changed setting that a stage
reads remakes it (a per-item stage only the items it changes); one it does not read leaves it "up to date".

The dive is processed once (check to bundle_adjust, serially, with fewer features than the default so that the
stages are quick); a test that changes products works on a copy of the products folder.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

MINE = ["check", "mosaic", "dead_reckoning", "slam_initial", "stereo_pairs", "colour_model", "loop_closures", "bundle_adjust"]
BASE = ["run.workers=1", "stereo.features.n_features=400", "stereo.loops.max_iterations=2",
        "stereo.bundle.max_iterations=3"]


def _cfg(root, *overrides):
    from pipeline.config import load_config

    return load_config("default", root, [*BASE, *overrides])


def _stages():
    from pipeline.stages import all_stages, select

    stages = select(all_stages(), None, "bundle_adjust")
    assert [s.name for s in stages] == MINE
    return stages


@pytest.fixture(scope="module")
def processed(tiny_dive, tmp_path_factory):
    """(Dive, config): a private copy of the tiny dive (its images' mtimes may be changed) with products to
    bundle_adjust."""
    from pipeline.dive import Dive
    from pipeline.stages import run_stages

    root = tmp_path_factory.mktemp("cache_nav_stereo") / "dive"
    shutil.copytree(tiny_dive, root, ignore=shutil.ignore_patterns("products"))
    dive = Dive(root, root.parent / "products")
    cfg = _cfg(root)
    run_stages(dive, cfg, _stages())
    return dive, cfg


def _copy(processed, tmp_path):
    """The processed dive with a copy of its products folder, to change."""
    from pipeline.dive import Dive

    dive, _ = processed
    shutil.copytree(dive.products, tmp_path / "products")
    return Dive(dive.root, tmp_path / "products")


def _stale(dive, cfg) -> set[str]:
    from pipeline.stages import HashCache, fingerprint, is_fresh

    cache = HashCache(dive.cache_dir / "hashes.json")
    return {s.name for s in _stages() if not is_fresh(dive, s, fingerprint(dive, s, cfg, cache))}


def _ran(summaries) -> set[str]:
    return {s["stage"] for s in summaries if not s["skipped"]}


def _pair_products(dive) -> list:
    return [dive.pair_product(os.path.splitext(name)[0]) for name in dive.nav.images.left]


NAV_GRAPH = {"slam_initial", "loop_closures", "bundle_adjust"}


@pytest.mark.parametrize("setting, stale", [
    ("nav.usbl_sigma_m=4.0", {"check", "dead_reckoning"} | NAV_GRAPH),  # check dead-reckons between USBL fixes
    ("nav.start_at=origin", {"check", "dead_reckoning"} | NAV_GRAPH),
    ("nav.robust_k=2.5", NAV_GRAPH),  # the graph's, not the dead reckoning's
    ("nav.usbl_mode=descent_ascent", NAV_GRAPH),
    ("stereo.colour_model_images=10", {"colour_model"}),
    ("stereo.frames.min_contrast=0.03", {"colour_model", "stereo_pairs"}),
    ("stereo.frames.min_points=30", {"stereo_pairs"}),
    ("stereo.features.n_features=600", {"stereo_pairs"}),
    ("stereo.matching.lk_window_px=13", {"stereo_pairs"}),
    ("stereo.features.max_width_px=300", {"stereo_pairs", "bundle_adjust"}),
    ("stereo.calibration.rectify_alpha=0.5", {"stereo_pairs", "bundle_adjust"}),
    ("stereo.loops.gate_sigma=2.5", {"loop_closures"}),
    ("stereo.relative_pose.min_inliers=25", {"loop_closures", "bundle_adjust"}),
    ("stereo.bundle.sigma_px=0.8", {"bundle_adjust"}),
])
def test_a_setting_makes_exactly_the_stages_that_read_it_stale(processed, setting, stale):
    dive, _ = processed
    assert _stale(dive, _cfg(dive.root, setting)) == stale


@pytest.mark.parametrize("setting", [
    "mesh.pair_max_edge_m=0.3", "mesh.dense=true",  # the meshing stages'
    "nav.rpe_distance_m=20.0", "nav.crossover_radius_m=2.0",  # evaluate's
    "stereo.calibration.pattern_cols=7",  # `seafloor calibrate`'s
    "run.workers=2",
])
def test_a_setting_no_stage_here_reads_leaves_them_all_up_to_date(processed, setting):
    from pipeline.stages import run_stages

    dive, _ = processed
    summaries = run_stages(dive, _cfg(dive.root, setting), _stages())
    assert _ran(summaries) == set()


def test_changed_settings_remake_the_stages_that_read_them(processed, tmp_path):
    from pipeline.stages import run_stages

    dive = _copy(processed, tmp_path)
    cfg = _cfg(dive.root, "stereo.colour_model_images=10", "nav.robust_k=2.5", "stereo.loops.gate_sigma=2.5",
               "stereo.bundle.sigma_px=0.8")
    summaries = run_stages(dive, cfg, _stages())
    # slam_initial's new trajectory alone would make loop_closures run again; so would its own setting
    assert _ran(summaries) == {"colour_model", "slam_initial", "loop_closures", "bundle_adjust"}
    assert dive.load_report("colour_model")["settings"]["stereo.colour_model_images"] == 10
    assert dive.load_report("colour_model")["result"]["n_images"] <= 10
    for stage in ("slam_initial", "loop_closures", "bundle_adjust"):
        assert dive.load_report(stage)["settings"]["nav.robust_k"] == 2.5
    assert dive.load_report("loop_closures")["settings"]["stereo.loops.gate_sigma"] == 2.5
    assert dive.load_report("bundle_adjust")["settings"]["stereo.bundle.sigma_px"] == 0.8
    assert _ran(run_stages(dive, cfg, _stages())) == set()


def test_a_changed_feature_count_remakes_every_pair_without_force(processed, tmp_path):
    from pipeline.pair_products import read_pair_product
    from pipeline.stages import run_stages

    dive = _copy(processed, tmp_path)
    stage = [s for s in _stages() if s.name == "stereo_pairs"]
    pairs = _pair_products(dive)
    before = [read_pair_product(p) for p in pairs]
    cfg = _cfg(dive.root, "stereo.features.n_features=250")
    assert _ran(run_stages(dive, cfg, stage)) == {"stereo_pairs"}
    rep = dive.load_report("stereo_pairs")
    assert rep["settings"]["stereo.features.n_features"] == 250
    assert rep["result"]["n_processed"] == len(pairs) and rep["result"]["n_existing"] == 0
    after = [read_pair_product(p) for p in pairs]
    assert all(len(a) < len(b) for a, b in zip(after, before) if not b.skip_reason)
    assert all(p.stat().st_size for p in pairs)
    # the same settings again: up to date; after an interruption (no report) every pair is kept by its key
    assert _ran(run_stages(dive, cfg, stage)) == set()
    dive.stage_report("stereo_pairs").unlink()
    run_stages(dive, cfg, stage)
    assert dive.load_report("stereo_pairs")["result"]["n_processed"] == 0
    # and back to the first settings: every pair is made again, as it was
    run_stages(dive, _cfg(dive.root), stage)
    assert dive.load_report("stereo_pairs")["result"]["n_processed"] == len(pairs)
    for a, b in zip((read_pair_product(p) for p in pairs), before):
        np.testing.assert_array_equal(a.points_cam_m, b.points_cam_m)


def test_a_changed_image_remakes_only_its_pair(processed, tmp_path):
    from pipeline.stages import run_stages

    dive = _copy(processed, tmp_path)
    stage = [s for s in _stages() if s.name == "stereo_pairs"]
    pairs = _pair_products(dive)
    mtimes = [p.stat().st_mtime_ns for p in pairs]
    image = dive.image_path(dive.nav.images.right[5])
    st = image.stat()
    os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    try:
        assert _ran(run_stages(dive, processed[1], stage)) == {"stereo_pairs"}
    finally:
        os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns))  # the other tests' dive is as it was
    assert dive.load_report("stereo_pairs")["result"]["n_processed"] == 1
    assert [k for k, p in enumerate(pairs) if p.stat().st_mtime_ns != mtimes[k]] == [5]
