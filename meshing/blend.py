"""Multi-band (Laplacian pyramid) blending, Burt & Adelson (1983), accumulated one view at a time.

Each view contributes its Laplacian pyramid weighted by the Gaussian pyramid of its (hard) label mask; the sums are
normalised per level and the pyramid collapsed. Low frequencies (lighting, gain) are then blended over wide
transitions and high frequencies (texture) over narrow ones, so seams between views do not show while detail stays
sharp. Views are added one at a time over a crop of the canvas, so memory is that of the canvas pyramids plus one
view's crop, whatever the number of views.
"""

from __future__ import annotations

import numpy as np


def _down(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.pyrDown(img, borderType=cv2.BORDER_REPLICATE)


def _up(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    out = cv2.pyrUp(img, dstsize=(shape[1], shape[0]))
    return out.reshape(shape + img.shape[2:])


def _channels(m: np.ndarray, like: np.ndarray) -> np.ndarray:
    """A per-pixel (h, w) array repeated to `like`'s channels: numpy broadcasting m[..., None] over a last axis of
    3 runs a 3-long inner loop per pixel, far slower than OpenCV's same arithmetic on full arrays."""
    import cv2

    if like.ndim == 2:
        return m
    c = like.shape[2]
    return cv2.merge([m] * c).reshape(m.shape + (c,)) if c <= 4 else np.repeat(m[..., None], c, axis=2)


def _mul(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """a * m[..., None] (float32), exactly, with OpenCV."""
    import cv2

    return cv2.multiply(a, _channels(m, a)).reshape(a.shape)


def _normalise(a: np.ndarray, wsum: np.ndarray) -> np.ndarray:
    """a / wsum[..., None] where wsum > 1e-6, else 0 (float32), exactly as numpy's where(...) of that division."""
    import cv2

    out = cv2.divide(a, _channels(np.maximum(wsum, np.float32(1e-6)), a)).reshape(a.shape)
    empty = wsum <= 1e-6
    if empty.any():
        cv2.copyTo(np.zeros_like(out), empty.view(np.uint8), out)
    return out


def fill_invalid(image: np.ndarray, valid: np.ndarray, levels: int = 8) -> np.ndarray:
    """Fill invalid pixels smoothly from valid ones (push-pull), so pyramids do not see hard edges at gaps."""
    import cv2

    image = np.asarray(image, np.float32)
    w = valid.astype(np.float32)
    stack = [(_mul(image, w), w)]
    for _ in range(levels):
        a, b = stack[-1]
        if min(b.shape[:2]) < 2:
            break
        stack.append((_down(a).reshape(_down(b).shape + a.shape[2:]), _down(b)))
    filled = None
    for a, b in reversed(stack):
        cur = _normalise(a, b)
        if filled is not None:
            cv2.copyTo(_up(filled, b.shape[:2]), (b <= 1e-6).view(np.uint8), cur)  # OpenCV masks all channels
        filled = cur
    cv2.copyTo(image, (w > 0).view(np.uint8), filled)
    return filled


class MultibandBlender:
    """Accumulates views into a canvas of `shape` (h, w) with `channels` colour channels."""

    def __init__(self, shape: tuple[int, int], channels: int = 3, levels: int = 5):
        self.levels = max(1, int(levels))
        self.shape = (int(shape[0]), int(shape[1]))
        self.channels = channels
        q = 2 ** (self.levels - 1)
        self.padded = (-(-self.shape[0] // q) * q, -(-self.shape[1] // q) * q)
        self.acc = []
        self.wsum = []
        h, w = self.padded
        for _ in range(self.levels):
            self.acc.append(np.zeros((h, w, channels), np.float32))
            self.wsum.append(np.zeros((h, w), np.float32))
            h, w = (h + 1) // 2, (w + 1) // 2

    def add(self, image: np.ndarray, mask: np.ndarray, valid: np.ndarray | None = None,
            offset: tuple[int, int] = (0, 0)) -> None:
        """Add one view.

        Args:
            image: (h, w, C) colours of this view over a crop of the canvas starting at `offset` (row, col).
            mask: (h, w) weight of the view (1 where it is the chosen view, 0 elsewhere).
            valid: (h, w) where `image` is defined (default everywhere); invalid pixels are filled smoothly.
        """
        image = np.asarray(image, np.float32)
        if image.ndim == 2:
            image = image[..., None]
        if valid is None:
            valid = np.ones(image.shape[:2], bool)
        r0, c0 = offset
        q = 2 ** (self.levels - 1)
        # Align the crop to the coarsest level so that every level's crop sits on whole pixels
        R0, C0 = (r0 // q) * q, (c0 // q) * q
        R1 = min(self.padded[0], -(-(r0 + image.shape[0]) // q) * q)
        C1 = min(self.padded[1], -(-(c0 + image.shape[1]) // q) * q)
        img = np.zeros((R1 - R0, C1 - C0, image.shape[2]), np.float32)
        m = np.zeros((R1 - R0, C1 - C0), np.float32)
        v = np.zeros((R1 - R0, C1 - C0), bool)
        hh = min(image.shape[0], R1 - r0)
        ww = min(image.shape[1], C1 - c0)
        img[r0 - R0:r0 - R0 + hh, c0 - C0:c0 - C0 + ww] = image[:hh, :ww]
        m[r0 - R0:r0 - R0 + hh, c0 - C0:c0 - C0 + ww] = mask[:hh, :ww]
        v[r0 - R0:r0 - R0 + hh, c0 - C0:c0 - C0 + ww] = valid[:hh, :ww]
        m *= v
        if not np.any(m > 0):
            return
        if self.levels > 1:
            img = fill_invalid(img, v)
        g = img
        gm = m
        for lev in range(self.levels):
            s = 2**lev
            rr, cc = R0 // s, C0 // s
            if lev < self.levels - 1:
                g_next = _down(g).reshape(((g.shape[0] + 1) // 2, (g.shape[1] + 1) // 2, g.shape[2]))
                lap = g - _up(g_next, g.shape[:2])
                gm_next = _down(gm)
            else:
                lap = g
            h, w = lap.shape[:2]
            self.acc[lev][rr:rr + h, cc:cc + w] += _mul(lap, gm)
            self.wsum[lev][rr:rr + h, cc:cc + w] += gm
            if lev < self.levels - 1:
                g, gm = g_next, gm_next

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """The blended canvas (h, w, C) float32 and where any view contributed (h, w) bool."""
        out = None
        for lev in reversed(range(self.levels)):
            band = _normalise(self.acc[lev], self.wsum[lev])
            if lev == self.levels - 1 and self.levels > 1:
                # The base band outside the coverage would pull the edges towards black when upsampled
                band = fill_invalid(band, self.wsum[lev] > 1e-6)
            out = band if out is None else band + _up(out, band.shape[:2])
        h, w = self.shape
        return out[:h, :w], self.wsum[0][:h, :w] > 1e-6
