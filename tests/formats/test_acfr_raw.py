"""ACFR .RAW.auv: writer -> reader round trip, every line type and variant, and bad input handled loudly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import SensorDataError
from core.formats.acfr_raw import RawReadOptions, read_raw_auv, write_raw_auv

T0 = 1715483700.0


def _write(tmp_path, text: str, name: str = "log.RAW.auv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_round_trip_recovers_measurements_to_file_precision(tmp_path, nav):
    p = tmp_path / "combined.RAW.auv"
    write_raw_auv(p, nav)
    got, report = read_raw_auv(p)
    assert np.allclose(got.dvl.stamp_s, nav.dvl.stamp_s, atol=5e-4)
    ok = nav.dvl.valid
    assert np.array_equal(got.dvl.valid, ok)
    assert np.abs(got.dvl.velocity_body_mps[ok] - nav.dvl.velocity_body_mps[ok]).max() < 1e-5
    assert np.all(np.isnan(got.dvl.velocity_body_mps[~ok]))  # the -32.768 sentinel never leaks out
    assert np.abs(got.dvl.altitude_m - nav.dvl.altitude_m).max() < 1e-3
    assert np.abs(got.depth.depth_m - nav.depth.depth_m).max() < 1e-4
    assert got.attitude.source == "PHINS_COMPASS"
    dh = np.angle(np.exp(1j * (got.attitude.heading_rad - nav.attitude.heading_rad)))
    assert np.abs(dh).max() < np.deg2rad(1e-5)
    assert np.all((got.attitude.heading_rad >= 0) & (got.attitude.heading_rad < 2 * np.pi))
    assert np.abs(got.attitude.roll_rad - nav.attitude.roll_rad).max() < np.deg2rad(1e-5)
    assert np.abs(got.usbl.position_ned_m - nav.usbl.position_ned_m).max() < 1e-3
    assert np.abs(got.usbl.ship_ne_m - nav.usbl.ship_ne_m).max() < 1e-3
    assert np.allclose(got.usbl.slant_range_m, np.linalg.norm(nav.usbl.position_ned_m - np.column_stack(
        [nav.usbl.ship_ne_m, np.zeros(len(nav.usbl.stamp_s))]), axis=1), atol=2e-3)
    assert np.abs(got.gps.position_ne_m - nav.gps.position_ne_m).max() < 1e-3
    assert got.images.left == nav.images.left and got.images.right == nav.images.right
    assert np.abs(got.images.stamp_s - nav.images.stamp_s).max() < 5e-4  # 1 ms quantisation
    assert report.counts == {"RDI ping without valid bottom track (kept as invalid)": 1}


def test_writer_sorts_lines_by_time_with_three_decimals(tmp_path, nav):
    p = tmp_path / "x.RAW.auv"
    write_raw_auv(p, nav)
    stamps = [line.split()[1] for line in p.read_text().splitlines()]
    assert all(len(s.split(".")[1]) == 3 for s in stamps)
    assert [float(s) for s in stamps] == sorted(float(s) for s in stamps)


ALL_TYPES = (
    "RDI: {t0} alt:5.2 r1:6.0 r2:6.1 r3:6.0 r4:5.9 h:359.5 p:1.0 r:-2.0 vx:0.5 vy:0.1 vz:-0.02 nx:0 ny:0 nz:0 "
    "COG:0 SOG:0 bt_status:0 h_true:0 p_gimbal:0 sv: 1500\n"
    "PAROSCI: {t0} 12.345\n"
    "PHINS_COMPASS: {t0} r: -2.29 p: 17.21 h: 359.0 std_r: 0 std_p: 0 std_h: 0\n"
    "3DM: {t0} Roll: 1.0 Pitch: 2.0 Heading: 90.0 Ax: 0 Ay: 0 Az: 1 Rx: 0 Ry: 0 Rz: 0 iR: 1 iP: 2 iH: 3\n"
    "SSBL_FIX: {t0} ship_x: -20 ship_y: 5 target_x: 3.0 target_y: 4.0 target_z: 12.0 target_hr: 24.5 "
    "target_sr: 27.3 target_bearing: 168.2\n"
    "VIS: {t0} [{t0}] PR_20240512_031500_000_LC16.tif exp: 4000\n"
    "VIS: {t0} [{t0b}] PR_20240512_031500_002_RC16.tif exp: 4000\n"
    "GPS_FIX: {t0} north: 1.5 east: -2.5\n"
    "RDI: {t1} alt:5.3 r1:6.0 r2:6.1 r3:6.0 r4:5.9 h:0.5 p:1.0 r:-2.0 vx:0.6 vy:0.1 vz:-0.02 bt_status:0\n"
    "PAROSCI: {t1} 12.4\n"
    "PHINS_COMPASS: {t1} r: -2.0 p: 17.0 h: 1.0 std_r: 0 std_p: 0 std_h: 0\n"
    "3DM: {t1} Roll: 1.0 Pitch: 2.0 Heading: 91.0\n"
)


def _all_types(sep: str = " ") -> str:
    text = ALL_TYPES.format(t0=f"{T0:.3f}", t0b=f"{T0 + 0.002:.3f}", t1=f"{T0 + 0.2:.3f}")
    return "\n".join(line.replace(" ", sep, 1) if sep != " " else line for line in text.splitlines()) + "\n"


@pytest.mark.parametrize("sep", [" ", "\t", "  "], ids=["space", "tab", "two-spaces"])
def test_every_line_type_parses_with_each_separator(tmp_path, sep):
    nav, report = read_raw_auv(_write(tmp_path, _all_types(sep)))
    assert report.counts == {}
    assert len(nav.dvl.stamp_s) == 2 and nav.dvl.valid.all()
    assert np.allclose(nav.dvl.velocity_body_mps[0], [0.5, 0.1, -0.02])
    assert nav.dvl.altitude_m[0] == pytest.approx(5.2)
    assert np.allclose(nav.depth.depth_m, [12.345, 12.4])
    assert nav.attitude.source == "PHINS_COMPASS"  # preferred over 3DM and RDI
    assert np.allclose(np.rad2deg(nav.attitude.roll_rad), [-2.29, -2.0])
    assert np.allclose(np.rad2deg(nav.attitude.heading_rad), [359.0, 1.0])
    assert np.allclose(nav.usbl.position_ned_m, [[3, 4, 12]]) and np.allclose(nav.usbl.ship_ne_m, [[-20, 5]])
    assert nav.usbl.slant_range_m[0] == pytest.approx(27.3)
    assert np.rad2deg(nav.usbl.bearing_rad[0]) == pytest.approx(168.2)
    assert np.allclose(nav.gps.position_ne_m, [[1.5, -2.5]])
    assert len(nav.images) == 1 and nav.images.stamp_s[0] == pytest.approx(T0)
    assert nav.images.right == ["PR_20240512_031500_002_RC16.tif"]


def test_key_value_glued_and_spaced_forms_are_equal(tmp_path):
    glued = f"PHINS_COMPASS: {T0:.3f} r:1.5 p:-0.5 h:45 std_r:0 std_p:0 std_h:0\nPAROSCI: {T0:.3f} 3\n"
    spaced = f"PHINS_COMPASS: {T0:.3f} r: 1.5 p: -0.5 h: 45 std_r: 0 std_p: 0 std_h: 0\nPAROSCI: {T0:.3f} 3\n"
    glued_label = f"PHINS_COMPASS:{T0:.3f} r: 1.5 p:-0.5 h: 45\nPAROSCI:{T0:.3f} 3\n"
    navs = [read_raw_auv(_write(tmp_path, s, f"{i}.RAW.auv"))[0] for i, s in enumerate((glued, spaced, glued_label))]
    for n in navs:
        assert np.allclose(np.rad2deg([n.attitude.roll_rad[0], n.attitude.pitch_rad[0], n.attitude.heading_rad[0]]),
                           [1.5, -0.5, 45])


def test_attitude_source_priority_and_choice(tmp_path):
    p = _write(tmp_path, _all_types())
    assert read_raw_auv(p)[0].attitude.source == "PHINS_COMPASS"
    n3 = read_raw_auv(p, RawReadOptions(attitude_source="3DM"))[0]
    assert n3.attitude.source == "3DM" and np.allclose(np.rad2deg(n3.attitude.heading_rad), [90, 91])
    nr = read_raw_auv(p, RawReadOptions(attitude_source="RDI"))[0]
    assert nr.attitude.source == "RDI" and np.allclose(np.rad2deg(nr.attitude.heading_rad), [359.5, 0.5])
    only_rdi = "\n".join(ln for ln in _all_types().splitlines() if not ln.startswith(("PHINS", "3DM")))
    assert read_raw_auv(_write(tmp_path, only_rdi, "r.RAW.auv"))[0].attitude.source == "RDI"
    no_3dm = "\n".join(ln for ln in _all_types().splitlines() if not ln.startswith("3DM"))
    with pytest.raises(SensorDataError, match="attitude_source 3DM has no readings; present: PHINS_COMPASS, RDI"):
        read_raw_auv(_write(tmp_path, no_3dm, "n.RAW.auv"), RawReadOptions(attitude_source="3DM"))


def test_heading_is_wrapped_to_0_360(tmp_path):
    text = "".join(f"PHINS_COMPASS: {T0 + i:.3f} r: 0 p: 0 h: {h} std_r: 0 std_p: 0 std_h: 0\n"
                   for i, h in enumerate((-1.0, 360.0, 361.5, 720.25)))
    nav, _ = read_raw_auv(_write(tmp_path, text + f"PAROSCI: {T0:.3f} 1\n"))
    assert np.allclose(np.rad2deg(nav.attitude.heading_rad), [359.0, 0.0, 1.5, 0.25])


def test_malformed_duplicate_backwards_and_unknown_lines_are_skipped_and_reported(tmp_path):
    good = [f"PAROSCI: {T0 + i:.3f} {10 + i}" for i in range(20)]
    lines = good[:5] + [
        "PAROSCI: 1715483704.000 11.5",  # line 6: duplicate stamp of line 5
        "PAROSCI: 1715483702.000 9",  # line 7: backwards
        "PAROSCI: 1715483705.500 deep",  # line 8: malformed value
        "garbage without a label",  # line 9
        "TCM: 1715483705.600 h: 3",  # line 10: unknown label
        "RDI: 1715483705.700 alt:2 vx:0.5 vy:0",  # line 11: RDI without vz
        "PHINS_COMPASS: 1715483705.800 r: nan p: 0 h: 1",  # line 12: NaN attitude
        "RDI: 1715483705.900 alt:2 vx:nan vy:0 vz:0 bt_status:0",  # line 13: NaN velocity -> kept as invalid
    ] + good[6:]
    p = _write(tmp_path, "\n".join(lines) + "\n")
    nav, report = read_raw_auv(p)
    assert len(nav.depth.stamp_s) == 5 + 14
    assert np.all(np.diff(nav.depth.stamp_s) > 0)
    c, ex = report.counts, report.examples
    assert c["duplicate stamp (PAROSCI)"] == 1 and ex["duplicate stamp (PAROSCI)"] == [f"{p}:6"]
    assert c["backwards stamp (PAROSCI)"] == 1 and ex["backwards stamp (PAROSCI)"] == [f"{p}:7"]
    assert ex["malformed PAROSCI line"] == [f"{p}:8"]
    assert ex["malformed line (no LABEL: head)"] == [f"{p}:9"]
    assert ex["unknown label TCM"] == [f"{p}:10"]
    assert ex["malformed RDI line"] == [f"{p}:11"]
    assert ex["malformed PHINS_COMPASS line"] == [f"{p}:12"]
    assert ex["non-finite RDI velocity (kept as invalid)"] == [f"{p}:13"]
    assert len(nav.dvl.stamp_s) == 1 and not nav.dvl.valid[0]


def test_invalid_bottom_track_and_both_sentinels(tmp_path):
    text = "".join([
        f"RDI: {T0:.3f} alt:2 vx:0.5 vy:0 vz:0 bt_status:0\n",
        f"RDI: {T0 + 1:.3f} alt:0 vx:-32.768 vy:-32.768 vz:-32.768 bt_status:0\n",
        f"RDI: {T0 + 2:.3f} alt:2 vx:-32.786 vy:0 vz:0 bt_status:0\n",  # acfr-lcm's typo value
        f"RDI: {T0 + 3:.3f} alt:2 vx:0.5 vy:0 vz:0 bt_status:3\n",
        f"RDI: {T0 + 4:.3f} alt:2 vx:0.5 vy:0 vz:0 bt_status:32768\n",
        f"PAROSCI: {T0:.3f} 5\n"])
    p = _write(tmp_path, text)
    nav, report = read_raw_auv(p)
    assert nav.dvl.valid.tolist() == [True, False, False, False, False]
    assert np.isnan(nav.dvl.altitude_m[1])  # alt 0 = unknown
    assert np.isnan(nav.dvl.velocity_body_mps[1]).all() and np.isnan(nav.dvl.velocity_body_mps[2]).all()
    oplab = read_raw_auv(p, RawReadOptions(valid_bt_status=(0, 32768)))[0]
    assert oplab.dvl.valid.tolist() == [True, False, False, False, True]


def test_time_offsets_and_dvl_mounting_rotation(tmp_path):
    from core.frames import rot_z

    text = (f"RDI: {T0:.3f} alt:2 vx:1.0 vy:0 vz:0 bt_status:0\nPAROSCI: {T0:.3f} 5\n"
            f"PHINS_COMPASS: {T0:.3f} r: 0 p: 0 h: 10\nVIS: {T0:.3f} [{T0:.3f}] PR_20240512_031500_000_LC16.tif\n"
            f"VIS: {T0:.3f} [{T0:.3f}] PR_20240512_031500_000_RC16.tif\n")
    body_R_dvl = rot_z(np.deg2rad(45))
    opt = RawReadOptions(time_offsets_s={"dvl": 0.5, "depth": -1.0, "attitude": 2.0, "images": 0.25},
                         body_R_dvl=tuple(map(tuple, body_R_dvl)))
    nav, _ = read_raw_auv(_write(tmp_path, text), opt)
    assert nav.dvl.stamp_s[0] == pytest.approx(T0 + 0.5)
    assert nav.depth.stamp_s[0] == pytest.approx(T0 - 1.0)
    assert nav.attitude.stamp_s[0] == pytest.approx(T0 + 2.0)
    assert nav.images.stamp_s[0] == pytest.approx(T0 + 0.25)
    assert np.allclose(nav.dvl.velocity_body_mps[0], [math.sqrt(0.5), math.sqrt(0.5), 0])


def test_options_from_dive_spec(tmp_path):
    from core.dive_spec import DiveSpec, LeverArms, NavSource, Origin, TimeOffsets

    spec = DiveSpec(Origin(-33.8, 151.2), nav=NavSource(attitude_source="RDI"), time_offsets_s=TimeOffsets(dvl=1.5),
                    lever_arms=LeverArms(body_T_dvl=(0.1, 0, 0.3, 0, 0, 90)))
    text = f"RDI: {T0:.3f} alt:2 h:15 p:0 r:0 vx:1.0 vy:0 vz:0 bt_status:0\nPAROSCI: {T0:.3f} 5\n"
    nav, _ = read_raw_auv(_write(tmp_path, text), spec)
    assert nav.attitude.source == "RDI" and nav.dvl.stamp_s[0] == pytest.approx(T0 + 1.5)
    # By default the mounting stays for navigation to apply (once): the velocity is as logged.
    assert np.allclose(nav.dvl.velocity_body_mps[0], [1, 0, 0], atol=1e-12)
    rotated, _ = read_raw_auv(tmp_path / "log.RAW.auv", RawReadOptions.from_spec(spec, apply_mountings=True))
    assert np.allclose(rotated.dvl.velocity_body_mps[0], [0, 1, 0], atol=1e-12)  # dvl x -> body starboard


def test_multiple_files_are_merged_in_time_order(tmp_path):
    a = _write(tmp_path, "".join(f"PAROSCI: {T0 + 2 * i:.3f} {i}\n" for i in range(5)), "a.RAW.auv")
    b = _write(tmp_path, "".join(f"PAROSCI: {T0 + 2 * i + 1:.3f} {i}\n" for i in range(5)) +
               f"PAROSCI: {T0:.3f} 0\n", "b.RAW.auv")
    nav, report = read_raw_auv([a, b])
    assert len(nav.depth.stamp_s) == 10 and np.all(np.diff(nav.depth.stamp_s) > 0)
    assert report.counts == {"backwards stamp (PAROSCI)": 1}


def test_gps_fix_with_lat_lon_only_uses_the_origin(tmp_path):
    from core.geo import LocalFrame

    frame = LocalFrame(-33.84, 151.26)
    lat, lon = frame.to_lat_lon(np.array([100.0]), np.array([-50.0]))
    text = f"PAROSCI: {T0:.3f} 1\nGPS_FIX: {T0:.3f} lat: {lat[0]:.10f} lon: {lon[0]:.10f}\n"
    nav, _ = read_raw_auv(_write(tmp_path, text), RawReadOptions(local_frame=frame))
    assert np.allclose(nav.gps.position_ne_m, [[100.0, -50.0]], atol=1e-3)
    nav2, rep2 = read_raw_auv(_write(tmp_path, text, "b.RAW.auv"))
    assert nav2.gps is None and rep2.counts == {"malformed GPS_FIX line": 1}


def test_mostly_unreadable_log_is_an_error_naming_the_file(tmp_path):
    text = f"PAROSCI: {T0:.3f} 1\n" + "".join(f"\x00\x17binary junk {i}\n" for i in range(10))
    p = _write(tmp_path, text)
    with pytest.raises(SensorDataError, match=rf"{p.name}: unreadable: 10 of 11 lines are malformed"):
        read_raw_auv(p)


def test_missing_empty_and_labelless_files_are_errors(tmp_path):
    with pytest.raises(SensorDataError, match="nope.RAW.auv: no such navigation log"):
        read_raw_auv(tmp_path / "nope.RAW.auv")
    with pytest.raises(SensorDataError, match="empty navigation log"):
        read_raw_auv(_write(tmp_path, "\n\n", "empty.RAW.auv"))
    with pytest.raises(SensorDataError, match="no known sensor lines"):
        read_raw_auv(_write(tmp_path, f"TCM: {T0:.3f} h: 3\n", "tcm.RAW.auv"))


def test_writer_3dm_dvl_compass_and_right_stamps(tmp_path, nav):
    from core.measurements import AttitudeSamples

    a = nav.attitude
    nav.attitude = AttitudeSamples(a.stamp_s, a.roll_rad, a.pitch_rad, a.heading_rad, source="3DM")
    dvl_compass = AttitudeSamples(nav.dvl.stamp_s, np.zeros(len(nav.dvl.stamp_s)), np.zeros(len(nav.dvl.stamp_s)),
                                  np.full(len(nav.dvl.stamp_s), np.deg2rad(123.0)), source="RDI")
    right_t = nav.images.stamp_s + 0.004
    p = tmp_path / "x.RAW.auv"
    write_raw_auv(p, nav, dvl_attitude=dvl_compass, right_stamps_s=right_t, image_exposure_us=2500)
    text = p.read_text()
    assert "PHINS_COMPASS" not in text and text.count("3DM:") == len(a.stamp_s) and "exp: 2500" in text
    got, _ = read_raw_auv(p)
    assert got.attitude.source == "3DM"
    assert np.abs(np.angle(np.exp(1j * (got.attitude.heading_rad - a.heading_rad)))).max() < 1e-6
    rdi = read_raw_auv(p, RawReadOptions(attitude_source="RDI"))[0]
    assert np.allclose(np.rad2deg(rdi.attitude.heading_rad), 123.0)
    # the right image's VIS time is its own; the pair keeps the left time
    vis_r = [ln for ln in text.splitlines() if ln.startswith("VIS") and "_RC16" in ln]
    assert float(vis_r[0].split()[1]) == pytest.approx(right_t[0], abs=5e-4)
    assert np.allclose(got.images.stamp_s, nav.images.stamp_s, atol=5e-4)


def test_writer_interpolates_heading_across_north_for_rdi(tmp_path):
    from core.measurements import (AttitudeSamples, DepthSamples, DvlSamples, NavMeasurements)

    t = T0 + np.array([0.0, 1.0])
    att = AttitudeSamples(t, np.zeros(2), np.zeros(2), np.deg2rad([359.0, 1.0]))
    nav = NavMeasurements(DvlSamples(np.array([T0 + 0.5]), np.zeros((1, 3)), np.array([2.0]), np.array([True])),
                          DepthSamples(t, np.ones(2)), att)
    p = tmp_path / "x.RAW.auv"
    write_raw_auv(p, nav)
    rdi = next(ln for ln in p.read_text().splitlines() if ln.startswith("RDI"))
    assert " h:0 " in rdi or " h:360 " in rdi  # not 180


def test_a_forward_clock_glitch_drops_one_line_not_the_rest(tmp_path):
    stamps = [T0 + i for i in range(10)]
    stamps[4] = T0 + 86400.0  # one reading a day in the future
    text = "".join(f"PAROSCI: {t:.3f} {i}\n" for i, t in enumerate(stamps))
    text += "".join(f"RDI: {t:.3f} alt:2 vx:0.5 vy:0 vz:0 bt_status:0\n" for t in (T0, T0 + 1, T0 + 5000, T0 + 2))
    p = _write(tmp_path, text)
    nav, report = read_raw_auv(p)
    assert nav.depth.depth_m.tolist() == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert report.examples["forward time jump (PAROSCI)"] == [f"{p}:5"]
    assert np.allclose(nav.dvl.stamp_s, [T0, T0 + 1, T0 + 2]) and report.counts["forward time jump (RDI)"] == 1
    assert "backwards stamp (PAROSCI)" not in report.counts
