"""Levels of detail, 3D Tiles, georeferenced exports."""

import io
import json

import numpy as np
import pytest

from meshing.config import MeshConfig
from core.geo import LocalFrame

FRAME = LocalFrame(-33.84, 151.26)


@pytest.fixture(scope="module")
def cell_mesh(fused):
    from meshing.cells import crop_to_core

    cell = fused["plan"][len(fused["plan"]) // 2][0]
    V, F, _ = crop_to_core(fused["vertices"], fused["triangles"], cell)
    return cell, V, F


@pytest.mark.parametrize("simplifier", ["fqmr", "meshlab"])
def test_lod_levels_shrink_with_bounded_error(cell_mesh, simplifier):
    from meshing.cells import boundary_edges
    from meshing.lod import build_levels

    cell, V, F = cell_mesh
    # colours that vary over the cell: each level's must follow the surface, not be scrambled
    colours = np.clip(np.column_stack([V[:, 0] * 40 % 256, V[:, 1] * 40 % 256, np.full(len(V), 100)]), 0,
                      255).astype(np.uint8)
    levels = build_levels(V, F, colours, MeshConfig(lod_face_fractions=(1.0, 0.2, 0.04), lod_simplifier=simplifier))
    faces = [len(lv["triangles"]) for lv in levels]
    errors = [lv["geometric_error_m"] for lv in levels]
    assert faces[0] == len(F) and faces[1] < 0.25 * faces[0] and faces[2] < 0.06 * faces[0]
    assert errors[0] == 0 and 0 < errors[1] < errors[2] < 0.05
    assert levels[2]["colours"].shape == (len(levels[2]["vertices"]), 3)
    from scipy.spatial import cKDTree

    for lv in levels[1:]:
        _, k = cKDTree(V).query(lv["vertices"])
        assert np.median(np.abs(lv["colours"].astype(int) - colours[k].astype(int)).max(1)) <= 2
    # Borders are preserved: the coarse level's outline stays on the cell's outline (no cracks between tiles)
    be = boundary_edges(levels[2]["triangles"])
    mid = levels[2]["vertices"][be].mean(1)
    x0, y0, x1, y1 = cell.core_bounds
    on_border = np.min(np.abs(np.stack([mid[:, 0] - x0, mid[:, 0] - x1, mid[:, 1] - y0, mid[:, 1] - y1], 1)), 1)
    assert np.median(on_border) < 0.02


def test_tileset_is_a_valid_refinement_tree(cell_mesh):
    from core.formats.tiles3d import bounding_box, enu_to_ecef, glb_tile, tileset
    from meshing.lod import build_levels

    _, V, F = cell_mesh
    levels = build_levels(V, F, None, MeshConfig())
    cells = [{"box": bounding_box(V), "levels": [{"uri": f"c_L{k}.glb", "geometric_error_m": lv["geometric_error_m"]}
                                                 for k, lv in enumerate(levels)]}]
    ts = tileset(cells, FRAME.origin_lat_deg, FRAME.origin_lon_deg)
    json.dumps(ts)
    assert ts["asset"]["version"] == "1.1"
    node, errs, uris = ts["root"], [], []
    while True:
        errs.append(node["geometricError"])
        if "content" in node:
            uris.append(node["content"]["uri"])
        if not node.get("children"):
            break
        node = node["children"][0]
    assert errs == sorted(errs, reverse=True) and errs[-1] == 0
    assert uris == ["c_L2.glb", "c_L1.glb", "c_L0.glb"]  # coarsest first, refined down to the full mesh
    box = ts["root"]["children"][0]["boundingVolume"]["box"]
    enu = np.stack([V[:, 1], V[:, 0], -V[:, 2]], 1)
    assert np.all(np.abs(enu - box[:3]) <= np.array([box[3], box[7], box[11]]) + 1e-6)
    # The root transform puts the local origin on the WGS84 ellipsoid (|ECEF| ~ 6371 km)
    T = np.array(ts["root"]["transform"]).reshape(4, 4).T
    assert np.allclose(T, enu_to_ecef(FRAME.origin_lat_deg, FRAME.origin_lon_deg))
    assert 6.35e6 < np.linalg.norm(T[:3, 3]) < 6.39e6
    import trimesh

    scene = trimesh.load(io.BytesIO(glb_tile(V, F, np.full((len(V), 3), 200, np.uint8))), file_type="glb")
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.faces) == len(F)
    # glTF axes: y up = -NED z
    assert np.allclose(np.sort(mesh.vertices[:, 1]), np.sort(-V[:, 2]), atol=1e-4)


def test_ned_to_crs_round_trips_and_defaults_to_utm():
    from pyproj import Transformer

    from core.formats.mesh_files import make_georef, ned_to_crs

    g = make_georef(FRAME)
    assert g.epsg == 32756  # 151.26 E, 33.84 S: UTM zone 56 south
    pts = np.array([[0.0, 0.0, 20.0], [10.0, -5.0, 22.5], [-30.0, 40.0, 18.0]])
    xyz = ned_to_crs(pts, FRAME, g)
    e, n = Transformer.from_crs("EPSG:32756", FRAME.proj4, always_xy=True).transform(xyz[:, 0] + g.offset_xyz[0],
                                                                                    xyz[:, 1] + g.offset_xyz[1])
    assert np.allclose(n, pts[:, 0], atol=1e-4) and np.allclose(e, pts[:, 1], atol=1e-4)
    assert np.allclose(xyz[:, 2], -pts[:, 2])
    assert np.all(np.abs(xyz[:, :2]) < 1000)  # offset keeps float32 (glTF) coordinates small
    g2 = make_georef(FRAME, 28356)  # GDA94 / MGA zone 56
    assert g2.epsg == 28356
    assert "GDA94" in g2.sidecar(FRAME)["crs_wkt"]


def test_ply_obj_glb_files_load_back(cell_mesh, tmp_path):
    import trimesh

    from core.formats.mesh_files import TexturedPart, make_georef, ned_to_crs, obj_files
    from core.formats.ply import ply_bytes, read_ply

    _, V, F = cell_mesh
    C = (np.arange(len(V) * 3) % 255).astype(np.uint8).reshape(-1, 3)
    (tmp_path / "m.ply").write_bytes(ply_bytes(V, F, C))
    V2, F2, C2 = read_ply(tmp_path / "m.ply")
    assert np.allclose(V2, V) and np.array_equal(F2, F) and np.array_equal(C2, C)
    import cv2

    g = make_georef(FRAME)
    uv = np.random.default_rng(0).uniform(0, 1, (len(V), 2))
    png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    part = TexturedPart(ned_to_crs(V, FRAME, g), F, uv, png, "c0")
    for name, data in obj_files([part]).items():
        (tmp_path / name).write_bytes(data)
    obj = trimesh.load(tmp_path / "model.obj", process=False)
    assert len(obj.faces) == len(F)
    assert np.allclose(obj.visual.uv, uv, atol=1e-5)
    glb = trimesh.load(io.BytesIO(_trimesh_glb([part])), file_type="glb")
    assert sum(len(g.faces) for g in glb.geometry.values()) == len(F)


def _trimesh_glb(parts) -> bytes:
    """The reference GLB: trimesh's in-memory export of the parts (glTF axes x east, y up, z south)."""
    import trimesh
    from PIL import Image

    scene = trimesh.Scene()
    for p in parts:
        v = p.vertices_file
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.open(io.BytesIO(p.atlas_png)),
                                                       metallicFactor=0.0, roughnessFactor=1.0)
        scene.add_geometry(trimesh.Trimesh(np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1), p.triangles,
                                           visual=trimesh.visual.TextureVisuals(uv=p.uv, material=material),
                                           process=False), geom_name=p.name)
    return scene.export(file_type="glb")


def test_streaming_ply_writer_welds_like_stitch(fused, tmp_path):
    from core.formats.ply import StreamingPlyWriter, read_ply

    path = tmp_path / "fused.ply"
    with StreamingPlyWriter(path, colours=True) as w:
        for (cell, _), (V, F) in zip(fused["plan"], fused["parts"]):
            w.add(V, F, np.full((len(V), 3), 7, np.uint8), cell.core_bounds)
    V, F, C = read_ply(path)
    assert len(V) == len(fused["vertices"]) and len(F) == len(fused["triangles"])
    assert np.all(C == 7)
    assert np.allclose(np.sort(V[:, 0]), np.sort(fused["vertices"][:, 0]))


def test_streamed_obj_and_glb_equal_the_in_memory_ones(cell_mesh, tmp_path):
    """model.obj / model.glb are written cell by cell; they must load back as the in-memory exports do."""
    import cv2
    import trimesh

    from core.formats.mesh_files import (StreamingGlbWriter, StreamingObjWriter, TexturedPart, make_georef, ned_to_crs,
                                         obj_files)

    _, V, F = cell_mesh
    g = make_georef(FRAME)
    rng = np.random.default_rng(1)
    parts = []
    for k, (lo, hi) in enumerate([(0, len(F) // 2), (len(F) // 2, len(F))]):
        used, tri = np.unique(F[lo:hi], return_inverse=True)
        png = cv2.imencode(".png", rng.integers(0, 255, (16, 8 + 8 * k, 3), dtype=np.uint8))[1].tobytes()
        parts.append(TexturedPart(ned_to_crs(V[used], FRAME, g), tri.reshape(-1, 3), rng.uniform(0, 1, (len(used), 2)),
                                  png, f"c{k}"))
    (tmp_path / "mem").mkdir()
    (tmp_path / "stream").mkdir()
    for name, data in obj_files(parts).items():
        (tmp_path / "mem" / name).write_bytes(data)
    with StreamingObjWriter(tmp_path / "stream" / "model.obj") as w:
        for p in parts:
            (tmp_path / "stream" / w.add(p)).write_bytes(p.atlas_png)
    (tmp_path / "stream" / "model.mtl").write_text(w.mtl_text)
    for name in ("model.obj", "model.mtl"):
        assert (tmp_path / "mem" / name).read_bytes() == (tmp_path / "stream" / name).read_bytes()

    with StreamingGlbWriter(tmp_path / "stream" / "model.glb") as w:
        for p in parts:
            w.add(p)
    mem = trimesh.load(io.BytesIO(_trimesh_glb(parts)), file_type="glb")
    streamed = trimesh.load(tmp_path / "stream" / "model.glb")
    assert sorted(streamed.geometry) == sorted(mem.geometry) == ["c0", "c1"]
    for name, p in zip(["c0", "c1"], parts):
        a, b = mem.geometry[name], streamed.geometry[name]
        assert np.array_equal(a.faces, b.faces)
        assert np.allclose(a.vertices, b.vertices, atol=1e-4)
        assert np.allclose(b.visual.uv, p.uv, atol=1e-6)  # the v flip of glTF undone on load
        assert b.visual.material.baseColorTexture.size == a.visual.material.baseColorTexture.size


def test_simplifiers_agree_on_the_error_of_a_level(cell_mesh):
    """pyfqmr (the default, ~10x faster) loses no more than pymeshlab's quadric collapse does, by much."""
    from meshing.lod import level_error, simplify

    _, V, F = cell_mesh
    err = {m: level_error(V, *simplify(V, F, len(F) // 5, None, m)[:2]) for m in ("fqmr", "meshlab")}
    assert 0 < err["fqmr"] < 2.0 * err["meshlab"] + 1e-4, err
    with pytest.raises(ValueError, match="mesh.lod_simplifier"):
        simplify(V, F, len(F) // 5, None, "bogus")


def test_read_ply_fast_path_round_trips_and_other_plys_still_load(tmp_path):
    import trimesh

    from core.formats.ply import _read_own_ply, ply_bytes, read_ply
    from core.errors import SensorDataError

    rng = np.random.default_rng(0)
    V = rng.normal(size=(50, 3)) + 1000.0  # world coordinates: float64 keeps the millimetres
    F = rng.integers(0, 50, size=(80, 3)).astype(np.int32)
    C = rng.integers(0, 255, size=(50, 3)).astype(np.uint8)
    for colours in (None, C):
        p = tmp_path / f"own_{colours is None}.ply"
        p.write_bytes(ply_bytes(V, F, colours))
        assert _read_own_ply(p) is not None  # numpy, not trimesh
        V2, F2, C2 = read_ply(p)
        assert np.array_equal(V2, V) and np.array_equal(F2, F)
        assert (C2 is None) if colours is None else np.array_equal(C2, C)
    # another writer's PLY (ASCII) goes through trimesh
    q = tmp_path / "ascii.ply"
    q.write_bytes(trimesh.Trimesh(V, F, process=False).export(file_type="ply", encoding="ascii"))
    assert _read_own_ply(q) is None and np.allclose(read_ply(q)[0], V)
    # a truncated file is an error naming it
    t = tmp_path / "truncated.ply"
    t.write_bytes(ply_bytes(V, F)[:-7])
    with pytest.raises(SensorDataError, match="truncated.ply"):
        read_ply(t)
