"""Volumetric fusion of placed per-pair meshes with Open3D's tensor VoxelBlockGrid, one spatial cell at a time.

Each pair mesh is rendered to a depth image from its own camera pose (RaycastingScene), masked to the cell's fuse
area, and integrated into a TSDF (Curless & Levoy 1996, VRIP's role in Johnson-Roberson et al. 2010). The legacy
ScalableTSDFVolume of open3d 0.20.0 extracts empty meshes, hence the tensor API.
"""

from __future__ import annotations

import logging

import numpy as np

from meshing.cells import Cell, crop_to_core
from meshing.config import MeshConfig
from meshing.pair_mesh import PairMesh
from meshing.raycast import make_scene

logger = logging.getLogger(__name__)


def fusion_camera(calib, scale: float) -> tuple[np.ndarray, tuple[int, int]]:
    """A pinhole camera (K, (w, h)) at `scale` of the left camera's focal length that covers the whole undistorted
    field of view of the (distorted) left image: barrel distortion sees further at the corners than a pinhole of
    the same size, and a pair mesh reaches those corners."""
    import cv2

    w, h = calib.image_size
    u = np.concatenate([np.linspace(0, w - 1, 33), np.full(33, w - 1.0), np.linspace(0, w - 1, 33), np.zeros(33)])
    v = np.concatenate([np.zeros(33), np.linspace(0, h - 1, 33), np.full(33, h - 1.0), np.linspace(0, h - 1, 33)])
    norm = cv2.undistortPoints(np.stack([u, v], 1).reshape(-1, 1, 2), calib.K_left, calib.dist_left).reshape(-1, 2)
    fx, fy = calib.K_left[0, 0] * scale, calib.K_left[1, 1] * scale
    x0, y0 = norm.min(axis=0)
    x1, y1 = norm.max(axis=0)
    W, H = int(np.ceil((x1 - x0) * fx)) + 3, int(np.ceil((y1 - y0) * fy)) + 3
    K = np.array([[fx, 0.0, -x0 * fx + 1.0], [0.0, fy, -y0 * fy + 1.0], [0.0, 0.0, 1.0]])
    return K, (W, H)


def camera_rays(K: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(h, w, 6) float32 rays of every pixel of a pinhole camera in its own frame: origin 0, direction with unit z
    (so a ray's hit distance is the depth)."""
    w, h = image_size
    rays = np.zeros((h, w, 6), np.float32)
    rays[..., 3] = ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :]
    rays[..., 4] = ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None]
    rays[..., 5] = 1.0
    return rays


def render_pair_depth(mesh: PairMesh, K: np.ndarray, image_size: tuple[int, int],
                      bounds_xy: tuple[float, float, float, float] | None = None,
                      rays: np.ndarray | None = None) -> np.ndarray:
    """Depth image (h, w) float32 in m of a placed pair mesh seen from its own camera; 0 where empty or outside
    `bounds_xy` (x_min, y_min, x_max, y_max). `rays`: camera_rays(K, image_size), when the caller renders many.

    The mesh is cast in its camera's frame: its coordinates there are metres, not the hundreds of metres of the
    dive frame, which float32 (the ray caster's type) holds to 0.1 um instead of 30 um; and the pixels' rays are
    the same for every pair."""
    import open3d as o3d

    w, h = image_size
    depth = np.zeros((h, w), np.float32)
    if len(mesh.triangles) == 0:
        return depth
    window = _pixel_window(mesh, K, w, h, bounds_xy)
    if window is None:
        return depth
    r0, r1, c0, c1 = window
    if rays is None:
        rays = camera_rays(K, image_size)
    R, t = mesh.world_T_cam[:3, :3], mesh.world_T_cam[:3, 3]
    scene = make_scene((mesh.vertices_world - t) @ R, mesh.triangles)
    ray_block = np.ascontiguousarray(rays[r0:r1, c0:c1]).reshape(-1, 6)
    t_hit = scene.cast_rays(o3d.core.Tensor(ray_block))["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    d = np.where(hit, t_hit, np.float32(0.0))
    if bounds_xy is not None:
        x0, y0, x1, y1 = bounds_xy
        xy = (ray_block[hit, 3:] * t_hit[hit, None].astype(float)) @ R[:2].T + t[:2]
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        d[np.flatnonzero(hit)[~inside]] = 0.0
    depth[r0:r1, c0:c1] = d.reshape(r1 - r0, c1 - c0)
    return depth


def _pixel_window(mesh: PairMesh, K: np.ndarray, w: int, h: int,
                  bounds_xy: tuple[float, float, float, float] | None) -> tuple[int, int, int, int] | None:
    """(r0, r1, c0, c1): the pixels whose rays can meet the mesh inside bounds_xy, None when none can.

    A hit inside the bounds lies in the box of the bounds (clipped to the mesh's extent) over the mesh's depths;
    its pixel is inside the projection of that box's corners. A pair mesh covers a third of a cell's fuse area on
    average, so casting only there halves the rays (same depths: the rays of those pixels are the same).
    """
    if bounds_xy is None:
        return 0, h, 0, w
    V = mesh.vertices_world
    lo, hi = V.min(axis=0), V.max(axis=0)
    x0, y0 = max(bounds_xy[0], lo[0]), max(bounds_xy[1], lo[1])
    x1, y1 = min(bounds_xy[2], hi[0]), min(bounds_xy[3], hi[1])
    if x0 > x1 or y0 > y1:
        return None
    corners = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (lo[2], hi[2])])
    cam_T_world = np.linalg.inv(mesh.world_T_cam)
    p = corners @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    if np.any(p[:, 2] <= 1e-6):
        return 0, h, 0, w  # a corner behind the camera: no simple bound, cast them all
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    c0, c1 = max(0, int(np.floor(u.min())) - 1), min(w, int(np.ceil(u.max())) + 2)
    r0, r1 = max(0, int(np.floor(v.min())) - 1), min(h, int(np.ceil(v.max())) + 2)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def fuse_meshes(meshes: list[PairMesh], K: np.ndarray, image_size: tuple[int, int], cfg: MeshConfig,
                bounds_xy: tuple[float, float, float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """TSDF-fuse placed pair meshes (in list order) and extract the surface.

    Args:
        K, image_size: pinhole intrinsics and (w, h) of the depth images to render (e.g. the left camera at
            cfg.fuse_image_scale, undistorted: the meshes are already in true geometry).
        bounds_xy: only geometry inside (x_min, y_min, x_max, y_max) is integrated (bounded memory per cell).
    Returns:
        vertices (N, 3) world m, triangles (M, 3) int32.
    """
    import open3d as o3d
    import open3d.core as o3c

    device = o3c.Device(cfg.device)
    area = 1.0 if bounds_xy is None else max(1.0, (bounds_xy[2] - bounds_xy[0]) * (bounds_xy[3] - bounds_xy[1]))
    block_m = cfg.voxel_size_m * cfg.block_resolution
    # The initial capacity only: Open3D's hash map grows when more blocks are touched (checked: the same meshes from
    # 100 blocks). A survey cell touches about 0.9 blocks per block_m^2 of area; a much larger first allocation is
    # time spent zeroing memory the cell never uses (docs/performance.md).
    block_count = int(min(2_000_000, max(1000, 1.5 * area / block_m**2)))
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                        attr_channels=((1), (1)), voxel_size=cfg.voxel_size_m,
                                        block_resolution=cfg.block_resolution, block_count=block_count, device=device)
    intrinsic = o3c.Tensor(np.asarray(K, dtype=np.float64))
    trunc_mult = cfg.sdf_trunc_m / cfg.voxel_size_m
    n_integrated = 0
    rays = camera_rays(K, image_size)
    for mesh in meshes:
        depth_np = render_pair_depth(mesh, K, image_size, bounds_xy, rays)
        if not np.any(depth_np > 0):
            continue
        depth = o3d.t.geometry.Image(o3c.Tensor(depth_np[..., None])).to(device)
        extrinsic = o3c.Tensor(np.linalg.inv(mesh.world_T_cam))
        try:
            coords = vbg.compute_unique_block_coordinates(depth, intrinsic, extrinsic, 1.0, cfg.depth_max_m,
                                                          trunc_mult)
        except RuntimeError:
            # Open3D samples the depth image with a stride: a pair that only grazes the cell touches no block
            logger.debug("pair at %.3f: %d depth pixels touch no block; skipped", mesh.stamp_s,
                         int((depth_np > 0).sum()))
            continue
        vbg.integrate(coords, depth, intrinsic, extrinsic, 1.0, cfg.depth_max_m, trunc_mult)
        n_integrated += 1
    if n_integrated == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    try:
        tm = vbg.extract_triangle_mesh(weight_threshold=cfg.weight_threshold)
    except RuntimeError:
        # Open3D raises instead of returning an empty mesh when no voxel passes the weight threshold
        logger.debug("no surface above weight %.2f from %d frames", cfg.weight_threshold, n_integrated)
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    V = tm.vertex.positions.cpu().numpy().astype(np.float64)
    F = tm.triangle.indices.cpu().numpy().astype(np.int32) if "indices" in tm.triangle else np.zeros((0, 3), np.int32)
    return canonical_order(V, F)


def canonical_order(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with vertices sorted by position and faces sorted, so a fused cell's file does not depend on
    the order in which Open3D's parallel hash map visited its blocks (resumed and distributed runs give
    byte-identical products). Each face keeps its orientation (rotated to start at its smallest index).

    Marching cubes emits a few vertices twice at exactly the same position (19 in 260,000 on a survey cell); which
    copy a face used depended on that visiting order, so copies are welded (and faces that collapse dropped)."""
    if len(V) == 0:
        return V, F
    # rows sorted by x, then y, then z, exact copies welded (what np.unique(axis=0) does, without its row views)
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    Vs = V[order]
    first = np.r_[True, np.any(Vs[1:] != Vs[:-1], axis=1)]
    rank = np.empty(len(V), np.int64)
    rank[order] = np.cumsum(first) - 1
    V = Vs[first]
    F = rank[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    roll = np.argmin(F, axis=1)
    idx = (roll[:, None] + np.arange(3)[None, :]) % 3
    F = np.take_along_axis(F, idx, axis=1)
    n = np.int64(len(V))
    if n ** 3 < 2 ** 62:  # one int64 key per face sorts faster than three
        F = F[np.argsort((F[:, 0] * n + F[:, 1]) * n + F[:, 2], kind="stable")]
    else:
        F = F[np.lexsort((F[:, 2], F[:, 1], F[:, 0]))]
    return V, F.astype(np.int32)


def fuse_cell(cell: Cell, meshes: list[PairMesh], K: np.ndarray, image_size: tuple[int, int],
              cfg: MeshConfig) -> tuple[np.ndarray, np.ndarray]:
    """Fuse one cell over its fuse area and crop it to its core. Pass `meshes` in global pair order."""
    V, F = fuse_meshes(meshes, K, image_size, cfg, cell.fuse_bounds)
    V, F, _ = crop_to_core(V, F, cell)
    logger.debug("%s: %d pairs -> %d vertices, %d triangles", cell.name, len(meshes), len(V), len(F))
    return V, F
