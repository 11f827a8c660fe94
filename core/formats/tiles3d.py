"""3D Tiles: GLB tiles of a cell's levels and the tileset.json that chains them.

Each cell becomes a chain of tiles, coarsest first, each refined (REPLACE) by the next finer level, down to the full
fused cell mesh; the `geometricError` of a tile is the level's measured error (meshing.lod). Tiles are GLB with vertex
colours, in a local east-north-up frame of the dive origin (glTF axes: x east, y up, z south), placed on the globe by
the root tile's ENU -> ECEF transform, so Cesium and other 3D Tiles viewers page them as the camera moves.
"""

from __future__ import annotations

import numpy as np


def ned_to_enu(vertices_ned: np.ndarray) -> np.ndarray:
    return np.stack([vertices_ned[:, 1], vertices_ned[:, 0], -vertices_ned[:, 2]], axis=1)


def glb_tile(vertices_ned: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None) -> bytes:
    """GLB bytes of one tile: local ENU of the origin in glTF axes (x east, y up, z south)."""
    import trimesh

    enu = ned_to_enu(vertices_ned)
    gl = np.stack([enu[:, 0], enu[:, 2], -enu[:, 1]], axis=1)
    mesh = trimesh.Trimesh(gl, triangles, process=False)
    if colours is not None:
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(
            [colours, np.full((len(colours), 1), 255, np.uint8)], axis=1))
    return trimesh.Scene(mesh).export(file_type="glb")


def bounding_box(vertices_ned: np.ndarray) -> list[float]:
    """3D Tiles `box` (centre, then three half-axis vectors) in local ENU, m."""
    enu = ned_to_enu(vertices_ned)
    lo, hi = enu.min(axis=0), enu.max(axis=0)
    c, h = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-3)
    return [float(c[0]), float(c[1]), float(c[2]), float(h[0]), 0.0, 0.0, 0.0, float(h[1]), 0.0, 0.0, 0.0, float(h[2])]


def enu_to_ecef(lat_deg: float, lon_deg: float, height_m: float = 0.0) -> np.ndarray:
    """4x4 transform from the local ENU frame at (lat, lon, height) to ECEF (m)."""
    from pyproj import Transformer

    t = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x, y, z = t.transform(lon_deg, lat_deg, height_m)
    la, lo = np.deg2rad(lat_deg), np.deg2rad(lon_deg)
    east = [-np.sin(lo), np.cos(lo), 0.0]
    north = [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)]
    up = [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = east, north, up, [x, y, z]
    return T


def merge_boxes(boxes: list[list[float]]) -> list[float]:
    lo = np.min([[b[0] - b[3], b[1] - b[7], b[2] - b[11]] for b in boxes], axis=0)
    hi = np.max([[b[0] + b[3], b[1] + b[7], b[2] + b[11]] for b in boxes], axis=0)
    c, h = (lo + hi) / 2, (hi - lo) / 2
    return [float(c[0]), float(c[1]), float(c[2]), float(h[0]), 0, 0, 0, float(h[1]), 0, 0, 0, float(h[2])]


def tileset(cells: list[dict], origin_lat_deg: float, origin_lon_deg: float) -> dict:
    """A 3D Tiles 1.1 tileset.

    Args:
        cells: per cell {"box": bounding_box(...), "levels": [{"uri": ..., "geometric_error_m": ...}, ...] finest
            first}.
    """
    children = []
    for cell in cells:
        tile = None
        for lev in cell["levels"]:  # finest first: build from the leaf up
            node = {"boundingVolume": {"box": cell["box"]}, "geometricError": float(lev["geometric_error_m"]),
                    "refine": "REPLACE", "content": {"uri": lev["uri"]}}
            if tile is not None:
                node["children"] = [tile]
            tile = node
        if tile is not None:
            children.append(tile)
    root_box = merge_boxes([c["box"] for c in cells]) if cells else [0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1]
    root_error = float(max([c["levels"][-1]["geometric_error_m"] for c in cells] + [0.1]) * 4)
    T = enu_to_ecef(origin_lat_deg, origin_lon_deg)
    return {
        "asset": {"version": "1.1", "generator": "seafloor", "gltfUpAxis": "Y"},
        "geometricError": root_error,
        "root": {"transform": [float(v) for v in T.T.ravel()], "boundingVolume": {"box": root_box},
                 "geometricError": root_error, "refine": "REPLACE", "children": children},
    }
