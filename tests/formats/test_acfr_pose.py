"""stereo_pose_est.data (V1, V2) and vehicle_pose_est.data: round trips to 1e-9 deg / 1 mm, conventions, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.frames import BODY_R_CAM_DOWN, make_pose, rpy_to_matrix
from core.trajectory import Trajectory
from core.errors import SensorDataError
from core.formats.acfr_pose import (read_stereo_pose_est, read_vehicle_pose_est, write_stereo_pose_est,
                                        write_vehicle_pose_est)
from core.geo import LocalFrame

FRAME = LocalFrame(-33.8412345678, 151.2634567891)


def _body_traj(n=40, seed=0, extent_m=800.0) -> Trajectory:
    rng = np.random.default_rng(seed)
    rpy = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-np.pi, np.pi, n)])
    T = np.stack([make_pose(rpy_to_matrix(*a), p) for a, p in
                  zip(rpy, rng.uniform(-extent_m, extent_m, (n, 3)) + [0, 0, extent_m + 50])])
    return Trajectory(1715483700.0 + np.arange(n) * 0.5, T, ids=np.arange(n) * 2 + 7)


def _rot_err_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.rad2deg(Rotation.from_matrix(np.swapaxes(A, 1, 2) @ B).magnitude()).max())


@pytest.mark.parametrize("version", [1, 2])
def test_stereo_pose_round_trip(tmp_path, version):
    body = _body_traj()
    cam = body.transformed(make_pose(BODY_R_CAM_DOWN, [0.5, -0.035, 0.4]))
    n = len(cam)
    left = [f"PR_{i:04d}_LC16.tif" for i in range(n)]
    right = [f"PR_{i:04d}_RC16.tif" for i in range(n)]
    alt = np.linspace(1.5, 3.0, n)
    p = tmp_path / "stereo_pose_est.data"
    write_stereo_pose_est(p, cam, left, right, alt, FRAME, version=version, overlap=np.arange(n) % 2)
    got = read_stereo_pose_est(p)
    assert got.version == version and len(got) == n
    assert np.abs(got.trajectory.positions_xyz - cam.positions_xyz).max() < 1e-3
    assert _rot_err_deg(got.trajectory.rotations, cam.rotations) < 1e-9
    assert np.array_equal(got.trajectory.ids, cam.ids)
    assert np.abs(got.trajectory.stamp_s - cam.stamp_s).max() < 1e-6
    assert got.left == left and got.right == right and np.allclose(got.altitude_m, alt)
    assert np.allclose(got.footprint_radius_m, 0.74 * alt) and got.overlap.tolist() == (np.arange(n) % 2).tolist()
    assert got.frame == FRAME
    cols = [ln.split("\t") for ln in p.read_text().splitlines() if ln and ln[0].isdigit()]
    assert {len(c) for c in cols} == {15 if version == 2 else 13}
    if version == 2:  # the lat/lon columns are the same points as X/Y through the local transverse Mercator
        lat, lon = np.array([[float(c[2]), float(c[3])] for c in cols]).T
        nn, ee = FRAME.to_north_east(lat, lon)
        assert np.hypot(nn - cam.positions_xyz[:, 0], ee - cam.positions_xyz[:, 1]).max() < 1e-3
        assert got.trajectory.meta["latlon_xy_mismatch_m"] < 1e-3
    else:  # version 1: UTM grid offsets, which differ from the local TM by the grid convergence and scale
        xy = np.array([[float(c[2]), float(c[3])] for c in cols])
        assert np.abs(xy - cam.positions_xyz[:, :2]).max() > 0.05


def test_vehicle_pose_round_trip(tmp_path):
    body = _body_traj(seed=1)
    alt = np.full(len(body), 2.5)
    p = tmp_path / "vehicle_pose_est.data"
    write_vehicle_pose_est(p, body, alt, FRAME)
    got = read_vehicle_pose_est(p)
    assert np.abs(got.trajectory.positions_xyz - body.positions_xyz).max() < 1e-3
    assert _rot_err_deg(got.trajectory.rotations, body.rotations) < 1e-9
    assert np.array_equal(got.trajectory.ids, body.ids) and np.allclose(got.altitude_m, alt)
    assert got.version == 3 and "VEHICLE_POSE_FILE VERSION 3" in p.read_text().splitlines()[0]
    rows = [ln.split("\t") for ln in p.read_text().splitlines() if ln and ln[0].isdigit()]
    heading = np.array([float(r[9]) for r in rows])
    want = np.arctan2(body.rotations[:, 1, 0], body.rotations[:, 0, 0])
    assert np.abs(np.angle(np.exp(1j * (heading - want)))).max() < 1e-12  # column 10 is the heading


def test_stereo_angles_follow_the_acfr_convention(tmp_path):
    """Down-looking camera, image top forward: c10 - heading = +90 deg and c8, c9 carry the body roll/pitch."""
    heading, roll, pitch = np.deg2rad(30.0), 0.0, 0.0
    body = Trajectory(np.array([1.0]), make_pose(rpy_to_matrix(roll, pitch, heading), [1, 2, 30])[None])
    cam = body.transformed(make_pose(BODY_R_CAM_DOWN, [0, 0, 0]))
    p = tmp_path / "s.data"
    write_stereo_pose_est(p, cam, ["l"], ["r"], np.array([2.0]), FRAME)
    row = next(ln.split("\t") for ln in p.read_text().splitlines() if ln and ln[0].isdigit())
    c8, c9, c10 = (float(row[i]) for i in (7, 8, 9))
    assert np.rad2deg(c10 - heading) == pytest.approx(90.0, abs=1e-9)
    assert abs(c8) < 1e-12 and abs(c9) < 1e-12


def _angles(tmp_path, roll_deg, pitch_deg, heading_deg, body_R_cam):
    body = Trajectory(np.array([1.0]), make_pose(rpy_to_matrix(*np.deg2rad([roll_deg, pitch_deg, heading_deg])),
                                                 [1, 2, 30])[None])
    p = tmp_path / "a.data"
    write_stereo_pose_est(p, body.transformed(make_pose(body_R_cam, [0, 0, 0])), ["l"], ["r"], [2.0], FRAME)
    row = next(ln.split("\t") for ln in p.read_text().splitlines() if ln and ln[0].isdigit())
    return np.rad2deg([float(row[i]) for i in (7, 8, 9)])


def test_stereo_angles_match_oplabs_mapping_for_an_aft_facing_image_top(tmp_path):
    """oplab (SeaXerocks3 on AE2000, image top aft): vehicle roll = c9, pitch = -c8, yaw = c10 + 90 deg."""
    aft = rpy_to_matrix(0, 0, np.deg2rad(-90))
    assert _angles(tmp_path, 5, 0, 30, aft) == pytest.approx([0, 5, -60], abs=1e-9)
    assert _angles(tmp_path, 0, 4, 30, aft) == pytest.approx([-4, 0, -60], abs=1e-9)
    # and with the image top forward (seafloor's default rig) roll and pitch change sign in c8/c9
    assert _angles(tmp_path, 5, 0, 30, BODY_R_CAM_DOWN) == pytest.approx([0, -5, 120], abs=1e-9)
    assert _angles(tmp_path, 0, 4, 30, BODY_R_CAM_DOWN) == pytest.approx([4, 0, 120], abs=1e-9)


def test_reader_scans_keywords_not_line_numbers(tmp_path):
    """oplab files start with a blank line and have other comments; tabs or spaces both separate."""
    body = _body_traj(n=3)
    p = tmp_path / "a.data"
    write_vehicle_pose_est(p, body, np.zeros(3), FRAME)
    lines = p.read_text().splitlines()
    rows = [ln.replace("\t", "   ") for ln in lines if ln and ln[0].isdigit()]
    text = "\n" + lines[0] + "\n% extra comment\n%\n\n" + "ORIGIN_LONGITUDE " + repr(FRAME.origin_lon_deg) + \
        "\n% between\nORIGIN_LATITUDE " + repr(FRAME.origin_lat_deg) + "\n\n" + "\n".join(rows) + "\n"
    p.write_text(text)
    got = read_vehicle_pose_est(p)
    assert got.frame == FRAME and len(got) == 3
    assert np.abs(got.trajectory.positions_xyz - body.positions_xyz).max() < 1e-3


def test_pose_file_errors_name_file_and_line(tmp_path):
    body = _body_traj(n=3)
    p = tmp_path / "s.data"
    write_stereo_pose_est(p, body, ["a"] * 3, ["b"] * 3, np.zeros(3), FRAME)
    lines = p.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln and ln[0].isdigit())
    short = lines.copy()
    short[i] = "\t".join(short[i].split("\t")[:-1])
    p.write_text("\n".join(short) + "\n")
    with pytest.raises(SensorDataError, match=rf"s.data:{i + 1}: has 14 columns, expected 15"):
        read_stereo_pose_est(p)
    nonnum = lines.copy()
    cells = nonnum[i].split("\t")
    cells[5] = "east"
    nonnum[i] = "\t".join(cells)
    p.write_text("\n".join(nonnum) + "\n")
    with pytest.raises(SensorDataError, match=rf"s.data:{i + 1}: column 6 'east' is not a number"):
        read_stereo_pose_est(p)
    p.write_text("\n".join(ln for ln in lines if not ln.startswith("ORIGIN_LAT")) + "\n")
    with pytest.raises(SensorDataError, match="no ORIGIN_LATITUDE / ORIGIN_LONGITUDE"):
        read_stereo_pose_est(p)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(SensorDataError, match="is a STEREO_POSE_FILE, expected VEHICLE_POSE_FILE"):
        read_vehicle_pose_est(p)
    with pytest.raises(SensorDataError, match="no such"):
        read_stereo_pose_est(tmp_path / "none.data")
