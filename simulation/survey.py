"""Survey planning: a lawnmower (optionally a grid with cross lines) or a square loop over an L x B area.

The planner works in the dive's local frame (north, east, m). Line spacing comes from the camera's across-track
footprint at the survey altitude and the wanted side overlap (the seed paper's "divide L x B into segments" step):
spacing = footprint_across (1 - side_overlap). The path joins the waypoints with tangent arcs of the turn radius, and
the plan predicts the coverage of the rectangle by the image footprints (continuous imaging along the path).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from simulation.config import SurveyConfig


@dataclass(frozen=True)
class Footprint:
    """Ground footprint of the camera at the survey altitude (flat seafloor)."""

    along_m: float  # along track (image height: the image top points to the bow)
    across_m: float  # across track (image width)


@dataclass
class SurveyPlan:
    """Waypoints (north, east) with the kind of the leg that *ends* at each, and the predicted coverage."""

    waypoints_ne: np.ndarray  # (N, 2) m, local frame
    leg_kind: list[str]  # (N,) kind of the leg ending at waypoint i: start | line | cross | transit | loop
    line_id: np.ndarray  # (N,) int, survey line of the leg ending at waypoint i, -1 for transits
    altitude_m: float
    line_spacing_m: float
    footprint: Footprint
    turn_radius_m: float
    area_ne: tuple[tuple[float, float], tuple[float, float]]  # ((n_min, n_max), (e_min, e_max)) of the L x B box
    area_corners_ne: np.ndarray  # (4, 2) corners of the (possibly rotated) L x B rectangle
    coverage: dict = field(default_factory=dict)  # fraction covered once / twice or more, path length, duration

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints_ne, axis=0), axis=1)))

    def path(self) -> "PlanPath":
        return PlanPath.from_waypoints(self.waypoints_ne, self.turn_radius_m)


def footprint_at(altitude_m: float, hfov_rad: float, vfov_rad: float) -> Footprint:
    return Footprint(along_m=2 * altitude_m * math.tan(vfov_rad / 2), across_m=2 * altitude_m * math.tan(hfov_rad / 2))


def plan_survey(cfg: SurveyConfig, footprint: Footprint, speed_mps: float = 0.5) -> SurveyPlan:
    """Plan the survey: waypoints, line spacing and predicted coverage."""
    if cfg.length_m <= 0 or cfg.width_m <= 0:
        raise ValueError(f"survey area must be positive, got {cfg.length_m} x {cfg.width_m} m")
    h = math.radians(cfg.line_heading_deg)
    u = np.array([math.cos(h), math.sin(h)])  # along the first lines (north, east)
    w = np.array([-math.sin(h), math.cos(h)])  # to their right (starboard when flying u)
    c = np.array([cfg.centre_north_m, cfg.centre_east_m])
    L, B = cfg.length_m, cfg.width_m
    spacing = footprint.across_m * (1.0 - cfg.side_overlap)
    if cfg.pattern == "square":
        corners = [c + a * u * L / 2 + b * w * B / 2 for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
        over = c + (-1 + 2 * min(cfg.loop_overrun_m, L) / L) * u * L / 2 - w * B / 2
        pts = np.array(corners + [over])
        kinds = ["start"] + ["loop"] * 5
        ids = np.array([-1, 0, 1, 2, 3, 0])
    elif cfg.pattern == "lawnmower":
        pts_list: list[np.ndarray] = []
        kinds = []
        ids_list: list[int] = []
        n_lines = cfg.lines or max(1, math.ceil((B - footprint.across_m) / max(spacing, 1e-6)) + 1)
        for rep in range(cfg.repeats):
            for sweep, (du, dw, LL, BB, kind) in enumerate(((u, w, L, B, "line"), (w, -u, B, L, "cross"))):
                if sweep == 1 and not cfg.cross_lines:
                    continue
                n = cfg.lines or max(1, math.ceil((BB - footprint.across_m) / max(spacing, 1e-6)) + 1)
                offsets = _line_offsets(n, BB, footprint.across_m, cfg.lines > 0)
                if rep % 2 == 1:
                    offsets = offsets[::-1]
                for i, off in enumerate(offsets):
                    forward = (i % 2 == 0) != (rep % 2 == 1 and sweep == 1)
                    a, b = (c - du * LL / 2 + dw * off, c + du * LL / 2 + dw * off)
                    if not forward:
                        a, b = b, a
                    if pts_list:
                        kinds.append("transit")
                        ids_list.append(-1)
                    else:
                        kinds.append("start")
                        ids_list.append(-1)
                    pts_list.append(a)
                    pts_list.append(b)
                    kinds.append(kind)
                    ids_list.append(len({i for i in ids_list if i >= 0}))
        pts = np.array(pts_list)
        # Drop zero-length transits (a line ending where the next begins).
        keep = np.ones(len(pts), bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        pts, kinds, ids = pts[keep], [k for k, m in zip(kinds, keep) if m], np.array(ids_list)[keep]
        spacing = float(np.min(np.diff(_line_offsets(n_lines, B, footprint.across_m, cfg.lines > 0)))) \
            if n_lines > 1 else footprint.across_m
    else:
        raise ValueError(f"unknown survey pattern {cfg.pattern!r} (lawnmower or square)")
    corners4 = np.array([c + a * u * L / 2 + b * w * B / 2 for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    area = ((float(corners4[:, 0].min()), float(corners4[:, 0].max())),
            (float(corners4[:, 1].min()), float(corners4[:, 1].max())))
    plan = SurveyPlan(pts, kinds, ids, cfg.altitude_m, float(spacing), footprint, cfg.turn_radius_m, area, corners4)
    plan.coverage = predict_coverage(plan, speed_mps)
    return plan


def _line_offsets(n: int, width_m: float, swath_m: float, fixed: bool) -> np.ndarray:
    """Across-track offsets of n lines: evenly over the width (fixed count) or so the outer swaths touch the edges."""
    if n == 1:
        return np.zeros(1)
    if fixed:
        return (np.arange(n) - (n - 1) / 2) * (width_m / n)
    span = max(width_m - swath_m, 0.0)
    return np.linspace(-span / 2, span / 2, n)


def predict_coverage(plan: SurveyPlan, speed_mps: float, cell_m: float | None = None) -> dict:
    """Fraction of the L x B rectangle seen at least once and at least twice, by continuous imaging on the path."""
    path = plan.path()
    (n0, n1), (e0, e1) = plan.area_ne
    cell = cell_m or max(0.02, min(n1 - n0, e1 - e0) / 400)
    gn = np.arange(n0 + cell / 2, n1, cell)
    ge = np.arange(e0 + cell / 2, e1, cell)
    GN, GE = np.meshgrid(gn, ge, indexing="ij")
    # Inside the rotated rectangle only.
    a = plan.area_corners_ne
    u = (a[1] - a[0]) / np.linalg.norm(a[1] - a[0])
    w = (a[3] - a[0]) / np.linalg.norm(a[3] - a[0])
    P = np.stack([GN - a[0, 0], GE - a[0, 1]], axis=-1)
    pu, pw = P @ u, P @ w
    inside = (pu >= 0) & (pu <= np.linalg.norm(a[1] - a[0])) & (pw >= 0) & (pw <= np.linalg.norm(a[3] - a[0]))
    count = np.zeros(GN.shape, np.int32)
    # Each straight leg sweeps a rectangle footprint.across wide, extended by half the along-track footprint.
    hx, ha = plan.footprint.across_m / 2, plan.footprint.along_m / 2
    for p, q in zip(plan.waypoints_ne[:-1], plan.waypoints_ne[1:]):
        d = q - p
        length = float(np.linalg.norm(d))
        if length < 1e-9:
            continue
        t = d / length
        nrm = np.array([-t[1], t[0]])
        s = (GN - p[0]) * t[0] + (GE - p[1]) * t[1]
        o = (GN - p[0]) * nrm[0] + (GE - p[1]) * nrm[1]
        count += ((s >= -ha) & (s <= length + ha) & (np.abs(o) <= hx)).astype(np.int32)
    n_in = max(int(inside.sum()), 1)
    return {
        "covered_fraction": float(((count >= 1) & inside).sum() / n_in),
        "covered_twice_fraction": float(((count >= 2) & inside).sum() / n_in),
        "path_length_m": float(path.length_m),
        "duration_s": float(path.length_m / speed_mps),
        "line_spacing_m": float(plan.line_spacing_m),
        "side_overlap": float(1.0 - plan.line_spacing_m / plan.footprint.across_m),
        "footprint_along_m": plan.footprint.along_m,
        "footprint_across_m": plan.footprint.across_m,
        "n_waypoints": int(len(plan.waypoints_ne)),
    }


@dataclass
class PlanPath:
    """The plan as a smooth path: straight legs joined by tangent arcs, parametrised by arc length."""

    kinds: list[str]  # per primitive: "line" or "arc"
    params: list[tuple]  # line: (p0, p1); arc: (centre, radius, angle0, signed sweep)
    lengths: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.lengths.sum())

    @classmethod
    def from_waypoints(cls, pts: np.ndarray, radius_m: float) -> "PlanPath":
        pts = np.asarray(pts, dtype=float)
        n = len(pts)
        kinds: list[str] = []
        params: list[tuple] = []
        lengths: list[float] = []
        start = pts[0]
        for i in range(1, n):
            p, q = pts[i - 1], pts[i]
            if i == n - 1:
                end, arc = q, None
            else:
                r = pts[i + 1]
                d1, d2 = q - p, r - q
                l1, l2 = np.linalg.norm(d1), np.linalg.norm(d2)
                t1, t2 = d1 / l1, d2 / l2
                cross = t1[0] * t2[1] - t1[1] * t2[0]
                theta = math.atan2(cross, float(t1 @ t2))  # signed turn angle
                if abs(theta) < 1e-6:
                    end, arc = q, None
                else:
                    # Leave room on both legs (half each, as the neighbour corner uses the other half).
                    rr = min(radius_m, 0.5 * min(l1, l2) / math.tan(abs(theta) / 2) * 0.999)
                    tan_len = rr * math.tan(abs(theta) / 2)
                    end = q - t1 * tan_len
                    side = np.array([-t1[1], t1[0]]) * np.sign(cross)  # towards the centre
                    centre = end + side * rr
                    a0 = math.atan2(end[1] - centre[1], end[0] - centre[0])
                    arc = (centre, rr, a0, theta)
                    nxt_start = q + t2 * tan_len
            seg = float(np.linalg.norm(end - start))
            if seg > 1e-9:
                kinds.append("line")
                params.append((start.copy(), end.copy()))
                lengths.append(seg)
            if arc is not None:
                kinds.append("arc")
                params.append(arc)
                lengths.append(abs(arc[3]) * arc[1])
                start = nxt_start
            else:
                start = end
        return cls(kinds, params, np.array(lengths))

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) north/east and tangent headings (N,) rad (clockwise from north) at arc lengths s."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        cum = np.concatenate([[0.0], np.cumsum(self.lengths)])
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(self.lengths) - 1)
        pos = np.zeros((len(s), 2))
        head = np.zeros(len(s))
        for k in np.unique(idx):
            m = idx == k
            ds = s[m] - cum[k]
            if self.kinds[k] == "line":
                p0, p1 = self.params[k]
                t = (p1 - p0) / self.lengths[k]
                pos[m] = p0 + ds[:, None] * t
                head[m] = math.atan2(t[1], t[0])
            else:
                centre, rr, a0, sweep = self.params[k]
                a = a0 + np.sign(sweep) * ds / rr
                pos[m] = centre + rr * np.column_stack([np.cos(a), np.sin(a)])
                # Tangent: d/da (cos a, sin a) = (-sin a, cos a), times the direction of travel.
                tn, te = -np.sin(a) * np.sign(sweep), np.cos(a) * np.sign(sweep)
                head[m] = np.arctan2(te, tn)
        return pos, head


def plan_csv_text(plan: SurveyPlan, to_lat_lon: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
                  ) -> str:
    """Waypoints as CSV: index, kind, line, north_m, east_m, latitude_deg, longitude_deg, altitude_m."""
    lat, lon = to_lat_lon(plan.waypoints_ne[:, 0], plan.waypoints_ne[:, 1])
    rows = ["index,kind,line,north_m,east_m,latitude_deg,longitude_deg,altitude_m"]
    for i, ((n, e), la, lo) in enumerate(zip(plan.waypoints_ne, np.atleast_1d(lat), np.atleast_1d(lon))):
        rows.append(f"{i},{plan.leg_kind[i]},{int(plan.line_id[i])},{n:.3f},{e:.3f},{la:.8f},{lo:.8f},"
                    f"{plan.altitude_m:.2f}")
    return "\n".join(rows) + "\n"


def plan_geojson(plan: SurveyPlan, to_lat_lon: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
                 ) -> dict:
    """GeoJSON FeatureCollection: the survey area, the planned track, the waypoints; coverage in the properties."""
    lat, lon = to_lat_lon(plan.waypoints_ne[:, 0], plan.waypoints_ne[:, 1])
    clat, clon = to_lat_lon(plan.area_corners_ne[:, 0], plan.area_corners_ne[:, 1])
    ring = [[float(a), float(b)] for a, b in zip(clon, clat)]
    ring.append(ring[0])
    feats = [
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
         "properties": {"name": "survey area", **plan.coverage}},
        {"type": "Feature", "geometry": {"type": "LineString",
                                          "coordinates": [[float(a), float(b)] for a, b in zip(lon, lat)]},
         "properties": {"name": "track", "altitude_m": plan.altitude_m, "turn_radius_m": plan.turn_radius_m}},
    ]
    for i, (a, b) in enumerate(zip(lon, lat)):
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(a), float(b)]},
                      "properties": {"index": i, "kind": plan.leg_kind[i], "line": int(plan.line_id[i])}})
    return {"type": "FeatureCollection", "features": feats}


def plan_geojson_text(plan: SurveyPlan, to_lat_lon: Callable) -> str:
    return json.dumps(plan_geojson(plan, to_lat_lon), indent=1) + "\n"


def polygon_coverage(area_corners_ne: np.ndarray, polygons_ne: list[np.ndarray], cell_m: float = 0.05) -> dict:
    """Fraction of a rectangle (4 corners, north/east) covered at least once / twice by polygons (image footprints)."""
    import cv2

    a = np.asarray(area_corners_ne, dtype=float)
    u = a[1] - a[0]
    w = a[3] - a[0]
    L, B = float(np.linalg.norm(u)), float(np.linalg.norm(w))
    u, w = u / L, w / B
    nx, ny = int(np.ceil(L / cell_m)), int(np.ceil(B / cell_m))
    count = np.zeros((ny, nx), np.uint16)
    for poly in polygons_ne:
        rel = np.asarray(poly, dtype=float) - a[0]
        px = np.column_stack([rel @ u, rel @ w]) / cell_m - 0.5  # raster x along u, y along w
        x0, y0 = np.floor(px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 1
        x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, nx), min(y1, ny)
        if x1c <= x0c or y1c <= y0c:
            continue
        mask = np.zeros((y1c - y0c, x1c - x0c), np.uint8)
        pts = np.round((px - [x0c, y0c]) * 16).astype(np.int32)  # 4 fractional bits
        cv2.fillPoly(mask, [pts.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=4)
        count[y0c:y1c, x0c:x1c] += mask
    n = max(count.size, 1)
    return {"covered_fraction": float((count >= 1).sum() / n),
            "in_two_or_more_images_fraction": float((count >= 2).sum() / n),
            "n_footprints": len(polygons_ne), "cell_m": cell_m}
