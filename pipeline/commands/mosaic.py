"""`seafloor mosaic IMAGES OUT`: a seabed mosaic from images alone (no navigation needed)."""

from __future__ import annotations

import argparse
import logging

NAME = "mosaic"
HELP = "a mosaic from a folder of images alone (camera-only; navigation optional)"
DESCRIPTION = """Mosaic the images of IMAGES (file names in time order; TIFF, PNG or JPEG of any bit depth, grey,
colour, or a Bayer mosaic with --bayer) into OUT: SIFT links between temporal neighbours and between overlapping
frames of other strips, one robust least-squares alignment of every frame (similarity by default), exposure gains
and multi-band blending. Writes the mosaic (PNG, or a tiled TIFF when large), transforms.csv (each frame's
transform into the mosaic, or why it was left out), match_graph.png and mosaic.json. With --nav (frame positions) or
--scale, the mosaic is drawn north-up and also written as a GeoTIFF in a local transverse Mercator at --origin.
See docs/mosaic.md."""

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", metavar="IMAGES", help="folder of images, names in time order")
    parser.add_argument("out", metavar="OUT", help="output folder (made if missing)")
    parser.add_argument("--calibration", metavar="FILE",
                        help="camera calibration (ACFR .calib or OpenCV/oplab YAML; the left camera) to undistort")
    parser.add_argument("--bayer", metavar="PATTERN", help="raw Bayer mosaic images: rggb, bggr, grbg or gbrg")
    parser.add_argument("--white-level", type=float, metavar="DN",
                        help="the camera's white level (4095 for a 12-bit camera in 16-bit files)")
    parser.add_argument("--nav", metavar="FILE",
                        help="navigation: TUM (stamp x y z qx qy qz qw, x north, y east) or CSV with a time column "
                             "(ts, stamp_s or time) and x, y (north, east); frames need times (ACFR names or --fps)")
    parser.add_argument("--fps", type=float, help="frame rate: frame k is at --start-time + k / fps")
    parser.add_argument("--start-time", type=float, default=0.0, metavar="S", help="time of the first frame (s)")
    parser.add_argument("--scale", type=float, metavar="M_PER_PX", help="ground size of a pixel of the first frame")
    parser.add_argument("--origin", metavar="LAT,LON",
                        help="origin of the GeoTIFF's local transverse Mercator (write --origin=-33.84,151.26 for a "
                             "southern latitude)")
    parser.add_argument("--plan", metavar="LxB",
                        help="the survey as L frames per strip and B strips, alternate strips flown back: links "
                             "between strips are looked for where the plan puts frames side by side")
    parser.add_argument("--model", choices=["similarity", "affine", "homography"], help="per-frame transform")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="a mosaic setting, e.g. --set mosaic.n_features=2000 (repeatable; docs/mosaic.md)")
    parser.add_argument("--workers", type=int, default=2, help="threads for features and matching (default 2)")


def _plan(text: str):
    from core.errors import ConfigError
    from mosaic.build import Plan

    try:
        a, b = text.lower().split("x")
        plan = Plan(int(a), int(b))
    except ValueError:
        raise ConfigError(f"--plan {text!r}: expected LxB, e.g. 40x5 (40 frames per strip, 5 strips)") from None
    if plan.frames_per_strip < 1 or plan.strips < 1:
        raise ConfigError(f"--plan {text!r}: L and B must be at least 1")
    return plan


def _camera(path: str, first_image):
    from pathlib import Path

    import numpy as np

    from core.formats.acfr_calib import read_acfr_calib
    from core.formats.opencv_yaml import read_opencv_stereo_yaml

    p = Path(path)
    cal = read_acfr_calib(p) if p.suffix.lower() == ".calib" else read_opencv_stereo_yaml(p)
    K = cal.K_left.copy()
    h, w = first_image.shape[:2]
    if cal.image_size != (w, h):  # a calibration of the full sensor used on smaller images
        sx, sy = w / cal.image_size[0], h / cal.image_size[1]
        K[0] *= sx
        K[1] *= sy
        logger.info("mosaic: calibration of %dx%d scaled to the %dx%d images", *cal.image_size, w, h)
    return K, np.asarray(cal.dist_left, float)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    import numpy as np

    from core.dataclass_yaml import from_dict, merge, parse_set, to_dict
    from core.errors import ConfigError
    from mosaic.config import MosaicConfig
    from pipeline.dive import LAYOUT
    from core.formats.positions import read_positions
    from pipeline.stages_mosaic import folder_frames, make_mosaic
    from stereo.preprocess import Levels

    values = {}
    for item in args.overrides:
        key, sep, _ = item.partition("=")
        if not key.startswith("mosaic.") or not sep:
            raise ConfigError(f"--set {item!r}: expected mosaic.KEY=VALUE")
    sets = parse_set(args.overrides) if args.overrides else {}
    values = sets.get("mosaic", {})
    if args.model:
        values["model"] = args.model
    cfg = from_dict(MosaicConfig, merge(to_dict(MosaicConfig()), values), "mosaic") if values else MosaicConfig()
    levels = Levels(0.0, args.white_level) if args.white_level else None
    src = folder_frames(Path(args.images), args.bayer, levels)
    if args.fps:
        src.stamps_s = args.start_time + np.arange(len(src.names)) / args.fps
    if args.calibration:
        src.camera = _camera(args.calibration, src.load(0))
    nav = read_positions(Path(args.nav)) if args.nav else None
    if nav is not None and src.stamps_s is None:
        raise ConfigError("--nav needs the frames' times: ACFR image names, or --fps (and --start-time)")
    crs = None
    if nav is not None or args.scale:
        from core.geo import LocalFrame

        lat, lon = 0.0, 0.0
        if args.origin:
            try:
                lat, lon = (float(v) for v in args.origin.split(","))
            except ValueError:
                raise ConfigError(f"--origin {args.origin!r}: expected LAT,LON in degrees") from None
        else:
            logger.warning("mosaic: no --origin; the GeoTIFF's local transverse Mercator is at 0 N, 0 E")
        crs = LocalFrame(lat, lon).proj4
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = ["mosaic_image", "mosaic_tiff", "mosaic_geotiff", "mosaic_transforms", "mosaic_graph_png",
             "mosaic_summary"]
    paths = {n: out / Path(LAYOUT[n]).name for n in names}
    plan = _plan(args.plan) if args.plan else None

    def progress(step, k, n):
        if k == n or k % 50 == 0:
            logger.info("mosaic: %s %d/%d", step, k, n)

    summary = make_mosaic(src, cfg, paths, plan=plan, nav=nav, scale_m_per_px=args.scale, crs=crs,
                          workers=max(1, args.workers), progress=progress)
    print(f"mosaic: {summary['summary']}")
    for name, why in list(summary["skipped"].items())[:10]:
        print(f"  left out: {name}: {why}")
    if "navigation" in summary and "rms_m" in summary["navigation"]:
        n = summary["navigation"]
        print(f"frame motion against the navigation: {n['frames']} frames, {n['m_per_px'] * 1000:.2f} mm/px, "
              f"RMS {n['rms_m']:.3f} m over a {n['track_m']:.2f} m track")
    print(f"products in {out}: {summary['image']['path']}, {paths['mosaic_transforms'].name}, "
          f"{paths['mosaic_graph_png'].name}, {paths['mosaic_summary'].name}"
          + (f", {paths['mosaic_geotiff'].name}" if "geotiff" in summary else ""))
    _ = dataclasses
    return 0
