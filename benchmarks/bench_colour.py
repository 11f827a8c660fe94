"""Colours against the true albedo, before and after range-aware colour correction. Prints figures; asserts nothing.

Simulates the `slope` preset (flown at one depth over a 15 deg slope: the camera's altitude runs from 1.6 to 3.3 m),
processes it to the bundle adjustment once, then the rest twice from a copy: with stereo.colour_correction=altitude
(the per-image altitude model with per-pixel mean/variance normalisation) and =range (each pixel's range from the
pair's stereo points, the strobes' pattern and vignetting as an image-space field). The `evaluate` stage compares
each orthomosaic with truth/texture_ortho.tif (pipeline.evaluate.ortho_colour_error); this prints its figures side
by side and draws docs/img/colour_before_after.png (the orthomosaic after a per-channel gain and offset, the truth,
and the green channel's ratio to the truth).

    nice .venv/bin/python benchmarks/bench_colour.py [--work /tmp/bench_colour] [--preset slope] [--png PATH]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

KEYS = ["ortho colour RMSE, red (albedo x 255)", "ortho colour RMSE, green (albedo x 255)",
        "ortho colour RMSE, blue (albedo x 255)", "ortho colour RMSE, mean of channels (albedo x 255)",
        "ortho colour RMSE, red, gain only (albedo x 255)", "ortho colour RMSE, green, gain only (albedo x 255)",
        "ortho colour RMSE, blue, gain only (albedo x 255)", "ortho colour RMSE, red (% of the mean albedo)",
        "ortho colour RMSE, green (% of the mean albedo)", "ortho colour RMSE, blue (% of the mean albedo)",
        "seam step between strips (albedo x 255)", "colour step within a strip (albedo x 255)",
        "model colour RMSE, mean of channels (albedo x 255)", "model colour RMSE, red (% of the mean albedo)",
        "model colour RMSE, green (% of the mean albedo)", "model colour RMSE, blue (% of the mean albedo)"]


def _run(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([str(Path(sys.executable).parent / "seafloor"), *args], check=True)
    return time.perf_counter() - t0


def _figure(dive_root: Path, products: dict[str, Path], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.trajectory import read_tum
    from navigation import metrics
    from pipeline import evaluate as ev
    from pipeline.dive import Dive

    fig, axes = plt.subplots(2, 3, figsize=(13, 8.5))
    truth = read_tum(dive_root / "truth" / "camera_poses.tum")
    im = None
    for row, (name, prod) in enumerate(products.items()):
        dive = Dive(dive_root, prod)
        est = read_tum(dive.trajectory("slam"))
        ie, it = metrics.match(est, truth)
        T = metrics.umeyama_rigid(est.positions_xyz[ie], truth.positions_xyz[it])
        # map points lie on the seafloor: the cameras' depth plus their altitude (the colour model's reference)
        depth = float(np.median(truth.positions_xyz[:, 2])) + dive.load_report("colour_model")["result"]["ref_altitude_m"]
        for ortho, alpha, tr, _, _ in ev.truth_on_ortho(dive.path("orthomosaic"), dive_root / "truth" /
                                                         "texture_ortho.tif", dive.local_frame, T, depth, 4096, 1):
            f = 8
            h, w = ortho.shape[1] // f * f, ortho.shape[2] // f * f

            def blocks(a):
                return a[..., :h, :w].reshape(a.shape[:-2] + (h // f, f, w // f, f)).mean(axis=(-3, -1))

            ob, tb = blocks(ortho), blocks(tr)
            valid = (blocks((alpha > 0).astype(float)) > 0.999) & (blocks((tr.sum(0) > 0).astype(float)) > 0.999)
            fitted = []
            for c in range(3):
                A = np.column_stack([ob[c][valid], np.ones(valid.sum())])
                (g, b), *_ = np.linalg.lstsq(A, tb[c][valid], rcond=None)
                fitted.append(g * ob[c] + b)
            fitted = np.stack(fitted)
            rgb = lambda a: (np.moveaxis(np.clip(a, 0, 255), 0, -1) * valid[..., None]).astype(np.uint8)  # noqa
            axes[row, 0].imshow(rgb(fitted))
            axes[row, 0].set_title(f"orthomosaic, {name} correction")
            axes[row, 1].imshow(rgb(tb))
            axes[row, 1].set_title("true albedo")
            im = axes[row, 2].imshow(np.where(valid, fitted[1] / np.maximum(tb[1], 1), np.nan), vmin=0.7, vmax=1.3,
                                     cmap="RdBu_r")
            axes[row, 2].set_title(f"green: orthomosaic / truth ({name})")
            break
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes[:, 2], shrink=0.8)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=80, bbox_inches="tight")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/bench_colour")
    ap.add_argument("--preset", default="slope")
    ap.add_argument("--png", default="docs/img/colour_before_after.png")
    a = ap.parse_args()
    work = Path(a.work)
    dive = work / "dive"
    if not (dive / "truth" / "sim_config.yaml").exists():
        print(f"simulate {a.preset}: {_run('simulate', '--preset', a.preset, str(dive)):.0f} s")
    shared = work / "shared"
    print(f"process to bundle_adjust: {_run('process', str(dive), '--out', str(shared), '--to', 'bundle_adjust'):.0f} s")
    products = {}
    for kind in ("altitude", "range"):
        out = work / kind
        if not out.exists():
            shutil.copytree(shared, out)
        wall = _run("process", str(dive), "--out", str(out), "--from", "colour_model", "--set",
                    f"stereo.colour_correction={kind}")
        print(f"process with {kind} correction: {wall:.0f} s")
        products[kind] = out
    figures = {k: json.loads((p / "evaluation" / "truth.json").read_text())["figures"] for k, p in products.items()}
    print(f"{'figure':60s} {'altitude':>10s} {'range':>10s}")
    for key in KEYS:
        print(f"{key:60s} " + " ".join(f"{figures[k].get(key, float('nan')):10.3f}" for k in products))
    _figure(dive, products, Path(a.png))
    print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
