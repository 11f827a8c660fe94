"""Levels of detail: per cell, quadric edge collapse (pyfqmr or pymeshlab) at several levels, each with its
measured error.

Each cell becomes a chain of levels, finest first, down from the full fused cell mesh; a level's `geometric_error_m`
is the measured error (99th percentile distance of the full mesh's vertices to the level, m) that a viewer accepts by
not refining it. Cell borders are kept in the simplification (boundary-preserving quadrics) so neighbouring tiles meet
without cracks at every level. core.formats.tiles3d writes the levels as GLB tiles and a 3D Tiles tileset.
"""

from __future__ import annotations

import logging

import numpy as np

from meshing.config import MeshConfig

logger = logging.getLogger(__name__)


def simplify(vertices: np.ndarray, triangles: np.ndarray, target_faces: int,
             colours: np.ndarray | None = None, method: str = "fqmr") -> tuple[np.ndarray, np.ndarray,
                                                                              np.ndarray | None]:
    """Quadric edge collapse to about `target_faces` faces, borders and vertex colours kept (MeshConfig.lod_simplifier
    says how)."""
    if len(triangles) <= target_faces:
        return vertices, triangles, colours
    # Centre the coordinates: both libraries work in float and world coordinates lose precision
    centre = vertices.mean(axis=0)
    if method == "fqmr":
        import pyfqmr
        from scipy.spatial import cKDTree

        s = pyfqmr.Simplify()
        s.setMesh(np.ascontiguousarray(vertices - centre, np.float64), np.ascontiguousarray(triangles, np.int32))
        # preserve_border: a cell's border vertices stay exactly where they are, so neighbouring tiles meet
        s.simplify_mesh(target_count=int(target_faces), aggressiveness=7, preserve_border=True, verbose=False)
        V, F, _ = s.getMesh()
        V = np.asarray(V, np.float64) + centre
        F = np.asarray(F, np.int32)
        C = None
        if colours is not None:
            # a collapsed vertex sits on the surface between its parents: the nearest one's colour is theirs
            _, nearest = cKDTree(vertices).query(V)
            C = np.asarray(colours, np.uint8)[nearest]
        return V, F, C
    if method != "meshlab":
        raise ValueError(f"mesh.lod_simplifier = {method!r}: expected 'fqmr' or 'meshlab'")
    import pymeshlab

    kw = {}
    if colours is not None:
        rgba = np.ones((len(vertices), 4))
        rgba[:, :3] = np.asarray(colours, float) / 255.0
        kw["v_color_matrix"] = rgba
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices - centre, face_matrix=triangles, **kw))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(target_faces), preserveboundary=True,
                                                boundaryweight=2.0, preservenormal=True, planarquadric=True,
                                                optimalplacement=True, autoclean=True)
    m = ms.current_mesh()
    V = m.vertex_matrix().astype(np.float64) + centre
    F = m.face_matrix().astype(np.int32)
    C = None
    if colours is not None:
        C = np.clip(m.vertex_color_matrix()[:, :3] * 255, 0, 255).round().astype(np.uint8)
    return V, F, C


def level_error(fine_vertices: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, n_sample: int = 20000) -> float:
    """99th percentile distance (m) of (a sample of) the fine mesh's vertices to a simplified level."""
    import open3d as o3d

    from meshing.raycast import make_scene

    if len(triangles) == 0 or len(fine_vertices) == 0:
        return 0.0
    rng = np.random.default_rng(0)
    pts = fine_vertices if len(fine_vertices) <= n_sample else fine_vertices[rng.choice(len(fine_vertices), n_sample,
                                                                                        replace=False)]
    centre = fine_vertices.mean(axis=0)
    scene = make_scene(vertices - centre, triangles)
    d = scene.compute_distance(o3d.core.Tensor((pts - centre).astype(np.float32))).numpy()
    return float(np.percentile(d, 99))


def level_target(n_faces: int, level: int, cfg: MeshConfig) -> int:
    """Face count of LOD level `level` of a mesh of n_faces."""
    return max(cfg.lod_min_faces, int(round(n_faces * cfg.lod_face_fractions[level])))


def build_levels(vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None,
                 cfg: MeshConfig, known: dict[int, tuple] | None = None) -> list[dict]:
    """Levels finest first: dicts with vertices, triangles, colours, geometric_error_m.

    known: {level: (V, F, C)} levels already simplified (the texture stage makes level 1 for its atlas mesh), used
    instead of simplifying again; they must be `simplify(previous level, level_target(...), C, cfg.lod_simplifier)`.
    """
    levels = []
    V, F, C = vertices, triangles, colours
    for k, frac in enumerate(cfg.lod_face_fractions):
        if known and k in known:
            V, F, C = known[k]
        else:
            V, F, C = simplify(V, F, level_target(len(triangles), k, cfg), C, cfg.lod_simplifier)
        err = 0.0 if k == 0 else level_error(vertices, V, F)
        levels.append({"vertices": V, "triangles": F, "colours": C, "geometric_error_m": err})
    # A coarser level is never claimed to be better than a finer one
    for k in range(1, len(levels)):
        levels[k]["geometric_error_m"] = max(levels[k]["geometric_error_m"], levels[k - 1]["geometric_error_m"] * 1.01,
                                             1e-4)
    return levels
