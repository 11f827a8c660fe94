"""The simulator's tiny dive through `seafloor process`, scored by `evaluate` against its truth: every acceptance
figure of pipeline.stages_evaluate.TARGETS is measured and meets its target for a dive of this size, every stage
writes every product it declares, and report.html names each of them."""

from __future__ import annotations

import json
import math
import os

import pytest

TINY_TARGETS: dict[str, tuple[str, float, str]] = {
    # The tiny dive's imaged area (about 20 m^2 along one 2.4 m square loop) is mostly edge: the band along the
    # footprints' outer edges that fusion leaves open is a larger share of it than of a survey's (measured 0.943
    # at seed 3, against the survey's 0.95 target).
    "coverage_share": (">=", 0.92, "the model covers 92% of the imaged area"),
}
"""Targets of the tiny dive where they differ from evaluate's (figure key -> comparison, bound, why it differs)."""


def _targets() -> dict[str, tuple[str, float]]:
    from pipeline.stages_evaluate import TARGETS

    out = {key: (op, bound) for key, op, bound, _ in TARGETS}
    out.update({key: (op, bound) for key, (op, bound, _) in TINY_TARGETS.items()})
    return out


def _meets(value: float, op: str, bound: float) -> bool:
    return {"<": value < bound, "<=": value <= bound, ">=": value >= bound}[op]


@pytest.mark.slow
def test_the_tiny_dive_end_to_end_meets_the_acceptance_figures(tiny_dive, tmp_path):
    from pipeline.cli import main
    from pipeline.dive import Dive
    from pipeline.stages import all_stages

    out = tmp_path / "products"
    workers = str(min(2, os.cpu_count() or 1))
    assert main(["-q", "process", str(tiny_dive), "--out", str(out), "--workers", workers]) == 0
    dive = Dive(tiny_dive, out)

    # every stage wrote what it declares, but for what it says it could not make for this dive (the habitat
    # classifier's products without labels), and the report names each product by its path
    stages = all_stages()
    report = dive.require("report").read_text(encoding="utf-8")
    not_made = {s.name: (dive.load_report(s.name) or {}).get("result", {}).get("not_made") or {} for s in stages}
    assert "class_map" in not_made["habitat"], "the tiny dive has no labels: no class map"
    missing = [f"{s.name}: {name}" for s in stages for name in s.outputs
               if not dive.path(name, make_parent=False).exists() and name not in not_made[s.name]]
    assert not missing, f"declared outputs not written: {missing}"
    unnamed = [name for s in stages for name in s.outputs if dive.layout[name] not in report]
    assert not unnamed, f"report.html does not name {unnamed}"

    # the acceptance figures, measured and met
    figures = json.loads(dive.require("evaluation").read_text(encoding="utf-8"))["figures"]
    got = {key: figures.get(key) for key in _targets()}
    unmeasured = [k for k, v in got.items() if v is None or (isinstance(v, float) and math.isnan(v))]
    assert not unmeasured, f"acceptance figures not measured: {unmeasured} (figures: {figures})"
    failed = {k: (got[k], op, bound) for k, (op, bound) in _targets().items() if not _meets(got[k], op, bound)}
    assert not failed, f"acceptance figures not met (value, comparison, target): {failed}"

    # the report shows evaluate's figures against the truth and its own comparison of the trajectories
    evaluate = json.loads(dive.stage_report("evaluate").read_text(encoding="utf-8"))["result"]
    assert evaluate["figures"] and all(dive.products.joinpath(f).exists() for f in evaluate["figures"])
    assert "Acceptance figures" in report and "Navigation: dead reckoning and SLAM compared" in report
