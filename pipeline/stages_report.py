"""The `report` stage: previews of the maps, then products/report.html from every stage's report."""

from __future__ import annotations

import logging
from pathlib import Path

from core.atomic import atomic_write_text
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
    nav_figures = _navigation_figures(ctx)
    figures += nav_figures
    order = list(ORDER)
    order.insert(order.index("pair_meshes") if "pair_meshes" in order else len(order), "report_navigation")
    text = build_report(products, ctx.dive.spec.name, order + ["report_previews"])
    out = ctx.dive.product("report.html")
    atomic_write_text(out, text)
    return {"summary": f"report.html ({len(text) / 1e6:.1f} MB)", "figures": figures}


def _navigation_figures(ctx) -> list[str]:
    """The Williams et al. (2010) figures 7-10 comparing every trajectory product (seafloor compare)."""
    from pipeline.commands.compare import compare

    nav = ctx.dive.products / "nav"
    order = ["dead_reckoning", "slam_initial", "slam_pose_graph", "slam"]
    paths = [nav / f"{s}.tum" for s in order if (nav / f"{s}.tum").exists()]
    if not paths:
        return []
    truth = ctx.dive.truth_dir / "camera_poses.tum" if ctx.dive.truth_dir else None
    try:
        res = compare(paths, truth if truth and truth.exists() else None, ctx.dive.product("report/nav/x").parent)
    except Exception as e:  # noqa: BLE001 - a failed figure must not cost the report
        logger.warning("report: navigation comparison failed: %s", e)
        return []
    rel = [str(Path(f).resolve().relative_to(ctx.dive.products.resolve())) for f in res["figures"]]
    ctx.dive.save_report("report_navigation", {"stage": "report_navigation", "status": "done", "result": {
        "summary": "Tracks (with USBL fixes and loop-closure links), position difference, 2-sigma uncertainty, "
                   "innovations with their 2-sigma bounds, and loop-closure registration errors under each "
                   "trajectory (as Williams et al. 2010, figures 7-10).", "figures": rel}})
    return rel


# The report reflects the latest stage reports, so it is re-made on every run.
STAGES = [("report", make_report, [], ["report"], (), True)]
