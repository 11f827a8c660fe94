"""`seafloor init DIVE [--out DIR]`: detect what a folder of raw dive data holds and write a commented dive.yaml."""

from __future__ import annotations

import argparse
import logging

NAME = "init"
HELP = "detect the raw data of a dive folder and write a commented dive.yaml to review"
DESCRIPTION = """Detect the navigation logs, images, calibration, origin (mission.cfg) and lever arms (an oplab
vehicle.yaml in DIVE or beside it) of DIVE, measure the images' white level, and write a commented dive.yaml to
review: DIVE/dive.yaml, or DIR/dive.yaml with --out DIR (the products folder), which is how a read-only dive is
described; then pass the same --out DIR to `seafloor check` and `seafloor process`. Besides ACFR and native dives it
recognises an oplab dive (mission.yaml with nav_standard.json) and ROS 1/2 bags (DIVE a bag folder, or holding bags),
whose topic mapping, camera_info calibration and static-TF lever arms it writes into dive.yaml (docs/formats.md)."""

logger = logging.getLogger(__name__)


def _origin(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LAT,LON in degrees, e.g. -33.84,151.26") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"{text!r}: latitude must be in [-90, 90], longitude in [-180, 180]")
    return lat, lon


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dive", metavar="DIVE", help="the dive folder (raw data; nothing but dive.yaml is written)")
    parser.add_argument("--out", metavar="DIR",
                        help="write DIR/dive.yaml (the products folder) instead of DIVE/dive.yaml; required when "
                             "DIVE is read-only")
    parser.add_argument("--origin", type=_origin, metavar="LAT,LON",
                        help="origin of the local frame, when there is no mission.cfg or GPS fix with lat/lon")
    parser.add_argument("--vehicle", metavar="FILE",
                        help="oplab vehicle.yaml with the lever arms (default: DIVE/vehicle.yaml, else one beside DIVE)")
    parser.add_argument("--name", help="dive name (default: the folder name)")
    parser.add_argument("--force", action="store_true", help="write over an existing dive.yaml")


def run(args: argparse.Namespace) -> int:
    from pipeline.inspect_dive import printable, init_dive

    out, det = init_dive(args.dive, origin=args.origin, force=args.force, name=args.name, out=args.out,
                         vehicle=args.vehicle)
    for n in det.notes:
        logger.info("  %s", printable(n, 400))
    if det.levels is not None:
        logger.info("  images: white level %s (REVIEW), black level %g; %s", det.levels.white_level,
                    det.levels.black_level, printable(det.levels.white_note, 400))
    then = f"seafloor check {args.dive}" + (f" --out {args.out}" if args.out else "")
    logger.info("init: wrote %s (origin from %s); review it, then run `%s`", out, printable(det.origin_source), then)
    return 0
