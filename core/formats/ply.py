"""PLY meshes: the one binary layout seafloor writes, read straight into numpy, and any other PLY through trimesh.

The layout: binary little-endian, `element vertex` with float64 x y z (float32 with coord="float", as the
simulator's truth/terrain.ply) and optionally uchar red green blue, then `element face` as `list uchar int` with 3
indices each; at most comment lines added after the format line. `ply_bytes`, `write_ply` and `StreamingPlyWriter`
write it; `read_ply` reads it (and any PLY another tool wrote).
"""

from __future__ import annotations

import os

import numpy as np

from core.atomic import atomic_path


def _ply_records(colours: bool, coord: str = "double") -> tuple[np.dtype, np.dtype]:
    """The vertex and face records of our own PLY layout: float64 x y z (float32 with coord="float", as the
    simulator's terrain.ply) (+ uint8 r g b), then uchar 3 + 3 int32."""
    f = "<f8" if coord == "double" else "<f4"
    v = [("x", f), ("y", f), ("z", f)] + ([("r", "u1"), ("g", "u1"), ("b", "u1")] if colours else [])
    return np.dtype(v), np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def _ply_header(n_vertices: int, n_faces: int, colours: bool, coord: str = "double", comment: str | None = None
                ) -> bytes:
    """The header of our own PLY layout (ply_bytes, write_ply, StreamingPlyWriter; _read_own_ply reads exactly this,
    whatever its comment lines)."""
    lines = ["ply", "format binary_little_endian 1.0"] + ([f"comment {comment}"] if comment else []) + [
        f"element vertex {n_vertices}", f"property {coord} x", f"property {coord} y", f"property {coord} z"]
    if colours:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    lines += [f"element face {n_faces}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode()


def _records(vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None, coord: str
             ) -> tuple[np.ndarray, np.ndarray]:
    vdt, fdt = _ply_records(colours is not None, coord)
    v = np.empty(len(vertices), dtype=vdt)
    v["x"], v["y"], v["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if colours is not None:
        v["r"], v["g"], v["b"] = colours[:, 0], colours[:, 1], colours[:, 2]
    f = np.empty(len(triangles), dtype=fdt)
    f["n"] = 3
    f["i"] = triangles
    return v, f


def ply_bytes(vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None = None, *,
              coord: str = "double", comment: str | None = None) -> bytes:
    """Binary little-endian PLY of a mesh (float64 vertices keep millimetres at any coordinate), RGB uint8 colours."""
    v, f = _records(vertices, triangles, colours, coord)
    return _ply_header(len(v), len(f), colours is not None, coord, comment) + v.tobytes() + f.tobytes()


def write_ply(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray,
              colours: np.ndarray | None = None, *, coord: str = "double", comment: str | None = None) -> None:
    """The file of `ply_bytes`, written atomically without holding the whole file in memory."""
    v, f = _records(vertices, triangles, colours, coord)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(_ply_header(len(v), len(f), colours is not None, coord, comment))
            fh.write(v.tobytes())
            fh.write(f.tobytes())


def _read_own_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """The layout that ply_bytes and StreamingPlyWriter write (and the simulator's terrain.ply: float32, a comment),
    read straight into numpy; None for any other PLY.

    trimesh's loader costs far more per file than reading the arrays (its caches hash every array), and the fuse and
    ortho stages read thousands of pair meshes (docs/performance.md)."""
    import re

    with open(path, "rb") as f:
        head = f.read(1024)
        end = head.find(b"end_header\n") + len(b"end_header\n")
        counts = re.search(rb"element vertex (\d+)\n.*element face (\d+)\n", head[:end], re.S)
        if counts is None:
            return None
        n, m = int(counts[1]), int(counts[2])
        colours = b"property uchar red" in head[:end]
        coord = "float" if b"property float x" in head[:end] else "double"
        own = b"".join(line for line in head[:end].splitlines(keepends=True) if not line.startswith(b"comment "))
        if own != _ply_header(n, m, colours, coord):
            return None
        vdt, fdt = _ply_records(colours, coord)
        f.seek(end)
        body = f.read()
    if len(body) != n * vdt.itemsize + m * fdt.itemsize:
        return None  # truncated, or faces that are not all triangles: let the general reader say what is wrong
    v = np.frombuffer(body, vdt, n)
    faces = np.frombuffer(body, fdt, m, offset=n * vdt.itemsize)
    if m and np.any(faces["n"] != 3):
        return None
    V = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64, copy=False)
    C = np.stack([v["r"], v["g"], v["b"]], axis=1) if colours else None
    return V, np.ascontiguousarray(faces["i"], np.int32).reshape(-1, 3), C


def ply_counts(path) -> tuple[int, int]:
    """The vertex and face counts in a PLY's header, without reading its body."""
    import re

    from core.errors import SensorDataError

    with open(path, "rb") as f:
        head = f.read(4096)
    end = head.find(b"end_header")
    v = re.search(rb"element vertex (\d+)", head[:end])
    fc = re.search(rb"element face (\d+)", head[:end])
    if end < 0 or v is None:
        raise SensorDataError(f"{path}: not a PLY mesh (no 'element vertex' in its header)")
    return int(v[1]), int(fc[1]) if fc else 0


def read_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vertices (N, 3), triangles (M, 3) and vertex colours (N, 3) uint8 or None, of a PLY (any writer)."""
    import trimesh

    from core.errors import SensorDataError

    try:
        own = _read_own_ply(path)
    except OSError as e:
        raise SensorDataError(f"{path}: not a readable PLY mesh ({e})") from None
    if own is not None:
        return own
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:
        raise SensorDataError(f"{path}: not a readable PLY mesh ({e})") from None
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int32).reshape(-1, 3)
    colours = None
    vc = getattr(mesh.visual, "vertex_colors", None)
    if vc is not None and len(vc) == len(V) and mesh.visual.kind == "vertex":
        colours = np.asarray(vc)[:, :3].astype(np.uint8)
    return V, F, colours


_KEY = np.dtype([("x", "<i8"), ("y", "<i8"), ("z", "<i8")])  # a welding key, compared as a row


class StreamingPlyWriter:
    """Write a welded binary PLY of many cell meshes one cell at a time (memory: one cell plus the border vertices).

    Neighbouring cells share the vertices of the triangles that straddle their common border (see meshing.cells);
    only vertices within `border_m` of a cell's core border can be shared, so only those are keyed for welding.

        with atomic_path(out) as tmp, StreamingPlyWriter(tmp, colours=True) as w:
            for cell, (V, F, C) in ...: w.add(V, F, C, cell.core_bounds)
    """

    def __init__(self, path, colours: bool = False, border_m: float = 0.05, weld_tol_m: float = 1e-6):
        import tempfile

        self.path = str(path)
        self.colours = colours
        self.border_m = border_m
        self.tol = weld_tol_m
        # per cell added: its core bounds, its border vertices' keys (sorted) and their vertex indices
        self._borders: list[tuple[tuple[float, float, float, float], np.ndarray, np.ndarray]] = []
        self.n_vertices = 0
        self.n_faces = 0
        self._v = tempfile.TemporaryFile(dir=os.path.dirname(self.path) or ".")
        self._f = tempfile.TemporaryFile(dir=os.path.dirname(self.path) or ".")
        self._vdt, self._fdt = _ply_records(colours)

    def __enter__(self) -> "StreamingPlyWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._v.close()
            self._f.close()

    def add(self, vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None,
            core_bounds: tuple[float, float, float, float]) -> None:
        if len(triangles) == 0:
            return
        # Weld within the cell first (marching cubes can repeat a vertex at block seams)
        key_all = np.round(np.asarray(vertices, float) / self.tol).astype(np.int64)
        _, first, inverse = np.unique(key_all, axis=0, return_index=True, return_inverse=True)
        vertices = np.asarray(vertices, float)[first]
        colours = None if colours is None else np.asarray(colours)[first]
        triangles = inverse.ravel()[np.asarray(triangles, np.int64)]
        x0, y0, x1, y1 = core_bounds
        b = self.border_m
        x, y = vertices[:, 0], vertices[:, 1]
        border = (np.abs(x - x0) < b) | (np.abs(x - x1) < b) | (np.abs(y - y0) < b) | (np.abs(y - y1) < b)
        index = np.empty(len(vertices), np.int64)
        new = np.ones(len(vertices), bool)
        keys = np.ascontiguousarray(np.round(vertices[border] / self.tol).astype(np.int64)).view(_KEY).ravel()
        bidx = np.flatnonzero(border)
        # A shared vertex lies in both cells' meshes, each within a triangle of its core: only the border keys of
        # cells whose cores come that close can match (exact keys, sorted, searched; no dict of every key)
        reach = 2 * b + 1e-9
        for (c0, c1, c2, c3), skeys, sidx in self._borders:
            if c0 > x1 + reach or c2 < x0 - reach or c1 > y1 + reach or c3 < y0 - reach or not len(skeys):
                continue
            look = np.flatnonzero(new[bidx])
            pos = np.minimum(np.searchsorted(skeys, keys[look]), len(skeys) - 1)
            hit = skeys[pos] == keys[look]
            index[bidx[look[hit]]] = sidx[pos[hit]]
            new[bidx[look[hit]]] = False
        n_new = int(new.sum())
        index[new] = self.n_vertices + np.arange(n_new)
        mine = new[bidx]
        order = np.argsort(keys[mine], kind="stable")
        self._borders.append((tuple(core_bounds), keys[mine][order], index[bidx[mine]][order]))
        rec = np.empty(n_new, self._vdt)
        vn = vertices[new]
        rec["x"], rec["y"], rec["z"] = vn[:, 0], vn[:, 1], vn[:, 2]
        if self.colours:
            c = np.zeros((len(vertices), 3), np.uint8) if colours is None else colours
            rec["r"], rec["g"], rec["b"] = c[new, 0], c[new, 1], c[new, 2]
        self._v.write(rec.tobytes())
        self.n_vertices += n_new
        tri = index[triangles]
        ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        f = np.empty(int(ok.sum()), dtype=self._fdt)
        f["n"] = 3
        f["i"] = tri[ok]
        self._f.write(f.tobytes())
        self.n_faces += len(f)

    def close(self) -> None:
        import shutil

        with open(self.path, "wb") as out:
            out.write(_ply_header(self.n_vertices, self.n_faces, self.colours))
            for tmp in (self._v, self._f):
                tmp.seek(0)
                shutil.copyfileobj(tmp, out, 1 << 22)
                tmp.close()
