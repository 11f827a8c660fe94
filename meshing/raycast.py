"""Ray casting helpers over Open3D's RaycastingScene (depth rendering, visibility, surface height)."""

from __future__ import annotations

import numpy as np


def make_scene(vertices: np.ndarray, triangles: np.ndarray):
    """A RaycastingScene of one triangle mesh (float32 vertices, uint32 triangles)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    if len(triangles):
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
    return scene


def raycast_pixels(scene, world_T_cam: np.ndarray, K: np.ndarray, w: int, h: int,
                   uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cast the rays of pixels (all of them, or `uv` (N,2)) of an undistorted pinhole camera.

    Returns t_hit (rays have unit z in the camera, so this is the depth in m; inf for misses) and world hit points
    (..., 3; NaN for misses).
    """
    import open3d as o3d

    if uv is None:
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    else:
        u, v = uv[:, 0], uv[:, 1]
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    d_world = d_cam @ world_T_cam[:3, :3].T
    o_world = np.broadcast_to(world_T_cam[:3, 3], d_world.shape)
    rays = np.concatenate([o_world, d_world], axis=-1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))
    t_hit = ans["t_hit"].numpy().reshape(u.shape).astype(float)
    hit = o_world + d_world * np.where(np.isfinite(t_hit), t_hit, np.nan)[..., None]
    return t_hit, hit


def cast_down(scene, north_m: np.ndarray, east_m: np.ndarray, z_top_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertical rays (NED +z) from z_top_m at the given north/east: surface z (NaN where missed) and hit normals."""
    import open3d as o3d

    n = np.asarray(north_m, dtype=float)
    e = np.asarray(east_m, dtype=float)
    rays = np.zeros(n.shape + (6,), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = n, e, z_top_m, 1.0
    ans = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))
    t = ans["t_hit"].numpy().reshape(n.shape).astype(float)
    normals = ans["primitive_normals"].numpy().reshape(n.shape + (3,)).astype(float)
    z = np.where(np.isfinite(t), z_top_m + t, np.nan)
    return z, normals
