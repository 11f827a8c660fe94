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
from pathlib import Path

import numpy as np

from pipeline.atomic import atomic_path
from pipeline.errors import CalibrationError
from pipeline.formats.acfr_calib import check_camera_matrix, check_rotation, rectify
from stereo.camera import StereoCalibration

logger = logging.getLogger(__name__)


def _node_to_py(node):
    """A cv2.FileNode -> plain Python (dict / list / float / str / ndarray for !!opencv-matrix)."""
    import cv2

    if node.isMap():
        try:
            if not node.getNode("dt").empty():
                return np.asarray(node.mat(), dtype=float)
        except cv2.error:
            pass
        return {k: _node_to_py(node.getNode(k)) for k in node.keys()}
    if node.isSeq():
        return [_node_to_py(node.at(i)) for i in range(node.size())]
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return node.real()
    return None


def _load_doc(path: Path) -> dict:
    """The file's top-level mapping, read with cv2.FileStorage (YAML or XML), else with PyYAML.

    OpenCV's YAML parser rejects some valid YAML (block lists indented at their key's level, as PyYAML writes them),
    and PyYAML rejects OpenCV's `%YAML:1.0` header and `!!opencv-matrix` tags; each covers the other's gap.
    """
    import cv2

    if not path.exists():
        raise CalibrationError(f"{path}: no such calibration file")
    why = ""
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if fs.isOpened():
                root = fs.root()
                return {k: _node_to_py(root.getNode(k)) for k in root.keys()}
        finally:
            fs.release()
    except (cv2.error, SystemError) as e:
        why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
    if path.suffix.lower() == ".xml":
        raise CalibrationError(f"{path}: cannot be read as an OpenCV FileStorage XML file ({why})")
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    _Loader.add_constructor("tag:yaml.org,2002:opencv-matrix",
                            lambda loader, node: loader.construct_mapping(node, deep=True))
    text = path.read_text(encoding="utf-8", errors="replace")
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        doc = yaml.load(text, Loader=_Loader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise CalibrationError(f"{path}{line}: neither OpenCV FileStorage nor YAML could read it "
                               f"({getattr(e, 'problem', e)})") from None
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: expected a mapping at the top level")
    return doc


def _mat(doc: dict, key: str, where: str, shape: tuple[int, ...] | None = None,
         required: bool = True) -> np.ndarray | None:
    """A matrix entry: !!opencv-matrix, {rows, cols, data}, a flat list or a list of rows."""
    v = doc.get(key) if isinstance(doc, dict) else None
    if v is None:
        if required:
            raise CalibrationError(f"{where}: missing")
        return None
    if isinstance(v, dict):
        if "data" not in v:
            raise CalibrationError(f"{where}: a mapping without 'data'; expected a matrix")
        v = v["data"]
    try:
        m = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: expected numbers, got {str(v)[:60]!r}") from None
    if shape is not None and m.size != int(np.prod(shape)):
        raise CalibrationError(f"{where}: has {m.size} values, expected {int(np.prod(shape))} "
                               f"({'x'.join(map(str, shape))})")
    return m.reshape(shape) if shape is not None else m.ravel()


def _int(doc: dict, key: str) -> int | None:
    v = doc.get(key) if isinstance(doc, dict) else None
    if v is None:
        return None
    try:
        return int(round(float(v)))
    except (TypeError, ValueError):
        return None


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


def read_opencv_intrinsics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """K_left, dist_left, K_right, dist_right from an OpenCV stereo_calib intrinsics.yml (M1 D1 M2 D2)."""
    path = Path(path)
    doc = _load_doc(path)
    out = {"K_left": _mat(doc, "M1", f"{path}: M1 (left camera matrix)", (3, 3)),
           "dist_left": _dist5(_mat(doc, "D1", f"{path}: D1 (left distortion)"), f"{path}: D1"),
           "K_right": _mat(doc, "M2", f"{path}: M2 (right camera matrix)", (3, 3)),
           "dist_right": _dist5(_mat(doc, "D2", f"{path}: D2 (right distortion)"), f"{path}: D2")}
    check_camera_matrix(out["K_left"], f"{path}: M1")
    check_camera_matrix(out["K_right"], f"{path}: M2")
    return out


def read_opencv_stereo_yaml(path: str | os.PathLike, *, extrinsics_path: str | os.PathLike | None = None,
                            image_size: tuple[int, int] | None = None) -> StereoCalibration:
    """Read a stereo calibration in the oplab (`left`/`right`/`extrinsics`) or OpenCV (M1 D1 M2 D2 R T) layout.

    Args:
        path: the YAML/XML file.
        extrinsics_path: where R and T are when not in `path` (default: extrinsics.yml/.yaml/.xml beside it).
        image_size: (width, height) px when the file does not say.
    Raises:
        CalibrationError naming the file and the missing or impossible entry.
    """
    path = Path(path)
    doc = _load_doc(path)
    if isinstance(doc.get("left"), dict):
        left, right, ext = doc["left"], doc.get("right"), doc.get("extrinsics")
        if not isinstance(right, dict) or not isinstance(ext, dict):
            raise CalibrationError(f"{path}: has 'left' but not 'right' and 'extrinsics' (oplab layout)")
        w, h = _int(left, "image_width"), _int(left, "image_height")
        wr, hr = _int(right, "image_width"), _int(right, "image_height")
        K1 = _mat(left, "camera_matrix", f"{path}: left.camera_matrix", (3, 3))
        D1 = _dist5(_mat(left, "distortion_coefficients", f"{path}: left.distortion_coefficients"),
                    f"{path}: left.distortion_coefficients")
        K2 = _mat(right, "camera_matrix", f"{path}: right.camera_matrix", (3, 3))
        D2 = _dist5(_mat(right, "distortion_coefficients", f"{path}: right.distortion_coefficients"),
                    f"{path}: right.distortion_coefficients")
        R = _mat(ext, "rotation_matrix", f"{path}: extrinsics.rotation_matrix", (3, 3))
        T = _mat(ext, "translation_vector", f"{path}: extrinsics.translation_vector", (3,))
        where_R = f"{path}: extrinsics.rotation_matrix"
    elif "M1" in doc:
        w, h = _int(doc, "image_width"), _int(doc, "image_height")
        wr = hr = None
        K1 = _mat(doc, "M1", f"{path}: M1", (3, 3))
        D1 = _dist5(_mat(doc, "D1", f"{path}: D1"), f"{path}: D1")
        K2 = _mat(doc, "M2", f"{path}: M2", (3, 3))
        D2 = _dist5(_mat(doc, "D2", f"{path}: D2"), f"{path}: D2")
        R = _mat(doc, "R", f"{path}: R", (3, 3), required=False)
        T = _mat(doc, "T", f"{path}: T", (3,), required=False)
        where_R = f"{path}: R"
        if R is None or T is None:
            R, T, where_R = _read_extrinsics(path, extrinsics_path)
    else:
        raise CalibrationError(f"{path}: expected either maps left/right/extrinsics (oplab) or M1 D1 M2 D2 R T "
                               "(OpenCV stereo_calib)")
    if w is None or h is None:
        if image_size is None:
            raise CalibrationError(f"{path}: no image_width/image_height; pass the image size (e.g. from the "
                                   "images) or add the two keys")
        w, h = image_size
    check_camera_matrix(K1, f"{path}: left camera matrix")
    check_camera_matrix(K2, f"{path}: right camera matrix")
    check_rotation(R, where_R)
    if not 0 < np.linalg.norm(T) <= 10:
        raise CalibrationError(f"{path}: baseline |T| = {np.linalg.norm(T):.4g}, expected 0 < |T| <= 10 m "
                               "(translation in metres)")
    size_r = (wr, hr) if wr and hr and (wr, hr) != (w, h) else None
    return StereoCalibration((w, h), K1, D1, K2, D2, R, T, image_size_right=size_r)


def _read_extrinsics(path: Path, extrinsics_path) -> tuple[np.ndarray, np.ndarray, str]:
    cands = [Path(extrinsics_path)] if extrinsics_path else \
        [path.with_name(n) for n in ("extrinsics.yml", "extrinsics.yaml", "extrinsics.xml")]
    for p in cands:
        if p.exists():
            doc = _load_doc(p)
            R = _mat(doc, "R", f"{p}: R (rotation left->right)", (3, 3))
            T = _mat(doc, "T", f"{p}: T (translation left->right, m)", (3,))
            return R, T, f"{p}: R"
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
