"""The `mosaic` stage of `seafloor process` on the tiny dive: nothing made while its navigation is usable, the
camera-only mosaic once the navigation is marked unreliable, and fresh on a second run."""

from __future__ import annotations

import csv
import json

import pytest

from pipeline.dive import Dive

pytestmark = pytest.mark.slow


def test_mosaic_stage_runs_only_without_usable_navigation(tiny_dive, tmp_path):
    from pipeline.runner import process_dive

    out = tmp_path / "products"
    process_dive(str(tiny_dive), out=str(out), stop="mosaic", workers=1)
    dive = Dive(tiny_dive, out)
    report = dive.load_report("mosaic")
    assert set(report["result"]["not_made"]) >= {"mosaic_image", "mosaic_transforms"}
    assert not dive.path("mosaic_transforms", make_parent=False).exists()

    process_dive(str(tiny_dive), out=str(out), stop="mosaic", workers=1,
                 overrides=["mosaic.navigation_unreliable=true"])
    report = dive.load_report("mosaic")
    res = report["result"]
    assert res["navigation_state"] == "unreliable"
    n = len(dive.nav.images)
    assert res["frames"] == n and res["placed"] >= 0.9 * n, res["summary"]
    rows = list(csv.DictReader(dive.path("mosaic_transforms", make_parent=False).open()))
    assert len(rows) == n and sum(r["placed"] == "1" for r in rows) == res["placed"]
    assert dive.path("mosaic_image", make_parent=False).stat().st_size > 10_000
    assert dive.path("mosaic_graph_png", make_parent=False).exists()
    summary = json.loads(dive.path("mosaic_summary", make_parent=False).read_text())
    assert summary["links_by_kind"]["overlap"] > 0  # the square loop closes on itself
    # the report shows the mosaic and its match graph
    assert set(res["figures"]) == {str(dive.path(n, make_parent=False).relative_to(out))
                                   for n in ("mosaic_image", "mosaic_graph_png")}

    # unchanged inputs and settings: the stage is fresh and skipped
    mtime = dive.path("mosaic_summary", make_parent=False).stat().st_mtime_ns
    process_dive(str(tiny_dive), out=str(out), stop="mosaic", workers=1,
                 overrides=["mosaic.navigation_unreliable=true"])
    assert dive.path("mosaic_summary", make_parent=False).stat().st_mtime_ns == mtime
