"""Degraded inputs injected into a copy of a simulated dive: each kind a real dive has shown."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

# pair index -> (kind, which image): spaced out so that every kind has good pairs around it
FAULTS = {
    4: ("zero_byte", "left"),
    8: ("truncated", "right"),
    12: ("wrong_size", "left"),
    16: ("blank", "left"),
    20: ("saturated", "right"),
    24: ("blurred", "left"),
    28: ("missing", "right"),
    32: ("garbage", "left"),
}
REASONS = {"zero_byte": "empty file", "truncated": "truncated", "wrong_size": "the calibration is for",
           "blank": "blank frame", "saturated": "over-exposed", "blurred": "too few stereo points",
           "missing": "no such file", "garbage": "not an image file"}


def copy_dive(src: Path, dst: Path, truth: bool = True) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("products", *(() if truth else ("truth",))))
    return dst


def inject(dive: Path, faults: dict[int, tuple[str, str]] = FAULTS) -> dict[int, str]:
    """Damage the images of the given pairs in place; returns {pair index: expected words of the skip reason}."""
    import cv2

    images = sorted(p for p in dive.glob("i*/*LC16.tif"))
    out = {}
    for k, (kind, side) in faults.items():
        left = images[k]
        path = left if side == "left" else left.with_name(left.name.replace("LC16", "RC16"))
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if kind == "zero_byte":
            path.write_bytes(b"")
        elif kind == "truncated":
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 3])
        elif kind == "wrong_size":
            cv2.imwrite(str(path), img[: img.shape[0] // 2, : img.shape[1] // 2])
        elif kind == "blank":
            cv2.imwrite(str(path), np.full_like(img, int(np.median(img))))
        elif kind == "saturated":
            cv2.imwrite(str(path), np.full_like(img, np.iinfo(img.dtype).max))
        elif kind == "blurred":
            # a frame far out of focus: nothing left for SIFT at feature scale
            cv2.imwrite(str(path), cv2.GaussianBlur(img, (0, 0), 25))
        elif kind == "missing":
            path.unlink()
        elif kind == "garbage":
            path.write_bytes(np.random.default_rng(k).integers(0, 256, 5000, dtype=np.uint8).tobytes())
        out[k] = REASONS[kind]
    return out
