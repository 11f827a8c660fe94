"""`seafloor init DIVE`: detect what a folder of raw dive data holds and write a commented dive.yaml."""

from __future__ import annotations

import argparse
import logging

NAME = "init"
HELP = "detect the raw data of a dive folder and write a commented dive.yaml to review"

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
    parser.add_argument("dive", metavar="DIVE", help="the dive folder (raw data; only dive.yaml is written)")
    parser.add_argument("--origin", type=_origin, metavar="LAT,LON",
                        help="origin of the local frame, when there is no mission.cfg or GPS fix with lat/lon")
    parser.add_argument("--name", help="dive name (default: the folder name)")
    parser.add_argument("--force", action="store_true", help="write over an existing dive.yaml")


def run(args: argparse.Namespace) -> int:
    from pipeline.inspect_dive import init_dive

    out, det = init_dive(args.dive, origin=args.origin, force=args.force, name=args.name)
    for n in det.notes:
        logger.info("  %s", n)
    logger.info("init: wrote %s (origin from %s); review it, then run `seafloor check %s`", out,
                det.origin_source, args.dive)
    return 0
