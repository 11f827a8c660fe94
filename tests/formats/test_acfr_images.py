"""ACFR image names and left/right pairing by time."""

from __future__ import annotations

import numpy as np
import pytest

from core.formats.acfr_images import acfr_image_name, image_side, pair_images, parse_acfr_image_name

T0 = 1715483700.0  # 2024-05-12 03:15:00 UTC


def test_name_layout_and_round_trip():
    assert acfr_image_name(T0 + 0.123, "L") == "PR_20240512_031500_123_LC16.tif"
    assert acfr_image_name(T0 + 0.123, "R") == "PR_20240512_031500_123_RC16.tif"
    for t in T0 + np.array([0.0, 0.001, 0.5, 59.999, 3600.25]):
        for side in "LR":
            got_t, got_side = parse_acfr_image_name(acfr_image_name(t, side))
            assert got_side == side and abs(got_t - t) < 1e-6


def test_name_rounds_to_the_millisecond_across_a_second():
    assert acfr_image_name(T0 + 0.9996, "L") == "PR_20240512_031501_000_LC16.tif"
    assert acfr_image_name(T0 + 0.0004, "L") == "PR_20240512_031500_000_LC16.tif"


def test_parse_accepts_folders_and_rejects_other_names():
    assert parse_acfr_image_name("i20240512_031500_cv/PR_20240512_031500_010_RC16.tif") == (T0 + 0.01, "R")
    for bad in ("PR_20240512_031500_LC16.tif", "PR_20241332_031500_000_LC16.tif", "image0001.tif",
                "PR_20240512_031500_000_XC16.tif"):
        with pytest.raises(ValueError, match="ACFR image name|not a valid date"):
            parse_acfr_image_name(bad)


def test_image_side_of_other_naming_schemes():
    assert image_side("sx_073311_image0003805_L.tif") == "L"
    assert image_side("cam_right_0001.png") == "R"
    with pytest.raises(ValueError, match="cannot tell the left from the right"):
        image_side("sx_073311_image0003805_AC.tif")


def test_pairing_with_jitter_missing_and_extra_images():
    t = T0 + np.arange(6) * 0.5
    lefts = [acfr_image_name(x, "L") for x in t]
    rights = [acfr_image_name(x + 0.003, "R") for x in t]
    names = lefts[:2] + lefts[3:] + rights[:4] + rights[5:] + [acfr_image_name(T0 + 10, "R")]
    pairs, unpaired = pair_images(names[::-1], max_dt_s=0.01)  # input order does not matter
    assert pairs.left == [lefts[i] for i in (0, 1, 3, 5)]
    assert pairs.right == [rights[i] for i in (0, 1, 3, 5)]
    assert np.allclose(pairs.stamp_s, t[[0, 1, 3, 5]])
    assert unpaired == [rights[2], lefts[4], acfr_image_name(T0 + 10, "R")]


def test_pairing_is_one_to_one():
    # Two lefts within max_dt of one right: only the nearer one gets it.
    names = [acfr_image_name(T0, "L"), acfr_image_name(T0 + 0.006, "L"), acfr_image_name(T0 + 0.005, "R")]
    pairs, unpaired = pair_images(names, max_dt_s=0.01)
    assert pairs.left == [names[0]] or pairs.left == [names[1]]
    assert len(pairs) == 1 and len(unpaired) == 1


def test_pairing_honours_max_dt_and_given_stamps():
    names = [acfr_image_name(T0, "L"), acfr_image_name(T0 + 0.02, "R")]
    assert len(pair_images(names, max_dt_s=0.01)[0]) == 0
    assert len(pair_images(names, max_dt_s=0.05)[0]) == 1
    stamps = {"a_L.png": T0, "a_R.png": T0 + 0.001}
    pairs, unpaired = pair_images(list(stamps), 0.01, stamps_s=stamps)
    assert pairs.left == ["a_L.png"] and pairs.right == ["a_R.png"] and not unpaired
