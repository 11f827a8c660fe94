"""Comparison plots of navigation solutions (after Williams et al. 2010, figs 7-10), matplotlib Agg, PNG.

Every function takes trajectories and arrays and returns the figure it saved; `pipeline/nav_compare.py` chooses
the paths. Solutions are a dict name -> Trajectory (world_T_cam at image times, covariances optional).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from navigation.metrics import match, position_covariance_world
from core.trajectory import Trajectory

COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown"]


@dataclass
class Residuals:
    """Per-sensor residuals of one solution (the nav stages' `<stem>_residuals.npz`)."""

    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def sensor(self, name: str) -> dict[str, np.ndarray] | None:
        keys = [k for k in self.arrays if k.startswith(name + "_")]
        return {k[len(name) + 1:]: self.arrays[k] for k in keys} if keys else None


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> str:
    from core.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    _plt().close(fig)
    return str(path)


def robust_limits(points_xy: np.ndarray, pct: tuple[float, float] = (0.5, 99.5), margin: float = 0.08,
                  min_span: float = 1.0) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) around the bulk of the points: their pct percentiles each way, widened by `margin` of the
    span (at least min_span in all), so that a stray point (a far USBL fix) does not shrink the survey to a corner."""
    p = np.asarray(points_xy, float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return (-min_span / 2, min_span / 2, -min_span / 2, min_span / 2)
    lo, hi = np.percentile(p, pct[0], axis=0), np.percentile(p, pct[1], axis=0)
    span = np.maximum(hi - lo, min_span)
    mid = (lo + hi) / 2
    half = span * (0.5 + margin)
    return (float(mid[0] - half[0]), float(mid[0] + half[0]), float(mid[1] - half[1]), float(mid[1] + half[1]))


def include_near(limits: tuple[float, float, float, float], points_xy: np.ndarray,
                 reach: float = 0.3) -> tuple[float, float, float, float]:
    """`limits` widened to take in the points that lie within `reach` of their span beyond them (fixes around
    the survey); points further off stay outside, for mark_outside."""
    x0, x1, y0, y1 = limits
    p = np.asarray(points_xy, float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    rx, ry = reach * (x1 - x0), reach * (y1 - y0)
    near = (p[:, 0] > x0 - rx) & (p[:, 0] < x1 + rx) & (p[:, 1] > y0 - ry) & (p[:, 1] < y1 + ry)
    if not near.any():
        return limits
    q = p[near]
    pad_x, pad_y = 0.03 * (x1 - x0), 0.03 * (y1 - y0)
    return (min(x0, q[:, 0].min() - pad_x), max(x1, q[:, 0].max() + pad_x), min(y0, q[:, 1].min() - pad_y),
            max(y1, q[:, 1].max() + pad_y))


def mark_outside(ax, x: np.ndarray, y: np.ndarray, limits: tuple[float, float, float, float], colour: str,
                 what: str) -> int:
    """Points outside `limits` drawn on the frame's edge where they lie off it, each with a marker and its
    distance from the frame ("USBL fix 480 m off"); returns how many there were."""
    x0, x1, y0, y1 = limits
    x, y = np.asarray(x, float), np.asarray(y, float)
    out = np.isfinite(x) & np.isfinite(y) & ((x < x0) | (x > x1) | (y < y0) | (y > y1))
    if not out.any():
        return 0
    cx, cy = np.clip(x[out], x0, x1), np.clip(y[out], y0, y1)
    dist = np.hypot(x[out] - cx, y[out] - cy)
    ax.scatter(cx, cy, s=60, c=colour, marker="D", edgecolors="k", linewidths=0.6, zorder=6, clip_on=False,
               label=f"{what} off the map (at its edge)")
    for xe, ye, d in zip(cx, cy, dist):
        ax.annotate(f"{d:.0f} m off" if d >= 10 else f"{d:.1f} m off", (xe, ye), textcoords="offset points", xytext=(4, 4), fontsize=7, color=colour,
                    annotation_clip=False)
    return int(out.sum())


def plot_tracks(path, solutions: dict[str, Trajectory], truth: Trajectory | None = None,
                usbl_ne: np.ndarray | None = None, usbl_outlier: np.ndarray | None = None,
                links: list[tuple[int, int]] | None = None, links_outlier: np.ndarray | None = None) -> str:
    """Tracks overlaid (east right, north up), USBL fixes, loop-closure links drawn on the last solution."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 7))
    if usbl_ne is not None and len(usbl_ne):
        out = np.zeros(len(usbl_ne), bool) if usbl_outlier is None else np.asarray(usbl_outlier, bool)
        ax.scatter(usbl_ne[~out, 1], usbl_ne[~out, 0], s=8, c="0.6", label="USBL fixes", zorder=1)
        if out.any():
            ax.scatter(usbl_ne[out, 1], usbl_ne[out, 0], s=25, c="red", marker="x", label="USBL outliers", zorder=2)
    if truth is not None:
        ax.plot(truth.positions_xyz[:, 1], truth.positions_xyz[:, 0], "k--", lw=1, label="truth", zorder=3)
    last = None
    for k, (name, t) in enumerate(solutions.items()):
        ax.plot(t.positions_xyz[:, 1], t.positions_xyz[:, 0], color=COLOURS[k % 5], lw=1.2, label=name, zorder=4)
        last = t
    if links and last is not None:
        p = last.positions_xyz
        bad = np.zeros(len(links), bool) if links_outlier is None else np.asarray(links_outlier, bool)
        for (i, j), b in zip(links, bad):
            if i < len(p) and j < len(p):
                ax.plot([p[i, 1], p[j, 1]], [p[i, 0], p[j, 0]], color="red" if b else "green", lw=0.5,
                        alpha=0.8 if b else 0.4, zorder=5)
        ax.plot([], [], color="green", lw=0.8, label="loop closures")
        if bad.any():
            ax.plot([], [], color="red", lw=0.8, label="rejected closures")
    # zoomed to the tracks: a USBL fix far off is marked at the edge instead of setting the scale
    tracks = [t.positions_xyz[:, [1, 0]] for t in solutions.values()] + \
        ([truth.positions_xyz[:, [1, 0]]] if truth is not None else [])
    if tracks:
        limits = robust_limits(np.concatenate(tracks))
        if usbl_ne is not None and len(usbl_ne):
            limits = include_near(limits, usbl_ne[:, [1, 0]])
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
        if usbl_ne is not None and len(usbl_ne):
            mark_outside(ax, usbl_ne[:, 1], usbl_ne[:, 0], limits, "red", "USBL fixes")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="box")
    ax.legend(fontsize=8, loc="best")
    ax.set_title("tracks")
    return _save(fig, path)


def plot_position_difference(path, solutions: dict[str, Trajectory], truth: Trajectory | None = None) -> str:
    """Horizontal position difference over time: each solution vs truth, or vs the first solution without truth."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.5))
    names = list(solutions)
    ref = truth if truth is not None else solutions[names[0]]
    ref_name = "truth" if truth is not None else names[0]
    t0 = ref.stamp_s[0]
    for k, name in enumerate(names):
        if truth is None and k == 0:
            continue
        s = solutions[name]
        ie, ir = match(s, ref)
        d = np.linalg.norm(s.positions_xyz[ie, :2] - ref.positions_xyz[ir, :2], axis=1)
        ax.plot(s.stamp_s[ie] - t0, d, color=COLOURS[k % 5], lw=1, label=f"{name} - {ref_name}")
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("horizontal difference (m)")
    ax.legend(fontsize=8)
    ax.set_title("position difference")
    return _save(fig, path)


def plot_uncertainty(path, solutions: dict[str, Trajectory]) -> str:
    """2-sigma position uncertainty (north, east, depth) over time for each solution with covariances."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    t0 = min(s.stamp_s[0] for s in solutions.values())
    for k, (name, s) in enumerate(solutions.items()):
        if s.covariance is None:
            continue
        sd = np.sqrt(np.einsum("nii->ni", position_covariance_world(s)))
        for a, ax in enumerate(axes):
            ax.plot(s.stamp_s - t0, 2 * sd[:, a], color=COLOURS[k % 5], lw=1, label=name)
    for ax, lab in zip(axes, ["north", "east", "depth"]):
        ax.set_ylabel(f"2-sigma {lab} (m)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time since start (s)")
    axes[0].set_title("2-sigma position uncertainty")
    return _save(fig, path)


def plot_innovations(path, residuals: dict[str, Residuals]) -> str:
    """Residuals per sensor (USBL north/east, depth, heading) with their 2-sigma bounds, per solution."""
    plt = _plt()
    rows = [("usbl", 0, "USBL north (m)"), ("usbl", 1, "USBL east (m)"), ("depth", 0, "depth (m)"),
            ("heading", 0, "heading (deg)")]
    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 9), sharex=True)
    t0 = None
    for res in residuals.values():
        for name in ("depth", "usbl"):
            s = res.sensor(name)
            if s is not None and len(s["stamp_s"]):
                t0 = s["stamp_s"][0] if t0 is None else min(t0, s["stamp_s"][0])
    t0 = t0 or 0.0
    for k, (sol, res) in enumerate(residuals.items()):
        for ax, (name, col, lab) in zip(axes, rows):
            s = res.sensor(name)
            if s is None or len(s["stamp_s"]) == 0:
                continue
            scale = np.rad2deg(1.0) if name == "heading" else 1.0
            t = s["stamp_s"] - t0
            r = s["residual"][:, col] * scale
            sig = s["sigma"][:, col] * scale
            used = s["used"].astype(bool)
            out = s["outlier"].astype(bool)
            ax.plot(t[used & ~out], r[used & ~out], ".", ms=3, color=COLOURS[k % 5], label=f"{sol}")
            if (~used).any():
                ax.plot(t[~used], r[~used], ".", ms=3, color=COLOURS[k % 5], alpha=0.25)
            if out.any():
                ax.plot(t[out], r[out], "x", ms=5, color="red")
            order = np.argsort(t)
            ax.plot(t[order], 2 * sig[order], "-", lw=0.7, color=COLOURS[k % 5], alpha=0.6)
            ax.plot(t[order], -2 * sig[order], "-", lw=0.7, color=COLOURS[k % 5], alpha=0.6)
            ax.set_ylabel(lab, fontsize=8)
            if name == "usbl":
                lim = 4 * np.nanmax(np.abs(sig)) if len(sig) else 1
                ax.set_ylim(-lim, lim)
    axes[0].legend(fontsize=8)
    axes[0].set_title("innovations / residuals with 2-sigma bounds (faint: fixes not used; x: outliers)")
    axes[-1].set_xlabel("time since start (s)")
    return _save(fig, path)


def loop_closure_errors(traj: Trajectory, closures) -> np.ndarray:
    """Translation error (m) of each closure under a trajectory: |t((T_i^-1 T_j)^-1 Z_ij)|."""
    from core.frames import invert_pose

    out = []
    for c in closures:
        if c.i >= len(traj) or c.j >= len(traj):
            out.append(np.nan)
            continue
        rel = invert_pose(traj.world_T_x[c.i]) @ traj.world_T_x[c.j]
        E = invert_pose(rel) @ np.asarray(c.cam_i_T_cam_j)
        out.append(float(np.linalg.norm(E[:3, 3])))
    return np.asarray(out)


def plot_loop_closure_histogram(path, solutions: dict[str, Trajectory], closures) -> str:
    """Histogram of loop-closure registration errors under each solution."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    errs = {n: loop_closure_errors(t, closures) for n, t in solutions.items()}
    allv = np.concatenate([e[np.isfinite(e)] for e in errs.values()]) if errs else np.zeros(0)
    hi = np.percentile(allv, 99) if len(allv) else 1.0
    bins = np.linspace(0, max(hi, 1e-3), 40)
    for k, (n, e) in enumerate(errs.items()):
        ax.hist(np.clip(e[np.isfinite(e)], 0, bins[-1]), bins=bins, alpha=0.5, color=COLOURS[k % 5],
                label=f"{n} (median {np.nanmedian(e):.3f} m)")
    ax.set_xlabel("loop-closure registration error (m)")
    ax.set_ylabel("closures")
    ax.legend(fontsize=8)
    ax.set_title("loop-closure registration errors")
    return _save(fig, path)
