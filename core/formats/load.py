"""Load a dive's navigation and calibration as dive.yaml describes them (dispatch on the formats it names)."""

from __future__ import annotations

import logging
from pathlib import Path

from core.measurements import ImagePairs, NavMeasurements, ReadReport
from core.dive_spec import DiveSpec
from core.errors import DiveLayoutError, SensorDataError
from core.camera import StereoCalibration

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp")


def raw_nav_files(dive_root: Path, spec: DiveSpec) -> list[Path]:
    """The ACFR logs of a dive: dive.yaml's nav.files, else every dRAWLOGS*/*.RAW.auv (and *.RAW.auv at the top)."""
    dive_root = Path(dive_root)
    if spec.nav.files:
        return [dive_root / f for f in spec.nav.files]
    found = sorted(dive_root.glob("dRAWLOGS*/*.RAW.auv")) + sorted(dive_root.glob("*.RAW.auv"))
    if not found:
        raise DiveLayoutError(f"{dive_root}: dive.yaml names no nav.files and there is no dRAWLOGS*/*.RAW.auv")
    return found


def list_image_files(folder: Path) -> list[str]:
    """Image file names in `folder` (not recursive), sorted."""
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def list_acfr_images(folder: Path, max_pair_dt_s: float, offset_s: float = 0.0,
                     report: ReadReport | None = None) -> tuple[ImagePairs, list[str]]:
    """Pair the ACFR-named images of a folder by their name times (+ offset). Other image names are counted."""
    from core.formats.acfr_images import is_acfr_image_name, pair_images, parse_acfr_image_name

    names = []
    for n in list_image_files(folder):
        if is_acfr_image_name(n):
            names.append(n)
        elif report is not None:
            report.add("image name not in ACFR layout (ignored)", str(folder / n))
    stamps = {n: parse_acfr_image_name(n)[0] + offset_s for n in names}
    return pair_images(names, max_pair_dt_s, stamps_s=stamps)


def load_images(dive_root: Path, spec: DiveSpec, report: ReadReport | None = None) -> ImagePairs:
    """Stereo pairs from the image folder: ACFR names paired by time, or the native images.csv."""
    from core.formats.native import read_native_images

    folder = Path(dive_root) / spec.images.folder
    if spec.images.format == "rosbag":  # the bag reader pairs them; here only when the topics are not named
        raise DiveLayoutError(f"{folder}: dive.yaml names no ros.image_left / ros.image_right topics")
    if spec.images.format == "native":
        for p in (folder / "images.csv", Path(dive_root) / _native_folder(spec) / "images.csv"):
            if p.exists():
                return read_native_images(p, spec.time_offsets_s.images, report)
        raise DiveLayoutError(f"{folder / 'images.csv'}: no such file (images.format: native lists the pairs there)")
    if not folder.is_dir():
        raise DiveLayoutError(f"{folder}: no such image folder (dive.yaml images.folder)")
    pairs, unpaired = list_acfr_images(folder, spec.images.max_pair_dt_s, spec.time_offsets_s.images, report)
    if report is not None:
        for n in unpaired:
            report.add("unpaired image", str(folder / n))
    return pairs


def bag_files(dive_root: Path, spec: DiveSpec) -> list[Path]:
    """The bags of a rosbag dive: dive.yaml's nav.files (bags, or folders of bags), else the images.folder bag."""
    from core.formats.rosbag import is_bag

    dive_root = Path(dive_root)
    named = [dive_root / f for f in spec.nav.files] or [dive_root / spec.images.folder]
    out: list[Path] = []
    for p in named:
        if is_bag(p):
            out.append(p)
        elif p.is_dir():
            out += sorted(q for q in p.iterdir() if is_bag(q))
        else:
            raise DiveLayoutError(f"{p}: no such bag (dive.yaml nav.files: .bag files or ROS 2 bag folders)")
    if not out:
        raise DiveLayoutError(f"{', '.join(map(str, named))}: no ROS bag in it (dive.yaml nav.files)")
    return out


def _native_folder(spec: DiveSpec) -> str:
    return spec.nav.files[0] if spec.nav.files else "nav"


def load_nav(dive_root: Path, spec: DiveSpec) -> NavMeasurements:
    """All navigation measurements of a dive, with the image pairs; `nav.report` says what was skipped.

    Images come from the log's VIS lines when it has them (ACFR), else from the image folder (or images.csv).
    """
    dive_root = Path(dive_root)
    if spec.nav.format == "acfr_raw":
        from core.formats.acfr_raw import read_raw_auv

        nav, report = read_raw_auv(raw_nav_files(dive_root, spec), spec, max_pair_dt_s=spec.images.max_pair_dt_s)
    elif spec.nav.format == "native":
        from core.formats.native import read_native_nav

        nav, report = read_native_nav(dive_root / _native_folder(spec), spec)
    elif spec.nav.format == "rosbag":
        from core.formats.rosbag import read_rosbag_nav

        nav, report = read_rosbag_nav(bag_files(dive_root, spec), spec)
    elif spec.nav.format == "oplab":
        from core.formats.oplab import read_oplab_nav

        nav, report = read_oplab_nav(dive_root, spec)
    else:  # the schema's Literal keeps this out, but a hand-built spec might not
        raise DiveLayoutError(f"nav.format {spec.nav.format!r} is not one of acfr_raw, native, oplab, rosbag")
    if nav.images is None or len(nav.images) == 0:
        if nav.images is not None:
            report.add("VIS lines gave no stereo pair; pairs taken from the image folder's names", str(dive_root))
        try:
            nav.images = load_images(dive_root, spec, report)
        except DiveLayoutError as e:
            logger.warning("load_nav: no image pairs (%s)", e)
            nav.images = None
    nav.report = report
    if report.counts:
        logger.info("load_nav: skipped or flagged: %s",
                    "; ".join(f"{k}: {v} (e.g. {report.examples[k][0]})" for k, v in sorted(report.counts.items())))
    if len(nav.dvl.stamp_s) == 0 and len(nav.depth.stamp_s) == 0:
        raise SensorDataError(f"{dive_root}: no DVL and no depth readings in the navigation logs")
    return nav


def load_calibration(dive_root: Path, spec: DiveSpec) -> StereoCalibration:
    """The stereo calibration that dive.yaml names (ACFR .calib or OpenCV YAML)."""
    path = Path(dive_root) / spec.calibration.file
    if spec.calibration.format == "camera_info":
        from core.formats.rosbag import read_camera_info_calibration

        return read_camera_info_calibration([path], spec.ros)
    if spec.calibration.format == "acfr_calib":
        from core.formats.acfr_calib import read_acfr_calib

        return read_acfr_calib(path)
    from core.formats.opencv_yaml import read_opencv_stereo_yaml

    return read_opencv_stereo_yaml(path, image_size=_first_image_size(Path(dive_root) / spec.images.folder))


def _first_image_size(folder: Path) -> tuple[int, int] | None:
    names = list_image_files(folder)
    if not names:
        return None
    import cv2

    img = cv2.imread(str(folder / names[0]), cv2.IMREAD_UNCHANGED)
    return None if img is None else (int(img.shape[1]), int(img.shape[0]))
