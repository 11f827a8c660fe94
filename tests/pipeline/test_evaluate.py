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


def _cells_of(v, f, colours, out_dir, n=2):
    """The mesh cut into n x n cells by its triangles' centres, each written as a cell's coloured PLY (the vertices
    on a cut are in both cells, as the fused cells' are)."""
    from core.formats.ply import write_ply

    centre = v[f].mean(axis=1)
    edges = [np.quantile(centre[:, a], np.linspace(0, 1, n + 1)[1:-1]) for a in (0, 1)]
    cell = np.searchsorted(edges[0], centre[:, 0]) * n + np.searchsorted(edges[1], centre[:, 1])
    paths = []
    for k in range(n * n):
        fk = f[cell == k]
        used, inv = np.unique(fk, return_inverse=True)
        p = out_dir / f"cell_{k}.colour.ply"
        write_ply(p, v[used], inv.reshape(-1, 3), colours[used])
        paths.append((k, p))
    return paths


def test_the_model_figures_cell_by_cell_are_the_whole_models(truth, tiny_dive, tmp_path):
    """evaluate takes the model's figures in groups of its cells (no process holds a whole dive's model): with every
    vertex sampled they are the whole model's, however the cells are grouped; with a sample, close to them."""
    mesh, scene, imaged, _ = truth
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    rng = np.random.default_rng(3)
    # a model that is the terrain with noise and a hole, moved by a known rigid transform that the alignment undoes
    model = v + rng.normal(0, 0.004, v.shape)
    centre = model[f].mean(axis=1)
    f = f[np.hypot(*(centre[:, :2] - imaged[len(imaged) // 3, :2]).T) > 0.4]
    a = np.deg2rad(2.0)
    est_T_truth = np.eye(4)
    est_T_truth[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    est_T_truth[:3, 3] = [0.05, -0.03, 0.01]
    truth_T_est = np.linalg.inv(est_T_truth)
    placed = model @ est_T_truth[:3, :3].T + est_T_truth[:3, 3]
    colours = rng.integers(1, 255, (len(v), 3)).astype(np.uint8)
    cells = _cells_of(placed, f, colours, tmp_path)
    left_only = imaged[::7] + [0.0, 0.0, 0.0]  # any lattice points: their share is taken the same way
    terrain = tiny_dive / "truth" / "terrain.ply"

    # the whole model, as evaluate took it before: its cells joined (the cut vertices twice)
    from core.formats.ply import read_ply

    parts = [read_ply(p) for _, p in cells]
    V = np.concatenate([p[0] for p in parts])
    F = np.concatenate([p[1] + off for p, off in zip(parts, np.cumsum([0] + [len(p[0]) for p in parts[:-1]]))])
    Va = V @ truth_T_est[:3, :3].T + truth_T_est[:3, 3]
    whole_unaligned = ev.mesh_error(V, scene, imaged, max_vertices=10**9)
    whole = ev.mesh_error(Va, scene, imaged, max_vertices=10**9)
    both = np.concatenate([imaged, left_only])
    z = ev.lattice_depths(Va, F, both[:, 0], both[:, 1], ev.IMAGED_GRID_M)

    for grouping in ([[0, 1, 2, 3]], [[0], [1, 2], [3]]):
        got = ev.model_figures([ev.model_part_figures([cells[k] for k in g], terrain, imaged, left_only,
                                                      truth_T_est, None, None, 1.0) for g in grouping],
                               )
        assert got["mesh_vertices_compared"] == whole["mesh_vertices_compared"]
        for k in ("mesh_error_median_m", "mesh_error_p95_m"):
            assert got[k] == pytest.approx(whole[k], abs=1e-6)
        assert got["mesh_error_unaligned_median_m"] == pytest.approx(whole_unaligned["mesh_error_median_m"],
                                                                     abs=1e-6)
        assert got["coverage_share"] == ev.covered_share(z[:len(imaged)], imaged)
        assert got["coverage_share_of_left_image_area"] == ev.covered_share(z[len(imaged):], left_only)
    # the figures measure the model: the noise's median distance, the hole out of the coverage, the placement off
    assert 0.001 < got["mesh_error_median_m"] < 0.006 < got["mesh_error_unaligned_median_m"]
    assert 0.8 < got["coverage_share"] < 0.99
    sampled = ev.model_figures([ev.model_part_figures(cells, terrain, imaged, left_only, truth_T_est, None, None,
                                                      0.2)])
    assert 0.15 < sampled["mesh_vertices_compared"] / whole["mesh_vertices_compared"] < 0.25
    assert sampled["mesh_error_median_m"] == pytest.approx(whole["mesh_error_median_m"], rel=0.05)
