"""The nav stages on a tiny simulated dive folder: every product written, readable, and close to the truth."""
import json

import numpy as np
import pytest

from core.trajectory import read_tum


@pytest.fixture(scope="module")
def products(tmp_path_factory):
    """The products folder of these tests (the session's tiny dive is shared: nothing is written into it)."""
    return tmp_path_factory.mktemp("nav_products")


def _ctx(root, products):
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import Context

    return Context(Dive(root, products), load_config("default", root))


def test_nav_stages_write_all_products(tiny_dive, products):
    from navigation import metrics
    from pipeline.nav_export import read_trajectory_csv
    from pipeline.stages_nav import dead_reckoning, slam_initial

    ctx = _ctx(tiny_dive, products)
    rep_dr = dead_reckoning(ctx)
    rep_slam = slam_initial(ctx)
    json.dumps(rep_dr, default=str), json.dumps(rep_slam, default=str)
    dive = ctx.dive
    truth = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    for name, rep in (("dead_reckoning", rep_dr), ("slam_initial", rep_slam)):
        tum = read_tum(dive.trajectory(name, "tum"))
        csv = read_trajectory_csv(dive.trajectory(name, "csv"))
        assert len(tum) == len(csv) == len(truth)
        np.testing.assert_allclose(tum.positions_xyz, csv.positions_xyz, atol=1e-5)
        assert csv.covariance is not None and np.all(np.linalg.eigvalsh(csv.covariance) > 0)
        gj = json.loads(dive.trajectory(name, "geojson").read_text())
        lon, lat = gj["features"][0]["geometry"]["coordinates"][0]
        assert abs(lat - dive.spec.origin.latitude_deg) < 0.01 and abs(lon - dive.spec.origin.longitude_deg) < 0.01
        for fmt in ("stereo_pose_est", "vehicle_pose_est"):
            assert dive.trajectory(name, fmt).exists()
            assert str(dive.trajectory(name, fmt).relative_to(dive.products)) in rep["outputs"]
        assert metrics.ate_m(tum, truth) < 3.0  # tiny dive: a few metres of start uncertainty at most
    assert dive.path("slam_initial_residuals").exists()


def test_stages_list_is_well_formed():
    from pipeline.config import load_config, settings_dict
    from pipeline.dive import LAYOUT
    from pipeline.stages_nav import STAGES

    names = [s[0] for s in STAGES]
    assert names == ["dead_reckoning", "slam_initial"]
    cfg = load_config("default")
    for name, fn, inputs, outputs, settings in STAGES:
        assert callable(fn) and all(LAYOUT[o].startswith("nav/") for o in outputs)
        # each pattern names a setting of the nav section; the metrics' settings are evaluate's alone
        read = settings_dict(cfg, settings)
        assert read and all(k.startswith("nav.") for k in read)
        assert "nav.rpe_distance_m" not in read and "nav.crossover_radius_m" not in read


def test_compare_writes_table_plots_and_html(tiny_dive, products, tmp_path):
    from pipeline.commands.compare import _expand
    from pipeline.nav_compare import compare, format_table
    from pipeline.stages_nav import dead_reckoning, slam_initial

    ctx = _ctx(tiny_dive, products)
    nav = ctx.dive.trajectory("slam_initial", "csv").parent
    if not ctx.dive.trajectory("slam_initial", "csv").exists():
        dead_reckoning(ctx)
        slam_initial(ctx)
    res = compare(_expand([str(nav)]), tiny_dive / "truth" / "camera_poses.tum", tmp_path / "cmp")
    assert set(res["table"]) == {"dead_reckoning", "slam_initial"}
    assert "ate_aligned_m" in res["table"]["slam_initial"]
    names = {p.split("/")[-1] for p in res["figures"]}
    assert {"tracks.png", "position_difference.png", "uncertainty.png", "innovations.png"} <= names
    for f in res["figures"]:
        assert open(f, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    html = open(res["html"]).read()
    assert "<table>" in html and "tracks.png" in html and "<html" not in html
    assert "slam_initial" in format_table(res["table"])


def test_compare_cli_rejects_missing_file(tmp_path):
    from pipeline.commands.compare import _expand
    from core.errors import SensorDataError

    with pytest.raises(SensorDataError, match="no such trajectory"):
        _expand([str(tmp_path / "nope.tum")])
