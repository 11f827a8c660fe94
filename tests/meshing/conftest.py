"""Meshing fixtures: the in-memory synthetic survey (meshing.synthetic) and stand-ins for the stereo products of the
simulator's tiny dive (per-pair points ray-cast from the true terrain, as the stereo stage would triangulate them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshing.config import MeshConfig
from meshing.synthetic import SyntheticSpec, make_synthetic_dive

SMALL = SyntheticSpec(north_m=3.2, east_m=2.4, image_size=(680, 512), focal_px=885.0, points_per_pair=2500,
                      line_spacing_m=0.8, along_spacing_m=0.4, seed=2)
CFG = MeshConfig(cell_size_m=1.5, cell_margin_m=0.4)


@pytest.fixture(scope="session")
def syn():
    return make_synthetic_dive(SMALL)


@pytest.fixture(scope="session")
def truth_scene(syn):
    from meshing.raycast import make_scene

    return make_scene(syn.terrain_vertices, syn.terrain_triangles)


@pytest.fixture(scope="session")
def pair_meshes(syn):
    from meshing.pair_mesh import build_pair_mesh

    return [build_pair_mesh(p["points_cam_m"], p["uv_left_px"], syn.world_T_cam[i], CFG, p["stamp_s"])
            for i, p in enumerate(syn.pairs)]


@pytest.fixture(scope="session")
def fused(syn, pair_meshes):
    """Cells, per-cell meshes and the stitched model of the synthetic survey."""
    from meshing.cells import occupied_cells, plan_cells, stitch
    from meshing.tsdf import fuse_cell, fusion_camera

    K, size = fusion_camera(syn.calib, CFG.fuse_image_scale)
    plan = plan_cells([m.bounds_xy for m in pair_meshes], CFG,
                      [occupied_cells(m.vertices_world, CFG.cell_size_m) for m in pair_meshes])
    parts = [fuse_cell(c, [pair_meshes[k] for k in mem], K, size, CFG) for c, mem in plan]
    V, F, _ = stitch(parts)
    return {"plan": plan, "parts": parts, "vertices": V, "triangles": F}


@pytest.fixture(scope="session")
def views(syn):
    from meshing.texture import View, image_sharpness, normalise_sharpness

    s = 0.5
    cal = syn.calib.scaled(s)
    out = [View(cal.K_left, cal.dist_left, syn.world_T_cam[i], cal.image_size, image=syn.render_left(i, s))
           for i in range(len(syn.world_T_cam))]
    for v in out:
        v.sharpness = image_sharpness(v.image)
    normalise_sharpness(out)
    return out


def imaged_points(points_world: np.ndarray, poses: np.ndarray, K: np.ndarray, dist: np.ndarray,
                  image_size: tuple[int, int], inset: float = 0.05) -> np.ndarray:
    """Which world points are seen by at least one camera, inside its image shrunk by `inset` on each side."""
    from meshing.texture import View, project

    w, h = image_size
    seen = np.zeros(len(points_world), bool)
    for T in poses:
        uv, z = project(points_world, View(K, dist, T, image_size))
        seen |= (z > 0) & (uv[:, 0] > inset * w) & (uv[:, 0] < (1 - inset) * w) & (uv[:, 1] > inset * h) \
            & (uv[:, 1] < (1 - inset) * h)
    return seen


def write_stereo_stand_in(dive_root: Path, products: Path, n_points: int = 1500, disparity_noise_px: float = 0.1,
                          seed: int = 0, colour_model: bool = True) -> None:
    """products/stereo/pairs/<stem>.npz, products/nav/slam.tum and products/stereo/colour_model.npz for a simulated
    dive, from its truth (stand-ins for the stereo and SLAM stages).

    Points sit at random pixels of the (distorted) left image, on the true terrain seen from the true camera pose,
    with the depth noise of a stereo pair (sigma_z = z^2 sigma_d / (f b)); the trajectory is the true one.
    """
    import cv2

    from core.formats.ply import read_ply
    from meshing.raycast import make_scene
    from core.trajectory import read_tum, write_tum
    from pipeline.dive import Dive
    from core.formats.acfr_images import parse_acfr_image_name

    dive = Dive(dive_root, products)
    calib = dive.calibration
    traj = read_tum(dive_root / "truth" / "camera_poses.tum")
    V, F, _ = read_ply(dive_root / "truth" / "terrain.ply")
    scene = make_scene(V, F)
    rng = np.random.default_rng(seed)
    w, h = calib.image_size
    out = products / "stereo" / "pairs"
    out.mkdir(parents=True, exist_ok=True)
    (products / "nav").mkdir(parents=True, exist_ok=True)
    write_tum(products / "nav" / "slam.tum", traj)
    import open3d as o3d

    for p in sorted(dive.image_dir.glob("*_LC16.tif")):
        stamp, _ = parse_acfr_image_name(p.name)
        k = int(np.argmin(np.abs(traj.stamp_s - stamp)))
        if abs(traj.stamp_s[k] - stamp) > 0.01:
            continue
        T = traj.world_T_x[k]
        uv = np.stack([rng.uniform(4, w - 5, n_points), rng.uniform(4, h - 5, n_points)], axis=1)
        norm = cv2.undistortPoints(uv.reshape(-1, 1, 2), calib.K_left, calib.dist_left).reshape(-1, 2)
        d_cam = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
        d_world = d_cam @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d_world.shape), d_world], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
        ok = np.isfinite(t)
        z = t[ok]
        f = calib.K_left[0, 0]
        sigma = z * z * disparity_noise_px / (f * calib.baseline_m)
        zn = z + rng.normal(0, 1, len(z)) * sigma
        pts = d_cam[ok] * zn[:, None]
        cov = np.zeros((len(z), 3, 3))
        cov[:, 2, 2] = sigma**2
        np.savez(out / f"{p.stem}.npz", points_cam_m=pts, points_cov_m2=cov, uv_left_px=uv[ok],
                 descriptors=np.zeros((len(z), 0), np.float32), stamp_s=float(stamp), feature_scale=1.0)
    if colour_model:
        from stereo.preprocess import ColourModel, load_raw_image

        lefts = sorted(dive.image_dir.glob("*_LC16.tif"))
        bayer = dive.spec.images.bayer.lower()
        model = ColourModel.fit(load_raw_image(p, bayer) for p in lefts)
        model.save(products / "stereo" / "colour_model.npz")


@pytest.fixture(scope="session")
def helpers():
    """The module's helper functions and the small config, for tests (conftest is not importable by name)."""
    from types import SimpleNamespace

    return SimpleNamespace(imaged_points=imaged_points, write_stereo_stand_in=write_stereo_stand_in, cfg=CFG)
