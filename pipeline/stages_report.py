"""The `report` stage: previews of the maps, then products/report.html from every stage's report.

The report reads products and stage reports only, never truth/: what was measured against the truth is evaluate's,
and the report shows evaluate's section as evaluate wrote it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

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
    # the orthomosaic itself is the map at a glance (glance_map): the previews add the bathymetry
    for product, fn, png in (("bathymetry", previews.bathymetry_preview, "bathymetry.png"),):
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
    glance = None
    try:
        made = glance_map(dive, dive.report_file("glance_map.png"))
        glance = _relative(dive, made["path"]) if made else None
    except Exception as e:  # noqa: BLE001 - a failed map must not cost the report
        logger.warning("report: the map at a glance failed: %s", e)
    text = build_report(dive, dive.spec.name, order + ["report_previews"], outputs, glance)
    out = dive.path("report")
    atomic_write_text(out, text)
    return {"summary": f"report.html ({len(text) / 1e6:.1f} MB)", "figures": figures}


TRACK_WORDS = {"slam": "SLAM (bundle-adjusted)", "slam_pose_graph": "SLAM (pose graph)",
               "slam_initial": "SLAM (navigation only)"}


def glance_map(dive, out_png: Path, max_px: int = 1000, usbl_ne: np.ndarray | None = None) -> dict | None:
    """The map at a glance: the orthomosaic (when made) with the dead-reckoning and final SLAM tracks and the USBL
    fixes, in metres east and north of the map's south-west corner (of the first track's start without a map),
    zoomed to the survey: a fix or a track point far off is marked at the frame's edge with its distance.

    usbl_ne: the USBL fixes' local north/east (default: the dive's). Returns {"path", "limits" (x0, x1, y0, y1) of
    the frame in the plot's metres, "origin" (the plot's (0, 0) in the map's CRS, or local east/north without a
    map), "n_marked" (points drawn at the edge)}, or None with nothing to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pyproj import Transformer

    from core.atomic import atomic_path
    from navigation.plots import include_near, mark_outside, robust_limits
    from pipeline.report import load_track, final_track

    tracks = {}
    dr = load_track(dive.trajectory("dead_reckoning"))
    if dr is not None:
        tracks["dead reckoning"] = dr.positions_xyz[:, :2]
    name, slam = final_track(dive)
    if slam is not None:
        tracks[TRACK_WORDS.get(name, name)] = slam.positions_xyz[:, :2]
    usbl = usbl_ne
    if usbl is None:
        try:
            fixes = dive.nav.usbl
            usbl = fixes.position_ned_m[:, :2] if fixes is not None and len(fixes.stamp_s) else None
        except Exception as e:  # noqa: BLE001 - the map without its fixes rather than none
            logger.warning("report: no USBL fixes for the map: %s", e)
    ortho = dive.path("orthomosaic", make_parent=False)
    if not tracks and not ortho.exists():
        return None
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    to_map = None
    origin = np.zeros(2)
    frame_pts = []
    if ortho.exists():
        from core.formats.geotiff import open_geotiff, read_resampled

        with open_geotiff(ortho) as ds:
            f = max(1, int(np.ceil(max(ds.width, ds.height) / max_px)))
            shape = (max(1, ds.height // f), max(1, ds.width // f))
            rgb = read_resampled(ds, [1, 2, 3], shape, "average")
            alpha = read_resampled(ds, 4, shape, "nearest") if ds.count >= 4 else None
            b = ds.bounds
            to_map = Transformer.from_crs(dive.local_frame.proj4, ds.crs, always_xy=True)
        origin = np.array([b.left, b.bottom])
        img = np.moveaxis(rgb, 0, -1).astype(float) / 255.0
        if alpha is not None:
            img = np.dstack([img, alpha.astype(float) / 255.0])
        ax.imshow(img, extent=(0, b.right - b.left, 0, b.top - b.bottom), zorder=0)
        frame_pts.append(np.array([[0, 0], [b.right - b.left, b.top - b.bottom]]))

    def xy(ne: np.ndarray) -> np.ndarray:
        """Local north/east -> plot x (east), y (north)."""
        if to_map is None:
            return ne[:, ::-1] - origin
        x, y = to_map.transform(ne[:, 1], ne[:, 0])
        return np.column_stack([x, y]) - origin

    if to_map is None and tracks:
        origin = np.asarray(next(iter(tracks.values()))[0, ::-1], float)
    colours = {"dead reckoning": "tab:orange"}
    for label, ne in tracks.items():
        p = xy(ne)
        frame_pts.append(p)
        ax.plot(p[:, 0], p[:, 1], lw=1.3, color=colours.get(label, "tab:blue"), label=label, zorder=3)
    # the map whole, and the bulk of the tracks (a track point far off is marked at the edge)
    limits = robust_limits(np.concatenate(frame_pts[1:] if ortho.exists() and len(frame_pts) > 1 else frame_pts))
    if ortho.exists():
        (mx0, my0), (mx1, my1) = frame_pts[0]
        limits = (min(limits[0], mx0), max(limits[1], mx1), min(limits[2], my0), max(limits[3], my1))
    if usbl is not None:
        limits = include_near(limits, xy(usbl))
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    n_marked = 0
    if usbl is not None:
        p = xy(usbl)
        ax.scatter(p[:, 0], p[:, 1], s=10, c="0.35", label="USBL fixes", zorder=2)
        n_marked += mark_outside(ax, p[:, 0], p[:, 1], limits, "red", "USBL fixes")
    for label, ne in tracks.items():
        p = xy(ne)
        n_marked += mark_outside(ax, p[:, 0], p[:, 1], limits, colours.get(label, "tab:blue"), f"{label} points")
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(fontsize=8, loc="best", framealpha=0.85)
    ax.set_title("The dive at a glance: orthomosaic and tracks" if ortho.exists() else "The dive at a glance: tracks")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight", format="png")
    plt.close(fig)
    return {"path": str(out_png), "limits": limits, "origin": tuple(float(v) for v in origin), "n_marked": n_marked}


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
