"""The `report` stage: previews of the maps, then products/report.html from every stage's report."""

from __future__ import annotations

import logging

from pipeline.atomic import atomic_write_text
from pipeline.report import build_report

logger = logging.getLogger(__name__)


def make_report(ctx) -> dict:
    from pipeline import previews
    from pipeline.stages import ORDER

    products = ctx.dive.products
    figures = []
    for name, fn, src in (("report/orthomosaic.png", previews.ortho_preview, "ortho/orthomosaic.tif"),
                          ("report/bathymetry.png", previews.bathymetry_preview, "ortho/bathymetry.tif")):
        if (products / src).exists():
            try:
                fn(products / src, ctx.dive.product(name))
                figures.append(name)
            except Exception as e:  # noqa: BLE001 - a failed preview must not cost the report
                logger.warning("report: preview of %s failed: %s", src, e)
    if figures:
        ctx.dive.save_report("report_previews", {"stage": "report_previews", "status": "done",
                                                 "result": {"summary": "Map previews", "figures": figures}})
    text = build_report(products, ctx.dive.spec.name, ORDER + ["report_previews"])
    out = ctx.dive.product("report.html")
    atomic_write_text(out, text)
    return {"summary": f"report.html ({len(text) / 1e6:.1f} MB)", "figures": figures}


# The report reflects the latest stage reports, so it is re-made on every run.
STAGES = [("report", make_report, [], ["report.html"], None, True)]
