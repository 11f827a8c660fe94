"""`seafloor init` and `seafloor check` on crafted dive folders; raw inputs are never written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main
from core.dive_spec import load_dive_spec
from core.errors import DiveLayoutError

from .conftest import T0, make_nav, snapshot, write_acfr_dive


def test_init_then_check_a_real_layout_acfr_dive(acfr_dive, capsys):
    before = snapshot(acfr_dive)
    assert main(["init", str(acfr_dive)]) == 0
    spec = load_dive_spec(acfr_dive / "dive.yaml")
    assert (spec.origin.latitude_deg, spec.origin.longitude_deg) == (-33.84, 151.26)  # from mission.cfg
    assert spec.nav.format == "acfr_raw" and spec.nav.files == ("dRAWLOGS_cv/combined.RAW.auv",)
    assert spec.images.folder == "i20240512_031500_cv" and spec.images.format == "acfr"
    assert (spec.calibration.format, spec.calibration.file) == ("acfr_calib", "calib/stereo.calib")
    text = (acfr_dive / "dive.yaml").read_text()
    assert "REVIEW" in text and "# origin from mission.cfg" in text
    capsys.readouterr()
    assert main(["check", str(acfr_dive)]) == 0
    out = capsys.readouterr().out
    assert "DVL              100     5.00" in out
    assert "attitude         200    10.00" in out and "source PHINS_COMPASS" in out
    assert "image pairs: 10; unpaired images: 0" in out
    assert "baseline 69.5 mm" in out and "left fx 76.8" in out
    assert "combined.RAW.auv:" in out and "RDI ping without valid bottom track" in out
    assert out.rstrip().endswith("OK")
    after = snapshot(acfr_dive)
    assert after.pop("dive.yaml")
    assert after == before  # raw inputs untouched, nothing else written


def test_init_refuses_to_overwrite_without_force(acfr_dive, capsys):
    assert main(["init", str(acfr_dive)]) == 0
    (acfr_dive / "dive.yaml").write_text((acfr_dive / "dive.yaml").read_text() + "# my edits\n")
    assert main(["init", str(acfr_dive)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert "# my edits" in (acfr_dive / "dive.yaml").read_text()
    assert main(["init", "--force", str(acfr_dive)]) == 0
    assert "# my edits" not in (acfr_dive / "dive.yaml").read_text()


def test_init_needs_an_origin_without_mission_cfg(tmp_path, capsys):
    dive = write_acfr_dive(tmp_path / "d", with_mission_cfg=False)
    nav = make_nav()
    nav.gps = None
    dive = write_acfr_dive(tmp_path / "d", nav=nav, with_mission_cfg=False)
    assert main(["init", str(dive)]) == 1
    assert "pass --origin=LAT,LON" in capsys.readouterr().err
    assert not (dive / "dive.yaml").exists()
    assert main(["init", "--origin=-33.5,151.1", str(dive)]) == 0
    assert load_dive_spec(dive / "dive.yaml").origin.latitude_deg == -33.5


def test_init_takes_the_origin_from_a_gps_fix_with_lat_lon(tmp_path):
    from core.formats.acfr_raw import write_raw_auv
    from core.geo import LocalFrame

    dive = write_acfr_dive(tmp_path / "d", with_mission_cfg=False)
    frame = LocalFrame(-42.5, 147.25)
    write_raw_auv(dive / "dRAWLOGS_cv" / "combined.RAW.auv", make_nav(), local_frame=frame)
    assert main(["init", str(dive)]) == 0
    spec = load_dive_spec(dive / "dive.yaml")
    first = LocalFrame(spec.origin.latitude_deg, spec.origin.longitude_deg)
    n, e = frame.to_north_east(np.array([spec.origin.latitude_deg]), np.array([spec.origin.longitude_deg]))
    assert np.hypot(n[0] - 1.0, e[0] - 2.0) < 1e-3  # the fix at (1, 2) m became the origin
    assert first.origin_lat_deg != frame.origin_lat_deg


def test_check_reports_an_unknown_dive_yaml_key_with_its_line(acfr_dive, capsys):
    assert main(["init", str(acfr_dive)]) == 0
    lines = (acfr_dive / "dive.yaml").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("calibration:"))
    lines.insert(k + 1, "  fille: calib/other.calib")
    (acfr_dive / "dive.yaml").write_text("\n".join(lines) + "\n")
    assert main(["check", str(acfr_dive)]) == 1
    out = capsys.readouterr().out
    assert f"dive.yaml:{k + 2}" in out and "did you mean file?" in out and "NOT OK" in out
    with pytest.raises(DiveLayoutError, match=rf"dive.yaml:{k + 2}: .*did you mean file\?"):
        load_dive_spec(acfr_dive / "dive.yaml")


def test_check_fails_on_a_broken_calibration(acfr_dive, capsys):
    assert main(["init", str(acfr_dive)]) == 0
    calib = acfr_dive / "calib" / "stereo.calib"
    calib.write_text(" ".join(calib.read_text().split()[:-1]) + "\n")
    assert main(["check", str(acfr_dive)]) == 1
    out = capsys.readouterr().out
    assert "ERROR: calib/stereo.calib" in out and "has 56 numbers" in out
    assert "expected 55 (no k3), 57 (k3) or 100" in out


def test_check_reports_unpaired_missing_images_and_gaps(tmp_path, capsys):
    nav = make_nav(n_s=60.0, n_pairs=12)
    keep = (nav.dvl.stamp_s < T0 + 20) | (nav.dvl.stamp_s > T0 + 35)  # a 15 s DVL gap
    nav.dvl.stamp_s, nav.dvl.velocity_body_mps = nav.dvl.stamp_s[keep], nav.dvl.velocity_body_mps[keep]
    nav.dvl.altitude_m, nav.dvl.valid = nav.dvl.altitude_m[keep], nav.dvl.valid[keep]
    nav.images.right[3] = nav.images.right[3].replace("_RC16", "_XC16")  # no longer a right image
    dive = write_acfr_dive(tmp_path / "d", nav=nav, skip_images=1)  # first left image not on disk
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    rc = main(["check", str(dive)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "image pairs: 11; unpaired images: 1" in out
    assert "1 of 22 paired images are not on disk" in out
    assert "DVL: 1 gap(s), largest 15.4 s after 2024-05-12 03:15:19.800 UTC" in out
    assert "XC16" in out  # the odd VIS filename is reported with its line


def test_check_without_dive_yaml_says_run_init(tmp_path, capsys):
    dive = write_acfr_dive(tmp_path / "d")
    assert main(["check", str(dive)]) == 1
    assert "seafloor init" in capsys.readouterr().out


def test_load_nav_finds_logs_and_pairs_images_from_the_folder(tmp_path):
    from core.formats.load import load_calibration, load_nav

    nav = make_nav()
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.images = None  # a log without VIS lines: pairs come from the image folder
    from core.formats.acfr_raw import write_raw_auv

    write_raw_auv(dive / "dRAWLOGS_cv" / "combined.RAW.auv", nav)
    (dive / "dive.yaml").write_text("origin: {latitude_deg: -33.84, longitude_deg: 151.26}\n"
                                    "images: {folder: i20240512_031500_cv}\n")
    spec = load_dive_spec(dive / "dive.yaml")
    got = load_nav(dive, spec)
    assert len(got.images) == 10 and got.images.left[0].endswith("_LC16.tif")
    assert len(got.dvl.stamp_s) == 100
    assert load_calibration(dive, spec).image_size == (64, 48)


def test_init_and_check_a_native_dive(tmp_path, capsys):
    from core.formats.native import write_native_nav
    from core.formats.opencv_yaml import write_opencv_stereo_yaml

    from .conftest import make_calib

    dive = tmp_path / "auv_dive"
    write_native_nav(dive / "nav", make_nav())
    write_opencv_stereo_yaml(dive / "calib" / "stereo.yaml", make_calib())
    before = snapshot(dive)
    assert main(["init", "--origin", "10.5,-20.25", str(dive)]) == 0
    spec = load_dive_spec(dive / "dive.yaml")
    assert spec.nav.format == "native" and spec.nav.files == ("nav",)
    assert spec.images.format == "native" and spec.calibration.format == "opencv_yaml"
    capsys.readouterr()
    rc = main(["check", str(dive)])
    out = capsys.readouterr().out
    assert "image pairs: 10" in out and "baseline 69.5 mm" in out
    assert rc == 1 and "ERROR:" in out and "20 of 20 paired images are not on disk" in out  # no image files
    after = snapshot(dive)
    after.pop("dive.yaml")
    assert after == before


def test_check_counts_many_unpaired_and_images_missing_from_the_log(tmp_path, capsys):
    import shutil

    nav = make_nav(n_pairs=12)
    for i in range(7):  # 7 rights that no longer match their lefts (> the 5 examples a report keeps)
        nav.images.right[i] = nav.images.right[i].replace("_RC16", "_LC16").replace("_0", "_9", 1)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    imdir = dive / "i20240512_031500_cv"
    shutil.copy(imdir / nav.images.left[8], imdir / "PR_20240512_041500_000_LC16.tif")  # not in the log
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    assert main(["check", "--pairs", "0", str(dive)]) == 0
    out = capsys.readouterr().out
    assert "image pairs: 5; unpaired images: 14" in out
    assert "1 image file(s) on disk are not in the log's VIS lines, e.g. PR_20240512_041500_000_LC16.tif" in out


def test_reader_ignores_a_byte_order_mark(tmp_path):
    from core.formats.acfr_raw import read_raw_auv

    p = tmp_path / "bom.RAW.auv"
    p.write_text(f"\ufeffPAROSCI: {T0:.3f} 12.5\nPAROSCI: {T0 + 1:.3f} 12.6\n", encoding="utf-8")
    nav, report = read_raw_auv(p)
    assert nav.depth.depth_m.tolist() == [12.5, 12.6] and report.counts == {}


def test_init_finds_the_native_image_folder_from_images_csv(tmp_path):
    import cv2

    from core.formats.native import write_native_nav
    from core.formats.opencv_yaml import write_opencv_stereo_yaml

    from .conftest import make_calib

    nav = make_nav()
    nav.images.left = [f"left_{i:03d}.png" for i in range(len(nav.images))]  # not ACFR names
    nav.images.right = [f"right_{i:03d}.png" for i in range(len(nav.images))]
    dive = tmp_path / "auv"
    write_native_nav(dive / "nav", nav)
    write_opencv_stereo_yaml(dive / "calib" / "stereo.yaml", make_calib())
    (dive / "images").mkdir()
    for n in [*nav.images.left, *nav.images.right]:
        cv2.imwrite(str(dive / "images" / n), np.zeros((48, 64), np.uint16))
    assert main(["init", "--origin=1,2", str(dive)]) == 0
    spec = load_dive_spec(dive / "dive.yaml")
    assert spec.images.folder == "images" and spec.images.format == "native"
    (dive / "images" / nav.images.right[2]).unlink()
    assert main(["check", str(dive)]) == 0


def test_check_reports_loss_of_bottom_lock(tmp_path, capsys):
    nav = make_nav(n_s=30.0)
    nav.dvl.valid[(nav.dvl.stamp_s > T0 + 10) & (nav.dvl.stamp_s < T0 + 18)] = False
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    assert main(["check", "--pairs", "0", str(dive)]) == 0
    out = capsys.readouterr().out
    assert "DVL lock" in out and "DVL bottom lock lost 1 time(s), longest 8.0 s after 2024-05-12 03:15:10.000" in out


def test_check_spots_a_clock_offset_between_images_and_navigation(tmp_path, capsys):
    import json

    from core.formats.acfr_raw import write_raw_auv

    nav = make_nav()
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.images.stamp_s = nav.images.stamp_s + 9 * 3600  # the camera computer logged its VIS times in JST
    write_raw_auv(dive / "dRAWLOGS_cv" / "combined.RAW.auv", nav, right_stamps_s=nav.images.stamp_s + 0.002)
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    out_json = tmp_path / "check.json"
    assert main(["check", "--pairs", "0", "--json", str(out_json), str(dive)]) == 1
    out = capsys.readouterr().out
    assert "no image pair lies within the navigation's time span" in out and "about -9.00 h?" in out
    assert "differ from the times in their names by +32400.0 s" in out
    doc = json.loads(out_json.read_text())
    assert doc["ok"] is False and doc["n_pairs"] == 10 and any(p["fatal"] for p in doc["problems"])
    spec_text = (dive / "dive.yaml").read_text().replace("images: 0.0}", f"images: {-9 * 3600.0}}}")
    (dive / "dive.yaml").write_text(spec_text)
    assert main(["check", "--pairs", "0", str(dive)]) == 0


def test_check_reports_an_unreadable_image_as_an_image_problem(acfr_dive, capsys):
    assert main(["init", str(acfr_dive)]) == 0
    spec = load_dive_spec(acfr_dive / "dive.yaml")
    from core.formats.load import load_nav

    first = load_nav(acfr_dive, spec).images.right[0]
    (acfr_dive / spec.images.folder / first).write_bytes(b"not a tiff")
    capsys.readouterr()
    rc = main(["check", "--pairs", "1", str(acfr_dive)])
    out = capsys.readouterr().out
    assert rc == 0 and f"warning: {spec.images.folder}/{first}: unreadable image: 1 (not an image" in out
    assert "usable pairs 9 of 10" in out and "ERROR" not in out


def test_init_prefers_a_combined_log_over_the_logs_it_combines(acfr_dive):
    (acfr_dive / "dRAWLOGS_cv" / "20240512_0315.RAW.auv").write_text(f"PAROSCI: {T0:.3f} 1\n")
    assert main(["init", str(acfr_dive)]) == 0
    assert load_dive_spec(acfr_dive / "dive.yaml").nav.files == ("dRAWLOGS_cv/combined.RAW.auv",)
    assert "not the other 1 .RAW.auv file(s) it combines" in (acfr_dive / "dive.yaml").read_text()


def test_check_accepts_a_navigation_only_dive(tiny_dive, tmp_path, capsys):
    """A dive without its image folder (`seafloor simulate --no-images`, images not copied yet) checks with a warning."""
    import shutil

    from core.dive_spec import load_dive_spec

    dive = tmp_path / "navonly"
    folder = load_dive_spec(tiny_dive / "dive.yaml").images.folder
    shutil.copytree(tiny_dive, dive, ignore=lambda d, names: [folder] if Path(d) == tiny_dive else [])
    assert not (dive / folder).exists()
    capsys.readouterr()
    rc = main(["check", "--pairs", "0", str(dive)])
    out = capsys.readouterr().out
    assert rc == 0 and "image folder not found" in out and "navigation only" in out
