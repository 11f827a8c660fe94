"""The nav stages on a tiny simulated dive folder: every product written, readable, and close to the truth."""
import json

import numpy as np
import pytest

from core.trajectory import read_tum


@pytest.fixture(scope="module")
def tiny_dive(tmp_path_factory):
    import simulation

    root = tmp_path_factory.mktemp("dive") / "tiny"
    simulation.write_dive(root, "tiny", seed=0, progress=False)
    return root


def _ctx(root):
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import Context

    return Context(Dive(root), load_config("default", root))


def test_nav_stages_write_all_products(tiny_dive):
    from navigation import metrics
    from pipeline.nav_export import read_trajectory_csv
    from pipeline.stages_nav import dead_reckoning, slam_initial

    ctx = _ctx(tiny_dive)
    rep_dr = dead_reckoning(ctx)
    rep_slam = slam_initial(ctx)
    json.dumps(rep_dr, default=str), json.dumps(rep_slam, default=str)
    nav = ctx.dive.products / "nav"
    truth = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    for stem in ("dead_reckoning", "slam_initial"):
        tum = read_tum(nav / f"{stem}.tum")
        csv = read_trajectory_csv(nav / f"{stem}.csv")
        assert len(tum) == len(csv) == len(truth)
        np.testing.assert_allclose(tum.positions_xyz, csv.positions_xyz, atol=1e-5)
        assert csv.covariance is not None and np.all(np.linalg.eigvalsh(csv.covariance) > 0)
        gj = json.loads((nav / f"{stem}.geojson").read_text())
        lon, lat = gj["features"][0]["geometry"]["coordinates"][0]
        assert abs(lat - ctx.dive.spec.origin.latitude_deg) < 0.01 and abs(lon - ctx.dive.spec.origin.longitude_deg) < 0.01
        assert (nav / f"{stem}_stereo_pose_est.data").exists() and (nav / f"{stem}_vehicle_pose_est.data").exists()
        assert metrics.ate_m(tum, truth) < 3.0  # tiny dive: a few metres of start uncertainty at most
    assert (nav / "slam_initial_residuals.npz").exists()


def test_stages_list_is_well_formed():
    from pipeline.stages_nav import STAGES

    names = [s[0] for s in STAGES]
    assert names == ["dead_reckoning", "slam_initial"]
    for name, fn, inputs, outputs, section in STAGES:
        assert callable(fn) and section == "nav" and all(o.startswith("nav/") for o in outputs)


def test_compare_writes_table_plots_and_html(tiny_dive, tmp_path):
    from pipeline.commands.compare import _expand, compare, format_table
    from pipeline.stages_nav import dead_reckoning, slam_initial

    ctx = _ctx(tiny_dive)
    nav = ctx.dive.products / "nav"
    if not (nav / "slam_initial.csv").exists():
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
