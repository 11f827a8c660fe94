"""The tiny simulated dive written as a ROS 2 bag (MCAP) and as an oplab dive, each through `seafloor init`, `check`
and `process` exactly as a user runs them: the refined trajectory and the model must be as accurate as the ACFR
version's (within 10 %), and check must show each bag topic and each oplab file with its count, rate and gaps."""

from __future__ import annotations

import json
import os

import pytest

BOUND = 0.10
"""Largest relative difference from the ACFR dive's figures (the same readings, read through another format)."""


def _figures(products) -> dict:
    f = json.loads((products / "evaluation" / "truth.json").read_text(encoding="utf-8"))["figures"]
    return {"refined ATE (m)": f["slam ate_aligned_m"], "model error median (m)": f["mesh_error_median_m"]}


@pytest.mark.slow
def test_bag_and_oplab_versions_of_a_dive_process_as_accurately_as_the_acfr_one(tiny_dive, tmp_path, capsys):
    from pipeline.cli import main
    from simulation.writers_oplab import write_oplab_dive
    from simulation.writers_ros import write_rosbag_dive

    workers = str(min(2, os.cpu_count() or 1))
    write_rosbag_dive(tiny_dive, tmp_path / "bag", "mcap")
    write_oplab_dive(tiny_dive, tmp_path / "oplab")
    results = {}
    for name, dive in (("acfr", tiny_dive), ("rosbag2", tmp_path / "bag"), ("oplab", tmp_path / "oplab")):
        out = tmp_path / f"products_{name}"
        if name != "acfr":
            assert main(["-q", "init", str(dive), "--out", str(out)]) == 0
            capsys.readouterr()
            assert main(["check", str(dive), "--out", str(out)]) == 0
            shown = capsys.readouterr().out
            if name == "rosbag2":
                for topic in ("/dvl/twist", "/imu/data", "/depth/pressure", "/usbl/fix", "/stereo/left/image_raw",
                              "/stereo/right/camera_info", "/tf_static"):
                    assert topic in shown, topic
                assert "TwistWithCovarianceStamped; dvl" in shown and "rate Hz" in shown
            else:
                for f in ("nav/nav_standard.json:velocity", "nav/nav_standard.json:orientation",
                          "nav/nav_standard.json:image", "_LC*", "_RC*"):
                    assert f in shown, f
        assert main(["-q", "process", str(dive), "--out", str(out), "--workers", workers]) == 0
        results[name] = _figures(out)
        assert (out / "nav" / "slam_nav_standard.csv").is_file()
    print(json.dumps(results, indent=1))
    ref = results["acfr"]
    for name in ("rosbag2", "oplab"):
        for k, v in results[name].items():
            assert abs(v - ref[k]) <= BOUND * ref[k], f"{name} {k}: {v:.5f} vs ACFR {ref[k]:.5f}"
