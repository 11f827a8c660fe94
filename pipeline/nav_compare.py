"""Navigation solutions side by side: a metrics table and the Williams et al. (2010) figures 7-10.

Used by `seafloor compare` (files the user names), by the report (the dive's trajectories, no truth) and by
`evaluate` (the same against truth/). The caller names every file: the CLI infers the residuals and loop closures
from where the trajectories lie, the stages pass the dive's products.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

logger = logging.getLogger(__name__)


def _load(path: Path):
    from pipeline.nav_export import read_trajectory

    return read_trajectory(path)


def compare(paths: Sequence[str | os.PathLike], truth_path: str | os.PathLike | None = None,
            out_dir: str | os.PathLike | None = None, loop_closures_path: str | os.PathLike | None = None,
            residual_paths: Mapping[str, str | os.PathLike] | None = None) -> dict:
    """Write the comparison of the trajectories at `paths` into out_dir.

    Args:
        paths: trajectory files (TUM, or CSV with covariances); the first is the reference when there is no truth.
        truth_path: true camera poses (TUM), or None: differences are then to the first solution.
        out_dir: folder for the PNGs and compare.html (default <folder of the first solution>/compare).
        loop_closures_path: the loop-closure CSV (default <first solution's folder>/../stereo/loop_closures.csv).
        residual_paths: solution name (file stem) -> its residuals npz; None looks beside each file for
            `<stem>_residuals.npz`.

    Returns:
        {"table": {name: metrics}, "figures": [PNG paths], "html": path of compare.html}.
    """
    import numpy as np

    from core.atomic import atomic_write_text
    from core.trajectory import read_tum
    from navigation import metrics, plots

    paths = [Path(p) for p in paths]
    sols = {}
    for p in paths:
        name = p.stem if p.stem not in sols else f"{p.parent.name}/{p.stem}"
        sols[name] = _load(p)
    truth = read_tum(truth_path) if truth_path else None
    out = Path(out_dir) if out_dir else paths[0].parent / "compare"
    out.mkdir(parents=True, exist_ok=True)

    table: dict[str, dict] = {}
    ref_name = next(iter(sols))
    for name, t in sols.items():
        row: dict[str, float] = {"poses": len(t)}
        if truth is not None:
            row.update(metrics.summary(t, truth))
        elif name != ref_name:
            ie, ir = metrics.match(t, sols[ref_name])
            d = np.linalg.norm(t.positions_xyz[ie] - sols[ref_name].positions_xyz[ir], axis=1)
            row.update({f"rms_diff_to_{ref_name}_m": float(np.sqrt(np.mean(d ** 2))),
                        f"max_diff_to_{ref_name}_m": float(d.max())})
        if t.covariance is not None:
            sd = np.sqrt(np.einsum("nii->ni", metrics.position_covariance_world(t)))
            row["mean_2sigma_horizontal_m"] = float(np.mean(2 * np.hypot(sd[:, 0], sd[:, 1])))
        table[name] = row

    residuals = {}
    usbl_ne = usbl_out = None
    for name, p in zip(sols, paths):
        if residual_paths is None:
            npz = p.parent / f"{p.stem}_residuals.npz"
        else:
            npz = residual_paths.get(p.stem)
        if npz is not None and Path(npz).exists():
            with np.load(npz) as z:
                residuals[name] = plots.Residuals({k: z[k] for k in z.files})
            r = residuals[name].sensor("usbl")
            if r is not None and "measured" in r:
                usbl_ne, usbl_out = r["measured"][:, :2], r["outlier"].astype(bool)
    lc_path = Path(loop_closures_path) if loop_closures_path else paths[0].parent.parent / "stereo" / \
        "loop_closures.csv"
    closures = []
    if lc_path.exists():
        from core.formats.constraints import read_loop_closures_csv

        closures = [r.constraint for r in read_loop_closures_csv(lc_path) if r.accepted]

    figs = [plots.plot_tracks(out / "tracks.png", sols, truth, usbl_ne, usbl_out,
                              [(c.i, c.j) for c in closures] or None),
            plots.plot_position_difference(out / "position_difference.png", sols, truth)]
    if any(t.covariance is not None for t in sols.values()):
        figs.append(plots.plot_uncertainty(out / "uncertainty.png", sols))
    if residuals:
        figs.append(plots.plot_innovations(out / "innovations.png", residuals))
    if closures:
        figs.append(plots.plot_loop_closure_histogram(out / "loop_closure_errors.png", sols, closures))

    html = _html(table, [Path(f).name for f in figs], truth is not None)
    atomic_write_text(out / "compare.html", html)
    return {"table": table, "figures": figs, "html": str(out / "compare.html")}


def compare_dive(dive, out: Path, truth_path: str | os.PathLike | None = None) -> tuple[list[Path], dict] | None:
    """`compare` over every trajectory product of a dive (with its loop closures and the initial solution's
    residuals), into `out`: (the trajectories compared, compare's result), or None when there is none yet."""
    from pipeline.dive import TRAJECTORIES

    paths = [p for p in (dive.trajectory(s) for s in TRAJECTORIES) if p.exists()]
    if not paths:
        return None
    return paths, compare(paths, truth_path, out, dive.path("loop_closures", make_parent=False),
                          {"slam_initial": dive.path("slam_initial_residuals", make_parent=False)})


def format_table(table: dict[str, dict]) -> str:
    """compare's table as fixed-width text, one solution a line."""
    cols = sorted({k for row in table.values() for k in row}, key=lambda k: (k != "poses", k))
    w = max(len(n) for n in table) + 2
    lines = ["solution".ljust(w) + "  ".join(c for c in cols)]
    for name, row in table.items():
        cells = []
        for c in cols:
            v = row.get(c, "")
            s = f"{v:.3f}" if isinstance(v, float) else str(v)
            cells.append(s.rjust(len(c)))
        lines.append(name.ljust(w) + "  ".join(cells))
    return "\n".join(lines)


def _html(table: dict[str, dict], figures: list[str], has_truth: bool) -> str:
    """An HTML fragment (no <html>/<body>) the report can embed; image paths are relative to it."""
    import html as h

    cols = sorted({k for row in table.values() for k in row}, key=lambda k: (k != "poses", k))
    head = "".join(f"<th>{h.escape(c)}</th>" for c in cols)
    rows = []
    for name, row in table.items():
        cells = "".join(f"<td>{row[c]:.3f}</td>" if isinstance(row.get(c), float) else f"<td>{row.get(c, '')}</td>"
                        for c in cols)
        rows.append(f"<tr><th>{h.escape(name)}</th>{cells}</tr>")
    note = ("Metrics against the truth: ATE unaligned / after a rigid SE(3) alignment, RPE per 10 m, share of poses "
            "inside their 2-sigma ellipsoid, crossover misclosures (docs/navigation.md)." if has_truth else
            "No truth given: differences are to the first solution.")
    imgs = "\n".join(f'<figure><img src="{h.escape(f)}" alt="{h.escape(f)}" style="max-width:100%">'
                     f"<figcaption>{h.escape(f[:-4].replace('_', ' '))}</figcaption></figure>" for f in figures)
    return (f'<section class="nav-compare">\n<h2>Navigation</h2>\n<p>{note}</p>\n'
            f"<table><tr><th>solution</th>{head}</tr>\n" + "\n".join(rows) + f"\n</table>\n{imgs}\n</section>\n")
