"""The files of a mosaic: the navigation reader's errors, the tiled TIFF of a large mosaic, the GeoTIFF's
georeference and the transforms CSV."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from core.errors import SensorDataError
from core.formats.positions import read_positions
from pipeline.stages_mosaic import FrameSource, motion_against_navigation, similarity_fit, write_image, write_transforms


def test_navigation_csv_and_tum_are_read(tmp_path):
    p = tmp_path / "nav.csv"
    p.write_text("ts,source,target,x,y,z\n2.0,w,c,1.0,2.0,-3\n1.0,w,c,0.5,1.5,-3\n")
    t, ne = read_positions(p)
    assert t.tolist() == [1.0, 2.0] and ne.tolist() == [[0.5, 1.5], [1.0, 2.0]]
    tum = tmp_path / "nav.tum"
    tum.write_text("# stamp tx ty tz qx qy qz qw\n1.0 3 4 5 0 0 0 1\n2.0 3.5 4 5 0 0 0 1\n")
    t, ne = read_positions(tum)
    assert ne[1].tolist() == [3.5, 4.0]


@pytest.mark.parametrize("text, says", [
    ("when,x,y\n1,2,3\n", "names no time column"),
    ("ts,x,y\n1,2,3\n2,oops,3\n", ":3: expected numbers"),
    ("ts,x,y\n1,2,3\n", "1 positions"),
])
def test_bad_navigation_files_name_file_and_line(tmp_path, text, says):
    p = tmp_path / "nav.csv"
    p.write_text(text)
    with pytest.raises(SensorDataError, match=says.replace("(", r"\(")) as e:
        read_positions(p)
    assert str(p) in str(e.value)


def test_similarity_fit_recovers_a_mirrored_similarity():
    rng = np.random.default_rng(0)
    src = rng.uniform(-100, 100, (30, 2))
    th, s = 0.7, 0.004
    R = np.array([[np.cos(th), np.sin(th)], [np.sin(th), -np.cos(th)]])  # a reflection: rows down, north up
    dst = s * src @ R.T + [10.0, -3.0]
    M, fit = similarity_fit(src, dst)
    assert fit["reflection"] and abs(fit["scale"] - s) < 1e-9 and fit["rms"] < 1e-9


def test_large_mosaic_is_a_tiled_tiff(tmp_path):
    import rasterio

    img = np.random.default_rng(1).uniform(0, 1, (700, 900, 3)).astype(np.float32)
    cov = np.ones((700, 900), bool)
    cov[:10] = False
    path = write_image(img, cov, None, tmp_path / "mosaic.tif")
    with rasterio.open(path) as ds:
        assert ds.count == 4 and ds.block_shapes[0] == (512, 512) and ds.profile["tiled"]
        alpha = ds.read(4)
        assert alpha[:10].max() == 0 and alpha[10:].min() == 255
        assert np.abs(ds.read(1).astype(int) - np.round(img[..., 0] * 255)).max() == 0


def test_transforms_csv_maps_frame_pixels_into_the_image(tmp_path):
    from mosaic.build import MosaicResult

    T = {0: np.eye(3), 2: np.array([[0.0, -1.0, 50.0], [1.0, 0.0, 20.0], [0, 0, 1]])}
    res = MosaicResult(3, (100, 80), T, [], {1: "featureless (3 SIFT keypoints)"}, np.ones((3, 3)), None, 3)
    src = FrameSource(["a.png", "b.png", "c.png"], np.array([0.0, 0.5, 1.0]), lambda k: None)
    out = np.array([[1.0, 0, 5], [0, 1.0, 7], [0, 0, 1]])
    write_transforms(tmp_path / "t.csv", res, src, out)
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert [r["placed"] for r in rows] == ["1", "0", "1"] and rows[1]["reason"].startswith("featureless")
    H = np.array([[float(rows[2][f"h{r}{c}"]) for c in range(1, 4)] for r in range(1, 4)])
    # the frame's centre pixel lands at T's translation plus the output offset; the frame turned by 90 degrees
    centre = H @ np.array([49.5, 39.5, 1.0])
    assert np.allclose(centre[:2], [55.0, 27.0])
    assert float(rows[2]["rotation_deg"]) == pytest.approx(90.0)


def test_motion_against_navigation_scale_and_residual():
    from mosaic.build import MosaicResult

    # frames along a line every 10 px; the navigation moves 0.05 m north per frame, at 2 frames/s
    T = {k: np.array([[1.0, 0, 10.0 * k], [0, 1, 0], [0, 0, 1]]) for k in range(8)}
    res = MosaicResult(8, (100, 80), T, [], {}, np.ones((8, 1)), None, 1)
    stamps = np.arange(8) / 2.0
    nav_t = np.linspace(-1, 5, 61)
    nav_ne = np.column_stack([0.1 * nav_t, np.zeros_like(nav_t)])
    m = motion_against_navigation(res, stamps, nav_t, nav_ne)
    assert m["frames"] == 8 and m["m_per_px"] == pytest.approx(0.005) and m["rms_m"] < 1e-9
