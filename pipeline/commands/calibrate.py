"""`seafloor calibrate IMAGES OUT`: stereo calibration from chessboard image pairs.

Writes OUT/stereo.calib (ACFR), OUT/stereo.yaml (OpenCV FileStorage, oplab left/right/extrinsics layout) and
OUT/calibration_report.json (per-view and total RMS, rejected views and why).
"""

from __future__ import annotations

import argparse
import logging
import re
from pathlib import Path

NAME = "calibrate"
HELP = "stereo calibration from chessboard image pairs -> ACFR .calib + OpenCV YAML"

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", metavar="IMAGES", help="folder holding the chessboard image pairs")
    parser.add_argument("out", metavar="OUT", help="folder for stereo.calib, stereo.yaml, calibration_report.json")
    parser.add_argument("--left", default="left*", help="glob of the left images (default left*; ACFR: *LC16.tif)")
    parser.add_argument("--right", default="right*", help="glob of the right images (default right*)")
    parser.add_argument("--pattern", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    parser.add_argument("--square-size-m", type=float, default=0.025, help="chessboard square edge (m)")
    parser.add_argument("--max-view-rms-px", type=float, default=1.0, help="reject views above this RMS")
    parser.add_argument("--bayer", default="", help="Bayer pattern of raw left images (e.g. rggb); default none")


def _pair_images(folder: Path, left_glob: str, right_glob: str) -> list[tuple[Path, Path]]:
    from core.errors import CalibrationError

    lefts = sorted(p for p in folder.glob(left_glob) if p.is_file())
    rights = sorted(p for p in folder.glob(right_glob) if p.is_file())
    if not lefts:
        raise CalibrationError(f"{folder}: no left images match {left_glob!r}")

    def key(p: Path) -> str:  # the name without the left/right token: left01.jpg ~ right01.jpg, ..._LC16 ~ _RC16
        return re.sub(r"(left|right|LC|RC)", "", p.name, flags=re.IGNORECASE)

    by_key = {key(p): p for p in rights}
    pairs = [(p, by_key[key(p)]) for p in lefts if key(p) in by_key]
    if not pairs:
        raise CalibrationError(f"{folder}: no right image ({right_glob!r}) pairs with any of {len(lefts)} left images")
    missing = [p.name for p in lefts if key(p) not in by_key]
    if missing:
        logger.warning("calibrate: %d left images have no right image, e.g. %s", len(missing), missing[0])
    return pairs


def _grey_u8(path: Path, bayer: str | None):
    import numpy as np

    from stereo.preprocess import load_raw_image, to_grey, to_uint8

    img = load_raw_image(path, bayer or None)
    return to_uint8(to_grey(img)) if img.dtype != np.uint8 else img


def run(args: argparse.Namespace) -> int:
    import json

    from core.atomic import atomic_write_text
    from core.errors import CalibrationError
    from core.formats.acfr_calib import write_acfr_calib
    from core.formats.opencv_yaml import write_opencv_stereo_yaml
    from stereo.calibration import calibrate_stereo
    from stereo.config import CalibrationConfig

    m = re.fullmatch(r"(\d+)x(\d+)", args.pattern)
    if not m:
        raise CalibrationError(f"--pattern {args.pattern!r}: expected COLSxROWS of inner corners, e.g. 9x6")
    cfg = CalibrationConfig(pattern_cols=int(m.group(1)), pattern_rows=int(m.group(2)),
                            square_size_m=args.square_size_m, max_view_rms_px=args.max_view_rms_px)
    folder = Path(args.images)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder")
    pairs = _pair_images(folder, args.left, args.right)
    views = [(lp.name, _grey_u8(lp, args.bayer), _grey_u8(rp, None)) for lp, rp in pairs]
    res = calibrate_stereo(views, cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_acfr_calib(out / "stereo.calib", res.calib, variant=57)
    write_opencv_stereo_yaml(out / "stereo.yaml", res.calib)
    atomic_write_text(out / "calibration_report.json", json.dumps(res.summary(), indent=2) + "\n")
    for name, (el, er) in res.view_rms_px.items():
        logger.info("  %-24s left %.3f px  right %.3f px", name, el, er)
    for name, why in res.rejected.items():
        logger.info("  %-24s rejected: %s", name, why)
    logger.info("calibrate: %d/%d views, RMS %.3f px, baseline %.2f mm -> %s", len(res.view_rms_px), len(pairs),
                res.rms_px, 1000 * res.calib.baseline_m, out)
    return 0
