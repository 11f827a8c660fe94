"""A synthetic steep reef scene with a known solid texture, and views of it ray-cast from above and the sides: for
the tests of the steep-cell atlas (tests/meshing/test_steep_texture.py) and benchmarks/bench_meshing.py.

Local NED (z down, m). The scene is a sand floor at 10 m with a mushroom-shaped bommie (a vertical wall 1 m high
under a cap that overhangs it by 0.2 m: a down-facing ceiling) and a helicoid ramp whose top-down projection
covers itself one and a half times (a chart that must be cut). Faces are about `edge_m` across, like the LOD-1 mesh
of a 1 cm TSDF cell.
"""

from __future__ import annotations

import numpy as np


def _grid(u: np.ndarray, v: np.ndarray, fn, wrap_u: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Vertices fn(U, V) -> (..., 3) on a u x v grid and its triangles (u wraps around when wrap_u)."""
    U, W = np.meshgrid(u, v, indexing="ij")
    P = fn(U, W).reshape(-1, 3)
    nu, nv = len(u), len(v)
    idx = np.arange(nu * nv).reshape(nu, nv)
    if wrap_u:
        idx = np.concatenate([idx, idx[:1]])
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return P, np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])])


def _merge(parts):
    V, F, off = [], [], 0
    for P, T in parts:
        V.append(P)
        F.append(T + off)
        off += len(P)
    return np.concatenate(V), np.concatenate(F).astype(np.int64)


def flat_mesh(size_m: float = 3.0, edge_m: float = 0.025, depth_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A gently undulating floor (the flat reference)."""
    s = np.arange(-size_m / 2, size_m / 2 + 1e-9, edge_m)
    return _grid(s, s, lambda n, e: np.stack([n, e, depth_m + 0.05 * np.sin(n * 2.1) * np.cos(e * 1.7)], -1))


def steep_mesh(size_m: float = 3.0, edge_m: float = 0.025, depth_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    parts = [flat_mesh(size_m, edge_m, depth_m)]
    r_wall, r_cap, top = 0.6, 0.8, depth_m - 1.1
    n_th = int(round(2 * np.pi * r_cap / edge_m))
    th = np.linspace(0, 2 * np.pi, n_th, endpoint=False)
    # the bommie's wall (0.6 m radius, from the floor up to the cap's ceiling at 1 m)
    parts.append(_grid(th, np.arange(depth_m - 1.0, depth_m + 1e-9, edge_m),
                       lambda t, z: np.stack([r_wall * np.cos(t), r_wall * np.sin(t), z], -1), wrap_u=True))
    # the cap: ceiling (an annulus facing down), its rim, and its top
    ring = np.arange(r_wall, r_cap + 1e-9, edge_m)
    parts.append(_grid(th, ring, lambda t, r: np.stack([r * np.cos(t), r * np.sin(t), np.full_like(r, depth_m - 1.0)],
                                                       -1), wrap_u=True))
    parts.append(_grid(th, np.linspace(top, depth_m - 1.0, 5),
                       lambda t, z: np.stack([r_cap * np.cos(t), r_cap * np.sin(t), z], -1), wrap_u=True))
    parts.append(_grid(th, np.arange(0.05, r_cap + 1e-9, edge_m),
                       lambda t, r: np.stack([r * np.cos(t), r * np.sin(t), top - 0.1 * (1 - (r / r_cap) ** 2)], -1),
                       wrap_u=True))
    # a helicoid ramp, 1.5 turns, rising 0.05 m a radian, beside the bommie: its top-down chart overlaps itself
    th3 = np.arange(0, 3 * np.pi, edge_m / 0.4)
    parts.append(_grid(th3, np.arange(0.25, 0.55 + 1e-9, edge_m),
                       lambda t, r: np.stack([0.9 + r * np.cos(t), -0.9 + r * np.sin(t), depth_m - 0.3 - 0.05 * t],
                                             -1)))
    return _merge(parts)


def solid_texture(p: np.ndarray) -> np.ndarray:
    """Known RGB (N, 3) in 0-255 at world points: smooth 3D patterns of 8-20 cm, different in each channel, so that
    walls and ceilings have texture too."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r = 128 + 55 * np.sin(2 * np.pi * x / 0.17) * np.cos(2 * np.pi * z / 0.13) + 35 * np.sin(2 * np.pi * y / 0.2)
    g = 128 + 55 * np.sin(2 * np.pi * (y + z) / 0.15) + 30 * np.cos(2 * np.pi * x / 0.11)
    b = 128 + 50 * np.cos(2 * np.pi * (x - y) / 0.19) * np.sin(2 * np.pi * z / 0.09 + 1.0)
    return np.stack([r, g, b], axis=1)


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """world_T_cam (OpenCV axes: z forward, y down in the image) of a camera at centre looking at target."""
    z = target - centre
    z = z / np.linalg.norm(z)
    up_hint = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up_hint, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, centre
    return T


def render_views(V: np.ndarray, F: np.ndarray, size=(480, 360), focal_px: float = 420.0, depth_m: float = 10.0):
    """Views (meshing.texture.View) of the scene: one nadir and eight oblique (35-55 deg off vertical) from all
    sides, each pixel the solid texture at the ray's hit."""
    import open3d as o3d

    from meshing.raycast import make_scene
    from meshing.texture import View

    w, h = size
    K = np.array([[focal_px, 0, (w - 1) / 2], [0, focal_px, (h - 1) / 2], [0, 0, 1.0]])
    scene = make_scene(V, F)
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays_cam = np.stack([(uu - K[0, 2]) / focal_px, (vv - K[1, 2]) / focal_px, np.ones_like(uu)], -1).reshape(-1, 3)
    poses = [look_at(np.array([0.0, 0.0, depth_m - 4.0]), np.array([0.0, 0.0, depth_m]))]
    for k in range(8):
        a = 2 * np.pi * k / 8
        off = 1.8 + 0.6 * (k % 2)
        poses.append(look_at(np.array([off * np.cos(a), off * np.sin(a), depth_m - 3.0]),
                             np.array([0.3 * np.cos(a), 0.3 * np.sin(a), depth_m - 0.5])))
    views = []
    for T in poses:
        d = rays_cam @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d.shape), d], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        hit = np.isfinite(t)
        img = np.zeros((w * h, 3))
        img[hit] = solid_texture(T[:3, 3] + d[hit] * t[hit, None])
        image = np.clip(img, 0, 255).round().astype(np.uint8).reshape(h, w, 3)
        views.append(View(K, np.zeros(5), T, size, image=image))
    return views, scene
