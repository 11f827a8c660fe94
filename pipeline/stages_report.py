"""The `report` stage: products/report.html from every stage's report."""

from __future__ import annotations

from pipeline.atomic import atomic_write_text
from pipeline.report import build_report


def make_report(ctx) -> dict:
    from pipeline.stages import ORDER

    text = build_report(ctx.dive.products, ctx.dive.spec.name, ORDER)
    out = ctx.dive.product("report.html")
    atomic_write_text(out, text)
    return {"summary": f"report.html ({len(text) / 1e6:.1f} MB)"}


# The report reflects the latest stage reports, so it is re-made on every run.
STAGES = [("report", make_report, [], ["report.html"], None, True)]
