"""Per-pair meshes: image-space Delaunay, long/steep triangle removal, placement, dense SGBM points."""

import numpy as np
import pytest

from meshing.config import MeshConfig
from meshing.pair_mesh import build_pair_mesh, dense_points_sgbm, triangulate_pair

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _grid_points(depth_fn, step=20):
    u, v = np.meshgrid(np.arange(10, 630, step, dtype=float), np.arange(10, 470, step, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    ray = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], 1)
    return ray * depth_fn(uv)[:, None], uv


def test_triangulate_drops_triangles_across_a_depth_step():
    # Left half at 2 m, right half at 3 m: triangles bridging the step have edges > 0.25 m
    pts, uv = _grid_points(lambda uv: np.where(uv[:, 0] < 320, 2.0, 3.0))
    tris = triangulate_pair(pts, uv, MeshConfig(pair_max_edge_m=0.25))
    assert len(tris) > 0.9 * 2 * (31 - 1) * (23 - 1) - 2 * 22 * 3  # almost all grid triangles survive
    z = pts[tris][:, :, 2]
    assert np.all(np.ptp(z, axis=1) < 0.5), "a triangle spans the 1 m step"
    kept_all = triangulate_pair(pts, uv, MeshConfig(pair_max_edge_m=10.0, pair_max_view_angle_deg=90.0))
    assert np.any(np.ptp(pts[kept_all][:, :, 2], axis=1) > 0.5)  # without the limit the bridges are there


def test_triangulate_drops_steep_triangles():
    # A plane seen at 85 deg from its normal is rejected by an 80 deg limit and kept by an 88 deg one
    n = np.array([np.sin(np.deg2rad(85)), 0.0, -np.cos(np.deg2rad(85))])
    # Plane through (0, 0, 2) with normal n; depth along each ray: n . (t r) = n . p0
    def depth(uv):
        r = np.stack([(uv[:, 0] - 320) / 500, (uv[:, 1] - 240) / 500, np.ones(len(uv))], 1)
        return (n @ np.array([0, 0, 2.0])) / (r @ n)
    pts, uv = _grid_points(depth, step=4)
    near = np.abs(uv[:, 0] - 320) < 12  # near the optical axis the view angle is ~85 deg
    pts, uv = pts[near], uv[near]
    assert len(triangulate_pair(pts, uv, MeshConfig(pair_max_view_angle_deg=80, pair_max_edge_m=5))) == 0
    assert len(triangulate_pair(pts, uv, MeshConfig(pair_max_view_angle_deg=88, pair_max_edge_m=5))) > 10


def test_triangulate_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        triangulate_pair(np.zeros((10, 2)), np.zeros((10, 2)), MeshConfig())
    with pytest.raises(ValueError, match="uv_px"):
        triangulate_pair(np.zeros((10, 3)), np.zeros((9, 2)), MeshConfig())
    assert triangulate_pair(np.ones((2, 3)), np.ones((2, 2)), MeshConfig()).shape == (0, 3)


def test_pair_mesh_is_placed_by_the_pose():
    pts, uv = _grid_points(lambda uv: np.full(len(uv), 2.0))
    T = np.eye(4)
    T[:3, 3] = [10.0, -5.0, 18.0]
    m = build_pair_mesh(pts, uv, T, MeshConfig())
    assert np.allclose(m.vertices_world[:, 2], 20.0)
    assert np.allclose(m.vertices_world[:, :2].mean(0), [10.0, -5.0], atol=0.05)
    assert m.triangles.max() < len(m.vertices_world)


def test_pair_meshes_match_the_true_terrain(syn, pair_meshes, truth_scene):
    import open3d as o3d

    v = np.concatenate([m.vertices_world for m in pair_meshes])
    c = np.concatenate([m.vertices_world[m.triangles].mean(1) for m in pair_meshes])
    d_v = truth_scene.compute_distance(o3d.core.Tensor(v.astype(np.float32))).numpy()
    d_c = truth_scene.compute_distance(o3d.core.Tensor(c.astype(np.float32))).numpy()
    # Vertices carry the stereo depth noise (~1.5 mm at 2 m); face centres add interpolation over ~3 cm edges
    assert 0 < np.median(d_v) < 0.003
    assert np.percentile(d_c, 95) < 0.01


def test_dense_sgbm_points_lie_on_the_terrain(syn, truth_scene):
    import open3d as o3d

    cfg = MeshConfig(dense_image_scale=1.0, dense_num_disparities=64, dense_step_px=4)
    left, right = syn.render_left(7), syn.render_right(7)
    pts, uv = dense_points_sgbm(left, right, syn.calib, cfg)
    assert len(pts) > 5000
    T = syn.world_T_cam[7]
    world = pts @ T[:3, :3].T + T[:3, 3]
    d = truth_scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
    # 680 px, f = 885 px, b = 0.12 m, z = 2 m: 0.25 px of disparity is 9 mm of depth
    assert np.median(d) < 0.01, f"median {np.median(d):.4f} m"
    # uv are pixels of the original left image: re-projection lands where the points are
    K = syn.calib.K_left
    p = pts[:200]
    assert np.allclose(p[:, 0] / p[:, 2] * K[0, 0] + K[0, 2], uv[:200, 0], atol=0.01)


def test_clean_pair_points_drops_spikes_and_smooths_noise():
    from meshing.pair_mesh import clean_pair_points

    rng = np.random.default_rng(4)
    pts, uv = _grid_points(lambda uv: np.full(len(uv), 2.0), step=10)
    noisy = pts * (1 + rng.normal(0, 0.004, len(pts)))[:, None]  # 8 mm depth noise
    spikes = rng.choice(len(pts), 20, replace=False)
    noisy[spikes] *= 1.1  # 20 cm mismatches
    kept, kuv = clean_pair_points(noisy, uv, MeshConfig(pair_smooth_iterations=0))
    assert len(kept) >= len(pts) - 40
    assert np.abs(kept[:, 2] - 2.0).max() < 0.05, "a spike survived"
    smooth, _ = clean_pair_points(noisy, uv, MeshConfig(pair_smooth_iterations=1))
    assert np.std(smooth[:, 2] - 2.0) < 0.6 * np.std(kept[:, 2] - 2.0)
    # Points move along their own rays only: the pixel direction is unchanged
    same = np.isin(kuv[:, 0] * 1000 + kuv[:, 1], uv[:, 0] * 1000 + uv[:, 1])
    assert same.all()
    off, _ = clean_pair_points(noisy, uv, MeshConfig(pair_outlier_sigma=0, pair_smooth_iterations=0))
    assert len(off) == len(pts)
