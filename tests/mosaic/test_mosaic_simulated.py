"""Camera-only mosaics of the simulated `mosaic` dive (a lawnmower of 5 strips, 153 frames at 680x512) with its
navigation withheld, against the truth: where each frame's pixels truly land on the seafloor (true poses, terrain),
i.e. on the true orthophoto, after the best similarity (tests/mosaic/truth_eval.py). Every other frame dropped, and
the links between strips taken away, too. Slow: the dive takes minutes to simulate."""

from __future__ import annotations

import pytest

from mosaic.build import build
from mosaic.config import MosaicConfig
from tests.mosaic.truth_eval import DiveTruth, ortho_agreement, strip_drift

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def mosaic_dive(tmp_path_factory):
    from pipeline.cli import main

    root = tmp_path_factory.mktemp("mosaic") / "dive"
    assert main(["simulate", "--preset", "mosaic", str(root)]) == 0
    return DiveTruth(root)


def _mosaic(truth: DiveTruth, step: int = 1, ortho: bool = False, **settings):
    from stereo.preprocess import load_raw_image

    d = truth.dive
    pairs = d.nav.images  # only the image list and times: the mosaic reads no navigation
    frames = list(range(0, len(pairs), step))
    files = [d.image_path(pairs.left[k]) for k in frames]
    cal = d.calibration
    camera = (cal.K_left, cal.dist_left)

    def load(k):
        return load_raw_image(files[k], d.bayer, levels=d.image_levels)

    res = build(len(files), load, MosaicConfig(**settings), camera=camera)
    drift = strip_drift(res, truth, frames)
    if ortho:
        drift["ortho"] = ortho_agreement(res, truth, drift["error"], load, camera)
    return res, drift


@pytest.fixture(scope="module")
def full(mosaic_dive):
    return _mosaic(mosaic_dive, ortho=True)


def test_mosaic_against_the_true_orthophoto(full):
    res, drift = full
    ev = drift["error"]
    assert ev["placed_share"] == 1.0
    assert len(drift["strips"]) >= 4
    # the target of a camera-only mosaic; concatenating frames would be tens of percent off
    assert ev["median_share"] < 0.005, ev["median_share"]
    assert ev["p95_share"] < 0.015, ev["p95_share"]
    # the blended image against the albedo orthophoto at the same ground positions: correlated, and clearly less
    # so with the orthophoto shifted by 5 cm (measured 0.31 and 0.17)
    o = drift["ortho"]
    assert o["ncc"] > 0.25 and o["ncc"] > o["ncc_shifted_5cm"] + 0.08, o


def test_every_other_frame_dropped(mosaic_dive):
    res, drift = _mosaic(mosaic_dive, step=2)
    ev = drift["error"]
    assert ev["placed_share"] >= 0.95
    assert ev["median_share"] < 0.0075, ev["median_share"]


def test_links_between_strips_hold_the_drift(mosaic_dive, full):
    """Without the links between strips each strip hangs on the one before through the turn: its direction and
    scale errors add up along the lawnmower."""
    _, with_links = full
    _, without = _mosaic(mosaic_dive, ortho=True, cross_strip=False)
    assert without["error"]["median_share"] > 2 * with_links["error"]["median_share"]
    assert without["max_centre_error_m"] > 2 * with_links["max_centre_error_m"]
    assert without["drift_share_median"] > 2 * with_links["drift_share_median"]
    assert without["ortho"]["ncc"] < 0.5 * with_links["ortho"]["ncc"]  # measured 0.06 against 0.31
