"""Georeferenced mesh exports: local NED -> a projected CRS (UTM of the dive origin by default, any EPSG by option).

* `model.ply`: local NED (x north, y east, z down, m), vertex colours; for tests, MeshLab and CloudCompare
  (core.formats.ply).
* `model.obj` (+ `.mtl`, one atlas PNG per cell): projected CRS, z up, vertices relative to an offset.
* `model.glb`: the same in glTF axes (x east, y up, z south), relative to the same offset.
* `model.crs.json` and `model.prj` beside them: the CRS (EPSG and WKT), the offset, the axes and the local frame.
Large projected coordinates (UTM northings ~ 6e6 m) lose centimetres in float32 (glTF), hence the offset: a point's
CRS coordinates are the file's coordinates plus the offset (as in the .xyz/.prj conventions of photogrammetry tools).

These functions take arrays and return bytes/text, or stream them to a file the caller names; the stage makes the
writes atomic through core.atomic.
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


def _write_rows(out, fmt: str, rows: np.ndarray, chunk: int = 65536) -> None:
    """The text of np.savetxt(out, rows, fmt) (fmt % row, one line per row), formatted a block of rows at a time
    by one % operation: savetxt's Python loop per row dominated the OBJ export of a survey-sized model
    (docs/performance.md)."""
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
