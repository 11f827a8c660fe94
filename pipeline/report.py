"""The dive report: one self-contained HTML file (figures inlined) that a scientist reads without a terminal.

It is assembled from what the stages left in `products/reports/<stage>.json`. A stage contributes to the report
through keys of its result dict:
  summary:   one line
  metrics:   {name: value} shown as a table (accuracy figures, counts)
  figures:   [product-relative PNG paths] inlined as images
  html:      [product-relative HTML fragment paths] inlined as they are
  warnings:  [strings]
  not_made:  {product name: why} for a declared output the stage could not make for this dive
and the framework adds wall time, CPU time and peak memory. The report ends with every stage's declared products,
each linked by its path relative to report.html (which lies at the top of the products folder).
"""

from __future__ import annotations

import base64
import html
import json
import logging
import time
from pathlib import Path
from typing import Any

from pipeline.stages import reason_counts

logger = logging.getLogger(__name__)

SECTION_TITLES = {
    "check": "What went in",
    "colour_model": "Colour and lighting model",
    "dead_reckoning": "Dead reckoning",
    "slam_initial": "SLAM with navigation sensors",
    "stereo_pairs": "Stereo pairs",
    "loop_closures": "Visual loop closures",
    "bundle_adjust": "Stereo bundle adjustment",
    "habitat": "Habitats",
    "pair_meshes": "Per-pair meshes",
    "fuse": "Volumetric fusion",
    "texture": "Texturing",
    "lod": "Levels of detail",
    "ortho": "Orthomosaic and bathymetry",
    "evaluate": "Accuracy against the simulation's truth",
    "report_previews": "Model and map previews",
    "report_navigation": "Navigation: dead reckoning and SLAM compared",
}

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#1b2631;line-height:1.45}
h1{border-bottom:3px solid #1f618d;padding-bottom:.2em}h2{color:#1f618d;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccd1d1;padding:.25em .6em;text-align:left;
font-size:.92em}th{background:#eaf2f8}td.num{text-align:right;font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #ccd1d1;margin:.4em 0}.warn{background:#fef5e7;border-left:4px solid #f39c12;
padding:.4em .8em;margin:.3em 0}.muted{color:#7f8c8d}figure{margin:.8em 0}
"""


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)) and len(v) <= 6 and all(isinstance(x, (int, float)) for x in v):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, (dict, list)):
        s = json.dumps(v, default=str)
        return s if len(s) < 200 else s[:197] + "..."
    return str(v)


def _table(rows: dict) -> str:
    out = ["<table>"]
    for k, v in rows.items():
        cls = ' class="num"' if isinstance(v, (int, float)) else ""
        out.append(f"<tr><th>{html.escape(str(k))}</th><td{cls}>{html.escape(_fmt(v))}</td></tr>")
    out.append("</table>")
    return "\n".join(out)


def _img(path: Path, caption: str = "") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    mime = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    cap = f"<figcaption class='muted'>{html.escape(caption)}</figcaption>" if caption else ""
    return f"<figure><img alt='{html.escape(path.name)}' src='data:{mime};base64,{data}'>{cap}</figure>"


def _skipped_section(reports: dict, order: list[str], max_rows: int = 50) -> list[str]:
    """What the dive lost: per stage, the items (pairs, images, cells, tiles) skipped or failed, how many of each
    reason and which, so that a degraded product is never mistaken for a complete one."""
    rows, lines = [], []
    for stage in order:
        res = reports[stage].get("result") or {}
        for kind, entries in (("skipped", res.get("skipped") or []), ("failed", res.get("failed") or [])):
            if not isinstance(entries, list) or not entries:
                continue
            counts = reason_counts(e.get("reason", "") for e in entries)
            why = "; ".join(f"{n} {html.escape(k)}" for k, n in counts.items())
            title = SECTION_TITLES.get(stage, stage)
            lines.append(f"<li><b>{html.escape(title)}</b>: {len(entries)} {kind} ({why})</li>")
            rows += [(title, kind, e) for e in entries]
    if not rows:
        return []
    out = ["<h2>Skipped and failed items</h2>", f"<p>{len(rows)} items could not be used; every product was made "
           "without them.</p>", "<ul>", *lines, "</ul>",
           "<table><tr><th>stage</th><th></th><th>item</th><th>reason</th></tr>"]
    for title, kind, e in rows[:max_rows]:
        out.append(f"<tr><td>{html.escape(title)}</td><td>{kind}</td><td>{html.escape(str(e.get('item', '')))}</td>"
                   f"<td>{html.escape(str(e.get('reason', '')))}</td></tr>")
    out.append("</table>")
    if len(rows) > max_rows:
        out.append(f"<p class='muted'>... and {len(rows) - max_rows} more (products/reports/&lt;stage&gt;.json "
                   "lists them all).</p>")
    return out


def _size(path: Path) -> str:
    """A product's size: bytes of a file, or the count and bytes of the files in a folder."""
    if path.is_file():
        n_files, n_bytes = 1, path.stat().st_size
    else:
        sizes = [p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.name.startswith(".")]
        n_files, n_bytes = len(sizes), sum(sizes)
    mb = f"{n_bytes / 1e6:.1f} MB" if n_bytes >= 1e5 else f"{n_bytes / 1e3:.1f} kB"
    return mb if path.is_file() else f"{n_files} files, {mb}"


def _products_section(dive, reports: dict, outputs: dict[str, list[str]]) -> list[str]:
    """Every stage's declared products with their paths (links relative to report.html) and sizes; one a stage
    could not make says why, one not made yet says so."""
    out = ["<h2>Products</h2><table><tr><th>stage</th><th>product</th><th>path</th><th>size</th></tr>"]
    for stage, names in outputs.items():
        not_made = ((reports.get(stage) or {}).get("result") or {}).get("not_made") or {}
        for name in names:
            rel = dive.layout[name]
            p = dive.path(name, make_parent=False)
            if name == "report":
                size = "this page"
            elif p.exists():
                size = _size(p)
            elif name in not_made:
                size = f"not made: {not_made[name]}"
            else:
                size = "not made yet"
            link = f"<a href='{html.escape(rel)}'>{html.escape(rel)}</a>" if p.exists() or name == "report" else \
                html.escape(rel)
            out.append(f"<tr><td>{html.escape(stage)}</td><td>{html.escape(name)}</td><td><code>{link}</code></td>"
                       f"<td>{html.escape(size)}</td></tr>")
    out.append("</table>")
    return out


def build_report(dive, dive_name: str = "dive", stage_order: list[str] | None = None,
                 outputs: dict[str, list[str]] | None = None) -> str:
    """The report's HTML text from the stage reports of `dive` (a pipeline.dive.Dive).

    Args:
        stage_order: the order of the sections (stages not named follow, sorted).
        outputs: stage -> the names of its declared products (pipeline.dive.LAYOUT), listed at the end.
    """
    products = dive.products
    reports: dict[str, dict] = {}
    for p in sorted(dive.reports_dir.glob("*.json")):
        try:
            reports[p.stem] = json.loads(p.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            logger.warning("%s: unreadable stage report, left out of the dive report", p)
    order = [s for s in (stage_order or []) if s in reports] + sorted(set(reports) - set(stage_order or []))
    order = [s for s in order if s != "report"]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>seafloor report: {html.escape(dive_name)}"
             f"</title><style>{CSS}</style></head><body>",
             f"<h1>Dive report: {html.escape(dive_name)}</h1>",
             f"<p class='muted'>Made by seafloor on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
             f"products in <code>{html.escape(str(products))}</code>.</p>"]
    parts += _skipped_section(reports, order)
    warnings = [(s, w) for s in order for w in (reports[s].get("result") or {}).get("warnings", [])]
    if warnings:
        parts.append("<h2>Warnings</h2>")
        parts += [f"<div class='warn'><b>{html.escape(s)}</b>: {html.escape(str(w))}</div>" for s, w in warnings]
    for stage in order:
        rep = reports[stage]
        res = rep.get("result") or {}
        parts.append(f"<h2>{html.escape(SECTION_TITLES.get(stage, stage))}</h2>")
        if res.get("summary"):
            parts.append(f"<p>{html.escape(str(res['summary']))}</p>")
        for frag in res.get("html", []):
            p = products / frag
            if p.exists():
                parts.append(p.read_text(encoding="utf-8"))
        if res.get("metrics"):
            parts.append(_table(res["metrics"]))
        else:
            scalars = {k: v for k, v in res.items() if k not in ("summary", "figures", "html", "warnings")
                       and isinstance(v, (int, float, str)) and not isinstance(v, bool)}
            if scalars:
                parts.append(_table(scalars))
        for fig in res.get("figures", []):
            p = products / fig
            if p.exists() and p.suffix.lower() in (".png", ".jpg", ".jpeg"):
                parts.append(_img(p, fig))
    if outputs:
        parts += _products_section(dive, reports, outputs)
    parts.append("<h2>Processing time and memory</h2><table><tr><th>stage</th><th>wall time (s)</th>"
                 "<th>CPU time (s)</th><th>peak memory (MB)</th><th>finished</th></tr>")
    total = 0.0
    for stage in order:
        r = reports[stage]
        if "wall_time_s" not in r:
            continue  # a section the report stage made itself
        total += float(r.get("wall_time_s", 0))
        parts.append(f"<tr><td>{html.escape(stage)}</td><td class='num'>{r.get('wall_time_s', '')}</td>"
                     f"<td class='num'>{r.get('cpu_time_s', '')}</td><td class='num'>{r.get('peak_rss_mb', '')}</td>"
                     f"<td>{html.escape(str(r.get('finished_utc', '')))}</td></tr>")
    parts.append(f"<tr><th>total</th><th class='num'>{total:.1f}</th><th></th><th></th><th></th></tr></table>")
    parts.append("</body></html>")
    return "\n".join(parts)
