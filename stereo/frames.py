"""Frame quality before stereo: blank, over-exposed and dark frames, judged on the camera's own scale.

Images come in at the container's full scale (stereo.preprocess.Levels has stretched the camera's levels onto it).
A blank or saturated frame is skipped with its reason; a dark one is brightened for the detector, because SIFT's
contrast threshold is absolute and a frame at a tenth of full scale keeps a tenth of its keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo.config import FrameConfig
from stereo.preprocess import full_scale


@dataclass(frozen=True)
class FrameQuality:
    low: float  # 0.5th intensity percentile, share of full scale
    high: float  # 99.5th percentile
    mean: float
    saturated_share: float  # pixels at full scale
    gain: float  # what the detector image is multiplied by (1: not dark)
    reason: str = ""  # why the frame is unusable; "" when it is fit

    @property
    def ok(self) -> bool:
        return not self.reason


def assess(image: np.ndarray, cfg: FrameConfig = FrameConfig()) -> FrameQuality:
    """The quality of one grey (or colour) image at its container's scale."""
    img = np.asarray(image)
    full = full_scale(img.dtype)
    # every 4th pixel each way: percentiles of 20 k samples instead of 350 k, the same to a grey level
    sample = img[::4, ::4].reshape(-1).astype(np.float32) / full
    if sample.size == 0:
        return FrameQuality(0.0, 0.0, 0.0, 0.0, 1.0, "empty image")
    low, high = (float(v) for v in np.percentile(sample, [0.5, 99.5]))
    saturated = float(np.mean(sample >= 1.0 - 0.5 / full))
    gain = float(np.clip(0.25 / high, 1.0, cfg.dark_gain_max)) if high > 0 else cfg.dark_gain_max
    reason = ""
    if saturated > cfg.max_saturated_share:
        reason = f"over-exposed ({saturated:.0%} of pixels at full scale)"
    elif high - low < cfg.min_contrast:
        what = "dark" if high < cfg.min_contrast else "blank"
        reason = (f"{what} frame (intensities {low:.1%}-{high:.1%} of full scale; "
                  f"stereo.frames.min_contrast is {cfg.min_contrast:.1%})")
    return FrameQuality(low, high, float(sample.mean()), saturated, gain, reason)
