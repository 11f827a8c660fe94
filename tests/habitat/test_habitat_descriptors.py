import numpy as np
import pytest

from habitat.config import HabitatConfig
from habitat.descriptors import (MIN_IMAGE_PX, STATISTICS_BLOCKS, STATISTICS_LENGTH, image_statistics, root_sift,
                                 statistics_names)


def _block(stats: np.ndarray, name: str) -> np.ndarray:
    start = 0
    for block, n in STATISTICS_BLOCKS:
        if block == name:
            return stats[start:start + n]
        start += n
    raise KeyError(name)


@pytest.fixture(scope="module")
def texture_stats(textures):
    images, labels = textures
    return np.array([image_statistics(im) for im in images]), labels


def test_statistics_have_fixed_length_and_named_columns(textures):
    s = image_statistics(textures[0][0])
    assert s.shape == (STATISTICS_LENGTH,) and s.dtype == np.float64 and np.isfinite(s).all()
    names = statistics_names()
    assert len(names) == STATISTICS_LENGTH == 72 and len(set(names)) == len(names)


def test_histogram_blocks_are_fractions(textures):
    s = image_statistics(textures[0][5])
    hist = _block(s, "lab_histograms").reshape(3, 8)
    np.testing.assert_allclose(hist.sum(axis=1), 1.0)
    for name in ("lbp_r1", "lbp_r2"):
        np.testing.assert_allclose(_block(s, name).sum(), 1.0)
    np.testing.assert_allclose(_block(s, "gradient")[:8].sum(), 1.0)
    assert (s[6:50] >= 0).all()


def test_input_types_agree():
    rng = np.random.default_rng(0)
    rgb8 = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    a = image_statistics(rgb8)
    b = image_statistics(rgb8.astype(np.float32) / 255)
    c = image_statistics(rgb8.astype(np.uint16) * 257)
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a, c, atol=1e-4)
    grey = image_statistics(rgb8[..., 0])
    np.testing.assert_allclose(_block(grey, "lab_moments")[[1, 2, 4, 5]], 0.0, atol=1e-3)  # no chroma


def test_flat_image_has_no_texture():
    s = image_statistics(np.full((48, 64, 3), 0.4))
    assert _block(s, "lbp_r1")[8] == 1.0  # every neighbour equals the centre: the all-ones uniform code
    np.testing.assert_allclose(_block(s, "gradient"), 0.0)
    np.testing.assert_allclose(_block(s, "gabor"), 0.0, atol=1e-6)


def test_rotation_by_90_degrees(textures):
    """LBP riu2 is rotation invariant; gradient orientation turns by 90 degrees (4 of 8 bins); colour stays."""
    img = textures[0][30]
    a, b = image_statistics(img), image_statistics(np.rot90(img).copy())
    for name in ("lab_moments", "lab_histograms", "lbp_r1", "lbp_r2"):
        np.testing.assert_allclose(_block(a, name), _block(b, name), atol=1e-6, err_msg=name)
    np.testing.assert_allclose(np.roll(_block(a, "gradient")[:8], 4), _block(b, "gradient")[:8], atol=0.02)
    np.testing.assert_allclose(_block(a, "gradient")[8:], _block(b, "gradient")[8:], rtol=1e-5)


def test_max_px_resizes_first():
    import cv2

    rng = np.random.default_rng(1)
    big = cv2.GaussianBlur(rng.random((256, 320, 3)).astype(np.float32), (0, 0), 2)
    small = cv2.resize(big, (160, 128), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(image_statistics(big, max_px=160), image_statistics(small), atol=1e-6)


@pytest.mark.parametrize("shape", [(64,), (64, 64, 4), (64, 64, 3, 1)])
def test_statistics_reject_bad_shapes(shape):
    with pytest.raises(ValueError, match="shape"):
        image_statistics(np.zeros(shape))


def test_statistics_reject_tiny_images():
    with pytest.raises(ValueError, match=str(MIN_IMAGE_PX)):
        image_statistics(np.zeros((16, 64, 3)))


def _cv_accuracy(x: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    from habitat.classify import cross_validate
    from habitat.features import standardise

    scores = cross_validate(standardise(x), labels, HabitatConfig(cv_folds=5))
    return {s.name: s.accuracy_mean for s in scores}


def test_statistics_separate_four_textures(texture_stats):
    x, labels = texture_stats
    acc = _cv_accuracy(x, labels)
    assert max(acc.values()) >= 0.95, acc
    assert acc["lda"] >= 0.95 and acc["svm"] >= 0.95, acc


def test_texture_blocks_alone_separate_textures_of_one_colour(grey_textures):
    images, labels = grey_textures
    x = np.array([image_statistics(im) for im in images])[:, 30:]  # LBP, gradient and Gabor blocks only
    acc = _cv_accuracy(x, labels)
    assert max(acc.values()) >= 0.95, acc


def test_root_sift_properties():
    rng = np.random.default_rng(0)
    sift = rng.integers(0, 160, (50, 128)).astype(np.float32)
    r = root_sift(sift)
    assert r.shape == (50, 128) and r.dtype == np.float32 and (r >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, rtol=1e-5)
    # Euclidean geometry of RootSIFT is the Hellinger kernel of the L1-normalised SIFT
    p, q = sift[0] / sift[0].sum(), sift[1] / sift[1].sum()
    assert r[0] @ r[1] == pytest.approx(np.sqrt(p * q).sum(), rel=1e-5)
    np.testing.assert_allclose(root_sift(sift.astype(np.uint8)), r, rtol=1e-6)
    np.testing.assert_array_equal(root_sift(np.zeros((2, 128))), 0.0)
    assert root_sift(np.zeros((0, 128))).shape == (0, 128)


@pytest.mark.parametrize("shape", [(128,), (10, 64), (2, 10, 128)])
def test_root_sift_rejects_bad_shapes(shape):
    with pytest.raises(ValueError, match=r"\(N, 128\)"):
        root_sift(np.zeros(shape))
