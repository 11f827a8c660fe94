"""Survey planner: spacing from footprint and overlap, coverage, turns, exports; `seafloor plan`; light imports."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from simulation.config import SurveyConfig
from simulation.survey import Footprint, footprint_at, plan_geojson, plan_survey

FP = footprint_at(2.0, 2 * math.atan(680 / 1720), 2 * math.atan(512 / 1720))


def test_footprint_of_the_sirius_camera_at_2m():
    assert FP.across_m == pytest.approx(1.58, abs=0.01) and FP.along_m == pytest.approx(1.19, abs=0.01)


@pytest.mark.parametrize("overlap", [0.1, 0.3, 0.5])
def test_line_spacing_from_footprint_and_overlap_covers_the_area(overlap):
    cfg = SurveyConfig(length_m=20, width_m=15, lines=0, side_overlap=overlap, cross_lines=False)
    plan = plan_survey(cfg, FP)
    assert plan.line_spacing_m <= FP.across_m * (1 - overlap) + 1e-9
    n_lines = int(np.sum(np.array(plan.leg_kind) == "line"))
    assert n_lines == math.ceil((15 - FP.across_m) / (FP.across_m * (1 - overlap))) + 1
    c = plan.coverage
    assert c["covered_fraction"] == pytest.approx(1.0, abs=0.005)
    assert c["side_overlap"] >= overlap - 1e-9
    # Neighbouring swaths overlap by about the wanted fraction, so "seen twice" grows with it.
    assert c["covered_twice_fraction"] == pytest.approx(c["side_overlap"] * (n_lines - 1) * FP.across_m / 15, abs=0.06)


def test_sparse_grid_coverage_and_cross_lines():
    plain = plan_survey(SurveyConfig(length_m=12, width_m=12, lines=4, cross_lines=False), FP)
    grid = plan_survey(SurveyConfig(length_m=12, width_m=12, lines=4, cross_lines=True), FP)
    assert plain.line_spacing_m == pytest.approx(3.0)
    assert plain.coverage["covered_fraction"] == pytest.approx(4 * FP.across_m / 12, abs=0.03)
    assert grid.coverage["covered_fraction"] > plain.coverage["covered_fraction"] + 0.2
    assert grid.coverage["covered_twice_fraction"] > 0.1  # the crossings
    assert sum(k == "cross" for k in grid.leg_kind) == 4 and sum(k == "line" for k in grid.leg_kind) == 4


def test_path_is_smooth_and_turns_with_the_radius():
    plan = plan_survey(SurveyConfig(length_m=12, width_m=12, lines=4, turn_radius_m=1.0), FP)
    path = plan.path()
    s = np.linspace(0, path.length_m, 20000)
    pos, head = path.sample(s)
    ds = s[1] - s[0]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.allclose(step, ds, rtol=1e-6)  # unit speed in arc length: no jumps at arc ends
    # Heading is continuous and the tightest curvature is 1 / turn radius.
    dh = np.abs(np.diff(np.unwrap(head)))
    assert dh.max() <= ds / 1.0 * 1.001
    # Path length = waypoint polyline minus what each corner's arc cuts: 2 r tan(theta / 2) - r theta (r = 1 m).
    d = np.diff(plan.waypoints_ne, axis=0)
    a = np.arctan2(d[:, 1], d[:, 0])
    theta = np.abs(np.angle(np.exp(1j * np.diff(a))))
    cut = np.sum(2 * np.tan(theta / 2) - theta)
    assert path.length_m == pytest.approx(plan.length_m - cut, rel=1e-6)


def test_square_loop_overlaps_itself():
    plan = plan_survey(SurveyConfig(pattern="square", length_m=2.4, width_m=2.4, turn_radius_m=1.0,
                                    loop_overrun_m=0.8), FP)
    pos, _ = plan.path().sample(np.array([0.0, plan.path().length_m]))
    assert np.linalg.norm(pos[1] - pos[0]) == pytest.approx(0.8, abs=1e-6)
    assert plan.waypoints_ne[0] == pytest.approx(plan.waypoints_ne[4])


def test_geojson_and_csv_exports(tmp_path):
    from core.geo import LocalFrame

    plan = plan_survey(SurveyConfig(length_m=10, width_m=6, lines=0, cross_lines=False), FP)
    frame = LocalFrame(-14.1, 121.8)
    gj = plan_geojson(plan, frame.to_lat_lon)
    kinds = [f["geometry"]["type"] for f in gj["features"]]
    assert kinds[:2] == ["Polygon", "LineString"] and kinds.count("Point") == len(plan.waypoints_ne)
    lon, lat = np.array(gj["features"][1]["geometry"]["coordinates"]).T
    n, e = frame.to_north_east(lat, lon)
    np.testing.assert_allclose(np.column_stack([n, e]), plan.waypoints_ne, atol=1e-3)
    assert gj["features"][0]["properties"]["covered_fraction"] == plan.coverage["covered_fraction"]
    from pipeline.cli import main

    assert main(["-q", "plan", str(tmp_path / "p"), "--area", "10x6", "--lines", "0", "--no-cross-lines",
                 "--set", "origin_latitude_deg=-14.1", "--set", "origin_longitude_deg=121.8"]) == 0
    rows = (tmp_path / "p" / "plan.csv").read_text().splitlines()
    assert rows[0].startswith("index,kind,line,north_m,east_m,latitude_deg,longitude_deg")
    assert len(rows) == 1 + len(plan.waypoints_ne)
    assert json.loads((tmp_path / "p" / "plan.geojson").read_text())["type"] == "FeatureCollection"


def test_bad_plan_input():
    from pipeline.cli import main

    with pytest.raises(ValueError, match="must be positive"):
        plan_survey(SurveyConfig(length_m=0), Footprint(1.2, 1.5))
    assert main(["-q", "plan", "/nonexistent-never-written", "--area", "10by6"]) == 1


def test_simulate_and_plan_commands_import_nothing_heavy():
    code = ("import sys, pipeline.commands.simulate, pipeline.commands.plan, simulation, simulation.config, "
            "simulation.presets; heavy = [m for m in ('open3d', 'cv2', 'gtsam', 'rasterio') if m in sys.modules]; "
            "print(heavy); sys.exit(1 if heavy else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_polygon_coverage_of_known_squares():
    from simulation.survey import polygon_coverage

    area = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)  # 2 m north x 1 m east
    sq = lambda n0, e0, s: np.array([[n0, e0], [n0 + s, e0], [n0 + s, e0 + s], [n0, e0 + s]])  # noqa: E731
    c = polygon_coverage(area, [sq(0, 0, 1), sq(1, 0, 1)], cell_m=0.01)
    assert c["covered_fraction"] == pytest.approx(1.0, abs=0.01) and c["in_two_or_more_images_fraction"] < 0.01
    c = polygon_coverage(area, [sq(0, 0, 1), sq(0.5, 0, 1)], cell_m=0.01)
    assert c["covered_fraction"] == pytest.approx(0.75, abs=0.01)
    assert c["in_two_or_more_images_fraction"] == pytest.approx(0.25, abs=0.01)


def test_realised_coverage_of_a_dense_lawnmower():
    import simulation
    from simulation.dive import realised_coverage

    sim = simulation.simulate_nav("demo", 0, {"survey": {"length_m": 6, "width_m": 5, "lines": 0, "side_overlap": 0.3,
                                                         "cross_lines": False}})
    assert sim.plan.coverage["covered_fraction"] == pytest.approx(1.0, abs=0.01)
    c = realised_coverage(sim)
    assert c["covered_fraction"] > 0.97  # the images really cover what the plan promised
    assert c["in_two_or_more_images_fraction"] > 0.9  # 2 Hz at 0.5 m/s: ~80 % forward overlap
