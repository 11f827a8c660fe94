"""`seafloor check DIVE [--out DIR]`: validate a dive and print what it holds (sensors, images, calibration,
problems with file:line)."""

from __future__ import annotations

import argparse
import logging

NAME = "check"
HELP = "validate a dive: sensors (count, rate, span, gaps), images, calibration, problems with file:line"

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dive", metavar="DIVE", help="the dive folder (nothing is written)")
    parser.add_argument("--out", metavar="DIR",
                        help="the products folder: its dive.yaml (from `seafloor init DIVE --out DIR`) is used "
                             "before DIVE/dive.yaml")
    parser.add_argument("--pairs", type=int, default=3, metavar="N",
                        help="measure the rectification error on SIFT matches of N image pairs (0: skip; default 3)")
    parser.add_argument("--json", metavar="FILE", help="also write the findings as JSON to FILE (outside the dive)")


def run(args: argparse.Namespace) -> int:
    import json

    from pipeline.inspect_dive import check_dive, format_check

    res = check_dive(args.dive, n_image_pairs=args.pairs, out=args.out)
    print(format_check(res))
    if args.json:
        from core.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(res.to_dict(), indent=2, default=float) + "\n")
    return 0 if res.ok else 1
