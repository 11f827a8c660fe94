"""TSDF fusion in cells against the true terrain; seamless stitching; every cell non-empty."""

import numpy as np

from meshing.cells import Cell, boundary_edges, crop_to_core, plan_cells, stitch
from meshing.config import MeshConfig


def test_every_fused_cell_is_non_empty(fused):
    # open3d 0.20.0's legacy ScalableTSDFVolume returns empty meshes; the tensor VoxelBlockGrid must not
    assert len(fused["plan"]) >= 4
    counts = [len(F) for _, F in fused["parts"]]
    assert min(counts) > 0, f"empty cells: {[c.name for (c, _), n in zip(fused['plan'], counts) if n == 0]}"


def test_fused_model_matches_truth_inside_the_imaged_area(syn, fused, truth_scene, helpers):
    import open3d as o3d

    from meshing.raycast import make_scene

    imaged_points = helpers.imaged_points
    V, F = fused["vertices"], fused["triangles"]
    seen = imaged_points(syn.terrain_vertices, syn.world_T_cam, syn.calib.K_left, syn.calib.dist_left,
                         syn.calib.image_size)
    d = truth_scene.compute_distance(o3d.core.Tensor(V.astype(np.float32))).numpy()
    median, p95 = np.median(d), np.percentile(d, 95)
    assert 0 < median < 0.01 and p95 < 0.03, f"median {median:.4f} m, p95 {p95:.4f} m"
    # Coverage: the true surface seen by a camera has fused surface within 2 cm
    dist_to_model = make_scene(V, F).compute_distance(
        o3d.core.Tensor(syn.terrain_vertices[seen].astype(np.float32))).numpy()
    coverage = float(np.mean(dist_to_model < 0.02))
    assert coverage >= 0.95, f"coverage {coverage:.3f}"


def test_cells_stitch_without_seams(fused):
    V, F = fused["vertices"], fused["triangles"]
    s = fused["plan"][0][0].size_m
    edges = boundary_edges(F)
    mid = V[edges].mean(axis=1)
    lo, hi = V[:, :2].min(0), V[:, :2].max(0)
    interior = np.all((mid[:, :2] > lo + 0.3) & (mid[:, :2] < hi - 0.3), axis=1)
    on_line = np.min(np.abs(mid[:, :2] / s - np.round(mid[:, :2] / s)) * s, axis=1) < 0.015
    # Open edges on internal cell borders would be cracks between cells
    assert np.sum(interior & on_line) == 0, mid[interior & on_line][:5]
    # and welding actually joined the cells: fewer vertices than the parts had
    assert len(V) < sum(len(v) for v, _ in fused["parts"])


def test_cell_fusion_equals_one_volume_near_cell_borders(syn, pair_meshes, fused, helpers):
    import open3d as o3d

    from meshing.raycast import make_scene
    from meshing.tsdf import fuse_meshes, fusion_camera

    # One volume over a 1.2 x 1.2 m window centred on a cell corner, fused from all the pairs that see it
    V, F = fused["vertices"], fused["triangles"]
    s = fused["plan"][0][0].size_m
    x, y = np.round(V[:, :2].mean(0) / s) * s  # the cell corner nearest the middle of the survey
    win = (x - 0.6, y - 0.6, x + 0.6, y + 0.6)
    CFG = helpers.cfg
    K, size = fusion_camera(syn.calib, CFG.fuse_image_scale)
    Vw, Fw = fuse_meshes(pair_meshes, K, size, CFG, bounds_xy=(win[0] - 0.4, win[1] - 0.4, win[2] + 0.4, win[3] + 0.4))
    cw = Vw[Fw].mean(1)
    inside = np.all((cw[:, :2] > win[:2]) & (cw[:, :2] < win[2:]), axis=1)
    vin = np.all((V[:, :2] > np.array(win[:2]) + 0.05) & (V[:, :2] < np.array(win[2:]) - 0.05), axis=1)
    d = make_scene(Vw, Fw[inside]).compute_distance(o3d.core.Tensor(V[vin].astype(np.float32))).numpy()
    assert vin.sum() > 1000
    assert np.max(d) < 1e-4, f"cells differ from one volume by up to {np.max(d):.5f} m"


def test_plan_cells_and_crop():
    cfg = MeshConfig(cell_size_m=2.0, cell_margin_m=0.5)
    plan = plan_cells([(0.1, 0.1, 1.9, 1.9), (1.5, 0.2, 3.9, 1.0), (np.inf, np.inf, -np.inf, -np.inf)], cfg)
    names = [c.name for c, _ in plan]
    assert names == ["cell_+000_+000", "cell_+001_+000"]
    assert plan[0][1] == [0, 1] and plan[1][1] == [0, 1]  # pair 0 reaches cell 1's margin (1.9 > 2 - 0.5)
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [3, 1, 0]], float)
    F = np.array([[0, 1, 2], [1, 3, 4]])
    v, f, used = crop_to_core(V, F, Cell(0, 0, 2.0, 0.5))
    assert len(f) == 1 and len(v) == 3 and list(used) == [0, 1, 2]
    v2, f2, _ = stitch([(V[:3], F[:1]), (V[[1, 3, 4]], np.array([[0, 1, 2]]))])
    assert len(v2) == 5 and len(f2) == 2  # the shared vertex (1, 0, 0) is welded


def test_canonical_order_does_not_depend_on_vertex_order_even_with_coincident_vertices():
    """Open3D's marching cubes emits a few vertices twice at one position, in an order that depends on its parallel
    hash map; the fused cell must still be the same bytes (distributed and resumed runs compare equal)."""
    from meshing.tsdf import canonical_order

    rng = np.random.default_rng(2)
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0), indexing="ij"), -1).reshape(-1, 2)
    V = np.column_stack([grid, rng.normal(0, 0.01, len(grid))])
    F = np.array([[a, a + 5, a + 1] for a in range(len(grid) - 6) if (a + 1) % 5], np.int64)
    # Duplicate three vertices and let some faces use the copies
    dup = np.array([7, 12, 13])
    V2 = np.concatenate([V, V[dup]])
    F2 = F.copy()
    for k, d in enumerate(dup):
        rows = np.flatnonzero((F2 == d).any(axis=1))[::2]  # every second face around d uses the copy
        F2[rows] = np.where(F2[rows] == d, len(V) + k, F2[rows])
    ref = canonical_order(V, F)
    for seed in range(3):
        p = np.random.default_rng(seed).permutation(len(V2))
        inv = np.argsort(p)
        Vp, Fp = canonical_order(V2[p], inv[F2])
        assert np.array_equal(Vp, ref[0]) and np.array_equal(Fp, ref[1])


def test_overlapping_is_overlaps_on_every_finite_box():
    from meshing.cells import overlapping, overlaps

    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 10, (500, 2))
    boxes = np.column_stack([lo, lo + rng.uniform(0, 3, (500, 2))])
    boxes[::50] = (np.inf, np.inf, -np.inf, -np.inf)  # a pair without geometry
    boxes[7] = (np.nan, 0, 1, 1)
    boxes[8] = (2.0, 2.0, 4.0, 4.0)  # touches the query box's corner
    for box in [(4.0, 4.0, 6.0, 5.0), (-1.0, -1.0, 0.0, 0.0), (0.0, 0.0, 20.0, 20.0)]:
        want = [k for k, b in enumerate(boxes) if np.all(np.isfinite(b)) and overlaps(tuple(b), box)]
        assert overlapping(boxes, box) == want
    assert 8 in overlapping(boxes, (4.0, 4.0, 6.0, 5.0))
