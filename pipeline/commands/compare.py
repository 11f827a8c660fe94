"""`seafloor compare A B [--truth T] [--out DIR]`: metrics table and plots of navigation solutions side by side."""

from __future__ import annotations

import argparse
import logging

NAME = "compare"
HELP = "compare navigation solutions (TUM or CSV): metrics table, track/difference/uncertainty/innovation plots"

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("solutions", nargs="+", metavar="TRAJ",
                        help="trajectory files (nav/<stem>.tum or .csv; a .csv carries covariances); a dive's "
                             "products/nav folder compares every solution in it")
    parser.add_argument("--truth", metavar="T", help="true camera poses (TUM), e.g. <dive>/truth/camera_poses.tum")
    parser.add_argument("--out", metavar="DIR", help="where to write the PNGs and compare.html (default: "
                                                     "<folder of the first solution>/compare)")
    parser.add_argument("--loop-closures", metavar="CSV", help="stereo/loop_closures.csv for links and the "
                                                                "registration-error histogram (default: beside)")


def _load(path):
    from pipeline.nav_export import read_trajectory

    return read_trajectory(path)


def _expand(paths: list[str]) -> list:
    from pathlib import Path

    from core.errors import SensorDataError

    out = []
    for s in paths:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.tum"))
            order = ["dead_reckoning", "slam_initial", "slam_pose_graph", "slam"]
            found.sort(key=lambda q: (order.index(q.stem) if q.stem in order else 99, q.stem))
            if not found:
                raise SensorDataError(f"{p}: no .tum trajectories in this folder")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise SensorDataError(f"{p}: no such trajectory file")
    return out


def compare(paths: list, truth_path=None, out_dir=None, loop_closures_path=None) -> dict:
    """Write the comparison into out_dir; returns {"table": {name: metrics}, "figures": [...], "html": path}."""
    from pathlib import Path

    import numpy as np

    from navigation import metrics, plots
    from core.trajectory import read_tum
    from core.atomic import atomic_write_text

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
        npz = p.parent / f"{p.stem}_residuals.npz"
        if npz.exists():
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


def format_table(table: dict[str, dict]) -> str:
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


def run(args: argparse.Namespace) -> int:
    from core.errors import SeafloorError

    paths = _expand(args.solutions)
    if len(paths) < 1:
        raise SeafloorError("compare: give at least one trajectory")
    res = compare(paths, args.truth, args.out, args.loop_closures)
    print(format_table(res["table"]))
    for f in res["figures"]:
        print(f"wrote {f}")
    print(f"wrote {res['html']}")
    return 0
