"""Multi-band blending, view selection, texture atlas, vertex colours, orthomosaic and bathymetry against truth."""

import numpy as np
import pytest

from meshing.blend import MultibandBlender
from meshing.config import MeshConfig
from core.geo import LocalFrame

FRAME = LocalFrame(-33.84, 151.26)


def _noise(h, w, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 1.5)
    return 60 + (img - img.mean()) * 3 + 60


def _blend_halves(levels):
    T = _noise(128, 160)
    b = MultibandBlender((128, 160), 3, levels)
    left = np.zeros((128, 160), np.float32)
    left[:, :80] = 1
    b.add(T * 0.8, left)
    b.add(T * 1.2, 1 - left)
    out, valid = b.result()
    return T, out, valid


def test_multiband_blending_hides_a_gain_seam_and_keeps_detail():
    T, hard, _ = _blend_halves(1)
    _, soft, valid = _blend_halves(5)
    assert valid.all()

    def jump(img):
        ratio = img.mean(axis=2) / T.mean(axis=2)
        return abs(np.median(ratio[:, 79]) - np.median(ratio[:, 80]))

    assert jump(hard) == pytest.approx(0.4, abs=0.02)
    assert jump(soft) < 0.05, f"seam jump {jump(soft):.3f} after blending"
    # Away from the seam each side keeps its own view (detail and gain) to within 3 %
    assert np.allclose(soft[:, :20], T[:, :20] * 0.8, rtol=0.03, atol=2)
    assert np.allclose(soft[:, -20:], T[:, -20:] * 1.2, rtol=0.03, atol=2)


def test_blender_crops_match_full_canvas_adds():
    T = _noise(100, 120, seed=3)
    m = np.zeros((100, 120), np.float32)
    m[20:60, 30:90] = 1
    full = MultibandBlender((100, 120), 3, 4)
    full.add(T, m)
    full.add(T * 0.5, 1 - m)
    crop = MultibandBlender((100, 120), 3, 4)
    crop.add(T[5:80, 10:110], m[5:80, 10:110], offset=(5, 10))
    crop.add(T * 0.5, 1 - m)
    a, _ = full.result()
    b, _ = crop.result()
    assert np.abs(a - b)[30:50, 40:80].max() < 3.0


@pytest.fixture(scope="module")
def scene_fused(fused):
    from meshing.raycast import make_scene

    return make_scene(fused["vertices"], fused["triangles"])


@pytest.fixture(scope="module")
def orthos(syn, fused, scene_fused, views):
    from meshing.ortho import make_grid, ortho_tile

    cfg = MeshConfig()
    grid = make_grid((0.1, 0.1, 3.1, 2.3), 0.01, FRAME)
    z_top = float(fused["vertices"][:, 2].min() - 1)
    out = {}
    for levels in (1, 5):
        rgb, valid = ortho_tile(grid, FRAME, slice(0, grid.height), slice(0, grid.width), scene_fused, z_top, views,
                                cfg, blend_levels=levels)
        out[levels] = (rgb, valid)
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    n, e = grid.local_ne(FRAME, rr, cc)
    return grid, out, syn.texture_at(n, e)


def _match_error_px(a, b):
    import cv2

    g1 = cv2.cvtColor(np.clip(a, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(np.clip(b, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.7 * n.distance]
    p1 = np.array([k1[m.queryIdx].pt for m in good])
    p2 = np.array([k2[m.trainIdx].pt for m in good])
    return np.linalg.norm(p1 - p2, axis=1)


def test_orthomosaic_geometric_error_against_the_true_texture(orthos):
    _, out, truth = orthos
    rgb, valid = out[5]
    assert valid.mean() > 0.95
    err = _match_error_px(rgb, truth)
    assert len(err) > 200
    assert np.median(err) < 2.0 and np.mean(err < 2.0) > 0.9, f"median {np.median(err):.2f} px"


def test_blending_removes_the_seams_between_views(orthos, syn, fused, scene_fused, views):
    # Views differ by up to +-20 % gain and vignetting: the ratio to the true texture jumps across label borders
    # with hard seams, and not after multi-band blending
    from meshing.ortho import surface_points
    from meshing.texture import colour_surface

    grid, out, truth = orthos
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    n, e = grid.local_ne(FRAME, rr, cc)
    pts, normals = surface_points(scene_fused, n, e, float(fused["vertices"][:, 2].min() - 1))
    _, _, labels = colour_surface(pts, normals, views, MeshConfig(), scene_fused, blend_levels=1)

    def seam_jump(rgb):
        import cv2

        r = cv2.GaussianBlur(np.log(np.maximum(rgb.mean(2), 1) / np.maximum(truth.mean(2), 1)), (0, 0), 2)
        border = (labels[:, 1:] != labels[:, :-1]) & (labels[:, 1:] >= 0) & (labels[:, :-1] >= 0)
        d = np.abs(r[:, 5:] - r[:, :-5])[:, 2:]  # a 5 px step across the border
        b = border[:, 2:-2][:, : d.shape[1]]
        return float(np.mean(d[b]))

    hard, soft = seam_jump(out[1][0]), seam_jump(out[5][0])
    assert soft < 0.6 * hard, f"seam step {hard:.4f} hard vs {soft:.4f} blended"


def test_bathymetry_against_the_true_terrain(syn, fused, scene_fused, pair_meshes):
    from meshing.ortho import bathymetry_tile, make_grid
    from meshing.raycast import make_scene

    grid = make_grid((0.2, 0.2, 3.0, 2.2), 0.05, FRAME)
    scenes = [make_scene(m.vertices_world, m.triangles) for m in pair_meshes]
    depth, unc, count = bathymetry_tile(grid, FRAME, slice(0, grid.height), slice(0, grid.width), scene_fused,
                                        float(fused["vertices"][:, 2].min() - 1), scenes)
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    n, e = grid.local_ne(FRAME, rr, cc)
    ok = np.isfinite(depth)
    assert ok.mean() > 0.98
    rmse = float(np.sqrt(np.mean((depth[ok] - syn.height(n, e)[ok]) ** 2)))
    assert rmse < 0.02, f"bathymetry RMSE {rmse:.4f} m"
    assert np.all(count[ok] >= 1) and np.median(count[ok]) >= 3
    assert 0 < np.nanmedian(unc) < 0.01  # per-pair surfaces scatter by millimetres about the fused one


def test_vertex_colours_and_atlas_follow_the_true_texture(syn, fused, scene_fused, views):
    from meshing.cells import crop_to_core
    from meshing.texture import rasterize_atlas, parametrize, texture_mesh, vertex_colours, vertex_normals

    cell = fused["plan"][len(fused["plan"]) // 2][0]
    V, F, _ = crop_to_core(fused["vertices"], fused["triangles"], cell)
    cfg = MeshConfig(texture_texel_m=0.006)
    col = vertex_colours(V, vertex_normals(V, F), views, cfg, scene_fused)
    truth = syn.texture_at(V[:, 0], V[:, 1])
    r = np.corrcoef(col.mean(1), truth.mean(1))[0, 1]
    assert r > 0.8, f"vertex colour correlation {r:.3f}"
    tm = texture_mesh(V, F, views, cfg, scene_fused)
    assert tm.atlas.shape[0] == tm.atlas.shape[1] and tm.atlas.dtype == np.uint8
    assert tm.uv.min() >= 0 and tm.uv.max() <= 1
    # Texel colours against the truth at the texels' surface points
    _, tris, uv_px, size = parametrize(tm.vertices, tm.triangles, cfg)
    pts, _ = rasterize_atlas(tm.vertices, tris, uv_px, size)
    ok = np.all(np.isfinite(pts), axis=2)
    t = syn.texture_at(pts[ok][:, 0], pts[ok][:, 1]).mean(1)
    r2 = np.corrcoef(tm.atlas[ok].mean(1), t)[0, 1]
    assert r2 > 0.8, f"atlas correlation {r2:.3f}"


def test_blending_on_real_seafloor_frames(shared_data):
    """Real imagery (Sparus II clip): frames 0 and 10 registered by a SIFT homography, split half-and-half; the
    step across the split does not grow with multi-band blending and nothing rings (the blend stays within the
    sources' range away from the split)."""
    import cv2

    folder = shared_data / "sparus_seafloor_clip" / "frames_sparus"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    frames = [cv2.imread(str(folder / f"frame_{k:03d}.png"))[..., ::-1].astype(np.float32) for k in (0, 10)]
    sift = cv2.SIFT_create(contrastThreshold=0.005)  # the clip is low-contrast
    g = [cv2.cvtColor(f.astype(np.uint8), cv2.COLOR_RGB2GRAY) for f in frames]
    (k0, d0), (k1, d1) = sift.detectAndCompute(g[0], None), sift.detectAndCompute(g[1], None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d0, k=2) if m.distance < 0.7 * n.distance]
    assert len(good) > 30, f"only {len(good)} SIFT matches between frames 0 and 10"
    H, inl = cv2.findHomography(np.float32([k1[m.queryIdx].pt for m in good]).reshape(-1, 1, 2),
                                np.float32([k0[m.trainIdx].pt for m in good]).reshape(-1, 1, 2), cv2.RANSAC, 3.0)
    assert H is not None and inl.sum() > 30
    h, w = g[0].shape
    warped = cv2.warpPerspective(frames[1], H, (w, h))
    valid1 = cv2.warpPerspective(np.ones((h, w), np.float32), H, (w, h)) > 0.99
    both = valid1  # frame 0 covers the whole canvas
    split = int(np.median(np.nonzero(both)[1]))
    m1 = np.zeros((h, w), np.float32)
    m1[:, split:] = 1
    m1 *= both

    def blend(levels):
        b = MultibandBlender((h, w), 3, levels)
        b.add(frames[0], 1 - m1)
        b.add(warped, m1, valid=valid1)
        return b.result()[0]

    def step(img):
        grey = cv2.GaussianBlur(img.mean(2), (0, 0), 3)
        rows = both[:, split - 6] & both[:, split + 6]
        return float(np.mean(np.abs(grey[rows, split + 5] - grey[rows, split - 6])))

    hard_img, soft_img = blend(1), blend(5)
    hard, soft = step(hard_img), step(soft_img)
    print(f"real frames: seam step {hard:.2f} hard, {soft:.2f} blended (grey levels)")
    assert soft <= hard + 0.5, (hard, soft)
    rows = both[:, split - 120:split + 120].all(axis=1)
    assert rows.sum() > 100
    far_left = (slice(None), slice(max(0, split - 120), split - 60))
    far_right = (slice(None), slice(split + 60, min(w, split + 120)))
    assert np.abs(soft_img[far_left] - frames[0][far_left])[rows].mean() < 3.0
    assert np.abs(soft_img[far_right] - warped[far_right])[rows].mean() < 3.0


def test_select_views_covers_the_corners_that_the_nearest_views_miss():
    from matplotlib.path import Path as MplPath

    from meshing.texture import select_views

    def square(n, e, half=0.6):
        return np.array([[n - half, e - half], [n + half, e - half], [n + half, e + half], [n - half, e + half]])

    # Two track lines cross the cell centre; a third runs along its north edge, far from the centre
    centres = [(2.5, e) for e in np.arange(0.5, 4.6, 0.25)] + [(n, 2.5) for n in np.arange(0.5, 4.6, 0.25)] \
        + [(4.6, e) for e in np.arange(0.5, 4.6, 0.5)]
    centres = np.array(centres)
    fps = [square(n, e) for n, e in centres]
    bounds = (0.0, 0.0, 5.0, 5.0)
    gx, gy = np.meshgrid(np.arange(0.05, 5, 0.1), np.arange(0.05, 5, 0.1))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    cover = np.array([MplPath(f).contains_points(pts) for f in fps])
    coverable = cover.any(axis=0)

    def covered(sel):
        return float(cover[sel].any(axis=0)[coverable].mean())

    nearest = np.argsort(np.linalg.norm(centres - 2.5, axis=1))[:16]
    chosen = select_views(fps, centres, bounds, 16)
    assert len(chosen) == 16 and len(set(chosen)) == 16
    assert covered(chosen) > 0.99, covered(chosen)
    assert covered(nearest) < 0.8, covered(nearest)
    # The northern line is reached although its views are the farthest from the centre
    assert any(centres[k, 0] > 4 for k in chosen)
    assert select_views(fps[:5], centres[:5], bounds, 16) == [0, 1, 2, 3, 4]


def test_orthomosaic_from_the_atlases_matches_the_truth_and_the_view_ortho(syn, fused, scene_fused, views, orthos):
    from meshing.ortho import AtlasPart, make_grid, ortho_tile_from_atlases
    from meshing.texture import texture_mesh

    cfg = MeshConfig()
    parts = []
    for (cell, _), (V, F) in zip(fused["plan"], [p[:2] for p in fused["parts"]]):
        if len(F) == 0:
            continue
        tm = texture_mesh(V, F, views, cfg, scene_fused)
        parts.append(AtlasPart(tm.vertices, tm.triangles, tm.uv, tm.atlas, tm.valid, cell.core_bounds))
    grid = make_grid((0.1, 0.1, 3.1, 2.3), 0.01, FRAME)
    z_top = float(fused["vertices"][:, 2].min() - 1)
    rgb, valid = ortho_tile_from_atlases(grid, FRAME, slice(0, grid.height), slice(0, grid.width), parts, z_top)
    _, out, truth = orthos
    rgb_views, valid_views = out[5]
    assert valid.mean() > 0.95 and valid.mean() > valid_views.mean() - 0.01
    err = _match_error_px(rgb, truth)
    assert len(err) > 200
    assert np.median(err) < 2.0 and np.mean(err < 2.0) > 0.9, f"median {np.median(err):.2f} px"
    # Same choice of views and blend: the two maps agree to a few grey levels
    both = valid & valid_views
    diff = np.abs(rgb[both].mean(1) - rgb_views[both].mean(1))
    assert np.median(diff) < 6, np.median(diff)


def test_a_loaded_view_is_read_once_and_held_as_uint8():
    from meshing.texture import View

    calls = []

    def load():
        calls.append(1)
        return np.full((4, 6, 3), 100.4, np.float32)

    v = View(np.eye(3), np.zeros(5), np.eye(4), (6, 4), loader=load)
    a, b = v.pixels(), v.pixels()
    assert len(calls) == 1 and a is b and a.dtype == np.uint8 and int(a[0, 0, 0]) == 100
    v.release()
    v.pixels()
    assert len(calls) == 2


def test_best_views_chosen_on_a_coarser_grid_agree_with_the_per_point_choice(fused, scene_fused, views):
    from meshing.ortho import make_grid, surface_points
    from meshing.texture import best_view_labels, colour_surface

    grid = make_grid((0.3, 0.3, 2.9, 2.1), 0.01, FRAME)
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    n, e = grid.local_ne(FRAME, rr, cc)
    pts, normals = surface_points(scene_fused, n, e, float(fused["vertices"][:, 2].min() - 1))
    fine = best_view_labels(pts, normals, views, MeshConfig(), scene_fused)
    _, valid, coarse = colour_surface(pts, normals, views, MeshConfig(view_label_step=2), scene_fused)
    has = np.all(np.isfinite(pts), axis=2)
    # Every surface point gets a view; they differ only along the seams (a block's sample point lies on one side)
    assert np.mean((coarse >= 0) == (fine >= 0)) > 0.99 and (fine[has] >= 0).mean() > 0.95
    assert (coarse[has] == fine[has]).mean() > 0.9
    assert valid[has].mean() > 0.95


def test_block_coordinates_match_pyproj_on_every_pixel():
    from meshing.ortho import make_grid

    # a survey-sized map in UTM, and a tile whose size is no multiple of the node step
    grid = make_grid((-40.0, -35.0, 40.0, 45.0), 0.005, FRAME)
    rows, cols = slice(3000, 4024), slice(5000, 5999)
    n, e = grid.local_ne_block(FRAME, rows, cols)
    rr, cc = np.mgrid[rows, cols]
    n_exact, e_exact = grid.local_ne(FRAME, rr, cc)
    assert n.shape == (1024, 999)
    assert np.abs(n - n_exact).max() < 1e-6 and np.abs(e - e_exact).max() < 1e-6
    n1, e1 = grid.local_ne_block(FRAME, slice(7, 8), slice(9, 10))  # a single pixel
    assert np.allclose([n1[0, 0], e1[0, 0]], [v[0] for v in grid.local_ne(FRAME, np.array([7]), np.array([9]))],
                       atol=1e-9)
