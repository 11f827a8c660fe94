"""Preprocessing: Bayer demosaicing on a synthetic mosaic, 16-bit loading, and the colour model's corrections."""

from __future__ import annotations

import numpy as np
import pytest

from stereo.preprocess import ColourModel, demosaic, load_raw_image


def _mosaic_rggb(rgb: np.ndarray) -> np.ndarray:
    raw = np.zeros(rgb.shape[:2])
    raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return raw


def _smooth_rgb(h: int = 96, w: int = 128) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    return np.stack([0.2 + 0.6 * xx, 0.5 + 0.3 * np.sin(3 * yy), 0.1 + 0.5 * yy], axis=-1)


def test_demosaic_rggb_recovers_channels():
    rgb = _smooth_rgb()
    out = demosaic((_mosaic_rggb(rgb) * 65535).astype(np.uint16), "rggb")
    inner = (slice(4, -4), slice(4, -4))
    err = np.abs(out[inner] - rgb[inner]).max(axis=(0, 1))
    assert out.shape == rgb.shape and out.dtype == np.float32
    assert np.all(err < 0.02), err
    # A wrong pattern swaps red and blue: the test can tell the codes apart
    wrong = demosaic((_mosaic_rggb(rgb) * 65535).astype(np.uint16), "bggr")
    assert np.abs(wrong[inner][..., 0] - rgb[inner][..., 0]).mean() > 0.1


def test_load_raw_image_16bit_tiff(tmp_path):
    import cv2

    rgb = _smooth_rgb()
    raw16 = (_mosaic_rggb(rgb) * 65535).astype(np.uint16)
    p = tmp_path / "PR_20240101_000000_000_LC16.tif"
    cv2.imwrite(str(p), raw16)
    img = load_raw_image(p, "rggb")
    assert img.shape == (96, 128, 3) and 0.0 <= img.min() and img.max() <= 1.0
    assert abs(img[40, 60, 0] - rgb[40, 60, 0]) < 0.02
    grey = load_raw_image(p, None)
    assert grey.shape == (96, 128) and abs(grey.mean() - raw16.mean() / 65535) < 1e-4


def test_load_raw_grey_is_the_luminance_of_the_demosaiced_image(tmp_path):
    """The stereo stage reads the left camera's mosaic straight to grey: the same grey levels as demosaicing to
    colour and taking the luminance, to within one 8-bit level (what SIFT sees)."""
    import cv2

    from stereo.preprocess import load_raw_grey, to_grey

    rng = np.random.default_rng(0)
    rgb = np.clip(_smooth_rgb() + 0.1 * cv2.GaussianBlur(rng.random((96, 128, 3)), (0, 0), 1.5), 0, 1)
    p = tmp_path / "PR_20240101_000000_000_LC16.tif"
    cv2.imwrite(str(p), (_mosaic_rggb(rgb) * 65535).astype(np.uint16))
    grey = load_raw_grey(p, "rggb")
    assert grey.shape == (96, 128) and grey.dtype == np.uint16
    ref = to_grey(load_raw_image(p, "rggb"))
    assert np.abs(grey / 65535.0 - ref).max() < 1.0 / 255, np.abs(grey / 65535.0 - ref).max()
    # colour files come out grey too, in their own type
    q = tmp_path / "rgb.png"
    cv2.imwrite(str(q), (rgb[..., ::-1] * 255).astype(np.uint8))
    assert load_raw_grey(q, None).shape == (96, 128) and load_raw_grey(q, None).dtype == np.uint8
    with pytest.raises(ValueError, match="Bayer pattern"):
        load_raw_grey(p, "rgbg")


def test_load_raw_image_missing_file(tmp_path):
    from core.errors import SensorDataError

    with pytest.raises(SensorDataError, match="cannot read"):
        load_raw_image(tmp_path / "nope.tif", "rggb")


def _underwater_images(n: int = 12, seed: int = 0):
    """Textures seen through a vignetting light cone and red-absorbing water at varying altitude."""
    rng = np.random.default_rng(seed)
    h, w = 48, 64
    yy, xx = np.mgrid[0:h, 0:w]
    cone = np.exp(-(((xx - w / 2) / (0.6 * w)) ** 2 + ((yy - h / 2) / (0.6 * h)) ** 2))
    atten = np.array([0.6, 0.25, 0.15])  # /m: red goes first
    imgs, alts = [], []
    for _ in range(n):
        alt = rng.uniform(1.5, 3.0)
        albedo = 0.3 + 0.4 * rng.random((h, w, 1)) * np.array([1.0, 0.9, 0.8])
        imgs.append((albedo * cone[..., None] * 0.9 * np.exp(-atten * alt)).astype(np.float32))
        alts.append(alt)
    return imgs, alts, atten


def test_colour_model_recovers_attenuation_and_balances_channels(tmp_path):
    imgs, alts, atten = _underwater_images()
    model = ColourModel.fit(imgs, alts)
    assert np.allclose(model.atten_per_m, atten, atol=0.05), model.atten_per_m
    out = model.apply(imgs[0], alts[0])
    # grey world: every channel ends at the target mean, and the vignetting is gone (centre ~ corner)
    assert np.allclose(out.mean(axis=(0, 1)), model.target_mean, atol=0.03)
    raw_ratio = imgs[0][:8, :8].mean() / imgs[0][20:28, 28:36].mean()
    out_ratio = out[:8, :8].mean() / out[20:28, 28:36].mean()
    assert raw_ratio < 0.7 and abs(out_ratio - 1.0) < 0.15
    p = tmp_path / "colour_model.npz"
    model.save(p)
    again = ColourModel.load(p)
    assert np.allclose(again.apply(imgs[1], alts[1]), model.apply(imgs[1], alts[1]))
    # works at another resolution (textures at full size, model fitted at any size)
    assert model.apply(np.repeat(np.repeat(imgs[0], 2, 0), 2, 1), alts[0]).shape == (96, 128, 3)


def test_colour_model_from_grids_made_apart_equals_the_streamed_fit():
    """The colour_model stage makes each image's statistics grid where it reads the image (on a worker) and fits
    from the grids: the model must be the streamed fit's, bit for bit, and the image size it records the images'."""
    imgs, alts, _ = _underwater_images(6)
    streamed = ColourModel.fit(imgs, alts)
    apart = ColourModel.fit_grids([ColourModel.statistics_grid(im) for im in imgs], imgs[0].shape[:2], alts)
    for name in ("mean", "std", "log_gain", "atten_per_m"):
        assert np.array_equal(getattr(streamed, name), getattr(apart, name)), name
    assert apart.image_shape == streamed.image_shape == imgs[0].shape[:2]
    assert apart.n_images == 6
    with pytest.raises(ValueError, match="no images"):
        ColourModel.fit_grids([], (48, 64))


def test_colour_model_grey_and_no_altitude():
    imgs, _, _ = _underwater_images(5)
    greys = [im.mean(axis=2) for im in imgs]
    model = ColourModel.fit(greys, None)
    out = model.apply(greys[2])
    assert out.shape == greys[2].shape and abs(out.mean() - model.target_mean) < 0.03
    assert np.all(model.atten_per_m == 0)
def test_colour_model_apply_is_the_normalisation_at_any_size():
    """apply() folds the model into cached multiply-add maps; it must equal the formula it documents at every
    image size it is asked for (the cache is per size)."""
    import cv2

    from stereo.preprocess import ColourModel

    rng = np.random.default_rng(4)
    mean = rng.uniform(0.2, 0.6, (12, 16, 3)).astype(np.float32)
    std = rng.uniform(0.05, 0.2, (12, 16, 3)).astype(np.float32)
    m = ColourModel(mean, std, np.log([0.4, 0.5, 0.3]), np.array([0.1, 0.3, 0.5]), 2.0, (480, 640))
    for (h, w), alt in [((480, 640), 2.5), ((240, 320), None), ((480, 640), 1.0)]:
        img = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
        mu = cv2.resize(mean, (w, h), interpolation=cv2.INTER_LINEAR)
        sd = cv2.resize(std, (w, h), interpolation=cv2.INTER_LINEAR)
        want = np.clip(m.target_mean + m.target_std * (img / m.gain(alt) - mu) / sd, 0, 1)
        assert np.allclose(m.apply(img, alt), want, atol=1e-5)
