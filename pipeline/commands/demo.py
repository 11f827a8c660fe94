"""`seafloor demo [DIR]`: simulate the built-in demo dive and process it, end to end."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

NAME = "demo"
HELP = "simulate the built-in demo dive and process it (the README's first command)"

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", nargs="?", default="seafloor-demo", metavar="DIR",
                        help="where to write the dive and its products (default ./seafloor-demo)")
    parser.add_argument("--sim-preset", default="demo", help="simulation preset (tiny, demo, survey)")
    parser.add_argument("--seed", type=int, default=1, help="simulation seed")
    from pipeline.commands.process import add_common_arguments

    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import time

    from pipeline.cli import main as cli_main
    from pipeline.dive import Dive
    from pipeline.runner import process_dive

    dive = Path(args.dir)
    t0 = time.perf_counter()
    if not (dive / "dive.yaml").exists():
        logger.info("demo: simulating the %s dive into %s", args.sim_preset, dive)
        rc = cli_main(["simulate", "--preset", args.sim_preset, "--seed", str(args.seed), str(dive)])
        if rc:
            return rc
    else:
        logger.info("demo: %s already holds a dive; processing it (delete the folder to simulate anew)", dive)
    process_dive(str(dive), out=args.out, preset=args.preset, overrides=args.overrides, start=args.start,
                 stop=args.stop, force=args.force, scheduler=args.scheduler, workers=args.workers)
    report = Dive(dive, args.out).path("report", make_parent=False)
    logger.info("demo: done in %.0f s; open %s", time.perf_counter() - t0, report)
    return 0
