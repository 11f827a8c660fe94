"""The `report` stage: previews of the maps, then products/report.html from every stage's report.

The report reads products and stage reports only, never truth/: what was measured against the truth is evaluate's,
and the report shows evaluate's section as evaluate wrote it.
"""

from __future__ import annotations

import logging
from pathlib import Path

from core.atomic import atomic_write_text
from pipeline.report import build_report

logger = logging.getLogger(__name__)


def _relative(dive, path: str | Path) -> str:
    """A product's path relative to the products folder, as stage reports name figures."""
    return str(Path(path).resolve().relative_to(dive.products.resolve()))


def make_report(ctx) -> dict:
    from pipeline import previews
    from pipeline.stages import ORDER, all_stages

    dive = ctx.dive
    figures = []
    for product, fn, png in (("orthomosaic", previews.ortho_preview, "orthomosaic.png"),
                             ("bathymetry", previews.bathymetry_preview, "bathymetry.png")):
        src = dive.path(product, make_parent=False)
        if src.exists():
            try:
                figures.append(_relative(dive, fn(src, dive.report_file(png))))
            except Exception as e:  # noqa: BLE001 - a failed preview must not cost the report
                logger.warning("report: preview of %s failed: %s", src, e)
    if figures:
        dive.save_report("report_previews", {"stage": "report_previews", "status": "done",
                                             "result": {"summary": "Map previews", "figures": figures}})
    nav_figures = _navigation_figures(dive)
    figures += nav_figures
    order = list(ORDER)
    order.insert(order.index("pair_meshes") if "pair_meshes" in order else len(order), "report_navigation")
    outputs = {s.name: list(s.outputs) for s in all_stages()}
    text = build_report(dive, dive.spec.name, order + ["report_previews"], outputs)
    out = dive.path("report")
    atomic_write_text(out, text)
    return {"summary": f"report.html ({len(text) / 1e6:.1f} MB)", "figures": figures}


def _navigation_figures(dive) -> list[str]:
    """The Williams et al. (2010) figures 7-10 comparing every trajectory product with the others (seafloor
    compare; evaluate draws them against the truth)."""
    from pipeline.nav_compare import compare_dive

    try:
        made = compare_dive(dive, dive.path("report_nav"))
    except Exception as e:  # noqa: BLE001 - a failed figure must not cost the report
        logger.warning("report: navigation comparison failed: %s", e)
        return []
    if made is None:
        return []
    paths, res = made
    rel = [_relative(dive, f) for f in res["figures"]]
    dive.save_report("report_navigation", {"stage": "report_navigation", "status": "done", "result": {
        "summary": f"Tracks (with USBL fixes and loop-closure links), position difference to {paths[0].stem}, "
                   "2-sigma uncertainty, innovations with their 2-sigma bounds, and loop-closure registration "
                   "errors under each trajectory (as Williams et al. 2010, figures 7-10).", "figures": rel}})
    return rel


# The report reflects the latest stage reports, so it is re-made on every run.
STAGES = [("report", make_report, [], ["report"], (), True)]
