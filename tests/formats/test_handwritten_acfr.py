"""A dive written by hand in ACFR's own style (not by our writers): tabs, mixed key forms, foreign labels."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cli import main
from core.dive_spec import load_dive_spec
from core.formats.acfr_calib import read_acfr_calib
from core.formats.load import load_calibration, load_nav

T0 = 1226464210.0  # 2008-11-12 04:30:10 UTC

# 57 numbers laid out as ACFR's sample files are (structured's calibFile.cpp): one value group per line.
CALIB = """2
1360 1024
1732.5  0  680.1
0  1731.9  511.7
0  0  1
-0.153  0.225  0.0003  -0.0002  -0.12
1 0 0
0 1 0
0 0 1
0 0 0
1360 1024
1736.2  0  675.3
0  1735.8  515.2
0  0  1
-0.149  0.198  0.0001  0.0004  -0.09
0.99999  0.00131  -0.00401
-0.00130  0.99999  0.00250
0.00401  -0.00249  0.99999
-0.0695  -0.0001  -0.0007
"""


def _log() -> str:
    out = []
    for i in range(50):
        t = T0 + 0.2 * i
        h = (358.0 + 0.2 * i) % 360  # crosses north
        out.append(f"RDI:\t{t:.3f}\talt:5.30 r1:5.43 r2:5.48 r3:6.06 r4:5.73 h:{h:.2f} p:0.66 r:-1.29 vx:0.574 "
                   f"vy:-0.011 vz:0.021 nx:0.000 ny:0.000 nz:0.000 COG:0.00 SOG:0.00 bt_status:0 h_true:0.00 "
                   f"p_gimbal:0.00 sv:1501.9")
        out.append(f"PHINS_COMPASS:  {t + 0.05:.3f}  r: -1.30 p: 0.65 h: {h:.3f} std_r: 0.01 std_p: 0.01 std_h: 0.05")
        if i % 2 == 0:
            out.append(f"PAROSCI:\t{t + 0.1:.3f}\t{60.0 + 0.01 * i:.3f}")
        if i % 10 == 0:
            out.append(f"EVOLOGICS_FIX:\t{t:.3f}\ttarget_x:3.1 target_y:4.2")
            out.append(f"SSBL_FIX: {t:.3f} ship_x: None ship_y: None target_x: 3.1 target_y: 4.2 target_z: 60.2 "
                       f"target_hr: 5.2 target_sr: 60.4 target_bearing: 53.6")
    return "\n".join(out) + "\n"


@pytest.fixture
def handwritten_dive(tmp_path):
    import cv2

    from core.formats.acfr_images import acfr_image_name

    d = tmp_path / "r20081112_043010_ng2"
    (d / "dRAWLOGS_cv").mkdir(parents=True)
    text = _log()
    vis = []
    for k in range(4):
        t = T0 + 0.12 + k * 1.0
        for side, dt in (("L", 0.0), ("R", 0.001)):
            name = acfr_image_name(t + dt, side)
            vis.append(f"VIS:\t{t + dt:.3f}\t[{t + dt:.3f}]\t{name}\texp: 6000")
            (d / "i20081112_043010_cv").mkdir(exist_ok=True)
            cv2.imwrite(str(d / "i20081112_043010_cv" / name), np.zeros((1024, 1360), np.uint16))
    (d / "dRAWLOGS_cv" / "ng2.RAW.auv").write_text(text + "\n".join(vis) + "\n")
    (d / "calib").mkdir()
    (d / "calib" / "ng2_20081112.calib").write_text(CALIB)
    (d / "dRAWLOGS_cv" / "mission.cfg").write_text('MAG_VAR_LAT -43.0702\nMAG_VAR_LNG 147.9573\n'
                                                   'MAG_VAR_DATE "2008/11/12"\nMAGNETIC_VAR_DEG 14.5\n')
    return d


def test_handwritten_calib_reads_as_acfr_documents_it(handwritten_dive):
    c = read_acfr_calib(handwritten_dive / "calib" / "ng2_20081112.calib")
    assert c.image_size == (1360, 1024)
    assert c.K_left[0, 0] == 1732.5 and c.K_right[1, 2] == 515.2 and c.dist_left[4] == -0.12
    assert c.baseline_m == pytest.approx(np.sqrt(0.0695**2 + 0.0001**2 + 0.0007**2), abs=1e-12)  # the 7 cm Sirius baseline


def test_init_and_check_a_handwritten_acfr_dive(handwritten_dive, capsys):
    d = handwritten_dive
    assert main(["init", str(d)]) == 0
    spec = load_dive_spec(d / "dive.yaml")
    assert spec.origin.latitude_deg == -43.0702 and spec.calibration.file == "calib/ng2_20081112.calib"
    nav = load_nav(d, spec)
    assert len(nav.dvl.stamp_s) == 50 and nav.dvl.valid.all()
    assert np.allclose(nav.dvl.velocity_body_mps[0], [0.574, -0.011, 0.021])
    assert nav.attitude.source == "PHINS_COMPASS" and len(nav.attitude.stamp_s) == 50
    h = np.rad2deg(nav.attitude.heading_rad)
    assert h.min() >= 0 and h.max() < 360 and np.any(h > 359) and np.any(h < 1)
    assert len(nav.depth.stamp_s) == 25 and nav.depth.depth_m[0] == pytest.approx(60.0)
    assert len(nav.usbl.stamp_s) == 5 and np.isnan(nav.usbl.ship_ne_m).all()  # ship position "None"
    assert len(nav.images) == 4
    assert nav.report.counts == {"unknown label EVOLOGICS_FIX": 5}
    assert load_calibration(d, spec).image_size == (1360, 1024)
    capsys.readouterr()
    assert main(["check", "--pairs", "1", str(d)]) == 0
    out = capsys.readouterr().out
    assert "skipped labels (sensors seafloor does not use): EVOLOGICS_FIX 5" in out and "baseline 69.5 mm" in out
    assert "no texture to measure the calibration on" in out  # black test images
