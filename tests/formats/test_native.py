"""The native CSV navigation format: round trip, header and row errors with file:line, skipped stamps."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import SensorDataError
from core.formats.native import read_native_nav, write_native_nav


def test_native_round_trip(tmp_path, nav):
    write_native_nav(tmp_path / "nav", nav)
    got, report = read_native_nav(tmp_path / "nav")
    assert report.counts == {}
    assert np.array_equal(got.dvl.stamp_s, nav.dvl.stamp_s) and np.array_equal(got.dvl.valid, nav.dvl.valid)
    assert np.allclose(got.dvl.velocity_body_mps, nav.dvl.velocity_body_mps, rtol=0, atol=1e-12)
    assert np.allclose(got.dvl.altitude_m, nav.dvl.altitude_m)
    assert np.allclose(got.depth.depth_m, nav.depth.depth_m)
    assert np.allclose(got.attitude.heading_rad, nav.attitude.heading_rad, atol=1e-12)
    assert np.allclose(got.attitude.roll_rad, nav.attitude.roll_rad, atol=1e-12)
    assert np.allclose(got.usbl.position_ned_m, nav.usbl.position_ned_m)
    assert np.allclose(got.gps.position_ne_m, nav.gps.position_ne_m)
    assert got.images.left == nav.images.left and np.allclose(got.images.stamp_s, nav.images.stamp_s)


def test_native_dvl_mounting_round_trip(tmp_path, nav):
    from core.frames import rpy_to_matrix
    from core.formats.acfr_raw import RawReadOptions

    R = rpy_to_matrix(0.1, 0.2, 0.7)
    write_native_nav(tmp_path / "nav", nav, body_R_dvl=R)
    got, _ = read_native_nav(tmp_path / "nav", RawReadOptions(body_R_dvl=tuple(map(tuple, R))))
    ok = nav.dvl.valid
    assert np.allclose(got.dvl.velocity_body_mps[ok], nav.dvl.velocity_body_mps[ok], atol=1e-12)


def test_native_columns_in_any_order_with_comments(tmp_path, nav):
    write_native_nav(tmp_path / "nav", nav)
    (tmp_path / "nav" / "depth.csv").write_text("# depth of the Paroscientific\ndepth_m,stamp_s,temp_c\n"
                                                "10.5,100.0,4\n10.6,101.0,4\n10.6,101.0,4\n10.0,100.5,4\n")
    got, report = read_native_nav(tmp_path / "nav")
    assert got.depth.stamp_s.tolist() == [100.0, 101.0] and got.depth.depth_m.tolist() == [10.5, 10.6]
    p = tmp_path / "nav" / "depth.csv"
    assert report.examples["duplicate stamp (depth.csv)"] == [f"{p}:5"]
    assert report.examples["backwards stamp (depth.csv)"] == [f"{p}:6"]
    assert report.counts["unknown column temp_c in depth.csv (ignored)"] == 1


@pytest.mark.parametrize("text, match", [
    ("stamp_s,depth\n1,2\n", r"depth.csv:1: header lacks depth_m"),
    ("stamp_s,depth_m\n1,2\n2,3,4\n", r"depth.csv:3: has 3 fields, expected 2"),
    ("stamp_s,depth_m\n1,2\n2,deep\n", r"depth.csv:3: depth_m 'deep' is not a number"),
    ("stamp_s,depth_m\n1,2\n2,\n", r"depth.csv:3: depth_m is missing"),
    ("stamp_s,depth_m\n1,2\n2,nan\n", r"depth.csv:3: depth_m is missing"),
    ("# nothing\n", r"depth.csv: empty"),
])
def test_native_row_errors_name_file_and_line(tmp_path, nav, text, match):
    write_native_nav(tmp_path / "nav", nav)
    (tmp_path / "nav" / "depth.csv").write_text(text)
    with pytest.raises(SensorDataError, match=match):
        read_native_nav(tmp_path / "nav")


def test_native_missing_file_or_folder(tmp_path, nav):
    with pytest.raises(SensorDataError, match="no such folder"):
        read_native_nav(tmp_path / "none")
    write_native_nav(tmp_path / "nav", nav)
    (tmp_path / "nav" / "attitude.csv").unlink()
    with pytest.raises(SensorDataError, match="attitude.csv: no such file"):
        read_native_nav(tmp_path / "nav")
