"""Synthetic habitat images with known classes: four procedural textures of different colour and spatial frequency."""

from __future__ import annotations

import numpy as np
import pytest

TEXTURES = ("sand", "rubble", "reef", "seagrass")


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    """scikit-learn's OpenMP and BLAS threads on these tiny problems only wait for each other (and, on a shared
    machine, for the cores): one thread each keeps the tests light."""
    import sklearn.cluster  # noqa: F401  (loads the OpenMP and BLAS libraries, which threadpoolctl limits)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield
SHAPE = (96, 128)


def _noise(rng: np.random.Generator, sigma: float, shape=SHAPE) -> np.ndarray:
    """White noise low-passed at `sigma` px, scaled to zero mean and unit standard deviation."""
    import cv2

    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    return (n - n.mean()) / (n.std() + 1e-9)


def texture_image(kind: str, rng: np.random.Generator, same_colour: bool = False) -> np.ndarray:
    """(96, 128, 3) float RGB in [0, 1] of one texture, with random brightness and colour jitter.

    sand: fine grain (sigma 0.8 px), low contrast, pale; rubble: medium blobs (3 px) thresholded into pebbles, grey;
    reef: coarse high-contrast blobs (7 px), brown; seagrass: long blades along a random direction, green.
    `same_colour` gives all four the same mean colour, so only texture tells them apart.
    """
    import cv2

    if kind == "sand":
        grey, colour, contrast = _noise(rng, 0.8), (0.80, 0.72, 0.55), 0.06
    elif kind == "rubble":
        grey, colour, contrast = np.tanh(3 * _noise(rng, 3.0)), (0.55, 0.55, 0.52), 0.15
    elif kind == "reef":
        grey, colour, contrast = _noise(rng, 7.0), (0.50, 0.38, 0.25), 0.22
    elif kind == "seagrass":
        angle = rng.uniform(0, 180)
        k = np.zeros((21, 21), np.float32)
        k[10, :] = 1.0 / 21
        k = cv2.warpAffine(k, cv2.getRotationMatrix2D((10, 10), angle, 1.0), (21, 21))
        grey = cv2.filter2D(rng.standard_normal(SHAPE).astype(np.float32), -1, k, borderType=cv2.BORDER_REFLECT)
        grey = (grey - grey.mean()) / (grey.std() + 1e-9)
        colour, contrast = (0.25, 0.50, 0.30), 0.15
    else:
        raise ValueError(kind)
    if same_colour:
        colour = (0.5, 0.5, 0.5)
    base = np.asarray(colour) * rng.uniform(0.85, 1.15) + rng.normal(0, 0.02, 3)
    img = base[None, None, :] * (1 + contrast * grey[..., None]) + rng.normal(0, 0.01, (*SHAPE, 3))
    return np.clip(img, 0, 1).astype(np.float32)


def texture_set(per_class: int, seed: int, same_colour: bool = False) -> tuple[list[np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    images, labels = [], []
    for kind in TEXTURES:
        for _ in range(per_class):
            images.append(texture_image(kind, rng, same_colour))
            labels.append(kind)
    return images, np.array(labels)


@pytest.fixture(scope="session")
def textures():
    """24 images of each of the four textures and their labels."""
    return texture_set(24, seed=1)


@pytest.fixture(scope="session")
def grey_textures():
    """The four textures, all of one mean colour (texture alone separates them)."""
    return texture_set(24, seed=2, same_colour=True)


@pytest.fixture
def blobs():
    """Four well-separated Gaussian blobs in 6-D, 40 points each, with string labels."""
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 8, (4, 6))
    truth = np.repeat(np.arange(4), 40)
    x = centres[truth] + rng.normal(0, 1, (len(truth), 6))
    return x, np.array(["a", "b", "c", "d"])[truth], truth
