"""`seafloor process DIVE`: every stage in order, each skipped when fresh; resumable and parallel on Dask."""

from __future__ import annotations

import argparse
import logging

NAME = "process"
HELP = "run the whole pipeline on a dive (resumable; parallel on Dask)"
DESCRIPTION = """Run every stage on DIVE: check, colour model, dead reckoning, initial SLAM, stereo pairs, loop
closures, bundle adjustment, per-pair meshes, fusion, texturing, LOD, ortho/bathymetry and the report. Stages whose
inputs and settings have not changed are skipped, so running the same command again after an interruption finishes
the job. `seafloor stages` lists the stage names for --from/--to."""

logger = logging.getLogger(__name__)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="DIR", help="products folder (default DIVE/products)")
    parser.add_argument("--preset", default="default", help="processing preset from configs/ (default: default)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override one setting, e.g. --set mesh.voxel_size_m=0.01 (repeatable)")
    parser.add_argument("--from", dest="start", metavar="STAGE", help="first stage to run")
    parser.add_argument("--to", dest="stop", metavar="STAGE", help="last stage to run")
    parser.add_argument("--force", action="store_true", help="redo the selected stages even when fresh")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on an existing Dask cluster")
    parser.add_argument("--workers", type=int, default=None,
                        help="local Dask worker processes (default: one per core; 1 = serial, no Dask)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dive", metavar="DIVE", help="dive folder (with dive.yaml; see `seafloor init`)")
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from pipeline.runner import process_dive

    process_dive(args.dive, out=args.out, preset=args.preset, overrides=args.overrides, start=args.start,
                 stop=args.stop, force=args.force, scheduler=args.scheduler, workers=args.workers)
    return 0
