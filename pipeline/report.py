"""The dive report: one self-contained HTML file (figures inlined) that a scientist reads without a terminal.

It opens with the dive at a glance (a map of the orthomosaic with both tracks, the figures that matter in words with
their units, the viewer and every product with what opens it), then a section per stage, and ends with the
processing details (time and memory per stage, the settings) folded away.

It is assembled from what the stages left in `products/reports/<stage>.json`. A stage contributes to the report
through keys of its result dict:
  summary:   one line
  metrics:   {name: value} shown as a table (accuracy figures, counts)
  figures:   [product-relative PNG paths] inlined as images
  html:      [product-relative HTML fragment paths] inlined as they are
  warnings:  [strings]
  not_made:  {product name: why} for a declared output the stage could not make for this dive
and the framework adds wall time, CPU time and peak memory. Every key is shown in words with its unit
(`label`, `format_value`), and numbers inside free text are given a sensible precision (`tidy_text`).
"""

from __future__ import annotations

import base64
import html
import json
import logging
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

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
    "viewer": "Browser viewer",
    "mosaic": "Camera-only mosaic",
    "report_previews": "Model and map previews",
    "report_navigation": "Navigation: dead reckoning and SLAM compared",
}

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:1.2em auto;padding:0 1em;
color:#1b2631;line-height:1.45}
h1{border-bottom:3px solid #1f618d;padding-bottom:.2em;margin-bottom:.2em}h2{color:#1f618d;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccd1d1;padding:.25em .6em;text-align:left;
font-size:.92em}th{background:#eaf2f8}td.num{text-align:right;font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #ccd1d1;margin:.4em 0}.warn{background:#fef5e7;border-left:4px solid #f39c12;
padding:.4em .8em;margin:.3em 0}.muted{color:#7f8c8d}figure{margin:.8em 0}
.glance{display:flex;gap:1.2em;align-items:flex-start;flex-wrap:wrap}.glance figure{flex:1 1 480px;margin:0}
.glance .facts{flex:1 1 380px}.facts th{width:11em;font-weight:600}.viewer{font-size:1.1em;margin:.6em 0}
details{margin:1.5em 0}summary{cursor:pointer;color:#1f618d;font-weight:600;font-size:1.2em}
"""

# --- quantities in words -----------------------------------------------------------------------------------------

SUFFIX_UNITS = [("_m2", "m²"), ("_mps", "m/s"), ("_per_m", "per m"), ("_mb", "MB"), ("_px", "px"), ("_deg", "deg"),
                ("_s", "s"), ("_m", "m"), ("_share", "%")]
"""Unit suffixes of result keys, longest first."""

KEY_LABELS: dict[str, tuple[str, str]] = {
    "n_pairs": ("stereo pairs", ""), "n_processed": ("pairs processed in this run", ""),
    "n_existing": ("pairs kept from an earlier run", ""), "n_skipped_existing": ("items kept from an earlier run", ""),
    "n_skipped": ("skipped", ""), "n_images": ("images", ""), "n_poses": ("poses", ""),
    "n_image_poses": ("poses at image times", ""), "n_factors": ("factors in the graph", ""),
    "n_accepted": ("loop closures accepted", ""), "n_hypotheses": ("loop closures tried", ""),
    "n_visual_odometry": ("visual odometry links", ""), "n_tracks": ("feature tracks", ""),
    "n_observations": ("feature observations", ""), "n_links": ("links between pairs", ""),
    "n_cells": ("cells", ""), "n_empty_cells": ("empty cells", ""), "n_vertices": ("vertices", ""),
    "n_triangles": ("triangles", ""), "n_tiles": ("tiles", ""), "n_grid": ("dead-reckoning samples", ""),
    "n_images_with_range": ("images with stereo ranges", ""),
    "peak_rss_mb": ("peak memory", "MB"), "peak_rss_mb_cells": ("peak memory of a cell's worker", "MB"),
    "peak_rss_mb_tiles": ("peak memory of a tile's worker", "MB"), "rss_after_mb": ("memory after the stage", "MB"),
    "wall_time_s": ("wall time", "s"), "cpu_time_s": ("CPU time", "s"), "s_per_pair": ("time per pair", "s"),
    "verify_time_s_median": ("median time to verify a closure", "s"),
    "ate_aligned_m": ("absolute trajectory error (aligned)", "m"),
    "ate_unaligned_m": ("absolute trajectory error (as georeferenced)", "m"),
    "inside_2sigma_share": ("share of poses inside their 2-sigma ellipse", "%"),
    "rpe_rms_m": ("relative pose error per 10 m", "m"),
    "registration_error_median_m": ("feature registration error, median", "m"),
    "points_per_pair_median": ("stereo points per pair, median", ""),
    "points_per_pair_min": ("stereo points per pair, least", ""),
    "travel_m": ("distance travelled", "m"), "duration_s": ("duration", "s"),
    "final_sigma_ne_m": ("final 1-sigma position uncertainty (north, east)", "m"),
    "start_offset_ne_m": ("start offset (north, east)", "m"),
    "heading_bias_deg": ("compass heading bias", "deg"), "heading_bias_sigma_deg": ("its 1-sigma", "deg"),
    "usbl_used": ("USBL fixes used", ""), "usbl_outliers": ("USBL fixes rejected as outliers", ""),
    "loop_closures": ("loop closures in the graph", ""), "loop_closure_outliers": ("loop closures rejected", ""),
    "error_initial": ("reprojection cost before", ""), "error_final": ("reprojection cost after", ""),
    "iterations": ("iterations", ""), "atten_per_m": ("attenuation with altitude (red, green, blue)", "per m"),
    "ref_altitude_m": ("reference altitude", "m"), "range_ref_m": ("reference range", "m"),
    "range_min_m": ("shortest range fitted", "m"), "range_max_m": ("longest range fitted", "m"),
    "kind": ("model", ""), "width_px": ("width", "px"), "height_px": ("height", "px"),
    "resolution_m": ("resolution (pixel size)", "m"), "epsg": ("coordinate system (EPSG code)", "code"),
    "coverage": ("share of the map's rectangle with data", "%"), "coverage_share": ("share of the imaged area covered", "%"),
    "mesh_error_median_m": ("model error against the true terrain, median", "m"),
    "mesh_error_p90_m": ("model error against the true terrain, 90th percentile", "m"),
    "bathymetry_rmse_m": ("bathymetry error (RMS)", "m"),
    "ortho_error_median_px": ("orthomosaic placement error, median", "px"),
    "ortho_error_p90_px": ("orthomosaic placement error, 90th percentile", "px"),
}

WORDS = {"ate": "absolute trajectory error", "rpe": "relative pose error", "rss": "memory", "rmse": "RMSE",
         "dvl": "DVL", "usbl": "USBL", "lod": "LOD", "gps": "GPS", "p90": "90th percentile", "p95": "95th percentile", "ne": "north/east",
         "cv": "cross-validated", "2sigma": "2-sigma", "ortho": "orthomosaic", "slam": "SLAM", "tsdf": "TSDF",
         "n": "number of"}

HIDDEN = {"summary", "figures", "html", "warnings", "metrics", "not_made", "skipped", "failed", "outputs",
          "timings_s", "worker_time_s", "wall_s", "reader", "suggest", "consistency", "prealignment", "counts",
          "rounds", "dead_reckoning", "navigation", "solver", "acceptance", "skipped_reasons", "reasons",
          "usbl_outlier_stamps_s", "loop_closure_outlier_pairs", "heading_bias_deg_per_node", "settings", "stage"}
"""Result keys the sections do not show as they are: lists of items, nested diagnostics, processing internals."""


def _humanise_token(token: str) -> tuple[str, str]:
    unit = ""
    for suffix, u in SUFFIX_UNITS:
        if token.endswith(suffix) and len(token) > len(suffix):
            token, unit = token[: -len(suffix)], u
            break
    words = token.split("_")
    if words and words[0] == "n" and len(words) > 1:
        words = words[1:]  # a count: "n_pairs" is the pairs
    return " ".join(WORDS.get(w, w) for w in words if w), unit


def label(key: str) -> tuple[str, str]:
    """A result key in words and its unit: ("peak memory of a cell's worker", "MB") for peak_rss_mb_cells."""
    if key in KEY_LABELS:
        return KEY_LABELS[key]
    if " " in key or "_" not in key:
        # a key already in words ("slam ate_aligned_m", "ortho colour RMSE, red (albedo x 255)"): its tokens
        unit = ""
        out = []
        for tok in key.split(" "):
            if "_" in tok:
                lab, u = KEY_LABELS.get(tok, _humanise_token(tok))
                unit = unit or u
                out.append(lab)
            else:
                out.append(WORDS.get(tok, tok) if tok in ("slam", "usbl", "dvl", "ortho") else tok)
        return " ".join(out), unit
    return _humanise_token(key)


def _sig(v: float, digits: int = 3) -> str:
    """v to `digits` significant digits, plainly (no exponent for everyday magnitudes, thousands separated)."""
    if v == 0 or not np.isfinite(v):
        return "0" if v == 0 else str(v)
    a = abs(v)
    if a >= 10 ** digits:
        return f"{v:,.0f}"
    if a < 1e-3:
        return f"{v:.1e}"
    decimals = max(0, digits - 1 - int(np.floor(np.log10(a))))
    text = f"{v:.{decimals}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text  # 4.70 -> 4.7: the zero says nothing


def format_value(v: Any, unit: str = "") -> str:
    """A value with its unit at a sensible precision: 0.0047 m -> "4.7 mm", 57.24 s -> "57.2 s", 0.973 (a share)
    -> "97.3 %", 280.6 MB -> "281 MB", [1.34, 1.01] per m -> "1.34, 1.01 per m"."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) and len(v) <= 6:
            parts = [format_value(x, unit) for x in v]
            if unit and all(p.endswith(" " + unit) for p in parts):
                return ", ".join(p[: -len(unit) - 1] for p in parts) + " " + unit
            return ", ".join(parts)
        return f"{len(v)} items"
    if isinstance(v, dict):
        return "; ".join(f"{label(str(k))[0]}: {format_value(x, unit)}" for k, x in v.items())
    if not isinstance(v, (int, float, np.integer, np.floating)):
        return tidy_text(str(v))
    if isinstance(v, (int, np.integer)) and unit in ("", "px"):
        return f"{int(v):,}" + (f" {unit}" if unit else "")
    v = float(v)
    if not np.isfinite(v):
        return "not available"
    if unit == "m":
        if abs(v) < 0.1:
            return f"{_sig(v * 1000)} mm"
        return f"{_sig(v)} m" if abs(v) < 1000 else f"{v / 1000:.3g} km"
    if unit == "s":
        if abs(v) >= 120:
            return f"{int(v // 60)} min {v % 60:.0f} s"
        return f"{_sig(v)} s"
    if unit == "MB":
        return f"{v:,.0f} MB"
    if unit == "%":
        return f"{_sig(100 * v)} %"
    return _sig(v) + (f" {unit}" if unit else "")


_LONG_NUMBER = re.compile(r"(?<![\w.])(-?\d+\.\d{4,})(?:\s*(m|s|deg|px|MB)\b)?")


def tidy_text(text: str) -> str:
    """Numbers with more digits than they mean in free text ("registration error median 0.014766255245984522 m")
    at a sensible precision with their unit ("14.8 mm")."""
    def repl(m: re.Match) -> str:
        unit = m.group(2) or ""
        return format_value(float(m.group(1)), unit)

    return _LONG_NUMBER.sub(repl, text)


_IDENTIFIER = re.compile(r"\b([a-z][a-z0-9]*(?:_[a-z0-9]+)+)\b(?:(\s*=\s*|\s+)(-?\d+(?:\.\d+)?(?:e[-+]?\d+)?)\b)?")
_CODE = re.compile(r"(`[^`]+`|--set \S+|\b[a-z][a-z0-9]*\.[a-z_][a-z0-9_.]*(?:=[^\s,;)]+)?)")


def words(text: str) -> str:
    """Result keys inside free text in words, a value after one with its unit ("mesh_error_p95_m = 0.0301" ->
    "model error against the true terrain, 95th percentile = 30.1 mm")."""
    def repl(m: re.Match) -> str:
        lab, unit = label(m.group(1))
        return lab + (f"{m.group(2)}{format_value(float(m.group(3)), unit)}" if m.group(3) else "")

    return _IDENTIFIER.sub(repl, text)


def prose(text: str) -> str:
    """A stage's line of text as HTML: numbers at their precision, keys in words, commands, setting names and file
    names in <code>."""
    parts = _CODE.split(tidy_text(str(text)))
    return "".join(f"<code>{html.escape(p.strip('`'))}</code>" if k % 2 else html.escape(words(p))
                   for k, p in enumerate(parts))


def _fragment(text: str) -> str:
    """An HTML fragment of a stage with its text (not its tags, nor what is in <code>) as `prose` words it."""
    out, in_code = [], 0
    for k, part in enumerate(re.split(r"(<[^>]+>)", text)):
        if k % 2:
            tag = part.lower()
            in_code += 1 if tag.startswith("<code") else -1 if tag.startswith("</code") else 0
            out.append(part)
        else:
            out.append(part if in_code else words(tidy_text(part)))
    return "".join(out)


def _table(rows: dict, said: set | None = None) -> str:
    """Rows in words with units; a row already shown in an earlier section (`said`) is not shown again."""
    out = ["<table>"]
    for k, v in rows.items():
        lab, unit = label(str(k))
        val = format_value(v, unit) if unit != "code" else str(v)
        row = (lab, val)
        if said is not None:
            if row in said:
                continue
            said.add(row)
        cls = ' class="num"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""
        out.append(f"<tr><th>{html.escape(lab[:1].upper() + lab[1:])}</th><td{cls}>{html.escape(val)}</td></tr>")
    out.append("</table>")
    return "\n".join(out) if len(out) > 2 else ""


def _img(path: Path, caption: str = "", alt: str = "") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    mime = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    cap = f"<figcaption class='muted'>{html.escape(caption)}</figcaption>" if caption else ""
    return f"<figure><img alt='{html.escape(alt or caption or 'figure')}' src='data:{mime};base64,{data}'>{cap}</figure>"


FIGURE_CAPTIONS = {
    "orthomosaic.png": "The orthomosaic (colour map of the seafloor seen from above).",
    "bathymetry.png": "The bathymetry: seafloor depth, hillshaded, and its spread.",
    "tracks.png": "The tracks of every navigation solution, with USBL fixes and loop-closure links.",
    "position_difference.png": "Horizontal position difference between the solutions over time.",
    "uncertainty.png": "Position uncertainty (2-sigma) over time.",
    "innovations.png": "Sensor innovations with their 2-sigma bounds.",
    "registration_errors.png": "Loop-closure feature registration errors under each trajectory.",
}


def _caption(fig: str, stage: str = "") -> str:
    name = Path(fig).name
    text = FIGURE_CAPTIONS.get(name, name.rsplit(".", 1)[0].replace("_", " ").capitalize() + ".")
    return text[:-1] + ", against the truth." if stage == "evaluate" else text


def _failed_stages(reports: dict, order: list[str]) -> list[str]:
    """The stages of the last run that failed, and those left out because they needed a product of one: their
    products are missing (or are an earlier run's), which the reader must know before anything else."""
    bad = [(s, reports[s]) for s in order if reports[s].get("status") in ("failed", "blocked")]
    if not bad:
        return []
    out = ["<h2>Stages that did not run to the end</h2>",
           "<p>Their products are missing, or are those of an earlier run; every other stage ran.</p>", "<ul>"]
    out += [f"<li class='warn'><b>{html.escape(_title(s))}</b> {'failed' if r['status'] == 'failed' else 'was'}: "
            f"{html.escape(str(r.get('error', '')))}</li>" for s, r in bad]
    return out + ["</ul>"]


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
            title = _title(stage)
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


# --- the dive at a glance ----------------------------------------------------------------------------------------

OPENS_WITH = [(".tif", "QGIS or any GIS (GeoTIFF)"), (".geojson", "QGIS or any GIS"), (".ply", "MeshLab, Blender"),
              (".obj", "MeshLab, Blender"), (".mtl", "with the OBJ"), (".glb", "Blender, the viewer, any glTF viewer"),
              ("tileset.json", "the viewer, CesiumJS (3D Tiles)"), (".tum", "evo (`evo_traj tum FILE --plot`)"),
              (".csv", "a spreadsheet"), (".data", "ACFR tools (text)"), (".html", "a web browser"),
              (".png", "an image viewer"), (".txt", "a text editor"), (".prj", "QGIS (the model's CRS)"),
              (".crs.json", "any text editor (the model's CRS)"), (".npz", "Python (numpy.load)"),
              (".json", "any text editor (JSON)"), (".log", "a text editor")]

PRODUCT_WORDS = {
    "orthomosaic": "Orthomosaic", "bathymetry": "Bathymetry (seafloor depth)", "model.glb": "Textured 3D model (glTF)",
    "model.ply": "3D model with vertex colours", "model.obj": "Textured 3D model (OBJ)", "tileset": "3D Tiles",
    "class_map": "Habitat class map", "cluster_map": "Habitat cluster map", "loop_closures": "Loop closures",
    "evaluation": "Accuracy against the truth", "colour_model": "Colour and lighting model", "report": "This report",
    "viewer": "Browser viewer", "check_text": "Input check (text)", "fused": "Fused mesh (untextured)",
    "model.mtl": "OBJ materials", "model.crs.json": "The model's coordinate system", "model.prj": "The model's CRS (prj)",
    "evaluation_nav_html": "Navigation against the truth (table)", "evaluation_nav": "Navigation figures against the truth",
    "slam_initial_residuals": "Sensor residuals of the navigation-only SLAM", "pairs": "Stereo points of each pair",
    "pose_graph": "Pose-graph covariances and closure inliers", "viewer_manifest": "What the viewer shows (manifest)",
    "check": "Input check", "pairs_index": "Index of the per-pair meshes", "surfaces": "Dense surfaces of the pairs",
    "pair_meshes": "Meshes of the pairs", "registration_errors": "Loop-closure registration errors",
    "visual_odometry": "Visual odometry links",
}
for _t, _w in (("dead_reckoning", "Dead-reckoning"), ("slam_initial", "SLAM (navigation only)"),
               ("slam_pose_graph", "SLAM with loop closures"), ("slam", "SLAM, bundle-adjusted (final)")):
    for _ext, _what in (("tum", "track (TUM)"), ("csv", "track (CSV)"), ("geojson", "track (GeoJSON)")):
        PRODUCT_WORDS[f"{_t}.{_ext}"] = f"{_w} {_what}"


def opens_with(rel: str, is_dir: bool = False) -> str:
    if is_dir or not Path(rel).suffix:
        return "a file manager (folder)"
    for end, what in OPENS_WITH:
        if rel.endswith(end):
            return what
    return ""


def _with_code(text: str) -> str:
    """Text as HTML, with `commands` in <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def load_track(path: Path):
    """A TUM track, or None when it is missing or unreadable (logged)."""
    from core.trajectory import read_tum

    try:
        return read_tum(path) if path.exists() else None
    except Exception as e:  # noqa: BLE001 - a bad track must not cost the report
        logger.warning("report: %s: %s", path, e)
        return None


def final_track(dive):
    """(name, Trajectory) of the best navigation solution that exists (the bundle-adjusted SLAM first)."""
    from pipeline.dive import TRAJECTORIES

    for stem in reversed(TRAJECTORIES):
        if stem == "dead_reckoning":
            break
        t = load_track(dive.trajectory(stem))
        if t is not None:
            return stem, t
    return None, None


def glance_facts(dive, reports: dict) -> list[tuple[str, str]]:
    """The figures that matter, in words with their units: (what, value) rows."""
    res = {k: (v.get("result") or {}) for k, v in reports.items()}
    facts: list[tuple[str, str]] = []
    o = res.get("ortho") or {}
    if o.get("resolution_m") and o.get("width_px"):
        area = float(o.get("coverage", 1.0)) * o["width_px"] * o["height_px"] * o["resolution_m"] ** 2
        facts.append(("Area mapped", f"{_sig(area)} m² (orthomosaic pixels with data)"))
    name, slam = final_track(dive)
    dr = load_track(dive.trajectory("dead_reckoning"))
    track = slam if slam is not None else dr
    if track is not None and len(track.stamp_s) > 1:
        p = track.positions_xyz
        length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        dur = float(track.stamp_s[-1] - track.stamp_s[0])
        facts.append(("Track length", f"{format_value(length, 'm')} over {format_value(dur, 's')} "
                                      f"({len(track.stamp_s):,} images)"))
        lo, hi = float(np.percentile(p[:, 2], 1)), float(np.percentile(p[:, 2], 99))
        facts.append(("Camera depth", f"{format_value(lo, 'm')} to {format_value(hi, 'm')}" if hi - lo >= 0.05
                      else f"{format_value((lo + hi) / 2, 'm')} throughout"))
    bathy = dive.path("bathymetry", make_parent=False)
    if bathy.exists():
        try:
            from core.formats.geotiff import read_geotiff

            r = read_geotiff(bathy)
            d = r.bands[0].astype(float)
            if r.nodata is not None and not np.isnan(r.nodata):
                d[d == r.nodata] = np.nan
            d = d[np.isfinite(d)]
            if len(d):
                facts.append(("Seafloor depth", f"{format_value(float(np.percentile(d, 1)), 'm')} to "
                                                f"{format_value(float(np.percentile(d, 99)), 'm')} (bathymetry, "
                                                "1st to 99th percentile)"))
        except Exception as e:  # noqa: BLE001
            logger.warning("report: %s: %s", bathy, e)
    cm = res.get("colour_model") or {}
    if cm.get("range_min_m") is not None:
        facts.append(("Camera range to the seafloor", f"{format_value(cm['range_min_m'], 'm')} to "
                                                      f"{format_value(cm['range_max_m'], 'm')}"))
    sp = res.get("stereo_pairs") or {}
    if sp.get("n_pairs") is not None:
        n, k = int(sp["n_pairs"]), int(sp.get("n_skipped", 0))
        why = "; ".join(f"{c} {html.escape(str(r))}" for r, c in (sp.get("skipped_reasons") or {}).items())
        facts.append(("Images", f"{n:,} stereo pairs: {n - k:,} used, {k:,} skipped" + (f" ({why})" if why else "")))
    if slam is not None and dr is not None:
        from navigation.metrics import match

        ie, ir = match(slam, dr)
        if len(ie):
            d = np.linalg.norm(slam.positions_xyz[ie, :2] - dr.positions_xyz[ir, :2], axis=1)
            facts.append(("SLAM against dead reckoning", f"{format_value(float(np.median(d)), 'm')} apart "
                                                          f"horizontally (median), {format_value(float(d.max()), 'm')} "
                                                          "at most"))
    lc = res.get("loop_closures") or {}
    if lc.get("n_hypotheses") is not None:
        reg = lc.get("registration_error_median_m") or {}
        txt = f"{int(lc.get('n_accepted', 0)):,} accepted of {int(lc['n_hypotheses']):,} tried"
        if reg.get("slam_pose_graph") is not None:
            txt += f"; their features meet within {format_value(reg['slam_pose_graph'], 'm')} (median) under SLAM"
            if reg.get("dead_reckoning") is not None:
                txt += f", {format_value(reg['dead_reckoning'], 'm')} under dead reckoning"
        facts.append(("Loop closures", txt))
    fu, tx = res.get("fuse") or {}, res.get("texture") or {}
    voxel = ((reports.get("fuse") or {}).get("settings") or {}).get("mesh.voxel_size_m")
    if fu.get("n_triangles") is not None:
        facts.append(("3D model", f"{int(fu['n_triangles']):,} triangles" +
                      (f", {format_value(voxel, 'm')} voxels" if voxel else "")))
    if o.get("resolution_m"):
        facts.append(("Map resolution", f"{format_value(o['resolution_m'], 'm')} per pixel, EPSG:{o.get('epsg', '?')}"))
    ev = (res.get("evaluate") or {}).get("metrics") or {}
    acc = []
    for key, what, unit in (("slam ate_aligned_m", "track", "m"), ("mesh_error_median_m", "model (median)", "m"),
                            ("bathymetry_rmse_m", "bathymetry (RMS)", "m"),
                            ("ortho_error_median_px", "map placement (median)", "px"),
                            ("ortho colour RMSE, mean of channels (albedo x 255)", "map colour (RMS, of 255)", "")):
        if isinstance(ev.get(key), (int, float)):
            acc.append(f"{what} {format_value(ev[key], unit)}")
    if acc:
        facts.append(("Accuracy against the truth", "; ".join(acc)))
    elif "evaluate" in res:
        facts.append(("Accuracy against the truth", "no truth for this dive (a real dive)"))
    return facts


def _products_rows(dive, reports: dict, outputs: dict[str, list[str]]) -> list[str]:
    """Every stage's declared products: what it is, its link (relative to report.html), what opens it, its size; one
    a stage could not make says why, one not made yet says so."""
    out = ["<table><tr><th>product</th><th>file</th><th>opens with</th><th>size</th></tr>"]
    seen = set()
    for stage, names in outputs.items():
        not_made = ((reports.get(stage) or {}).get("result") or {}).get("not_made") or {}
        for name in names:
            if name in seen or name not in dive.layout:
                continue
            seen.add(name)
            rel = dive.layout[name]
            p = dive.path(name, make_parent=False)
            size_html = None
            if name == "report":
                size = "this page"
            elif p.exists():
                size = _size(p)
            elif name in not_made:
                size = f"not made: {not_made[name]}"
                size_html = f"not made: {prose(not_made[name])}"
            else:
                size = "not made yet"
            link = f"<a href='{html.escape(rel)}'>{html.escape(rel)}</a>" if p.exists() or name == "report" else \
                html.escape(rel)
            words = PRODUCT_WORDS.get(name, label(name.replace(".", " "))[0].capitalize())
            out.append(f"<tr><td>{html.escape(words)}</td><td><code>{link}</code></td>"
                       f"<td>{_with_code(opens_with(rel, p.is_dir()))}</td><td>{size_html or html.escape(size)}</td></tr>")
    out.append("</table>")
    return out


def _viewer_line(dive) -> str:
    if "viewer" in dive.layout and dive.path("viewer", make_parent=False).exists():
        rel = dive.layout["viewer"]
        return (f"<p class='viewer'><b><a href='{html.escape(rel)}'>Open the 3D viewer</a></b> (the model, the maps "
                "and the tracks in a web browser; <code>seafloor view DIVE</code> serves it with its tiles).</p>")
    return ("<p class='viewer muted'>The 3D viewer is not made yet (<code>seafloor view DIVE</code> makes and "
            "serves it).</p>")


def _glance(dive, reports: dict, outputs: dict | None, glance_map: str | None) -> list[str]:
    parts = ["<h2>The dive at a glance</h2>", "<div class='glance'>"]
    products = dive.products  # the map is named like the stages' figures, relative to the products folder
    if glance_map and (products / glance_map).exists():
        what = "The orthomosaic with the" if dive.path("orthomosaic", make_parent=False).exists() else "The"
        parts.append(_img(products / glance_map, f"{what} dead-reckoning and SLAM tracks and the USBL fixes "
                          "(zoomed to the survey; a fix far off is marked at the edge).", "map at a glance"))
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in glance_facts(dive, reports))
    parts.append(f"<div class='facts'><table>{rows}</table>{_viewer_line(dive)}</div></div>")
    if outputs:
        parts.append("<h3>Products, and what opens them</h3>")
        parts += _products_rows(dive, reports, outputs)
    return parts


# --- processing details --------------------------------------------------------------------------------------------

def _details(reports: dict, order: list[str]) -> list[str]:
    out = ["<details><summary>Processing details: time and memory per stage, settings</summary>",
           "<table><tr><th>stage</th><th>wall time</th><th>CPU time</th><th>peak memory</th><th>finished (UTC)</th>"
           "</tr>"]
    total = 0.0
    for stage in order:
        r = reports[stage]
        if "wall_time_s" not in r:
            continue  # a section the report stage made itself
        total += float(r.get("wall_time_s", 0))
        out.append(f"<tr><td>{html.escape(_title(stage))}</td>"
                   f"<td class='num'>{format_value(r.get('wall_time_s', 0.0), 's')}</td>"
                   f"<td class='num'>{format_value(r.get('cpu_time_s', 0.0), 's')}</td>"
                   f"<td class='num'>{format_value(r.get('peak_rss_mb', 0.0), 'MB')}</td>"
                   f"<td>{html.escape(str(r.get('finished_utc', '')).replace('T', ' ').rstrip('Z'))}</td></tr>")
    out.append(f"<tr><th>all stages</th><th class='num'>{format_value(total, 's')}</th><th></th><th></th><th></th>"
               "</tr></table>")
    # one row per setting, with the stages that read it (many read the same navigation settings)
    readers: dict[str, list[str]] = {}
    values: dict[str, Any] = {}
    for stage in order:
        for k, v in (reports[stage].get("settings") or {}).items():
            readers.setdefault(k, []).append(_title(stage))
            values[k] = v
    if values:
        out.append("<p>Settings (change one with <code>--set name=value</code>), by the stages that read them:</p>"
                   "<table><tr><th>setting</th><th>value</th></tr>")
        groups: dict[tuple, list[str]] = {}
        for k in sorted(values):
            groups.setdefault(tuple(readers[k]), []).append(k)
        for who, keys in groups.items():
            out.append(f"<tr><th colspan='2'>read by {html.escape(', '.join(who))}</th></tr>")
            for k in keys:
                v = values[k]
                val = json.dumps(v) if isinstance(v, (list, dict, bool)) or v is None else str(v)
                out.append(f"<tr><td><code>{html.escape(k)}</code></td><td><code>{html.escape(val)}</code></td></tr>")
        out.append("</table>")
    out.append("</details>")
    return out


def _title(stage: str) -> str:
    return SECTION_TITLES.get(stage, label(stage)[0].capitalize())


def _section(dive, stage: str, rep: dict, said: set) -> list[str]:
    products = dive.products
    res = rep.get("result") or {}
    parts = [f"<h2>{html.escape(_title(stage))}</h2>"]
    if rep.get("status") in ("failed", "blocked"):
        parts.append(f"<div class='warn'>{'Failed' if rep['status'] == 'failed' else 'Not run'}: "
                     f"{html.escape(str(rep.get('error', '')))}</div>")
    if res.get("summary"):
        parts.append(f"<p>{prose(res['summary'])}</p>")
    for frag in res.get("html", []):
        p = products / frag
        if p.exists():
            parts.append(_fragment(p.read_text(encoding="utf-8")))
    if res.get("metrics"):
        parts.append(_table(res["metrics"], said))
    else:
        shown = {}
        for k, v in res.items():
            if k in HIDDEN or isinstance(v, bool):
                continue
            if isinstance(v, (int, float)) or (isinstance(v, str) and len(v) < 80):
                shown[k] = v
            elif isinstance(v, list) and 0 < len(v) <= 6 and all(isinstance(x, (int, float)) for x in v):
                shown[k] = v
            elif isinstance(v, dict) and v and len(v) <= 6 and all(isinstance(x, (int, float)) for x in v.values()):
                shown[k] = v
        shown = {k: words(v) if isinstance(v, str) else v for k, v in shown.items()}
        if shown:
            parts.append(_table(shown, said))
    for fig in res.get("figures", []):
        p = products / fig
        if p.exists() and p.suffix.lower() in (".png", ".jpg", ".jpeg"):
            parts.append(_img(p, _caption(fig, stage), fig))
    return parts


def build_report(dive, dive_name: str = "dive", stage_order: list[str] | None = None,
                 outputs: dict[str, list[str]] | None = None, glance_map: str | None = None) -> str:
    """The report's HTML text from the stage reports of `dive` (a pipeline.dive.Dive).

    Args:
        stage_order: the order of the sections (stages not named follow, sorted).
        outputs: stage -> the names of its declared products (pipeline.dive.LAYOUT), listed at a glance.
        glance_map: the product-relative PNG of the map at a glance (stages_report.glance_map).
    """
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
             f"products in <code>{html.escape(str(dive.products))}</code>.</p>"]
    parts += _glance(dive, reports, outputs, glance_map)
    warnings = [(s, w) for s in order for w in (reports[s].get("result") or {}).get("warnings", [])]
    if warnings:
        parts.append("<h2>Warnings</h2>")
        parts += [f"<div class='warn'><b>{html.escape(_title(s))}</b>: {prose(w)}</div>"
                  for s, w in dict.fromkeys(warnings)]
    parts += _failed_stages(reports, order)
    parts += _skipped_section(reports, order)
    said: set = set()
    for stage in order:
        parts += _section(dive, stage, reports[stage], said)
    parts += _details(reports, order)
    parts.append("</body></html>")
    return "\n".join(parts)
