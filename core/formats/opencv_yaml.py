"""OpenCV FileStorage stereo calibration (YAML or XML), in the two layouts seen in the field.

* oplab layout: maps `left` and `right` (image_width, image_height, camera_name, camera_matrix,
  distortion_coefficients, rectification_matrix, projection_matrix) and `extrinsics` (rotation_matrix,
  translation_vector, fundamental_matrix, essential_matrix).
* OpenCV stereo_calib sample layout: M1 D1 M2 D2 (intrinsics.yml) and R T R1 R2 P1 P2 Q (extrinsics.yml), either
  in one file or split across intrinsics.yml / extrinsics.yml in the same folder. The image size is not stored
  there; pass it, or add `image_width` / `image_height` keys.

Extrinsics follow OpenCV: X_right = R X_left + T, T in metres.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np

from core.atomic import atomic_path
from core.errors import CalibrationError
from core.formats.acfr_calib import rectify
from core.formats.calib_checks import check_stereo
from core.formats.textio import load_yaml, read_text
from core.camera import StereoCalibration

logger = logging.getLogger(__name__)


class _Doc(dict):
    """A mapping that knows the line of each of its keys (1-based), for errors that name the line."""

    def __init__(self, *args, lines: dict | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lines = lines or {}


def _line(doc, key: str) -> int | None:
    return getattr(doc, "lines", {}).get(key)


def _at(path: Path, doc, key: str) -> str:
    line = _line(doc, key)
    return f"{path}:{line}" if line else str(path)


def _node_to_py(node, lines: list[str], start: int):
    """A cv2.FileNode -> plain Python (_Doc / list / float / str / ndarray for !!opencv-matrix). `lines` and `start`
    (0-based) find each key's line in an XML text: the first `<key` at or after its parent's line."""
    import cv2

    if node.isMap():
        try:
            if not node.getNode("dt").empty():
                return np.asarray(node.mat(), dtype=float)
        except cv2.error:
            pass
        out = _Doc()
        for k in node.keys():
            at = next((i for i in range(start, len(lines)) if re.search(rf"<{re.escape(k)}[\s>/]", lines[i])), start)
            out.lines[k] = at + 1
            out[k] = _node_to_py(node.getNode(k), lines, at)
        return out
    if node.isSeq():
        return [_node_to_py(node.at(i), lines, start) for i in range(node.size())]
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return node.real()
    return None


def _yaml_loader():
    """A SafeLoader whose mappings are _Docs, accepting OpenCV's `!!opencv-matrix` (and other opencv-) tags."""
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    def mapping(loader, node, suffix=None):
        if not isinstance(node, yaml.MappingNode):
            raise yaml.constructor.ConstructorError(None, None, f"expected a mapping, found {node.id}",
                                                    node.start_mark)
        doc = _Doc()
        yield doc
        doc.update(loader.construct_mapping(node, deep=True))
        doc.lines = {k.value: k.start_mark.line + 1 for k, _ in node.value if isinstance(k, yaml.ScalarNode)}

    _Loader.add_constructor("tag:yaml.org,2002:map", mapping)
    _Loader.add_multi_constructor("tag:yaml.org,2002:opencv-", lambda loader, suffix, node: mapping(loader, node))
    return _Loader


def _load_doc(path: Path) -> _Doc:
    """The file's top-level mapping: YAML read with PyYAML (accepting OpenCV's `%YAML:1.0` header and
    `!!opencv-matrix` tags), XML with cv2.FileStorage.

    OpenCV's YAML parser is not used: it rejects valid YAML (block lists indented at their key's level, as PyYAML
    writes them), and in opencv-python 5.1 its parse errors corrupt memory (the process aborts later).
    """
    # Checked before any parser sees the file: OpenCV's binding frees memory twice after a non-UTF-8 key, and its
    # C parser stops at a NUL.
    text = read_text(path, CalibrationError, "calibration file")
    if path.suffix.lower() == ".xml" or text.lstrip().startswith("<?xml"):
        import cv2

        fs = cv2.FileStorage()
        try:
            if not fs.open(str(path), cv2.FILE_STORAGE_READ):
                raise CalibrationError(f"{path}: cannot be read as an OpenCV FileStorage XML file")
            doc = _node_to_py(fs.root(), text.splitlines(), 0)
        except cv2.error as e:
            why = str(e).strip().splitlines()[-1] if str(e).strip() else "parse error"
            raise CalibrationError(f"{path}: cannot be read as an OpenCV FileStorage XML file ({why})") from None
        except RecursionError:
            raise CalibrationError(f"{path}: cannot be read as an OpenCV FileStorage XML file (nested too "
                                   "deeply)") from None
        finally:
            fs.release()
    else:
        first, _, rest = text.partition("\n")
        if first.startswith("%YAML:"):
            text = "\n" + rest  # keep the line numbers
        doc = load_yaml(text, path, CalibrationError, _yaml_loader(), "neither OpenCV FileStorage nor YAML could read it")
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: expected a mapping at the top level")
    return doc


def _mat(path: Path, doc, key: str, name: str, shape: tuple[int, ...] | None = None,
         required: bool = True) -> np.ndarray | None:
    """A matrix entry: !!opencv-matrix, {rows, cols, data}, a flat list or a list of rows."""
    v = doc.get(key) if isinstance(doc, dict) else None
    where = f"{_at(path, doc, key)}: {name}"
    if v is None:
        if required:
            raise CalibrationError(f"{where}: missing")
        return None
    if isinstance(v, dict):
        if "data" not in v:
            raise CalibrationError(f"{where}: a mapping without 'data'; expected a matrix")
        dt = v.get("dt")
        v = v["data"]
    else:
        dt = None
    try:
        m = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{where}: expected numbers, got {str(v)[:60]!r}") from None
    if dt == "f":  # a float32 matrix: the values OpenCV itself would read
        m = m.astype(np.float32).astype(float)
    if shape is not None and m.size != int(np.prod(shape)):
        raise CalibrationError(f"{where}: has {m.size} values, expected {int(np.prod(shape))} "
                               f"({'x'.join(map(str, shape))})")
    return m.reshape(shape) if shape is not None else m.ravel()


def _size(path: Path, doc, name: str) -> tuple[float, float] | None:
    """(image_width, image_height) as numbers, None when the file has neither; validated by check_stereo."""
    w, h = (doc.get(k) if isinstance(doc, dict) else None for k in ("image_width", "image_height"))
    if w is None and h is None:
        return None
    out = []
    for k, x in (("image_width", w), ("image_height", h)):
        if isinstance(x, bool) or not isinstance(x, (int, float, str)):
            raise CalibrationError(f"{_at(path, doc, k)}: {name}{k}: {x!r} is not a positive integer")
        try:
            out.append(float(x))
        except (TypeError, ValueError):
            raise CalibrationError(f"{_at(path, doc, k)}: {name}{k}: {x!r} is not a positive integer") from None
    return out[0], out[1]


def _dist5(d: np.ndarray, where: str) -> np.ndarray:
    d = np.asarray(d, dtype=float).ravel()
    if len(d) < 4:
        raise CalibrationError(f"{where}: has {len(d)} distortion coefficients, expected 4, 5 or more "
                               "(k1 k2 p1 p2 [k3 ...])")
    if len(d) > 5 and np.any(np.abs(d[5:]) > 0):
        logger.warning("%s: %d distortion coefficients; only k1 k2 p1 p2 k3 are used", where, len(d))
    out = np.zeros(5)
    out[: min(5, len(d))] = d[:5]
    return out


def _locator(where: dict[str, tuple]):
    """locate(part, i) for check_stereo: the line of the key holding the part (width/height for a size)."""
    def locate(part: str, i: int) -> int | None:
        doc, key = where.get(part, (None, None))
        if isinstance(key, tuple):
            key = key[min(i, len(key) - 1)]
        return _line(doc, key) if key else None
    return locate


def read_opencv_intrinsics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """K_left, dist_left, K_right, dist_right from an OpenCV stereo_calib intrinsics.yml (M1 D1 M2 D2)."""
    path = Path(path)
    doc = _load_doc(path)
    out = {"K_left": _mat(path, doc, "M1", "M1 (left camera matrix)", (3, 3)),
           "dist_left": _dist5(_mat(path, doc, "D1", "D1 (left distortion)"), f"{_at(path, doc, 'D1')}: D1"),
           "K_right": _mat(path, doc, "M2", "M2 (right camera matrix)", (3, 3)),
           "dist_right": _dist5(_mat(path, doc, "D2", "D2 (right distortion)"), f"{_at(path, doc, 'D2')}: D2")}
    size = _size(path, doc, "")
    parts = {"left.K": out["K_left"], "right.K": out["K_right"], "left.dist": out["dist_left"],
             "right.dist": out["dist_right"], "left.size": size}
    where = {"left.K": (doc, "M1"), "right.K": (doc, "M2"), "left.dist": (doc, "D1"), "right.dist": (doc, "D2"),
             "left.size": (doc, ("image_width", "image_height"))}
    check_stereo(path, parts, locate=_locator(where),
                 labels={"left.K": "M1", "right.K": "M2", "left.dist": "D1", "right.dist": "D2", "left.size": ""})
    return out


def looks_like_stereo_yaml(path: str | os.PathLike) -> bool:
    """Whether a YAML file holds a stereo calibration in one of the layouts read_opencv_stereo_yaml reads (a sniff of
    its first 20 kB, for init's search of a dive folder; the reader checks it properly)."""
    try:
        head = Path(path).read_text(encoding="utf-8", errors="replace")[:20000]
    except OSError:
        return False
    return ("camera_matrix" in head and "extrinsics" in head) or ("M1" in head and "D1" in head)


def read_opencv_stereo_yaml(path: str | os.PathLike, *, extrinsics_path: str | os.PathLike | None = None,
                            image_size: tuple[int, int] | None = None) -> StereoCalibration:
    """Read a stereo calibration in the oplab (`left`/`right`/`extrinsics`) or OpenCV (M1 D1 M2 D2 R T) layout.

    Args:
        path: the YAML/XML file.
        extrinsics_path: where R and T are when not in `path` (default: extrinsics.yml/.yaml/.xml beside it).
        image_size: (width, height) px when the file does not say.
    Raises:
        CalibrationError naming the file, the line of the key, and the missing or impossible entry.
    """
    path = Path(path)
    doc = _load_doc(path)
    size_keys = ("image_width", "image_height")
    if isinstance(doc.get("left"), dict):
        left, right, ext = doc["left"], doc.get("right"), doc.get("extrinsics")
        if not isinstance(right, dict) or not isinstance(ext, dict):
            raise CalibrationError(f"{path}: has 'left' but not 'right' and 'extrinsics' (oplab layout)")
        size, size_r = _size(path, left, "left."), _size(path, right, "right.")
        K1 = _mat(path, left, "camera_matrix", "left.camera_matrix", (3, 3))
        D1 = _dist5(_mat(path, left, "distortion_coefficients", "left.distortion_coefficients"),
                    f"{_at(path, left, 'distortion_coefficients')}: left.distortion_coefficients")
        K2 = _mat(path, right, "camera_matrix", "right.camera_matrix", (3, 3))
        D2 = _dist5(_mat(path, right, "distortion_coefficients", "right.distortion_coefficients"),
                    f"{_at(path, right, 'distortion_coefficients')}: right.distortion_coefficients")
        R = _mat(path, ext, "rotation_matrix", "extrinsics.rotation_matrix", (3, 3))
        T = _mat(path, ext, "translation_vector", "extrinsics.translation_vector", (3,))
        where = {"left.size": (left, size_keys), "right.size": (right, size_keys),
                 "left.K": (left, "camera_matrix"), "right.K": (right, "camera_matrix"),
                 "left.dist": (left, "distortion_coefficients"), "right.dist": (right, "distortion_coefficients"),
                 "R": (ext, "rotation_matrix"), "t": (ext, "translation_vector")}
        labels = {"left.size": "left", "right.size": "right", "left.K": "left.camera_matrix",
                  "right.K": "right.camera_matrix", "left.dist": "left.distortion_coefficients",
                  "right.dist": "right.distortion_coefficients", "R": "extrinsics.rotation_matrix",
                  "t": "extrinsics.translation_vector"}
        ext_path = path
    elif "M1" in doc:
        size, size_r = _size(path, doc, ""), None
        K1 = _mat(path, doc, "M1", "M1", (3, 3))
        D1 = _dist5(_mat(path, doc, "D1", "D1"), f"{_at(path, doc, 'D1')}: D1")
        K2 = _mat(path, doc, "M2", "M2", (3, 3))
        D2 = _dist5(_mat(path, doc, "D2", "D2"), f"{_at(path, doc, 'D2')}: D2")
        R = _mat(path, doc, "R", "R", (3, 3), required=False)
        T = _mat(path, doc, "T", "T", (3,), required=False)
        ext, ext_path = doc, path
        if R is None or T is None:
            R, T, ext, ext_path = _read_extrinsics(path, extrinsics_path)
        where = {"left.size": (doc, size_keys), "left.K": (doc, "M1"), "right.K": (doc, "M2"),
                 "left.dist": (doc, "D1"), "right.dist": (doc, "D2"), "R": (ext, "R"), "t": (ext, "T")}
        labels = {"left.size": "", "left.K": "M1", "right.K": "M2", "left.dist": "D1", "right.dist": "D2",
                  "R": "R", "t": "T"}
    else:
        raise CalibrationError(f"{path}: expected either maps left/right/extrinsics (oplab) or M1 D1 M2 D2 R T "
                               "(OpenCV stereo_calib)")
    if size is None:
        if image_size is None:
            raise CalibrationError(f"{path}: no image_width/image_height; pass the image size (e.g. from the "
                                   "images) or add the two keys")
        size = image_size
        where.pop("left.size")
    parts = {"left.size": size, "right.size": size_r, "left.K": K1, "right.K": K2, "left.dist": D1,
             "right.dist": D2}
    check_stereo(path, parts, locate=_locator(where), labels=labels)
    # R and T may come from the extrinsics file: their errors name that file.
    check_stereo(ext_path, {"R": R, "t": T}, locate=_locator(where), labels=labels)
    w, h = int(size[0]), int(size[1])
    wr, hr = (int(size_r[0]), int(size_r[1])) if size_r is not None else (w, h)
    return StereoCalibration((w, h), K1, D1, K2, D2, R, T,
                             image_size_right=(wr, hr) if (wr, hr) != (w, h) else None)


def _read_extrinsics(path: Path, extrinsics_path) -> tuple[np.ndarray, np.ndarray, _Doc, Path]:
    cands = [Path(extrinsics_path)] if extrinsics_path else \
        [path.with_name(n) for n in ("extrinsics.yml", "extrinsics.yaml", "extrinsics.xml")]
    for p in cands:
        if p.exists():
            doc = _load_doc(p)
            R = _mat(p, doc, "R", "R (rotation left->right)", (3, 3))
            T = _mat(p, doc, "T", "T (translation left->right, m)", (3,))
            return R, T, doc, p
    raise CalibrationError(f"{path}: has intrinsics (M1 D1 M2 D2) but no R and T, and no extrinsics file "
                           f"({', '.join(str(c) for c in cands)}); expected R and T of X_right = R X_left + T")


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def write_opencv_stereo_yaml(path: str | os.PathLike, calib: StereoCalibration, layout: str = "oplab",
                             left_name: str = "left", right_name: str = "right") -> None:
    """Write `calib` as OpenCV FileStorage (atomically; XML for a .xml path, else YAML) in the `oplab` or `opencv`
    (M1 D1 M2 D2 R T R1 R2 P1 P2 Q) layout."""
    import cv2

    if layout not in ("oplab", "opencv"):
        raise ValueError(f"layout must be 'oplab' or 'opencv', got {layout!r}")
    R1, R2, P1, P2, Q = rectify(calib)
    E = _skew(calib.right_t_left_m) @ calib.right_R_left
    F = np.linalg.inv(calib.K_right).T @ E @ np.linalg.inv(calib.K_left)
    F = F / F[2, 2] if abs(F[2, 2]) > 1e-12 else F
    w, h = calib.image_size
    wr, hr = calib.image_size_right or calib.image_size
    fmt = cv2.FILE_STORAGE_FORMAT_XML if str(path).lower().endswith(".xml") else cv2.FILE_STORAGE_FORMAT_YAML
    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | fmt)
        try:
            if layout == "oplab":
                for key, name, (cw, ch), K, D, Rr, P in (
                        ("left", left_name, (w, h), calib.K_left, calib.dist_left, R1, P1),
                        ("right", right_name, (wr, hr), calib.K_right, calib.dist_right, R2, P2)):
                    fs.startWriteStruct(key, cv2.FILE_NODE_MAP)
                    fs.write("image_width", int(cw))
                    fs.write("image_height", int(ch))
                    fs.write("camera_name", name)
                    fs.write("camera_matrix", np.asarray(K, dtype=float))
                    fs.write("distortion_coefficients", np.asarray(D, dtype=float).reshape(1, -1))
                    fs.write("rectification_matrix", np.asarray(Rr, dtype=float))
                    fs.write("projection_matrix", np.asarray(P, dtype=float))
                    fs.endWriteStruct()
                fs.startWriteStruct("extrinsics", cv2.FILE_NODE_MAP)
                fs.write("rotation_matrix", calib.right_R_left)
                fs.write("translation_vector", calib.right_t_left_m.reshape(3, 1))
                fs.write("fundamental_matrix", F)
                fs.write("essential_matrix", E)
                fs.endWriteStruct()
            else:
                fs.write("image_width", int(w))
                fs.write("image_height", int(h))
                for key, val in (("M1", calib.K_left), ("D1", calib.dist_left.reshape(1, -1)),
                                 ("M2", calib.K_right), ("D2", calib.dist_right.reshape(1, -1)),
                                 ("R", calib.right_R_left), ("T", calib.right_t_left_m.reshape(3, 1)),
                                 ("R1", R1), ("R2", R2), ("P1", P1), ("P2", P2), ("Q", Q)):
                    fs.write(key, np.asarray(val, dtype=float))
        finally:
            fs.release()
