"""`seafloor simulate --preset tiny|demo|survey|reef|habitats|mosaic|slope|nav4h|dive1k|dive5k|dive4h OUT`: write a synthetic Sirius-style dive with ground truth."""

from __future__ import annotations

import argparse
import logging

NAME = "simulate"
HELP = "write a synthetic ACFR-layout dive with ground truth (presets tiny, demo, survey, reef, habitats, mosaic, slope, nav4h, dive1k, dive5k, dive4h)"
DESCRIPTION = (
    "Simulate a Sirius-style AUV dive over a synthetic reef: terrain, survey plan, vehicle motion, navigation "
    "sensors (DVL, depth, compass with deviation, USBL, GPS) and ray-traced stereo images, written in the ACFR "
    "layout (RAW.auv, .calib, 16-bit TIFFs, dive.yaml) with the truth in OUT/truth/. Re-running into the same "
    "folder with the same settings resumes an interrupted run. See docs/simulation.md.")

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="dive folder to write (new or empty, or a partial run to resume)")
    parser.add_argument("--preset", default="tiny", help="tiny (~42 pairs, 340x256), demo (12x12 m grid, ~480 "
                        "pairs, 680x512), survey (40x40 m, ~1230 pairs, 1360x1024), reef, habitats, mosaic (5 "
                        "strips, near-flat), slope (altitude 1.6-3.3 m), nav4h (4 h, no images), dive1k, dive5k, "
                        "dive4h (the scale benchmark: ~1,180, ~5,650 and ~26,700 pairs at 340x256)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (the dive is deterministic for a seed)")
    parser.add_argument("--no-images", action="store_true", help="navigation and truth only; no rendering")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting, e.g. survey.length_m=20, noise.enabled=false, area_m=20, lines=3, "
                             "resolution=680x512 (repeatable; keys in docs/simulation.md)")
    parser.add_argument("--workers", type=int, default=None, help="render processes (default: the preset's)")
    parser.add_argument("--layout", default="acfr", choices=("acfr", "rosbag2", "rosbag2-sqlite3", "rosbag1", "oplab"),
                        help="how the dive is written: ACFR (default), a ROS 2 bag (MCAP, or sqlite3), a ROS 1 bag, "
                             "or an oplab dive (simulation/writers_ros.py, writers_oplab.py); truth/ either way")


def run(args: argparse.Namespace) -> int:
    from simulation.dive_writer import write_dive
    from simulation.presets import parse_set

    import json
    from pathlib import Path

    layout = getattr(args, "layout", "acfr")
    target = Path(args.out)
    if layout != "acfr" and target.exists() and any(target.iterdir()):
        raise SystemExit(f"seafloor simulate: {target} exists and is not empty (--layout {layout} writes a new dive)")
    import contextlib
    import tempfile

    if layout != "acfr":
        target.resolve().parent.mkdir(parents=True, exist_ok=True)
    with (tempfile.TemporaryDirectory(prefix=".acfr-", dir=target.resolve().parent) if layout != "acfr"
          else contextlib.nullcontext(None)) as tmp:
        # other layouts are converted from the ACFR dive, which holds every reading the simulator made
        out = write_dive(args.out if tmp is None else Path(tmp) / "dive", args.preset, args.seed,
                         parse_set(args.overrides), images=False if args.no_images else None, workers=args.workers,
                         progress=logging.getLogger().getEffectiveLevel() <= logging.INFO
                         and not getattr(args, "quiet", False))
        cov = json.loads((Path(out) / "truth" / "coverage.json").read_text(encoding="utf-8"))
        if layout == "oplab":
            from simulation.writers_oplab import write_oplab_dive

            out = write_oplab_dive(out, target)
        elif layout != "acfr":
            from simulation.writers_ros import write_rosbag_dive

            write_rosbag_dive(out, target, {"rosbag2": "mcap", "rosbag2-sqlite3": "sqlite3",
                                            "rosbag1": "rosbag1"}[layout])
            out = target
    if layout != "acfr":
        print(f"{layout} dive written to {out}; run `seafloor init {out}` to describe it")
    plan, real = cov["predicted_by_plan"], cov["realised_by_images"]
    print(f"simulated dive written to {out}: {real['n_footprints']} stereo pairs, {plan['path_length_m']:.0f} m of "
          f"survey track, {real['covered_fraction']:.0%} of the area imaged (plan predicted "
          f"{plan['covered_fraction']:.0%}); truth in {Path(out) / 'truth'}")
    return 0
