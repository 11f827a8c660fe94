"""The truth evaluation measures what it claims: zero for the truth itself, the offset for a shifted copy."""

import numpy as np
import pytest

from pipeline import evaluate as ev


@pytest.fixture(scope="module")
def truth(tiny_dive):
    import trimesh

    from core.trajectory import read_tum
    from core.formats.load import load_calibration
    from core.dive_spec import load_dive_spec

    mesh = trimesh.load(tiny_dive / "truth" / "terrain.ply", process=False)
    scene = ev.terrain_scene(mesh)
    cams = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    calib = load_calibration(tiny_dive, load_dive_spec(tiny_dive / "dive.yaml"))
    lo, hi = mesh.bounds
    imaged = ev.imaged_grid(cams, calib, scene, (lo[0], hi[0], lo[1], hi[1]))
    return mesh, scene, imaged, cams


def test_imaged_area_is_about_the_footprints(truth):
    mesh, scene, imaged, cams = truth
    area = len(imaged) * 0.05**2
    # 42 footprints of ~1.6 x 1.2 m along a 2.4 m square loop: much less than their sum, more than one footprint.
    assert 6 < area < 42 * 1.6 * 1.2 * 0.5


def test_mesh_accuracy_of_the_truth_and_a_shifted_truth(truth):
    mesh, scene, imaged, _ = truth
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    exact = ev.mesh_accuracy(v, f, scene, imaged)
    assert exact["mesh_error_median_m"] < 1e-4 and exact["coverage_share"] > 0.99
    shifted = ev.mesh_accuracy(v + [0, 0, 0.02], f, scene, imaged)
    # Over gentle relief the closest-point distance of a 2 cm vertical shift is a little under 2 cm.
    assert 0.015 < shifted["mesh_error_median_m"] <= 0.0201
    assert shifted["coverage_share"] > 0.99  # within the 10 cm coverage tolerance
    far = ev.mesh_accuracy(v + [0, 0, 0.3], f, scene, imaged)
    assert far["coverage_share"] < 0.01


def test_lattice_depths_agree_with_vertical_rays_and_see_holes(truth):
    mesh, _, imaged, _ = truth
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    # turned and shifted off the terrain's own grid, so that lattice nodes fall inside triangles, and with a hole
    a = np.deg2rad(17.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    v = (v - v.mean(0)) @ R.T + v.mean(0) + [0.013, -0.007, 0.0]
    centre = v[f].mean(axis=1)
    hole_ne = imaged[len(imaged) // 2, :2]
    f = f[np.hypot(*(centre[:, :2] - hole_ne).T) > 0.3]
    z_rays = ev.vertical_hits(ev.terrain_scene(ev.Mesh(v, f)), imaged[:, 0], imaged[:, 1])
    z_lattice = ev.lattice_depths(v, f, imaged[:, 0], imaged[:, 1], ev.IMAGED_GRID_M)
    hit_r, hit_l = np.isfinite(z_rays), np.isfinite(z_lattice)
    assert (hit_r == hit_l).mean() > 0.999
    # the rays start 1000 m up and hit in float32 (a unit in the last place of t is 6e-5 m there)
    assert np.abs(z_rays - z_lattice)[hit_r & hit_l].max() < 5e-4
    in_hole = np.hypot(*(imaged[:, :2] - hole_ne).T) < 0.25
    assert in_hole.sum() > 20 and not hit_l[in_hole].any()
    with pytest.raises(ValueError, match="lattice"):
        ev.lattice_depths(v, f, imaged[:, 0] + 0.01 * np.arange(len(imaged)) % 0.03, imaged[:, 1], 0.05)


def test_the_terrain_is_read_by_our_own_reader_as_trimesh_reads_it(tiny_dive):
    import trimesh

    from core.formats.ply import _read_own_ply

    path = tiny_dive / "truth" / "terrain.ply"
    own = _read_own_ply(path)  # float32 coordinates and a comment line: still our layout
    assert own is not None
    mesh = trimesh.load(path, process=False)
    assert np.array_equal(own[0], np.asarray(mesh.vertices, float)) and np.array_equal(own[1], mesh.faces)
    assert np.array_equal(own[2], np.asarray(mesh.visual.vertex_colors)[:, :3])
