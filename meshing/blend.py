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


def fill_invalid(image: np.ndarray, valid: np.ndarray, levels: int = 8) -> np.ndarray:
    """Fill invalid pixels smoothly from valid ones (push-pull), so pyramids do not see hard edges at gaps."""
    image = np.asarray(image, np.float32)
    w = valid.astype(np.float32)
    if image.ndim == 3:
        w3 = w[..., None]
    else:
        w3 = w
    stack = [(image * w3, w)]
    for _ in range(levels):
        a, b = stack[-1]
        if min(b.shape[:2]) < 2:
            break
        stack.append((_down(a).reshape(_down(b).shape + a.shape[2:]), _down(b)))
    filled = None
    for a, b in reversed(stack):
        bb = b[..., None] if a.ndim == 3 else b
        cur = np.where(bb > 1e-6, a / np.maximum(bb, 1e-6), 0.0).astype(np.float32)
        if filled is not None:
            up = _up(filled, b.shape[:2])
            cur = np.where(bb > 1e-6, cur, up)
        filled = cur
    out = np.where(w3 > 0, image, filled)
    return out.astype(np.float32)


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
            self.acc[lev][rr:rr + h, cc:cc + w] += lap * gm[..., None]
            self.wsum[lev][rr:rr + h, cc:cc + w] += gm
            if lev < self.levels - 1:
                g, gm = g_next, gm_next

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """The blended canvas (h, w, C) float32 and where any view contributed (h, w) bool."""
        out = None
        for lev in reversed(range(self.levels)):
            w = self.wsum[lev][..., None]
            band = np.where(w > 1e-6, self.acc[lev] / np.maximum(w, 1e-6), 0.0).astype(np.float32)
            if lev == self.levels - 1 and self.levels > 1:
                # The base band outside the coverage would pull the edges towards black when upsampled
                band = fill_invalid(band, self.wsum[lev] > 1e-6)
            out = band if out is None else band + _up(out, band.shape[:2])
        h, w = self.shape
        return out[:h, :w], self.wsum[0][:h, :w] > 1e-6
