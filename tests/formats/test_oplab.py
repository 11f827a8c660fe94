"""oplab_pipeline dives (core.formats.oplab): mission.yaml, nav_standard.json records, camera folders, vehicle.yaml,
the processed-CSV writer; malformed records are counted with their line, never fatal alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import DiveLayoutError, SensorDataError
from tests.formats.conftest import T0, make_nav, write_acfr_dive

MISSION_V1 = """version: 1
origin: {latitude: -33.84, longitude: 151.26, coordinate_reference_system: wgs84, date: 2024/05/12}
velocity: {format: phins, filepath: nav/phins/, filename: x.txt, timezone: utc, timeoffset: 0.0}
image:
  format: acfr_standard
  timezone: utc
  timeoffset: 0.25
  cameras:
    - {name: LC, type: bayer_rggb, bit_depth: 12, path: image/r1/i1_cv}
    - {name: RC, type: grayscale, bit_depth: 12, path: image/r1/i1_cv}
"""


def _records(n: int = 20) -> list[dict]:
    recs = []
    for i in range(n):
        t = T0 + 0.2 * i
        recs.append({"epoch_timestamp": t, "epoch_timestamp_dvl": t, "class": "measurement", "sensor": "phins",
                     "frame": "body", "category": "velocity",
                     "data": [{"x_velocity": 0.5, "x_velocity_std": 0.1}, {"y_velocity": 0.01 * i,
                                                                           "y_velocity_std": 0.1},
                              {"z_velocity": -0.02, "z_velocity_std": 0.1}]})
        recs.append({"epoch_timestamp": t, "epoch_timestamp_dvl": t, "class": "measurement", "category": "altitude",
                     "frame": "body", "data": [{"altitude": 2.0 + 0.01 * i, "altitude_std": 0.02}]})
        recs.append({"epoch_timestamp": t + 0.05, "class": "measurement", "category": "orientation", "frame": "body",
                     "data": [{"heading": 359.0 + i, "heading_std": 1}, {"roll": 1.0, "roll_std": 0.1},
                              {"pitch": -2.0, "pitch_std": 0.1}]})
        recs.append({"epoch_timestamp": t + 0.1, "epoch_timestamp_depth": t + 0.1, "class": "measurement",
                     "category": "depth", "frame": "inertial", "data": [{"depth": 30.0 + 0.1 * i, "depth_std": 0.01}]})
        if i % 5 == 0:
            recs.append({"epoch_timestamp": t, "class": "measurement", "category": "usbl", "frame": "inertial",
                         "data_ship": [{"latitude": 0}, {"longitude": 0}, {"northings": -5.0}, {"eastings": 3.0}],
                         "data_target": [{"latitude": 0, "latitude_std": 1}, {"longitude": 0, "longitude_std": 1},
                                         {"northings": 1.0 * i, "northings_std": 1},
                                         {"eastings": -1.0 * i, "eastings_std": 1},
                                         {"depth": 30.0, "depth_std": 1}, {"distance_to_ship": 40.0}]})
    recs.append({"epoch_timestamp": T0, "class": "measurement", "category": "tide", "data": [{"height": 1.0}]})
    return recs


def _write(path: Path, recs: list[dict], indent: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if indent:
        path.write_text(json.dumps(recs, indent=indent))
    else:
        path.write_text("[\n" + ",\n".join(json.dumps(r) for r in recs) + "\n]\n")


def test_mission_yaml_v1_and_v0():
    from core.formats.oplab import image_layout, read_mission_yaml

    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mission.yaml"
        p.write_text(MISSION_V1)
        m = read_mission_yaml(p)
        assert (m.version, m.latitude_deg, m.longitude_deg, m.image_timeoffset_s) == (1, -33.84, 151.26, 0.25)
        assert [c.name for c in m.cameras] == ["LC", "RC"] and m.cameras[0].type == "bayer_rggb"
        assert image_layout(m) == ("image/r1/i1_cv", [".", "."])
        p.write_text("origin: {latitude: 26.67, longitude: 127.87}\nimage: {format: acfr_standard, "
                     "filepath: image/i2/, camera1: LC, camera2: RC}\n")
        m = read_mission_yaml(p)
        assert m.version == 0 and [c.path for c in m.cameras] == ["image/i2/"] * 2
        p.write_text("origin: {latitude: 26.67}\n")
        with pytest.raises(DiveLayoutError, match=r"mission.yaml: origin has no longitude"):
            read_mission_yaml(p)
        p.write_text("origin: {latitude: 1, longitude: 2}\nimage: [\n")
        with pytest.raises(DiveLayoutError, match=r"mission.yaml:3: not valid YAML"):
            read_mission_yaml(p)


@pytest.mark.parametrize("indent", [None, 2])
def test_nav_standard_records_read_and_bad_ones_counted_with_their_line(tmp_path, indent):
    from core.formats.oplab import read_nav_standard

    recs = _records()
    vel = [k for k, r in enumerate(recs) if r["category"] == "velocity"]
    dep = [k for k, r in enumerate(recs) if r["category"] == "depth"]
    recs[vel[1]]["data"] = [{"x_velocity": "fast"}]  # not a number
    del recs[dep[2]]["data"][0]["depth"]  # no depth
    p = tmp_path / "nav_standard.json"
    _write(p, recs, indent)
    if indent is None:  # one record per line (line k + 2 holds record k): cut one velocity record's line short
        lines = p.read_text().splitlines()
        lines[vel[4] + 1] = lines[vel[4] + 1][:40]
        p.write_text("\n".join(lines) + "\n")
    rows, images, rep = read_nav_standard(p)
    assert rep.counts["malformed nav_standard velocity record (skipped)"] == 1
    assert rep.counts["malformed nav_standard depth record (skipped)"] == 1
    where = rep.examples["malformed nav_standard depth record (skipped)"][0]
    if indent is None:
        assert where == f"{p}:{dep[2] + 2}"
        assert rep.examples["malformed nav_standard record (not JSON; skipped)"] == [f"{p}:{vel[4] + 2}"]
        assert len(rows["dvl"]) == 18
    else:
        assert where.startswith(f"{p}:") and int(where.rsplit(":", 1)[1]) > 1
        assert len(rows["dvl"]) == 19
    assert rep.counts["nav_standard category tide/ (not used)"] == 1
    assert len(rows["depth"]) == 19 and len(rows["orientation"]) == 20
    assert rows["usbl"][1][1:] == (5.0, -5.0, 30.0, -5.0, 3.0)


def test_a_mostly_malformed_nav_standard_is_unreadable(tmp_path):
    from core.formats.oplab import read_nav_standard

    p = tmp_path / "nav_standard.json"
    p.write_text("[\n" + ",\n".join(['{"epoch_timestamp": 1, "category": "depth", "data": [{}]}'] * 5) + "\n]\n")
    with pytest.raises(SensorDataError, match=r"unreadable: 5 of 5 records are malformed \(first line 2: no depth"):
        read_nav_standard(p)


def _oplab_dive(root: Path, image_records: bool) -> Path:
    """A small oplab dive: mission.yaml, vehicle.yaml, nav_standard.json, ACFR-named images, stereo YAML."""
    import cv2

    from core.formats.acfr_images import acfr_image_name
    from core.formats.opencv_yaml import write_opencv_stereo_yaml
    from tests.formats.conftest import make_calib

    recs = _records()
    folder = root / "image/r1/i1_cv"
    folder.mkdir(parents=True)
    img = (np.arange(64 * 48, dtype=np.uint16).reshape(48, 64) * 7)
    for k in range(4):
        t = T0 + 0.5 + k
        ln, rn = acfr_image_name(t, "L"), acfr_image_name(t + 0.002, "R")
        cv2.imwrite(str(folder / ln), img)
        cv2.imwrite(str(folder / rn), img)
        if image_records:
            recs.append({"epoch_timestamp": t, "class": "measurement", "category": "image",
                         "camera1": [{"epoch_timestamp": t + 0.3, "filename": ln}],
                         "camera2": [{"epoch_timestamp": t + 0.302, "filename": rn}]})
    _write(root / "nav/nav_standard.json", recs)
    (root / "mission.yaml").write_text(MISSION_V1)
    (root / "vehicle.yaml").write_text("version: 2\norigin: {surge_m: 0.1, sway_m: 0, heave_m: 0, roll_deg: 0, "
                                       "pitch_deg: 0, yaw_deg: 0}\n"
                                       "dvl: {surge_m: 0.5, sway_m: 0, heave_m: 0.4, roll_deg: 0, pitch_deg: 0, "
                                       "yaw_deg: 45}\n"
                                       "LC: {surge_m: 0.7, sway_m: -0.03, heave_m: 0.5, roll_deg: 0, pitch_deg: 0, "
                                       "yaw_deg: 90}\n")
    (root / "calibration").mkdir()
    write_opencv_stereo_yaml(root / "calibration" / "stereo.yaml", make_calib((64, 48)), "oplab", "LC", "RC")
    return root


@pytest.mark.parametrize("image_records", [True, False])
def test_init_and_read_an_oplab_dive(tmp_path, image_records):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_calibration, load_nav
    from pipeline.inspect_dive import check_dive, format_check, init_dive

    root = _oplab_dive(tmp_path / "dive", image_records)
    out, det = init_dive(root)
    text = out.read_text()
    for needle in ("format: oplab", '"mission.yaml", "nav/nav_standard.json"', 'folder: "image/r1/i1_cv"',
                   "format: opencv_yaml", "origin: {latitude_deg: -33.84, longitude_deg: 151.26}",
                   "images: 0.25", "bayer: RGGB"):
        assert needle in text, needle
    spec = load_dive_spec(out)
    # vehicle.yaml positions relative to its origin entry; the DVL's yaw is zeroed (oplab applied it)
    assert spec.lever_arms.body_T_dvl == (0.4, 0.0, 0.4, 0.0, 0.0, 0.0)
    assert spec.lever_arms.body_T_cam_left == (0.6, -0.03, 0.5, 0.0, 0.0, 90.0)
    assert any("zeroed" in n for n in det.notes)
    nav = load_nav(root, spec)
    assert len(nav.dvl.stamp_s) == 20 and np.allclose(nav.dvl.altitude_m, 2.0 + 0.01 * np.arange(20))
    assert np.allclose(nav.dvl.velocity_body_mps[3], [0.5, 0.03, -0.02])
    assert np.allclose(np.rad2deg(nav.attitude.heading_rad[:3]), [359.0, 0.0, 1.0])
    assert np.allclose(nav.depth.depth_m, 30.0 + 0.1 * np.arange(20))
    assert np.allclose(nav.usbl.ship_ne_m[0], [-5.0, 3.0])
    assert len(nav.images) == 4
    # image records carry their own stamps; acfr_standard names are timed by their names plus image.timeoffset
    expect = T0 + 0.5 + np.arange(4) + (0.3 if image_records else 0.25)
    assert np.allclose(nav.images.stamp_s, expect, atol=1.5e-3)
    assert load_calibration(root, spec).baseline_m == pytest.approx(0.0695, abs=1e-3)
    res = check_dive(root, n_image_pairs=0)
    shown = format_check(res)
    assert "nav/nav_standard.json:velocity" in shown and "image/r1/i1_cv/*_LC*" in shown
    row = next(s for s in res.sources if s.name == "nav/nav_standard.json:orientation")
    assert row.count == 20 and row.rate_hz == pytest.approx(5.0)


def test_processed_csv_round_trip(tmp_path):
    from core.formats.oplab import CSV_HEADER, read_oplab_nav_csv, write_oplab_nav_csv
    from core.frames import rpy_to_matrix
    from core.geo import LocalFrame
    from core.trajectory import Trajectory

    rng = np.random.default_rng(3)
    n = 12
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = rpy_to_matrix(*rng.uniform(-0.2, 0.2, 2), rng.uniform(0, 6.2))
        T[k, :3, 3] = rng.normal(0, 5, 3)
    cov = np.tile(np.diag([1e-4, 1e-4, 4e-4, 0.01, 0.04, 0.09]), (n, 1, 1))
    traj = Trajectory(T0 + np.arange(n), T, cov)
    p = tmp_path / "slam_nav_standard.csv"
    write_oplab_nav_csv(p, traj, LocalFrame(-33.84, 151.26), np.full(n, 2.5))
    header = p.read_text().splitlines()[0].split(", ")
    assert header[:10] == CSV_HEADER and header[10:13] == ["x_std [m]", "y_std [m]", "z_std [m]"]
    first = p.read_text().splitlines()[1].split(",")
    assert float(first[10]) == pytest.approx(0.1) and float(first[15]) == pytest.approx(np.degrees(0.02), rel=1e-5)
    back, alt = read_oplab_nav_csv(p)
    assert np.allclose(back.stamp_s, traj.stamp_s) and np.allclose(alt, 2.5)
    assert np.allclose(back.world_T_x[:, :3, 3], T[:, :3, 3], atol=1e-6)
    assert np.allclose(back.world_T_x[:, :3, :3], T[:, :3, :3], atol=1e-6)
    lines = p.read_text().splitlines()
    lines[3] = lines[3].replace(lines[3].split(",")[2], "x")
    p.write_text("\n".join(lines) + "\n")
    from core.measurements import ReadReport

    rep = ReadReport()
    back, _ = read_oplab_nav_csv(p, rep)
    assert len(back) == n - 1 and rep.examples["malformed oplab CSV row (skipped)"] == [f"{p}:4"]


def test_a_simulated_dive_written_as_an_oplab_dive_reads_as_the_source(tmp_path):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav
    from pipeline.inspect_dive import init_dive
    from simulation.writers_oplab import write_oplab_dive

    src = write_acfr_dive(tmp_path / "acfr", make_nav())
    init_dive(src)
    write_oplab_dive(src, tmp_path / "oplab")
    init_dive(tmp_path / "oplab")
    a = load_nav(src, load_dive_spec(src / "dive.yaml"))
    b = load_nav(tmp_path / "oplab", load_dive_spec(tmp_path / "oplab" / "dive.yaml"))
    ok = a.dvl.valid
    assert np.array_equal(a.dvl.stamp_s[ok], b.dvl.stamp_s)  # oplab keeps the pings with bottom lock only
    assert np.allclose(a.dvl.velocity_body_mps[ok], b.dvl.velocity_body_mps, atol=1e-12)
    assert np.allclose(a.attitude.heading_rad, b.attitude.heading_rad, atol=1e-12)
    assert np.allclose(a.usbl.position_ned_m, b.usbl.position_ned_m) and np.allclose(a.usbl.ship_ne_m, b.usbl.ship_ne_m)
    assert a.images.left == b.images.left and np.array_equal(a.images.stamp_s, b.images.stamp_s)


@pytest.mark.parametrize("layout", ["oplab", "rosbag2-sqlite3"])
def test_simulate_writes_other_layouts_with_their_truth(tmp_path, layout):
    """`seafloor simulate --layout`: the dive in the other layout, its truth beside it, and init recognises it."""
    from pipeline.cli import main
    from pipeline.inspect_dive import init_dive

    out = tmp_path / "dive"
    assert main(["-q", "simulate", "--preset", "tiny", "--no-images", "--layout", layout, str(out)]) == 0
    assert (out / "truth" / "camera_poses.tum").is_file() and not (out / "dRAWLOGS_cv").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".acfr-")]  # the ACFR source is gone
    _, det = init_dive(out)
    assert det.nav_format == ("oplab" if layout == "oplab" else "rosbag")
    assert det.origin == pytest.approx((-33.84, 151.26))
