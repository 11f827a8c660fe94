"""init and check on the simulator's tiny dive (written with these formats' writers): the two sides agree."""

from __future__ import annotations

import shutil

from pipeline.cli import main
from core.dive_spec import load_dive_spec
from pipeline.inspect_dive import check_dive

from .conftest import snapshot


def test_check_passes_on_the_simulated_dive_and_measures_its_calibration(tiny_dive):
    before = snapshot(tiny_dive)
    res = check_dive(tiny_dive, n_image_pairs=2)
    assert res.ok, [str(p) for p in res.problems]
    streams = {s.name: s for s in res.streams}
    assert streams["DVL"].count > 50 and abs(streams["DVL"].rate_hz - 5.0) < 0.1
    assert streams["attitude"].extra == "source PHINS_COMPASS"
    assert res.n_pairs > 20 and res.n_unpaired == 0
    fe = res.calibration["features"]
    assert fe["n_matches"] > 500 and fe["dy_median_px"] < 0.3  # the simulator renders with the written calibration
    assert snapshot(tiny_dive) == before


def test_init_on_the_raw_part_of_the_simulated_dive_finds_what_the_simulator_wrote(tiny_dive, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    truth_spec = load_dive_spec(tiny_dive / "dive.yaml")
    for rel in ("calib", "dRAWLOGS_cv", truth_spec.images.folder):
        shutil.copytree(tiny_dive / rel, raw / rel)
    o = truth_spec.origin
    assert main(["init", f"--origin={o.latitude_deg},{o.longitude_deg}", str(raw)]) == 0
    spec = load_dive_spec(raw / "dive.yaml")
    assert spec.nav == truth_spec.nav
    assert spec.images.folder == truth_spec.images.folder and spec.calibration == truth_spec.calibration
