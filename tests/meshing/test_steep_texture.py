"""The atlas of steep cells (walls, overhangs): axis-projected charts, packed, against the mesh's own geometry and a
known solid texture seen by ray-cast views (tests/meshing/steep_mesh.py)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from meshing.config import MeshConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from steep_mesh import flat_mesh, render_views, solid_texture, steep_mesh  # noqa: E402

TEXEL = 0.006


@pytest.fixture(scope="module")
def steep():
    return steep_mesh()


@pytest.fixture(scope="module")
def atlas(steep):
    from meshing.texture import parametrize

    V, F = steep
    cfg = MeshConfig(texture_texel_m=TEXEL)
    return parametrize(V, F, cfg)


def _strict_texels(uv_px, tris, size):
    """(face, texel index) of the texel centres strictly inside each triangle of the atlas."""
    from meshing.raster import barycentric, lattice_candidates

    a = np.ascontiguousarray((uv_px[tris, 1] - 0.5).T)
    b = np.ascontiguousarray((uv_px[tris, 0] - 0.5).T)
    faces, keys = [], []
    for t, i, j in lattice_candidates(a, b, (size, size)):
        w1, w2 = barycentric(a[:, t], b[:, t], i.astype(float), j.astype(float))
        inside = (w1 > 1e-6) & (w2 > 1e-6) & (w1 + w2 < 1 - 1e-6)
        faces.append(t[inside])
        keys.append(i[inside] * size + j[inside])
    return np.concatenate(faces), np.concatenate(keys)


def test_steep_mesh_is_steep_and_auto_does_not_need_xatlas(steep, monkeypatch):
    from meshing.texture import parametrize

    V, F = steep
    v = V[F]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    a = np.linalg.norm(fn, axis=1)
    steep_share = a[np.abs(fn[:, 2]) < np.cos(np.deg2rad(70)) * a].sum() / a.sum()
    assert steep_share > 0.2  # the auto rule's 5 % is far exceeded: this is a steep cell
    monkeypatch.setitem(sys.modules, "xatlas", None)  # importing it fails: auto must not use it
    vmap, tris, uv_px, size = parametrize(V[:20000], F[(F < 20000).all(axis=1)], MeshConfig())
    assert len(tris) and size > 0


def test_chart_atlas_is_valid_and_overlap_free(steep, atlas):
    V, F = steep
    vmap, tris, uv_px, size = atlas
    assert size <= MeshConfig().texture_max_atlas_px
    # the same triangles, in order, on split vertices
    np.testing.assert_array_equal(vmap[tris], F)
    uv = np.stack([uv_px[:, 0] / size, 1 - uv_px[:, 1] / size], axis=1)
    assert uv.min() >= 0 and uv.max() <= 1
    # no texel centre inside two triangles (the helicoid's 1.5 turns had to be cut)
    _, keys = _strict_texels(uv_px, tris, size)
    n_dup = len(keys) - len(np.unique(keys))
    assert n_dup <= 1e-4 * len(keys), f"{n_dup} of {len(keys)} texels covered twice"
    # texel density: each triangle's atlas area against its surface area in texels (orthographic projection on a
    # plane at most 72.5 deg off the face: between 0.3 and 1)
    P = V[vmap]
    e1, e2 = P[tris[:, 1]] - P[tris[:, 0]], P[tris[:, 2]] - P[tris[:, 0]]
    area3 = np.linalg.norm(np.cross(e1, e2), axis=1) / 2 / TEXEL**2
    d1, d2 = uv_px[tris[:, 1]] - uv_px[tris[:, 0]], uv_px[tris[:, 2]] - uv_px[tris[:, 0]]
    area2 = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / 2
    ratio = area2 / area3
    assert ratio.min() > 0.29 and ratio.max() < 1 + 1e-6 and np.median(ratio) > 0.8
    # packed tightly enough: the charts' texels fill a good part of the square atlas
    assert area2.sum() / size**2 > 0.35


def test_every_triangle_gets_texels_of_its_own_surface(steep, atlas):
    """At each triangle's atlas centroid, and in the 3x3 texels a bilinear or 1-texel-off lookup reads around it,
    the texel's surface point lies on or next to the triangle: no lookup reads another chart's surface."""
    from meshing.texture import rasterize_atlas

    V, F = steep
    vmap, tris, uv_px, size = atlas
    P = V[vmap]
    pts, _ = rasterize_atlas(P, tris, uv_px, size)
    c_uv = uv_px[tris].mean(axis=1)
    col = np.clip(np.floor(c_uv[:, 0]).astype(int), 0, size - 1)
    row = np.clip(np.floor(c_uv[:, 1]).astype(int), 0, size - 1)
    centre = P[tris].mean(axis=1)
    radius = np.linalg.norm(P[tris] - centre[:, None], axis=2).max(axis=1)
    assert np.isfinite(pts[row, col, 0]).all(), "a triangle without a texel at its centroid"
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            q = pts[np.clip(row + dr, 0, size - 1), np.clip(col + dc, 0, size - 1)]
            ok = np.isfinite(q[:, 0])
            d = np.linalg.norm(q[ok] - centre[ok], axis=1)
            # one texel is at most 1 / 0.3 texels of surface, diagonally sqrt(2) of that
            assert (d <= radius[ok] + 5 * TEXEL).all(), f"offset ({dr}, {dc}): {np.sum(d > radius[ok] + 5 * TEXEL)}"


def test_atlas_size_limit_is_kept_on_steep_cells(steep):
    from meshing.texture import parametrize

    V, F = steep
    _, _, uv_px, size = parametrize(V, F, MeshConfig(texture_texel_m=0.002, texture_max_atlas_px=1024))
    assert size <= 1024 and uv_px.max() <= size and uv_px.min() >= 0


def test_steep_texture_from_views_matches_the_known_texture(steep):
    """Views ray-cast from above and all sides; texture_mesh fills the atlas; each seen texel against the solid
    texture at its surface point, walls and the overhang's rim included."""
    from meshing.texture import rasterize_atlas, texture_mesh

    V, F = steep
    views, scene = render_views(V, F)
    cfg = MeshConfig(texture_texel_m=TEXEL)
    tm = texture_mesh(V, F, views, cfg, scene)
    size = tm.atlas.shape[0]
    assert tm.uv.min() >= 0 and tm.uv.max() <= 1
    uv_px = np.stack([tm.uv[:, 0] * size, (1 - tm.uv[:, 1]) * size], axis=1)
    pts, nrm = rasterize_atlas(tm.vertices, tm.triangles, uv_px, size)
    seen = tm.valid & np.isfinite(pts[..., 0])
    err = np.abs(tm.atlas[seen].astype(float) - solid_texture(pts[seen]))
    assert np.median(err) < 4 and np.percentile(err, 95) < 20, (np.median(err), np.percentile(err, 95))
    walls = seen & (np.abs(nrm[..., 2]) < 0.3)
    assert walls.sum() > 0.15 * seen.sum()  # the walls are textured, not left unseen
    werr = np.abs(tm.atlas[walls].astype(float) - solid_texture(pts[walls]))
    assert np.median(werr) < 5 and np.percentile(werr, 95) < 25, (np.median(werr), np.percentile(werr, 95))


def test_flat_cells_keep_the_planar_atlas():
    from meshing.texture import parametrize

    V, F = flat_mesh()
    auto = parametrize(V, F, MeshConfig())
    planar = parametrize(V, F, MeshConfig(texture_parametrization="planar"))
    np.testing.assert_array_equal(auto[0], np.arange(len(V)))
    for a, b in zip(auto, planar):
        np.testing.assert_array_equal(a, b)


def test_xatlas_is_still_an_option():
    pytest.importorskip("xatlas")
    from meshing.texture import parametrize

    V, F = steep_mesh(size_m=0.6, edge_m=0.08)
    vmap, tris, uv_px, size = parametrize(V, F, MeshConfig(texture_parametrization="xatlas", texture_texel_m=0.01))
    np.testing.assert_array_equal(vmap[tris], F)
    assert 0 <= uv_px.min() and uv_px.max() <= size
