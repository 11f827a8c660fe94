"""`seafloor compare A B [--truth T] [--out DIR]`: metrics table and plots of navigation solutions side by side."""

from __future__ import annotations

import argparse
import logging


NAME = "compare"
HELP = "compare navigation solutions (TUM or CSV): metrics table, track/difference/uncertainty/innovation plots"

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("solutions", nargs="+", metavar="TRAJ",
                        help="trajectory files (nav/<stem>.tum or .csv; a .csv carries covariances); a dive's "
                             "products/nav folder compares every solution in it")
    parser.add_argument("--truth", metavar="T", help="true camera poses (TUM), e.g. <dive>/truth/camera_poses.tum")
    parser.add_argument("--out", metavar="DIR", help="where to write the PNGs and compare.html (default: "
                                                     "<folder of the first solution>/compare)")
    parser.add_argument("--loop-closures", metavar="CSV", help="stereo/loop_closures.csv for links and the "
                                                                "registration-error histogram (default: beside)")


def _expand(paths: list[str]) -> list:
    """The trajectory files named, a folder standing for its .tum files in the pipeline's order."""
    from pathlib import Path

    from core.errors import SensorDataError
    from pipeline.dive import TRAJECTORIES

    out = []
    for s in paths:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.tum"))
            found.sort(key=lambda q: (TRAJECTORIES.index(q.stem) if q.stem in TRAJECTORIES else 99, q.stem))
            if not found:
                raise SensorDataError(f"{p}: no .tum trajectories in this folder")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise SensorDataError(f"{p}: no such trajectory file")
    return out


def run(args: argparse.Namespace) -> int:
    from core.errors import SeafloorError
    from pipeline.nav_compare import compare, format_table

    paths = _expand(args.solutions)
    if len(paths) < 1:
        raise SeafloorError("compare: give at least one trajectory")
    res = compare(paths, args.truth, args.out, args.loop_closures)
    print(format_table(res["table"]))
    for f in res["figures"]:
        print(f"wrote {f}")
    print(f"wrote {res['html']}")
    return 0
