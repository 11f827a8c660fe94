"""Georeferenced exports: local NED -> a projected CRS (UTM of the dive origin by default, any EPSG by option).

* `model.ply`: local NED (x north, y east, z down, m), vertex colours; for tests, MeshLab and CloudCompare.
* `model.obj` (+ `.mtl`, one atlas PNG per cell): projected CRS, z up, vertices relative to an offset.
* `model.glb`: the same in glTF axes (x east, y up, z south), relative to the same offset.
* `model.crs.json` and `model.prj` beside them: the CRS (EPSG and WKT), the offset, the axes and the local frame.
Large projected coordinates (UTM northings ~ 6e6 m) lose centimetres in float32 (glTF), hence the offset: a point's
CRS coordinates are the file's coordinates plus the offset (as in the .xyz/.prj conventions of photogrammetry tools).

These functions take arrays and return bytes/text; the stage writes them through core.atomic.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass

import numpy as np

from core.geo import LocalFrame


@dataclass(frozen=True)
class Georef:
    epsg: int
    offset_xyz: tuple[float, float, float]  # added to file coordinates to get CRS easting, northing, elevation

    def sidecar(self, frame: LocalFrame) -> dict:
        from pyproj import CRS

        return {
            "crs": f"EPSG:{self.epsg}",
            "crs_wkt": CRS.from_epsg(self.epsg).to_wkt(),
            "offset_xyz_m": list(self.offset_xyz),
            "obj_axes": "x easting, y northing, z elevation (= -depth), minus offset_xyz_m",
            "glb_axes": "glTF: x easting, y elevation, z -northing, minus offset_xyz_m (x, z, -y of the OBJ axes)",
            "ply_axes": "local NED of the dive origin: x north, y east, z down (m)",
            "local_frame": {"proj4": frame.proj4, "origin_lat_deg": frame.origin_lat_deg,
                            "origin_lon_deg": frame.origin_lon_deg},
            "vertical": "elevation = -NED z, relative to the origin's depth reference (sea surface)",
        }


def make_georef(frame: LocalFrame, epsg: int | None = None) -> Georef:
    """A georeference whose offset is the origin's CRS coordinates rounded to 100 m."""
    epsg = epsg or frame.utm_epsg()
    x, y = frame.to_crs(np.array([0.0]), np.array([0.0]), epsg)
    return Georef(int(epsg), (float(np.round(x[0], -2)), float(np.round(y[0], -2)), 0.0))


def ned_to_crs(vertices_ned: np.ndarray, frame: LocalFrame, georef: Georef) -> np.ndarray:
    """(N, 3) local NED -> (N, 3) (easting, northing, elevation) minus the offset."""
    x, y = frame.to_crs(vertices_ned[:, 0], vertices_ned[:, 1], georef.epsg)
    out = np.stack([x - georef.offset_xyz[0], y - georef.offset_xyz[1], -vertices_ned[:, 2] - georef.offset_xyz[2]], 1)
    return out


def ply_bytes(vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY of a mesh (float64 vertices keep millimetres at any coordinate), RGB uint8 colours."""
    n, m = len(vertices), len(triangles)
    vdt, fdt = _ply_records(colours is not None)
    v = np.empty(n, dtype=vdt)
    v["x"], v["y"], v["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if colours is not None:
        v["r"], v["g"], v["b"] = colours[:, 0], colours[:, 1], colours[:, 2]
    f = np.empty(m, dtype=fdt)
    f["n"] = 3
    f["i"] = triangles
    return _ply_header(n, m, colours is not None) + v.tobytes() + f.tobytes()


def _ply_records(colours: bool, coord: str = "double") -> tuple[np.dtype, np.dtype]:
    """The vertex and face records of our own PLY layout: float64 x y z (float32 with coord="float", as the
    simulator's terrain.ply) (+ uint8 r g b), then uchar 3 + 3 int32."""
    f = "<f8" if coord == "double" else "<f4"
    v = [("x", f), ("y", f), ("z", f)] + ([("r", "u1"), ("g", "u1"), ("b", "u1")] if colours else [])
    return np.dtype(v), np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def _ply_header(n_vertices: int, n_faces: int, colours: bool, coord: str = "double") -> bytes:
    """The header of our own PLY layout (ply_bytes, StreamingPlyWriter; _read_own_ply reads exactly this)."""
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {n_vertices}", f"property {coord} x",
             f"property {coord} y", f"property {coord} z"]
    if colours:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    lines += [f"element face {n_faces}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode()


def _read_own_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """The layout that ply_bytes and StreamingPlyWriter write (and the simulator's terrain.ply: float32, a comment),
    read straight into numpy; None for any other PLY.

    trimesh takes ~10 ms to load even a small PLY (its caches hash every array): the fuse and ortho stages read
    thousands of pair meshes."""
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


@dataclass
class TexturedPart:
    vertices_file: np.ndarray  # (N, 3) in the file's axes (OBJ: E, N, up minus offset)
    triangles: np.ndarray  # (M, 3)
    uv: np.ndarray  # (N, 2) OBJ convention (v up)
    atlas_png: bytes
    name: str


def obj_files(parts: list[TexturedPart], stem: str = "model") -> dict[str, bytes]:
    """{filename: bytes} of a multi-material OBJ: `<stem>.obj`, `<stem>.mtl` and one `<stem>_<part>.png` per part
    (in memory; the texture stage streams the same through StreamingObjWriter)."""
    buf = io.StringIO()
    out: dict[str, bytes] = {}
    with StreamingObjWriter(buf, stem) as w:
        for p in parts:
            out[w.add(p)] = p.atlas_png
    out[f"{stem}.mtl"] = w.mtl_text.encode()
    out[f"{stem}.obj"] = buf.getvalue().encode()
    return out


def prj_text(epsg: int) -> str:
    from pyproj import CRS

    return CRS.from_epsg(epsg).to_wkt(version="WKT1_ESRI")


def sidecar_json(georef: Georef, frame: LocalFrame) -> str:
    return json.dumps(georef.sidecar(frame), indent=2)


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


def _write_rows(out, fmt: str, rows: np.ndarray, chunk: int = 65536) -> None:
    """The text of np.savetxt(out, rows, fmt) (fmt % row, one line per row), formatted a block of rows at a time
    by one % operation: savetxt's Python loop per row took three quarters of the survey model's OBJ export."""
    rows = np.asarray(rows)
    for k in range(0, len(rows), chunk):
        block = rows[k:k + chunk]
        out.write((fmt + "\n") * len(block) % tuple(block.ravel().tolist()))


class StreamingObjWriter:
    """A multi-material OBJ written part by part (one `usemtl` and atlas PNG per cell), so the whole textured model
    is never in memory; the same file as obj_files() gives for the same parts. The caller makes the writes atomic:

        with atomic_path(obj) as tmp, StreamingObjWriter(tmp, "model") as w:
            for part in parts: png_name = w.add(part)   # write part.atlas_png as png_name beside the OBJ
        # then w.mtl_text as model.mtl
    """

    def __init__(self, path_or_file, stem: str = "model") -> None:
        self.stem = stem
        self._own = not hasattr(path_or_file, "write")
        self._out = open(path_or_file, "w", encoding="ascii") if self._own else path_or_file
        self._out.write(f"# seafloor textured model; see {stem}.crs.json for the CRS and offset\nmtllib {stem}.mtl\n")
        self._base = 1
        self._mtl: list[str] = []

    def __enter__(self) -> "StreamingObjWriter":
        return self

    def __exit__(self, *exc) -> None:
        if self._own:
            self._out.close()

    def add(self, p: TexturedPart) -> str:
        """Write one part; returns the file name its atlas PNG must have beside the OBJ."""
        png = f"{self.stem}_{p.name}.png"
        self._mtl.append(f"newmtl {p.name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {png}\n")
        self._out.write(f"o {p.name}\nusemtl {p.name}\n")
        _write_rows(self._out, "v %.4f %.4f %.4f", p.vertices_file)
        _write_rows(self._out, "vt %.6f %.6f", p.uv)
        f = p.triangles.astype(np.int64) + self._base
        _write_rows(self._out, "f %d/%d %d/%d %d/%d", np.repeat(f, 2, axis=1))
        self._base += len(p.vertices_file)
        return png

    @property
    def mtl_text(self) -> str:
        return "\n".join(self._mtl)


class StreamingGlbWriter:
    """A GLB (glTF 2.0 binary) written part by part: one mesh, material and PNG texture per part, in glTF axes
    (x east, y up, z south) minus the offset. The binary chunk is spooled to a temporary file beside the output and
    only the JSON (accessors, offsets) is kept in memory; trimesh's exporter needs the whole scene.
    A test checks it against trimesh's in-memory export of the same parts."""

    _FLOAT, _UINT = 5126, 5125
    _ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963

    def __init__(self, path) -> None:
        import tempfile

        self.path = str(path)
        self._bin = tempfile.TemporaryFile(dir=os.path.dirname(self.path) or ".")
        self._size = 0
        self.json: dict = {"asset": {"version": "2.0", "generator": "seafloor"}, "scene": 0, "scenes": [{"nodes": []}],
                           "nodes": [], "meshes": [], "materials": [], "textures": [], "images": [],
                           "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
                           "accessors": [], "bufferViews": [], "buffers": []}

    def __enter__(self) -> "StreamingGlbWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._bin.close()

    def _align(self) -> None:
        pad = (-self._size) % 4  # glTF wants every buffer view (and the chunk) on 4 bytes
        self._bin.write(b"\0" * pad)
        self._size += pad

    def _view(self, data: bytes, target: int | None = None) -> int:
        self._align()
        view = {"buffer": 0, "byteOffset": self._size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self._bin.write(data)
        self._size += len(data)
        self.json["bufferViews"].append(view)
        return len(self.json["bufferViews"]) - 1

    def _accessor(self, array: np.ndarray, component: int, kind: str, target: int, bounds: bool = False) -> int:
        acc = {"bufferView": self._view(np.ascontiguousarray(array).tobytes(), target), "componentType": component,
               "count": len(array), "type": kind}
        if bounds:
            acc["min"] = [float(x) for x in array.min(axis=0)]
            acc["max"] = [float(x) for x in array.max(axis=0)]
        self.json["accessors"].append(acc)
        return len(self.json["accessors"]) - 1

    def add(self, p: TexturedPart) -> None:
        if len(p.triangles) == 0:
            return
        v = np.asarray(p.vertices_file, float)
        gl = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1).astype(np.float32)
        uv = np.asarray(p.uv, float)
        tex = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1).astype(np.float32)  # glTF's v runs down the image
        j = self.json
        pos = self._accessor(gl, self._FLOAT, "VEC3", self._ARRAY_BUFFER, bounds=True)
        tc = self._accessor(tex, self._FLOAT, "VEC2", self._ARRAY_BUFFER)
        idx = self._accessor(np.asarray(p.triangles, np.uint32).ravel(), self._UINT, "SCALAR",
                             self._ELEMENT_ARRAY_BUFFER)
        j["images"].append({"bufferView": self._view(p.atlas_png), "mimeType": "image/png"})
        j["textures"].append({"sampler": 0, "source": len(j["images"]) - 1})
        j["materials"].append({"name": p.name, "doubleSided": True, "pbrMetallicRoughness": {
            "baseColorTexture": {"index": len(j["textures"]) - 1}, "metallicFactor": 0.0, "roughnessFactor": 1.0}})
        j["meshes"].append({"name": p.name, "primitives": [{"attributes": {"POSITION": pos, "TEXCOORD_0": tc},
                                                            "indices": idx, "material": len(j["materials"]) - 1}]})
        j["nodes"].append({"name": p.name, "mesh": len(j["meshes"]) - 1})
        j["scenes"][0]["nodes"].append(len(j["nodes"]) - 1)

    def close(self) -> None:
        import shutil
        import struct

        self._align()
        j = {k: v for k, v in self.json.items() if v != []}
        if self._size:
            j["buffers"] = [{"byteLength": self._size}]
        text = json.dumps(j, separators=(",", ":")).encode()
        text += b" " * ((-len(text)) % 4)
        total = 12 + 8 + len(text) + (8 + self._size if self._size else 0)
        with open(self.path, "wb") as out:
            out.write(struct.pack("<4sII", b"glTF", 2, total))
            out.write(struct.pack("<I4s", len(text), b"JSON") + text)
            if self._size:
                out.write(struct.pack("<I4s", self._size, b"BIN\0"))
                self._bin.seek(0)
                shutil.copyfileobj(self._bin, out, 1 << 22)
        self._bin.close()
