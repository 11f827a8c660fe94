"""Degraded data degrades the output, never stops it: every kind of bad frame a real dive has shown, injected into a
copy of the tiny simulated dive, is skipped with its reason, counted, and shown in the report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from faults import FAULTS, REASONS, copy_dive, inject  # noqa: E402


@pytest.fixture(scope="module")
def faulty_dive(tiny_dive, tmp_path_factory) -> tuple[Path, dict[int, str]]:
    dive = copy_dive(tiny_dive, tmp_path_factory.mktemp("faulty") / "dive", truth=False)
    return dive, inject(dive)


@pytest.fixture(scope="module")
def pair_items(faulty_dive):
    from pipeline.dive import Dive

    dive = Dive(faulty_dive[0])
    pairs = dive.nav.images
    return dive, [(str(dive.image_path(lft)), str(dive.image_path(r)), float(t))
                  for lft, r, t in zip(pairs.left, pairs.right, pairs.stamp_s)]


@pytest.mark.parametrize("k", sorted(FAULTS), ids=[FAULTS[k][0] for k in sorted(FAULTS)])
def test_a_bad_pair_is_skipped_with_its_reason(pair_items, k, tmp_path):
    from pipeline.config import load_config
    from pipeline.pair_products import read_pair_product
    from pipeline.stages_stereo import _pair_task

    dive, items = pair_items
    cfg = load_config("default").stereo
    left, right, stamp = items[k]
    out = tmp_path / "pair.npz"
    r = _pair_task((left, right, str(out), stamp), dive.calibration, cfg, dive.bayer, dive.image_levels)
    assert REASONS[FAULTS[k][0]] in r["skip_reason"], r["skip_reason"]
    sp = read_pair_product(out)
    assert len(sp) == 0 and sp.skip_reason == r["skip_reason"] and sp.stamp_s == stamp
    if FAULTS[k][0] not in ("wrong_size", "blank", "saturated", "blurred"):
        # an unreadable file is named in the reason
        side = FAULTS[k][1]
        assert Path(left if side == "left" else right).name in r["skip_reason"]
    # the good pair next to it still gives points
    good = _pair_task((*items[k + 1][:2], str(tmp_path / "good.npz"), items[k + 1][2]), dive.calibration, cfg,
                      dive.bayer, dive.image_levels)
    assert good["skip_reason"] == "" and good["n_points"] > 500


def test_dark_frames_are_brightened_for_the_detector_not_skipped(pair_items, tmp_path):
    """A frame at a twelfth of full scale (a weak strobe; or 12-bit data read without its white level) keeps most
    of its points; a frame with no signal at all is skipped as dark."""
    from pipeline.config import load_config
    from stereo.pair import pair_problem, process_pair
    from stereo.preprocess import load_raw_grey

    dive, items = pair_items
    cfg = load_config("default").stereo
    left, right, stamp = items[1]
    L, R = load_raw_grey(left, "rggb"), load_raw_grey(right, None)
    ref = process_pair(L, R, dive.calibration, cfg)
    dark = [(x // 12).astype(x.dtype) for x in (L, R)]
    reason, gains = pair_problem(*dark, dive.calibration, cfg)
    assert reason == "" and min(gains) > 4
    got = process_pair(*dark, dive.calibration, cfg, gains=gains)
    assert len(got) > 0.7 * len(ref), (len(got), len(ref))
    assert len(process_pair(*dark, dive.calibration, cfg)) < 0.5 * len(ref)  # what an ungained detector keeps
    black = [np.full_like(x, 3) for x in (L, R)]
    assert "dark frame" in pair_problem(*black, dive.calibration, cfg)[0]


@pytest.mark.slow
def test_a_degraded_dive_without_truth_makes_every_product_and_reports_what_it_skipped(faulty_dive, tmp_path):
    """`process` on a dive with every kind of bad frame and no truth/ ends with exit 0, every product and
    report.html, and the report names each skipped pair with its reason. A cell that fails in texture is then left
    out of the model, the tiles and the maps, and counted."""
    import shutil

    from pipeline.cli import main

    dive, expected = faulty_dive
    out = tmp_path / "products"
    assert main(["-q", "process", str(dive), "--out", str(out), "--workers", "2"]) == 0
    for product in ["nav/dead_reckoning.tum", "nav/slam_initial.tum", "nav/slam_pose_graph.tum", "nav/slam.tum",
                    "stereo/loop_closures.csv", "meshing/fused.ply", "meshing/model.ply", "meshing/model.obj",
                    "meshing/model.glb", "meshing/tiles/tileset.json", "ortho/orthomosaic.tif",
                    "ortho/bathymetry.tif", "report.html"]:
        assert (out / product).exists(), product
    assert not (out / "evaluation/truth.json").exists()
    ev = json.loads((out / "reports/evaluate.json").read_text())
    assert "no truth/ folder" in ev["result"]["summary"]
    rep = json.loads((out / "reports/stereo_pairs.json").read_text())["result"]
    assert rep["n_skipped"] == len(expected)
    stems = sorted(p.stem for p in dive.glob("i*/*LC16.tif"))
    by_item = {s["item"]: s["reason"] for s in rep["skipped"]}
    for k, words in expected.items():
        assert words in by_item[f"pair {stems[k]}"]
    html = (out / "report.html").read_text()
    assert "Skipped and failed items" in html and f"{len(expected)} skipped" in html
    for k in expected:
        assert stems[k] in html

    # a cell that cannot be read any more fails alone in texture
    again = tmp_path / "again"
    shutil.copytree(out, again)
    cells = sorted(p for p in (again / "meshing/cells").glob("cell_*.ply") if p.name.count(".") == 1)
    assert len(cells) >= 2
    cells[0].write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n")
    assert main(["-q", "process", str(dive), "--out", str(again), "--workers", "1", "--from", "texture",
                 "--force"]) == 0
    tex = json.loads((again / "reports/texture.json").read_text())["result"]
    assert tex["n_failed"] == 1 and tex["failed"][0]["item"] == f"cell {cells[0].stem}"
    lod = json.loads((again / "reports/lod.json").read_text())["result"]
    assert lod["n_skipped"] == 1 and lod["n_cells"] == len(cells) - 1
    assert (again / "ortho/orthomosaic.tif").exists() and (again / "meshing/model.glb").exists()
    assert "1 failed" in (again / "report.html").read_text()
