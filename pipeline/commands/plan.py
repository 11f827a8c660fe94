"""`seafloor plan OUT`: plan a lawnmower (or grid) survey and export waypoints with the coverage it predicts."""

from __future__ import annotations

import argparse
import logging

NAME = "plan"
HELP = "plan a lawnmower/grid survey over L x B: waypoints as CSV and GeoJSON with predicted coverage"
DESCRIPTION = (
    "Plan a survey over an L x B rectangle at a given altitude: line spacing from the camera footprint and the "
    "wanted side overlap (or a fixed number of lines), optional cross lines, tangent-arc turns. Writes "
    "OUT/plan.csv and OUT/plan.geojson (lat/lon from the origin) and prints the predicted coverage.")

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="folder to write plan.csv and plan.geojson into")
    parser.add_argument("--preset", default="demo", help="start from a simulate preset's survey (default demo)")
    parser.add_argument("--area", metavar="LxB", help="area in metres, e.g. 40x25 (L along the first lines)")
    parser.add_argument("--altitude", type=float, metavar="M", help="altitude of the camera above the seafloor")
    parser.add_argument("--side-overlap", type=float, metavar="F", help="wanted side overlap, e.g. 0.3 (with lines 0)")
    parser.add_argument("--lines", type=int, metavar="N", help="number of lines each way (0: from the overlap)")
    parser.add_argument("--heading", type=float, metavar="DEG", help="heading of the first lines (deg from north)")
    parser.add_argument("--no-cross-lines", action="store_true", help="a plain lawnmower, no cross lines")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="any simulate setting, e.g. survey.turn_radius_m=2 or origin_latitude_deg=-14.1")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from core.atomic import atomic_write_text
    from core.dataclass_yaml import merge
    from core.errors import ConfigError
    from core.geo import LocalFrame
    from simulation.camera import field_of_view_rad
    from simulation.presets import make_config, parse_set
    from simulation.survey import footprint_at, plan_csv_text, plan_geojson_text, plan_survey

    survey: dict = {}
    if args.area:
        try:
            L, B = (float(v) for v in args.area.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--area {args.area!r}: expected LxB in metres, e.g. 40x25") from None
        survey.update(length_m=L, width_m=B)
    for key, value in (("altitude_m", args.altitude), ("side_overlap", args.side_overlap), ("lines", args.lines),
                       ("line_heading_deg", args.heading)):
        if value is not None:
            survey[key] = value
    if args.no_cross_lines:
        survey["cross_lines"] = False
    cfg = make_config(args.preset, merge({"survey": survey}, parse_set(args.overrides)))
    hfov, vfov = field_of_view_rad(cfg.camera)
    plan = plan_survey(cfg.survey, footprint_at(cfg.survey.altitude_m, hfov, vfov), cfg.vehicle.speed_mps)
    frame = LocalFrame(cfg.origin_latitude_deg, cfg.origin_longitude_deg)
    out = Path(args.out)
    atomic_write_text(out / "plan.csv", plan_csv_text(plan, frame.to_lat_lon))
    atomic_write_text(out / "plan.geojson", plan_geojson_text(plan, frame.to_lat_lon))
    c = plan.coverage
    print(f"plan: {cfg.survey.pattern} {cfg.survey.length_m:g} x {cfg.survey.width_m:g} m at {plan.altitude_m:g} m "
          f"altitude: footprint {c['footprint_across_m']:.2f} x {c['footprint_along_m']:.2f} m, line spacing "
          f"{c['line_spacing_m']:.2f} m (side overlap {c['side_overlap']:.0%}), {c['n_waypoints']} waypoints, "
          f"{c['path_length_m']:.0f} m, {c['duration_s'] / 60:.1f} min at {cfg.vehicle.speed_mps:g} m/s")
    print(f"  predicted coverage: {c['covered_fraction']:.1%} seen, {c['covered_twice_fraction']:.1%} seen twice "
          f"or more; wrote {out / 'plan.csv'} and {out / 'plan.geojson'}")
    logger.debug("plan coverage: %s", json.dumps(c))
    return 0
