"""Crafted ACFR-style dives and measurements for the format tests (small, seeded, written with our writers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.measurements import (AttitudeSamples, DepthSamples, DvlSamples, GpsFixes, ImagePairs,
                                     NavMeasurements, UsblFixes)
from core.camera import StereoCalibration

T0 = 1715483700.0  # 2024-05-12 03:15:00 UTC
SHARED_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def make_nav(n_s: float = 20.0, seed: int = 0, n_pairs: int = 10) -> NavMeasurements:
    """A short, smooth dive: DVL 5 Hz, depth 2 Hz, attitude 10 Hz crossing north, USBL 0.2 Hz, GPS 1 fix, pairs 1 Hz."""
    from core.formats.acfr_images import acfr_image_name

    rng = np.random.default_rng(seed)
    t_dvl = T0 + np.arange(0, n_s, 0.2)
    v = np.column_stack([0.5 + 0.01 * rng.standard_normal(len(t_dvl)), 0.02 * np.sin(t_dvl - T0),
                         0.01 * rng.standard_normal(len(t_dvl))])
    valid = np.ones(len(t_dvl), bool)
    valid[7] = False
    alt = 2.0 + 0.1 * np.sin(0.3 * (t_dvl - T0))
    t_dep = T0 + np.arange(0, n_s, 0.5)
    t_att = T0 + np.arange(0, n_s, 0.1)
    heading = np.mod(np.deg2rad(350 + 1.0 * (t_att - T0)), 2 * np.pi)  # crosses north at ~10 s
    t_u = T0 + np.arange(0, n_s, 5.0)
    usbl = UsblFixes(t_u, np.column_stack([0.5 * (t_u - T0), np.zeros(len(t_u)), np.full(len(t_u), 10.0)]),
                     np.column_stack([np.full(len(t_u), -20.0), np.full(len(t_u), 5.0)]),
                     np.full(len(t_u), np.nan), np.full(len(t_u), np.nan))
    t_img = T0 + 0.05 + np.arange(n_pairs) * 1.0
    pairs = ImagePairs(t_img, [acfr_image_name(t, "L") for t in t_img], [acfr_image_name(t + 0.002, "R") for t in t_img])
    return NavMeasurements(
        DvlSamples(t_dvl, v, alt, valid), DepthSamples(t_dep, 10 + 0.01 * (t_dep - T0)),
        AttitudeSamples(t_att, np.deg2rad(2 * np.sin(t_att - T0)), np.deg2rad(np.full(len(t_att), -1.5)), heading,
                        source="PHINS_COMPASS"),
        usbl, GpsFixes(np.array([T0 - 60.0]), np.array([[1.0, 2.0]])), pairs)


def make_calib(size=(64, 48)) -> StereoCalibration:
    w, h = size
    f = 1.2 * w
    K1 = [[f, 0, w / 2 - 0.3], [0, f * 1.001, h / 2 + 0.2], [0, 0, 1]]
    K2 = [[f * 1.01, 0, w / 2 + 0.4], [0, f * 1.01, h / 2 - 0.1], [0, 0, 1]]
    from core.frames import rpy_to_matrix

    R = rpy_to_matrix(*np.deg2rad([0.3, -0.2, 0.1]))
    return StereoCalibration(size, K1, [-0.05, 0.01, 1e-4, -2e-4, 0.001], K2, [-0.04, 0.012, -1e-4, 1e-4, 0.0],
                             R, [-0.0695, -0.0001, -0.0007])


def write_acfr_dive(root: Path, nav: NavMeasurements | None = None, size=(64, 48), with_mission_cfg: bool = True,
                    skip_images: int = 0) -> Path:
    """A raw ACFR dive folder as a vehicle would leave it: logs, i<date>_cv/ images, .calib, mission.cfg."""
    import cv2

    from core.formats.acfr_calib import write_acfr_calib
    from core.formats.acfr_raw import write_raw_auv

    nav = nav or make_nav()
    root.mkdir(parents=True, exist_ok=True)
    write_raw_auv(root / "dRAWLOGS_cv" / "combined.RAW.auv", nav)
    imdir = root / "i20240512_031500_cv"
    imdir.mkdir(exist_ok=True)
    img = (np.arange(size[0] * size[1], dtype=np.uint16).reshape(size[1], size[0]) * 7)
    names = [*nav.images.left, *nav.images.right][skip_images:]
    for name in names:
        cv2.imwrite(str(imdir / name), img)
    (root / "calib").mkdir(exist_ok=True)
    write_acfr_calib(root / "calib" / "stereo.calib", make_calib(size), variant=57)
    if with_mission_cfg:
        (root / "mission.cfg").write_text('MAG_VAR_LAT -33.84\nMAG_VAR_LNG 151.26\nMAG_VAR_DATE "2024/05/12"\n'
                                          "MAGNETIC_VAR_DEG 12.5\n")
    return root


def snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def nav() -> NavMeasurements:
    return make_nav()


@pytest.fixture
def acfr_dive(tmp_path) -> Path:
    return write_acfr_dive(tmp_path / "r20240512_031500_demo")
