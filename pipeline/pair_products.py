"""The per-pair product of `stereo_pairs` (stereo/pairs/<left stem>.npz, Dive.pair_product): its writer and readers.

Read by the stereo stages (loop closures, bundle adjustment) and by the meshing stages, so it lives beside them
rather than in either.
"""

from __future__ import annotations

import os

import numpy as np


def write_pair_product(path: str | os.PathLike, sp) -> None:
    """Write a stereo.pair.StereoPoints as the per-pair .npz product, atomically."""
    from core.atomic import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **sp.to_arrays())


def read_pair_product(path: str | os.PathLike, geometry_only: bool = False):
    """Read a per-pair .npz product -> stereo.pair.StereoPoints.

    geometry_only: the points and image positions alone, without descriptors and covariances (0 rows): what the
    bundle adjustment reads, a sixth of the bytes.
    """
    from core.errors import SensorDataError
    from stereo.pair import StereoPoints

    try:
        with np.load(path) as z:
            if not geometry_only:
                return StereoPoints.from_arrays(z)
            return StereoPoints(np.asarray(z["points_cam_m"], float), np.zeros((0, 3, 3)),
                                np.asarray(z["uv_left_px"], float), np.zeros((0, 128), np.float32),
                                float(z["stamp_s"]), float(z["feature_scale"]),
                                np.asarray(z["uv_rect_left_px"], float), np.asarray(z["uv_rect_right_px"], float))
    except FileNotFoundError:
        raise SensorDataError(f"{path}: missing per-pair stereo product (run the stereo_pairs stage)") from None
    except (OSError, KeyError, ValueError) as e:
        raise SensorDataError(f"{path}: not a per-pair stereo product ({e})") from e


def pair_skip_reason(path: str | os.PathLike) -> str:
    """Why `stereo_pairs` skipped the pair of this product ("" for a pair with points), without reading its arrays."""
    with np.load(path) as z:
        return str(z["skip_reason"]) if "skip_reason" in z.files else ""


def pair_range_grid(product: str, image_size: tuple[int, int], grid_shape: tuple[int, int]) -> np.ndarray | None:
    """The range grid (stereo.preprocess.range_grid) of a pair's stereo points, for the colour model; None for a
    pair without any (not made, skipped): the colour model then takes the flat seabed at the altitude."""
    from stereo.preprocess import range_grid

    try:
        with np.load(product) as z:  # only the two arrays are read, not the descriptors
            pts, uv = z["points_cam_m"], z["uv_left_px"]
    except (OSError, KeyError, ValueError):
        return None
    return range_grid(pts, uv, image_size, grid_shape) if len(pts) else None
