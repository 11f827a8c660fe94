"""`seafloor mosaic` on the real Sparus II clip (22 colour frames, 384x288, no intrinsics) with its navigation: every
frame placed, the frames' rotation against the navigation's heading, and the products."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

CLIP = "sparus_seafloor_clip"
FPS = 5.0


def _start_time(folder) -> float:
    text = (folder / "sparus_time_offset.yaml").read_text()
    return float(text.split(":", 1)[1])


@pytest.fixture(scope="module")
def sparus(shared_data, tmp_path_factory):
    from pipeline.cli import main

    clip = shared_data / CLIP
    if not clip.is_dir():
        pytest.skip(f"{clip} not present")
    out = tmp_path_factory.mktemp("sparus")
    rc = main(["mosaic", str(clip / "frames_sparus"), str(out), "--nav", str(clip / "sparus_snippet.csv"),
               "--fps", str(FPS), "--start-time", repr(_start_time(clip)), "--workers", "2"])
    assert rc == 0
    return clip, out


def test_every_frame_is_placed_and_the_products_are_written(sparus):
    _, out = sparus
    summary = json.loads((out / "mosaic.json").read_text())
    assert summary["placed"] == summary["frames"] == 22
    assert summary["residual_px_median"] < 3.0
    assert summary["links_by_kind"]["temporal"] >= 21
    for name in ("mosaic.png", "transforms.csv", "match_graph.png", "mosaic_geo.tif"):
        assert (out / name).stat().st_size > 1000, name
    from core.formats.geotiff import read_geotiff

    g = read_geotiff(out / "mosaic_geo.tif")
    assert g.crs is not None and g.bands.shape[0] == 4  # RGB + coverage
    assert 0.002 < g.transform.a < 0.02  # mm per pixel of a 13 m deep down-looking camera at 384x288


def test_frame_rotation_follows_the_navigation_heading(sparus):
    """The vehicle turns by about 21 degrees over the clip (its quaternions); the frames turn the other way in the
    mosaic (image rows run down) by as much, to within the navigation's lag (it updates at about 1 Hz)."""
    from scipy.spatial.transform import Rotation

    clip, out = sparus
    rows = list(csv.DictReader((clip / "sparus_snippet.csv").open()))
    ts = np.array([float(r["ts"]) for r in rows])
    yaw = np.unwrap(Rotation.from_quat([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])
                    .as_euler("zyx")[:, 0])
    frames = list(csv.DictReader((out / "transforms.csv").open()))
    stamps = np.array([float(f["stamp_s"]) for f in frames])
    rot = np.unwrap(np.radians([float(f["rotation_deg"]) for f in frames]))
    turn_nav = np.degrees(np.interp(stamps[-1], ts, yaw) - np.interp(stamps[0], ts, yaw))
    turn_img = np.degrees(rot[-1] - rot[0])
    assert 15 < turn_nav < 30
    assert abs(abs(turn_img) - abs(turn_nav)) < 6.0, (turn_img, turn_nav)
    # frame by frame the image turns steadily: never more than 3 degrees between neighbours
    assert np.max(np.abs(np.diff(np.degrees(rot)))) < 3.0


def test_frame_motion_against_the_navigation(sparus):
    """The positions are noisy (jumps of 0.2-0.5 m between updates): the similarity from the mosaic to them still
    lands within 0.4 m everywhere, at a plausible ground pixel size."""
    _, out = sparus
    nav = json.loads((out / "mosaic.json").read_text())["navigation"]
    assert nav["frames"] >= 20
    assert 0.002 < nav["m_per_px"] < 0.02
    assert nav["max_m"] < 0.4
