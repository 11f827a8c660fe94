"""Habitat truth: the habitats preset's zones (four classes in comparable shares), truth/image_classes.csv, and the
default layout leaving the existing presets' terrain as it was."""

import numpy as np
import pytest

import simulation
from simulation.terrain import HABITATS


@pytest.fixture(scope="module")
def habitats_sim():
    return simulation.simulate_nav("habitats", 0)  # navigation and terrain only: a few seconds


def _imaged_cells(sim) -> np.ndarray:
    """(ny, nx) bool: terrain cells inside the footprint of at least one image."""
    import cv2

    from simulation.dive import image_footprints

    t = sim.terrain
    mask = np.zeros(t.shape, np.uint8)
    for fp in image_footprints(sim):
        cols_rows = np.column_stack([(fp[:, 1] - t.east0_m) / t.cell_m, (fp[:, 0] - t.north0_m) / t.cell_m])
        cv2.fillPoly(mask, [np.round(cols_rows).astype(np.int32)], 1)
    return mask > 0


def test_habitats_preset_crosses_four_classes_in_comparable_shares(habitats_sim):
    from simulation.dive import image_habitats

    sim = habitats_sim
    hab = sim.terrain.habitat[_imaged_cells(sim)]
    shares = np.bincount(hab, minlength=len(HABITATS)) / hab.size
    assert len(shares) == 4 and shares.min() >= 0.12, shares  # 0.23-0.26 each for seed 0
    n = len(sim.images)
    assert 500 <= n <= 700
    truth = image_habitats(sim)
    counts = np.bincount(truth.class_index, minlength=4)
    # 10 % of the images labelled, stratified, still gives at least 8 of each class
    assert counts.min() >= 80, counts
    assert np.mean(truth.share > 0.9) > 0.6  # most images see one class (8 m zones, lines through their centres)
    np.testing.assert_allclose(truth.shares.sum(axis=1), 1.0)


def test_zone_weights_are_soft_only_at_the_borders(habitats_sim):
    w = habitats_sim.terrain.habitat_weights
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-5)
    top = w.max(axis=0)
    assert np.mean(top > 0.99) > 0.8 and np.mean(top < 0.9) > 0.005  # pure zones, blended borders


def test_image_classes_csv_agrees_with_the_habitat_raster_under_each_image_centre(tiny_dive):
    import csv

    import rasterio

    from core.trajectory import read_tum

    with open(tiny_dive / "truth" / "image_classes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    poses = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    assert list(rows[0]) == ["image", "class", "class_index", "share"] and len(rows) == len(poses)
    sim = simulation.simulate_nav("tiny", 3)  # the fixture's dive
    assert [r["image"] for r in rows] == sim.images.left
    for r in rows:
        assert r["class"] == HABITATS[int(r["class_index"])] and 0.25 <= float(r["share"]) <= 1.0
    with rasterio.open(tiny_dive / "truth" / "habitat.tif") as ds:
        hab, tf = ds.read(1), ds.transform
    with rasterio.open(tiny_dive / "truth" / "bathymetry.tif") as ds:
        depth = ds.read(1)
    checked = 0
    for r, T in zip(rows, poses.world_T_x):
        if float(r["share"]) < 0.9:
            continue  # an image on a border: its centre may lie in the other class
        # The optical axis meets the seafloor: the depth under the camera, refined at the point it hits.
        c, axis = T[:3, 3], T[:3, 2]
        p = c
        for _ in range(5):
            row, col = rasterio.transform.rowcol(tf, p[1], p[0])
            p = c + (float(depth[row, col]) - c[2]) / axis[2] * axis
        row, col = rasterio.transform.rowcol(tf, p[1], p[0])
        assert hab[row, col] == int(r["class_index"]), r
        checked += 1
    assert checked >= 6  # 8 of the 42 for seed 3: the tiny loop crosses small patches


# The tiny dive's terrain (seed 3) as the code made it before the "zones" layout existed
_TINY_SEED3 = {"counts": [202073, 51049, 10669, 17109],
               "weight_means": [0.720228372, 0.181376563, 0.037120835, 0.06127423],
               "depth_mean_std": (35.686162086, 0.239613467)}


def test_the_default_layout_leaves_the_tiny_terrain_as_it_was():
    t = simulation.simulate_nav("tiny", 3).terrain
    assert np.bincount(t.habitat.ravel(), minlength=4).tolist() == _TINY_SEED3["counts"]
    np.testing.assert_allclose(t.habitat_weights.astype(np.float64).mean(axis=(1, 2)), _TINY_SEED3["weight_means"],
                               atol=1e-8)
    np.testing.assert_allclose((t.depth_m.mean(), t.depth_m.std()), _TINY_SEED3["depth_mean_std"], atol=1e-8)


def test_sim_config_records_the_zone_settings_only_when_they_are_used():
    from core.dataclass_yaml import from_dict
    from simulation.config import SimConfig
    from simulation.dive_writer import config_record
    from simulation.presets import make_config

    tiny = config_record(make_config("tiny"))
    assert "habitat_layout" not in tiny["terrain"] and "zone_size_m" not in tiny["terrain"]
    assert from_dict(SimConfig, tiny) == make_config("tiny")
    habitats = config_record(make_config("habitats"))
    assert habitats["terrain"]["habitat_layout"] == "zones"
    assert from_dict(SimConfig, habitats) == make_config("habitats")
