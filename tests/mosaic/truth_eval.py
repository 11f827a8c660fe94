"""The geometric error of a camera-only mosaic against a simulated dive's truth (tests and the benchmark only).

For each placed frame, a grid of its pixels is mapped twice: through the mosaic's transform (mosaic pixels), and
through the true camera pose and intrinsics onto the true terrain (truth/bathymetry.tif), giving where each pixel
truly lands on the seafloor, i.e. on the true orthophoto (truth/texture_ortho.tif is the albedo raster in the same
local transverse Mercator). The best similarity from mosaic pixels to the ground (Umeyama, with a reflection since
image rows run down and north up) is removed; what remains is the mosaic's geometric error, in metres and, divided
by the similarity's scale, in mosaic pixels.
"""

from __future__ import annotations

import numpy as np


def umeyama(src: np.ndarray, dst: np.ndarray, allow_reflection: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising |dst - (s R src + t)|^2 over 2-D points; R may be a reflection when that fits better."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(2)
    if not allow_reflection and np.linalg.det(U @ Vt) < 0:
        D[1, 1] = -1
    R = U @ D @ Vt
    var = (a * a).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var)
    return s, R, mu_d - s * R @ mu_s


class DiveTruth:
    """True ground positions of image pixels of a simulated dive."""

    def __init__(self, root):
        from pathlib import Path

        from core.formats.geotiff import read_geotiff
        from core.trajectory import read_tum
        from pipeline.dive import Dive

        self.dive = Dive(root)
        truth = Path(root) / "truth"
        self.poses = read_tum(truth / "camera_poses.tum")
        g = read_geotiff(truth / "bathymetry.tif")
        self.depth = np.asarray(g.bands[0], float)
        self.geo = g.transform  # (east, north) = geo * (col, row)
        cal = self.dive.calibration
        self.K = cal.K_left

    def depth_at(self, north: np.ndarray, east: np.ndarray) -> np.ndarray:
        inv = ~self.geo  # (col, row) = inv (east, north), written out (Affine's * on arrays is deprecated)
        col = inv.a * east + inv.b * north + inv.c
        row = inv.d * east + inv.e * north + inv.f
        col = np.clip(np.round(col - 0.5).astype(int), 0, self.depth.shape[1] - 1)
        row = np.clip(np.round(row - 0.5).astype(int), 0, self.depth.shape[0] - 1)
        return self.depth[row, col]

    def ground_ne(self, k: int, uv_px: np.ndarray) -> np.ndarray:
        """(M, 2) true (north, east) where pixels uv_px (undistorted, full resolution) of frame k land."""
        T = self.poses.world_T_x[k]
        rays = np.linalg.solve(self.K, np.column_stack([uv_px, np.ones(len(uv_px))]).T).T @ T[:3, :3].T
        o = T[:3, 3]
        z = np.full(len(uv_px), np.nanmedian(self.depth))
        for _ in range(4):  # ray against the terrain's depth where it lands, a few fixed-point steps
            lam = (z - o[2]) / rays[:, 2]
            p = o + lam[:, None] * rays
            z = self.depth_at(p[:, 0], p[:, 1])
        return p[:, :2]


def frame_grid(size_wh: tuple[int, int], nx: int = 7, ny: int = 5) -> np.ndarray:
    w, h = size_wh
    u, v = np.meshgrid(np.linspace(0.05 * w, 0.95 * w, nx), np.linspace(0.05 * h, 0.95 * h, ny))
    return np.column_stack([u.ravel(), v.ravel()])


def geometric_error(result, truth: DiveTruth, frames: list[int] | None = None) -> dict:
    """Median and p95 error of the mosaic after the best similarity, in mosaic pixels, metres and as a share of the
    mosaic's extent (its longer side), the share of frames placed, and per-frame centre errors.

    frames: the dive's pair index of each mosaic frame (default 0..n-1)."""
    from mosaic.align import apply
    from mosaic.build import frame_corners
    from mosaic.graph import centre_of

    frames = list(range(result.n_frames)) if frames is None else list(frames)
    grid = frame_grid(result.size_wh)
    c = centre_of(result.size_wh)
    M, G, owner = [], [], []
    for k, T in sorted(result.transforms.items()):
        M.append(apply(T, grid - c))
        G.append(truth.ground_ne(frames[k], grid)[:, ::-1])  # (east, north)
        owner.append(np.full(len(grid), k))
    M, G, owner = np.concatenate(M), np.concatenate(G), np.concatenate(owner)
    s, R, t = umeyama(M, G)
    err_m = np.linalg.norm(G - (s * M @ R.T + t), axis=1)
    err_px = err_m / s
    corners = np.concatenate([apply(T, frame_corners(result.size_wh)) for T in result.transforms.values()])
    extent_px = float((corners.max(0) - corners.min(0)).max())
    # per frame: its centre's error after the same similarity
    centre_err = {}
    for k, T in result.transforms.items():
        m = apply(T, np.zeros((1, 2)))
        g = truth.ground_ne(frames[k], c[None])[:, ::-1]
        centre_err[k] = float(np.linalg.norm(g - (s * m @ R.T + t)))
    return {"median_px": float(np.median(err_px)), "p95_px": float(np.percentile(err_px, 95)),
            "median_m": float(np.median(err_m)), "p95_m": float(np.percentile(err_m, 95)),
            "extent_px": extent_px, "median_share": float(np.median(err_px)) / extent_px,
            "p95_share": float(np.percentile(err_px, 95)) / extent_px, "placed_share": len(result.transforms) /
            result.n_frames, "m_per_px": s, "similarity": (s, R, t), "centre_error_m": centre_err}


def strips(truth: DiveTruth, frames: list[int], min_frames: int = 8, tol_deg: float = 20.0) -> list[list[int]]:
    """Runs of mosaic frames along straight legs (true heading of travel within tol_deg of the run's), in order."""
    p = truth.poses.world_T_x[np.asarray(frames)][:, :2, 3]
    d = np.diff(p, axis=0)
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    runs, cur = [], [0]
    for k in range(1, len(frames)):
        a = ang[k - 1]
        ref = ang[cur[0]] if len(cur) > 1 else a
        if len(cur) > 1 and abs((a - ref + 180) % 360 - 180) > tol_deg:
            runs.append(cur)
            cur = [k]
        else:
            cur.append(k)
    runs.append(cur)
    return [r for r in runs if len(r) >= min_frames]


def strip_drift(result, truth: DiveTruth, frames: list[int] | None = None) -> dict:
    """Along each strip, after the whole mosaic's best similarity: the error of the vector from the strip's first
    to its last placed frame as a share of the strip's length (drift), and the largest frame-centre error."""
    from mosaic.align import apply
    from mosaic.graph import centre_of

    frames = list(range(result.n_frames)) if frames is None else list(frames)
    ev = geometric_error(result, truth, frames)
    s, R, t = ev["similarity"]
    c = centre_of(result.size_wh)
    out = []
    for run in strips(truth, frames):
        run = [k for k in run if k in result.transforms]
        if len(run) < 2:
            continue
        a, b = run[0], run[-1]
        m = np.concatenate([apply(result.transforms[k], np.zeros((1, 2))) for k in (a, b)])
        g = np.concatenate([truth.ground_ne(frames[k], c[None])[:, ::-1] for k in (a, b)])
        est = s * m @ R.T + t
        length = float(np.linalg.norm(g[1] - g[0]))
        out.append({"frames": len(run), "length_m": length,
                    "drift_share": float(np.linalg.norm((est[1] - est[0]) - (g[1] - g[0]))) / length,
                    "max_centre_error_m": max(ev["centre_error_m"][k] for k in run)})
    return {"strips": out, "drift_share_median": float(np.median([o["drift_share"] for o in out])) if out else np.nan,
            "drift_share_max": float(max(o["drift_share"] for o in out)) if out else np.nan,
            "max_centre_error_m": float(max(ev["centre_error_m"].values())), "error": ev}


def ortho_agreement(result, truth: DiveTruth, ev: dict, load, camera, max_px: int = 1500) -> dict:
    """The blended mosaic against the true orthophoto (truth/texture_ortho.tif, albedo): the ortho is sampled at
    the ground position of every mosaic pixel through the best similarity of `ev` (geometric_error), and the two
    grey images are correlated (NCC) over the covered pixels, also with the ortho shifted by 5 cm to show how much
    a misplacement of that size costs. Rendered at most max_px on a side."""
    import cv2

    from core.formats.geotiff import read_geotiff
    from mosaic.build import output_frame, render

    M, shape, _ = output_frame(result, max_px=max_px)
    img, cov, _ = render(result, load, M, shape, camera=camera)
    g = read_geotiff(truth.dive.root / "truth" / "texture_ortho.tif")
    ortho = np.moveaxis(np.asarray(g.bands, np.float32), 0, -1)[..., :3].mean(-1) / 255.0
    s, R, t = ev["similarity"]
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    out_px = np.column_stack([cols.ravel(), rows.ravel(), np.ones(cols.size)])
    mos = (np.linalg.inv(M) @ out_px.T).T
    mos = mos[:, :2] / mos[:, 2:3]
    en = s * mos @ R.T + t

    def sample(shift_east=0.0):
        inv = ~g.transform
        e, n = en[:, 0] + shift_east, en[:, 1]
        c = (inv.a * e + inv.b * n + inv.c - 0.5).astype(np.float32).reshape(shape)
        r = (inv.d * e + inv.e * n + inv.f - 0.5).astype(np.float32).reshape(shape)
        return cv2.remap(ortho, c, r, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)

    grey = img.mean(-1)
    out = {}
    for name, dx in (("ncc", 0.0), ("ncc_shifted_5cm", 0.05)):
        ref = sample(dx)
        ok = cov & np.isfinite(ref)
        out[name] = float(np.corrcoef(grey[ok], ref[ok])[0, 1])
    return out
