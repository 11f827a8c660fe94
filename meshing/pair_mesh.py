"""Per-pair meshes: 2D Delaunay of a pair's stereo points in image space, cleaned, placed in the world by the pose.

Johnson-Roberson et al. (2010) step 2: each stereo pair's triangulated points are triangulated in the left image
(a 2.5D surface seen from the camera), long triangles (bridges across gaps or depth jumps) and steep ones (seen at
grazing angles) are removed, and the surface is moved into the dive frame with the SLAM pose of the pair.
Optionally, dense points from OpenCV SGBM on the rectified pair are added before triangulating.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from meshing.config import MeshConfig
from core.camera import StereoCalibration

logger = logging.getLogger(__name__)


@dataclass
class PairMesh:
    vertices_world: np.ndarray  # (N, 3) float64, m, world (local NED)
    triangles: np.ndarray  # (M, 3) int32
    world_T_cam: np.ndarray  # (4, 4) the left camera's pose
    stamp_s: float = 0.0

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the used vertices, m."""
        if len(self.vertices_world) == 0:
            return (np.inf, np.inf, -np.inf, -np.inf)
        used = self.vertices_world[np.unique(self.triangles)] if len(self.triangles) else self.vertices_world
        lo, hi = used[:, :2].min(0), used[:, :2].max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def triangulate_pair(points_cam_m: np.ndarray, uv_px: np.ndarray, cfg: MeshConfig) -> np.ndarray:
    """Delaunay triangles (M, 3) of the points in image space, without long or steep triangles.

    Args:
        points_cam_m: (N, 3) left-camera frame (OpenCV axes), m.
        uv_px: (N, 2) pixel coordinates of the points in the left image (any consistent image).
    """
    from scipy.spatial import Delaunay

    points_cam_m = np.asarray(points_cam_m, dtype=float)
    uv_px = np.asarray(uv_px, dtype=float)
    if points_cam_m.ndim != 2 or points_cam_m.shape[1] != 3:
        raise ValueError(f"points_cam_m must have shape (N, 3), got {points_cam_m.shape}")
    if uv_px.shape != (len(points_cam_m), 2):
        raise ValueError(f"uv_px must have shape ({len(points_cam_m)}, 2), got {uv_px.shape}")
    if len(points_cam_m) < max(3, cfg.pair_min_points):
        return np.zeros((0, 3), np.int32)
    # Duplicate pixels make Delaunay drop points silently; jitter-free dedupe keeps the first
    q = np.round(uv_px * 1000.0).astype(np.int64)  # 1e-3 px; one int64 key per pixel (1-D unique is fast)
    _, keep = np.unique((q[:, 0] << 32) + (q[:, 1] - q[:, 1].min()), return_index=True)
    if len(keep) < 3:
        return np.zeros((0, 3), np.int32)
    keep = np.sort(keep)
    try:
        tri = Delaunay(uv_px[keep])
    except Exception:
        logger.error("Delaunay failed on %d points, uv range %s..%s", len(keep), uv_px.min(0), uv_px.max(0))
        raise
    faces = keep[tri.simplices]
    p = points_cam_m[faces]  # (M, 3, 3)
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    longest = np.linalg.norm(e, axis=2).max(axis=1)
    n = np.cross(e[:, 0], -e[:, 2])
    n_norm = np.linalg.norm(n, axis=1)
    centroid = p.mean(axis=1)
    cos_view = np.abs(np.einsum("ij,ij->i", n, centroid)) / np.maximum(n_norm * np.linalg.norm(centroid, axis=1), 1e-12)
    ok = (longest <= cfg.pair_max_edge_m) & (n_norm > 1e-12) \
        & (cos_view >= np.cos(np.deg2rad(cfg.pair_max_view_angle_deg)))
    return faces[ok].astype(np.int32)


def _adjacency(faces: np.ndarray, n: int):
    from scipy.sparse import coo_matrix

    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1).astype(np.int64)
    key = np.unique(e[:, 0] * n + e[:, 1])
    e = np.stack([key // n, key % n], axis=1)
    A = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    return A, np.asarray(A.sum(axis=1)).ravel()


def clean_pair_points(points_cam_m: np.ndarray, uv_px: np.ndarray, cfg: MeshConfig,
                      return_faces: bool = False):
    """Drop depth outliers against their Delaunay neighbours, then (optionally) smooth depths along the rays.

    Returns the kept points (smoothed) and their uv (and, with return_faces, their cleaned Delaunay triangles, or
    None when they must be recomputed).
    """
    pts = np.asarray(points_cam_m, dtype=float)
    uv = np.asarray(uv_px, dtype=float)
    faces = None
    for _ in range(3 if cfg.pair_outlier_sigma > 0 else 0):
        if len(pts) < max(3, cfg.pair_min_points):
            faces = None
            break
        faces = triangulate_pair(pts, uv, cfg)
        if len(faces) == 0:
            break
        A, deg = _adjacency(faces, len(pts))
        z = pts[:, 2]
        has = deg > 0
        r = np.zeros(len(z))
        r[has] = z[has] - (A @ z)[has] / deg[has]
        sigma = 1.4826 * np.median(np.abs(r[has] - np.median(r[has])))
        # A spike also pulls its neighbours' residuals: drop only the local maxima of |r|, and look again
        nb_max = A.multiply(np.abs(r)[None, :]).max(axis=1).toarray().ravel()
        bad = has & (np.abs(r) > cfg.pair_outlier_sigma * sigma) & (np.abs(r) > cfg.pair_outlier_min_m) \
            & (np.abs(r) >= nb_max)
        bad |= ~has  # in no kept triangle (e.g. a spike whose triangles were all too steep): unused anyway
        if not np.any(bad):
            break
        pts, uv = pts[~bad], uv[~bad]
        faces = None
    if cfg.pair_smooth_iterations > 0 and len(pts) >= max(3, cfg.pair_min_points):
        if faces is None:
            faces = triangulate_pair(pts, uv, cfg)
        if len(faces):
            A, deg = _adjacency(faces, len(pts))
            z0 = pts[:, 2].copy()
            z = z0.copy()
            for _ in range(cfg.pair_smooth_iterations):
                z = (z + A @ z) / (1.0 + deg)
            pts = pts * (z / z0)[:, None]
    if return_faces:
        return pts, uv, faces
    return pts, uv


def pair_surface(points_cam_m: np.ndarray, uv_px: np.ndarray, cfg: MeshConfig) -> tuple[np.ndarray, np.ndarray]:
    """A pair's surface in its own camera frame: the cleaned points that its triangles use (N, 3) m and the
    triangles (M, 3) int32. It does not depend on the pose, so it can be made before the trajectory is final."""
    points_cam_m, uv_px, faces = clean_pair_points(points_cam_m, uv_px, cfg, return_faces=True)
    if faces is None:
        faces = triangulate_pair(points_cam_m, uv_px, cfg)
    used = np.unique(faces)
    remap = np.full(len(points_cam_m), -1, np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(points_cam_m, dtype=float)[used], remap[faces].astype(np.int32)


def place_pair_mesh(points_cam_m: np.ndarray, triangles: np.ndarray, world_T_cam: np.ndarray,
                    stamp_s: float = 0.0) -> PairMesh:
    """A pair surface (pair_surface) moved into the world frame by the left camera's pose."""
    world_T_cam = np.asarray(world_T_cam, dtype=float)
    world = np.asarray(points_cam_m, dtype=float) @ world_T_cam[:3, :3].T + world_T_cam[:3, 3]
    return PairMesh(world, np.asarray(triangles, np.int32), world_T_cam, float(stamp_s))


def build_pair_mesh(points_cam_m: np.ndarray, uv_px: np.ndarray, world_T_cam: np.ndarray, cfg: MeshConfig,
                    stamp_s: float = 0.0) -> PairMesh:
    """Clean a pair's points (outliers, optional smoothing), triangulate them and place them in the world frame
    (unused vertices removed)."""
    return place_pair_mesh(*pair_surface(points_cam_m, uv_px, cfg), world_T_cam, stamp_s)


def dense_points_sgbm(left: np.ndarray, right: np.ndarray, calib: StereoCalibration,
                      cfg: MeshConfig) -> tuple[np.ndarray, np.ndarray]:
    """Dense points from SGBM on the rectified pair.

    Args:
        left, right: full-resolution images (grey or RGB, uint8/uint16), original (distorted) geometry.
    Returns:
        points_cam_m (N, 3) in the left camera frame and uv_px (N, 2) in the full-resolution original left image.
    """
    import cv2

    def grey8(img: np.ndarray) -> np.ndarray:
        img = np.asarray(img)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        if img.dtype != np.uint8:
            img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        return img

    s = cfg.dense_image_scale
    cal = calib.scaled(s) if s != 1 else calib
    w, h = cal.image_size
    L = cv2.resize(grey8(left), (w, h), interpolation=cv2.INTER_AREA)
    R = cv2.resize(grey8(right), (w, h), interpolation=cv2.INTER_AREA)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(cal.K_left, cal.dist_left, cal.K_right, cal.dist_right, (w, h),
                                                cal.right_R_left, cal.right_t_left_m.reshape(3, 1), alpha=0)
    m1 = cv2.initUndistortRectifyMap(cal.K_left, cal.dist_left, R1, P1, (w, h), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(cal.K_right, cal.dist_right, R2, P2, (w, h), cv2.CV_32FC1)
    Lr = cv2.remap(L, *m1, cv2.INTER_LINEAR)
    Rr = cv2.remap(R, *m2, cv2.INTER_LINEAR)
    bs = cfg.dense_block_size
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=cfg.dense_num_disparities, blockSize=bs,
                                 P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1, uniquenessRatio=10,
                                 speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(Lr, Rr).astype(np.float32) / 16.0
    st = max(1, cfg.dense_step_px)
    d = disp[::st, ::st]
    vv, uu = np.mgrid[0:h:st, 0:w:st]
    ok = d > 0.5
    if not np.any(ok):
        return np.zeros((0, 3)), np.zeros((0, 2))
    # Sub-sampled pixels -> rectified 3D via Q, then back to the left camera frame (X_left = R1^T X_rect)
    hom = np.stack([uu[ok], vv[ok], d[ok], np.ones(ok.sum())], axis=1) @ Q.T
    rect = hom[:, :3] / hom[:, 3:4]
    pts = rect @ R1  # R1 maps left -> rectified; rows: (R1^T x)^T = x^T R1
    good = (pts[:, 2] > 0.05) & (pts[:, 2] < cfg.dense_max_depth_m)
    pts = pts[good]
    uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), calib.K_left, calib.dist_left)
    return pts, uv.reshape(-1, 2)


def pair_mesh_to_trimesh(mesh: PairMesh):
    import trimesh

    return trimesh.Trimesh(mesh.vertices_world, mesh.triangles, process=False)
