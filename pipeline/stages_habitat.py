"""The `habitat` stage of `seafloor process`: habitat classes and clusters of every left image, and their maps.

Per image (Dive.habitat_image, keyed by item_key): the left image's colour and texture statistics, read at the
camera's levels and Bayer pattern and resized to habitat.image_max_px, and the RootSIFT of the SIFT descriptors
that stereo_pairs left in the pair's product (no SIFT again). A changed classifier setting keeps these.
Whole dive (habitat/): a visual vocabulary and topic model learned from the dive, K-means clusters of every image
(always), and with expert labels (habitat.labels_csv, else DIVE/labels.csv when there is one) the four classifiers
cross-validated and the best one applied to every image. Positions are the left camera centres of slam.tum; each
image covers its footprint (the calibration's field of view at the pair's median depth, else the DVL altitude).

Products (pipeline.dive names):
  habitat_images         per image: statistics (F,), rootsift (N, 128) float16, median depth, skip reason
  habitat_labels         per image: class, probability, cluster, position, the given label
  class_map, cluster_map uint8 GeoTIFFs (255 = no data) in the orthomosaic's CRS, with colour table and names
  habitat_classifiers    per classifier: cross-validated accuracy (mean, std), folds, labelled images
  habitat_confusion(_png) the confusion matrices (out-of-fold), as CSV and one figure
  habitat_track_png      the track coloured by class, and the labelled images misclassified out of fold
  habitat_clusters_png   the clusters in the features' first two principal components, and along the track

Only `evaluate` compares them with truth/.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from pipeline.stages import forget_items, item_done, item_key, mark_item_done, reason_counts

logger = logging.getLogger(__name__)

HABITAT_SETTINGS = ["habitat", "mesh.crs_epsg"]
"""What the habitat stage reads: its section, and the CRS the orthomosaic is in (its maps share it)."""

IMAGE_SETTINGS = ["habitat.image_max_px"]
"""What one image's product depends on besides its files (its item key holds them)."""

DEFAULT_LABELS = "labels.csv"
"""The labels file looked for in the dive folder when habitat.labels_csv is empty."""

OUTPUTS = ["habitat_images", "habitat_labels", "class_map", "cluster_map", "habitat_classifiers",
           "habitat_confusion", "habitat_confusion_png", "habitat_track_png", "habitat_clusters_png"]
SUPERVISED = ["class_map", "habitat_classifiers", "habitat_confusion", "habitat_confusion_png"]
"""The outputs made only with labels."""


def labels_path(dive, setting: str) -> Path | None:
    """The labels file in use: habitat.labels_csv (relative to the dive folder or absolute), else DIVE/labels.csv
    when it exists, else None. A set file that does not exist is an error."""
    from core.errors import ConfigError

    if setting:
        p = Path(setting).expanduser()
        p = p if p.is_absolute() else dive.root / p
        if not p.is_file():
            raise ConfigError(f"habitat.labels_csv = {setting!r}: {p} is not a file")
        return p
    p = dive.raw(DEFAULT_LABELS)
    return p if p.is_file() else None


# --- per image ------------------------------------------------------------------------------------------------

def _image_task(item: dict, max_px: int, bayer: str | None, levels=None) -> dict:
    """One left image: statistics of the resized image and RootSIFT of its pair's descriptors -> its .npz product.

    item: {"image", "pair", "out", "key"}. A product with the same key is kept. An unreadable image is written as a
    product with its reason (no statistics), so a rerun with the same key does not try it again; a pair without
    descriptors (skipped by stereo_pairs) still gives statistics."""
    from core.atomic import atomic_path
    from core.errors import SensorDataError
    from habitat.descriptors import root_sift
    from pipeline.pair_products import read_pair_product
    from stereo.preprocess import load_raw_image

    out, key = item["out"], item["key"]
    if item_done([out], key):
        return {"existing": True}
    t0 = time.perf_counter()
    skip, stats = "", np.zeros(0)
    try:
        img = load_raw_image(item["image"], bayer, levels=levels)
    except SensorDataError as e:
        skip = f"unreadable image: {e}"
    if not skip:
        from habitat.descriptors import image_statistics

        # resized to the long side max_px (INTER_AREA) before the statistics, so their scales match across dives
        stats = np.asarray(image_statistics(np.clip(img, 0.0, 1.0), max_px=max_px), np.float64)
    t1 = time.perf_counter()
    desc, depth = np.zeros((0, 128), np.float16), np.nan
    try:
        sp = read_pair_product(item["pair"])
        if len(sp.descriptors):
            desc = root_sift(np.asarray(sp.descriptors, np.float32)).astype(np.float16)
        if len(sp) >= 10:
            depth = float(np.median(sp.points_cam_m[:, 2]))
    except SensorDataError as e:
        logger.debug("habitat: %s: no descriptors (%s)", item["pair"], e)
    with atomic_path(out) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, statistics=stats, rootsift=desc, depth_m=np.float64(depth), skip_reason=np.str_(skip))
    mark_item_done([out], key)
    return {"existing": False, "time_s": (t1 - t0, time.perf_counter() - t1)}


def _image_items(ctx, stems: list[str], lefts: list[str]) -> list[dict]:
    from core.image_source import image_exists  # a file, or an image inside a ROS bag

    dive = ctx.dive
    settings = ctx.item_settings(*IMAGE_SETTINGS)
    items = []
    for stem, left in zip(stems, lefts):
        img, pair = dive.image_path(left), dive.pair_product(stem)
        key = item_key({"image": left}, dive.image_levels, dive.bayer, settings,
                       inputs=[p for p in (img, pair) if image_exists(p)])
        items.append({"image": str(img), "pair": str(pair), "out": str(dive.habitat_image(stem)), "key": key})
    return items


# --- positions ------------------------------------------------------------------------------------------------

STAMP_TOL_S = 0.01
"""How far an image's stamp may be from its pose's in slam.tum (the poses are at the image times)."""


def _positions(dive, stamps: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) north/east of each left camera centre in slam.tum (NaN where it has no pose) and the (n, 2)
    north/east half extents of each image's footprint: its corners' rays at the median depth (the DVL altitude
    where the pair has none), rotated by the camera's attitude, boxed."""
    from core.trajectory import read_tum

    traj = read_tum(dive.require("slam.tum"))
    k = traj.rows_at(stamps, STAMP_TOL_S)
    T = np.where((k >= 0)[:, None, None], traj.world_T_x[np.maximum(k, 0)], np.nan)
    centres = T[:, :2, 3]
    d = np.asarray(depth, float).copy()
    alt = dive.nav.dvl.altitude_at(stamps, extrapolate=True) if dive.nav.dvl is not None else np.full(len(d), np.nan)
    d = np.where(np.isfinite(d), d, alt)
    d = np.where(np.isfinite(d), d, np.nanmedian(d) if np.isfinite(d).any() else 2.0)
    calib = dive.calibration
    w, h = calib.image_size
    K_inv = np.linalg.inv(np.asarray(calib.K_left, float))
    corners = K_inv @ np.array([[0, w, w, 0], [0, 0, h, h], [1, 1, 1, 1]], float)  # (3, 4), z = 1
    ne = np.einsum("nij,jk->nik", T[:, :2, :3], corners) * d[:, None, None]  # (n, 2, 4) offsets north, east
    half = (np.nanmax(ne, axis=2) - np.nanmin(ne, axis=2)) / 2
    return centres, half


# --- maps -----------------------------------------------------------------------------------------------------

def _write_map(dive, name: str, centres: np.ndarray, half: np.ndarray, classes: np.ndarray, names: list[str],
               cfg, epsg: int | None) -> dict:
    """Rasterise the images' classes on the local grid and write them, resampled (nearest) onto a north-up grid of
    the orthomosaic's CRS (meshing.ortho.make_grid: mesh.crs_epsg, else UTM of the origin), as a class GeoTIFF."""
    from core.formats.geotiff import CLASS_NODATA, write_class_geotiff
    from habitat.class_map import COLOURS, rasterise
    from meshing.ortho import make_grid

    ok = np.isfinite(centres).all(axis=1) & (classes >= 0)
    res = cfg.map_resolution_m
    local, north_max, east_min = rasterise(centres[ok], half[ok], classes[ok].astype(int), res, len(names))
    rows, cols = local.shape
    frame = dive.local_frame
    grid = make_grid((north_max - rows * res, east_min, north_max, east_min + cols * res), res, frame, epsg)
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    n, e = grid.local_ne(frame, rr.ravel(), cc.ravel())
    r = np.floor((north_max - n) / res).astype(int)
    c = np.floor((e - east_min) / res).astype(int)
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    out = np.full(grid.height * grid.width, CLASS_NODATA, np.uint8)
    out[inside] = local[r[inside], c[inside]]
    out = out.reshape(grid.height, grid.width)
    colours = [tuple(COLOURS[k % len(COLOURS)]) for k in range(len(names))]
    write_class_geotiff(dive.path(name), out, grid.epsg, grid.transform, names, colours,
                        tags={"resolution_m": f"{res:g}", "source": "seafloor habitat"})
    return {"width_px": grid.width, "height_px": grid.height, "epsg": grid.epsg,
            "mapped_share": float(np.mean(out != CLASS_NODATA))}


# --- tables and figures ---------------------------------------------------------------------------------------

def _write_labels(path: Path, stems, lefts, classes, prob, clusters, centres, latlon, given, skipped) -> None:
    from core.atomic import atomic_write_text

    def num(v: float, fmt: str) -> str:
        return "" if not np.isfinite(v) else format(v, fmt)

    lines = ["image,class,probability,cluster,north_m,east_m,latitude_deg,longitude_deg,labelled,skip_reason"]
    for k, left in enumerate(lefts):
        cl = "" if clusters[k] < 0 else str(int(clusters[k]))
        lines.append(",".join([left, classes[k], num(prob[k], ".4f"), cl, num(centres[k, 0], ".3f"),
                               num(centres[k, 1], ".3f"), num(latlon[k, 0], ".8f"), num(latlon[k, 1], ".8f"),
                               given.get(k, ""), skipped.get(k, "").replace(",", ";").replace("\n", " ")]))
    atomic_write_text(path, "\n".join(lines) + "\n")


def _write_classifiers(dive, scores, n_labelled: int, folds: int) -> None:
    from core.atomic import atomic_write_text

    lines = ["classifier,accuracy_mean,accuracy_std,folds,n_labelled"]
    lines += [f"{s.name},{s.accuracy_mean:.4f},{s.accuracy_std:.4f},{folds},{n_labelled}" for s in scores]
    atomic_write_text(dive.path("habitat_classifiers"), "\n".join(lines) + "\n")
    lines = ["classifier,true_class,predicted_class,count"]
    for s in scores:
        for i, a in enumerate(s.classes):
            lines += [f"{s.name},{a},{b},{int(s.confusion[i, j])}" for j, b in enumerate(s.classes)]
    atomic_write_text(dive.path("habitat_confusion"), "\n".join(lines) + "\n")


def _savefig(fig, path: Path) -> None:
    from core.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def _confusion_figure(path: Path, scores, best: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 8), constrained_layout=True)
    for ax, s in zip(axes.ravel(), scores):
        m = np.asarray(s.confusion, float)
        share = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(s.classes)):
            for j in range(len(s.classes)):
                ax.text(j, i, str(int(m[i, j])), ha="center", va="center",
                        color="white" if share[i, j] > 0.6 else "black", fontsize=9)
        ax.set_xticks(range(len(s.classes)), s.classes, rotation=30, ha="right")
        ax.set_yticks(range(len(s.classes)), s.classes)
        ax.set_xlabel("predicted (out of fold)")
        ax.set_ylabel("given label")
        mark = " (best)" if s.name == best else ""
        ax.set_title(f"{s.name}{mark}: {s.accuracy_mean:.1%} +- {s.accuracy_std:.1%}")
    for ax in axes.ravel()[len(scores):]:
        ax.axis("off")
    fig.suptitle("Cross-validated confusion matrices of the labelled images")
    _savefig(fig, path)
    plt.close(fig)


def _class_colours(n: int) -> list[tuple[float, float, float]]:
    from habitat.class_map import COLOURS

    return [tuple(c / 255 for c in COLOURS[k % len(COLOURS)]) for k in range(n)]


def _track_figure(path: Path, centres, classes_idx, names, labelled: np.ndarray, wrong: np.ndarray,
                  title: str) -> None:
    """The track coloured by class; beside it the labelled images, those the best classifier misclassified out of
    fold in red (as Williams et al. 2010, figure 17)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    colours = _class_colours(len(names))
    panels = 2 if labelled.any() else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 6), squeeze=False, constrained_layout=True)
    ax = axes[0, 0]
    ok = np.isfinite(centres).all(axis=1) & (classes_idx >= 0)
    ax.plot(centres[:, 1], centres[:, 0], color="0.8", lw=0.6, zorder=1)
    ax.scatter(centres[ok, 1], centres[ok, 0], c=[colours[k] for k in classes_idx[ok]], s=10, zorder=2)
    ax.legend(handles=[Line2D([], [], marker="o", ls="", color=colours[k], label=n) for k, n in enumerate(names)],
              loc="best", fontsize=8)
    ax.set_title(title)
    if panels == 2:
        ax = axes[0, 1]
        ax.plot(centres[:, 1], centres[:, 0], color="0.85", lw=0.6, zorder=1)
        good, bad = labelled & ~wrong, labelled & wrong
        ax.scatter(centres[good, 1], centres[good, 0], s=14, color="0.35", label=f"right ({good.sum()})", zorder=2)
        ax.scatter(centres[bad, 1], centres[bad, 0], s=30, color="#d62728", marker="x",
                   label=f"misclassified ({bad.sum()})", zorder=3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title("labelled images, out-of-fold prediction of the best classifier")
    for a in axes.ravel():
        a.set_xlabel("east (m)")
        a.set_ylabel("north (m)")
        a.set_aspect("equal", adjustable="datalim")
    _savefig(fig, path)
    plt.close(fig)


def _cluster_figure(path: Path, pcs, clusters, centres, ok: np.ndarray, k: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = _class_colours(k)
    fig, axes = plt.subplots(1, 2, figsize=(13, 6), constrained_layout=True)
    c = [colours[j] for j in clusters[ok]]
    axes[0].scatter(pcs[:, 0], pcs[:, 1], c=c, s=10)
    axes[0].set_xlabel("principal component 1")
    axes[0].set_ylabel("principal component 2")
    axes[0].set_title(f"K-means, {k} clusters, in the features' first two principal components")
    axes[1].plot(centres[:, 1], centres[:, 0], color="0.85", lw=0.6)
    at = np.flatnonzero(ok)
    pos = np.isfinite(centres[at]).all(axis=1)
    axes[1].scatter(centres[at[pos], 1], centres[at[pos], 0], c=[c[j] for j in np.flatnonzero(pos)], s=10)
    axes[1].set_xlabel("east (m)")
    axes[1].set_ylabel("north (m)")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].set_title("clusters along the track")
    _savefig(fig, path)
    plt.close(fig)


# --- the stage ------------------------------------------------------------------------------------------------

def _labels_of(path: Path, stems: list[str], lefts: list[str], usable: np.ndarray) -> tuple[dict[int, str], list[str]]:
    """{image index: given class} of the labels file, and warnings (labelled images that could not be used). A
    label naming no left image of the dive is an error naming its line."""
    from core.errors import SensorDataError
    from core.formats.labels import read_labels_csv

    index = {**{s: k for k, s in enumerate(stems)}, **{n: k for k, n in enumerate(lefts)}}
    given, warnings = {}, []
    for lab in read_labels_csv(path):
        k = index.get(lab.image, index.get(lab.stem))
        if k is None:
            raise SensorDataError(f"{path}:{lab.line}: image {lab.image} is not a left image of this dive")
        if not usable[k]:
            warnings.append(f"{path.name}:{lab.line}: labelled image {lab.image} could not be read; left out")
            continue
        given[k] = lab.label
    return given, warnings


def habitat(ctx) -> dict:
    """Statistics and words per image -> vocabulary, topics, clusters, and with labels the classifiers -> the
    habitat products."""
    from core.errors import DiveLayoutError, StageError

    dive, cfg = ctx.dive, ctx.cfg.habitat
    if not cfg.enabled:
        why = "habitat.enabled is false"
        return {"enabled": False, "not_made": {o: why for o in OUTPUTS}, "summary": f"not run ({why})"}
    lab_path = labels_path(dive, cfg.labels_csv)
    pairs = dive.nav.images
    if pairs is None or len(pairs) == 0:
        raise DiveLayoutError(f"{dive.image_dir}: no stereo image pairs found")
    stems, lefts = [Path(n).stem for n in pairs.left], [Path(n).name for n in pairs.left]
    items = _image_items(ctx, stems, list(pairs.left))
    forget_items(ctx, [it["out"] for it in items])
    t0 = time.perf_counter()
    results = ctx.map(_image_task, items, cfg.image_max_px, dive.bayer, dive.image_levels, desc="habitat images",
                      unit="image", name=lambda it: f"image {Path(it['image']).name}")
    t_images = time.perf_counter() - t0
    t1 = time.perf_counter()
    n = len(items)
    stats, descs, depth, skipped = [None] * n, [None] * n, np.full(n, np.nan), {}
    for k, (it, r) in enumerate(zip(items, results)):
        if hasattr(r, "reason"):  # an ItemFailure
            skipped[k] = r.reason
            continue
        with np.load(it["out"]) as z:
            if str(z["skip_reason"]):
                skipped[k] = str(z["skip_reason"])
                continue
            stats[k], descs[k], depth[k] = z["statistics"], z["rootsift"].astype(np.float32), float(z["depth_m"])
    usable = np.array([s is not None for s in stats])
    for k, why in list(skipped.items())[:10]:
        ctx.log.warning("habitat: image %s skipped: %s", lefts[k], why)
    if usable.sum() < max(2, cfg.clusters):
        raise StageError(f"habitat: {int(usable.sum())} of {n} images could be used, too few for "
                         f"{cfg.clusters} clusters ({reason_counts(skipped.values())})")
    given, warnings = _labels_of(lab_path, stems, lefts, usable) if lab_path is not None else ({}, [])
    ctx.log.info("habitat: %d images, %d labelled%s", int(usable.sum()), len(given),
                 f" ({lab_path})" if lab_path else "")

    from habitat.classify import best as best_of, cross_validate, fit_predict
    from habitat.cluster import cluster
    from habitat.features import image_features
    from habitat.topics import fit_topics
    from habitat.vocabulary import learn_vocabulary

    from threadpoolctl import threadpool_limits

    use = np.flatnonzero(usable)
    with_words = [descs[k] for k in use if len(descs[k])]
    if not with_words:
        raise StageError("habitat: no image has SIFT descriptors in its pair product (see the stereo_pairs report)")
    # one BLAS/OpenMP thread: scikit-learn's thread pools spin against the cluster's workers and every other
    # process on the cores, which made the vocabulary ten times slower on a busy 2-core machine
    # (docs/performance.md); the problems here are small enough for one core
    with threadpool_limits(1):
        vocab = learn_vocabulary(with_words, cfg)
        hist = vocab.histograms([descs[k] for k in use])  # one nearest-word search per batch of images
        topics, _ = fit_topics(hist, cfg)
        feats = image_features(hist, topics, np.stack([stats[k] for k in use]))
        clusters_u, pcs = cluster(feats, cfg)
    clusters = np.full(n, -1, int)
    clusters[use] = clusters_u
    t_model = time.perf_counter() - t1

    centres, half = _positions(dive, pairs.stamp_s, depth)
    lat, lon = dive.local_frame.to_lat_lon(centres[:, 0], centres[:, 1])
    latlon = np.column_stack([lat, lon])
    figures, metrics, not_made = [], {}, {}
    epsg = ctx.cfg.mesh.crs_epsg or None
    cluster_names = [f"cluster {j + 1}" for j in range(cfg.clusters)]
    maps = {"cluster_map": _write_map(dive, "cluster_map", centres, half, clusters, cluster_names, cfg, epsg)}
    _cluster_figure(dive.path("habitat_clusters_png"), pcs, clusters, centres, usable, cfg.clusters)
    classes, prob = [""] * n, np.full(n, np.nan)
    scores, best = [], None
    t2 = time.perf_counter()
    if given:
        lab_idx = np.array(sorted(given))
        lab = np.array([given[k] for k in lab_idx])
        pos_in_use = np.searchsorted(use, lab_idx)
        with threadpool_limits(1):
            scores = cross_validate(feats[pos_in_use], lab, cfg)
            best = best_of(scores)
            pred, p = fit_predict(best.name, feats[pos_in_use], lab, feats, cfg)
        for j, k in enumerate(use):
            classes[k], prob[k] = str(pred[j]), float(p[j])
        names = list(best.classes)
        folds = int(best.folds)
        _write_classifiers(dive, scores, len(lab), folds)
        _confusion_figure(dive.path("habitat_confusion_png"), scores, best.name)
        class_idx = np.array([names.index(c) if c in names else -1 for c in classes])
        maps["class_map"] = _write_map(dive, "class_map", centres, half, class_idx, names, cfg, epsg)
        wrong = np.zeros(n, bool)
        wrong[lab_idx] = np.asarray(best.predicted) != lab
        labelled = np.zeros(n, bool)
        labelled[lab_idx] = True
        _track_figure(dive.path("habitat_track_png"), centres, class_idx, names, labelled, wrong,
                      f"predicted class ({best.name})")
        figures += [dive.layout["habitat_track_png"], dive.layout["habitat_confusion_png"]]
        for s in scores:
            metrics[f"{s.name} cross-validated accuracy"] = round(s.accuracy_mean, 4)
        metrics.update({"best classifier": best.name, "labelled images": len(lab), "folds": folds,
                        "labelled misclassified out of fold": int(wrong.sum())})
        metrics.update({f"images of class {c}": sum(x == c for x in classes) for c in names})
        warnings += list(best.warnings)
    else:
        why = ("no labels (set habitat.labels_csv or put labels.csv in the dive folder; "
               "`seafloor classify DIVE --labels FILE`)")
        not_made = {o: why for o in SUPERVISED}
        _track_figure(dive.path("habitat_track_png"), centres, clusters, cluster_names, np.zeros(n, bool),
                      np.zeros(n, bool), "K-means cluster (no labels)")
        figures.append(dive.layout["habitat_track_png"])
    figures.append(dive.layout["habitat_clusters_png"])
    t_classify = time.perf_counter() - t2
    _write_labels(dive.path("habitat_labels"), stems, lefts, classes, prob, clusters, centres, latlon,
                  given, skipped)
    metrics.update({"images": n, "images used": int(usable.sum()), "images skipped": len(skipped),
                    "clusters": cfg.clusters, "vocabulary words": len(vocab.words), "topics": cfg.topics,
                    "cluster sizes": [int((clusters == j).sum()) for j in range(cfg.clusters)],
                    "map resolution (m)": cfg.map_resolution_m})
    done = [r for r in results if isinstance(r, dict) and not r.get("existing")]
    busy = np.sum([r["time_s"] for r in done], axis=0) if done else np.zeros(2)
    summary = (f"{int(usable.sum())} images in {cfg.clusters} clusters" +
               (f"; {len(given)} labelled, best classifier {best.name} at {best.accuracy_mean:.1%} cross-validated"
                if best else "; no labels, clusters only"))
    return {"summary": summary, "metrics": metrics, "figures": figures, "warnings": warnings, "not_made": not_made,
            "n_images": n, "n_used": int(usable.sum()), "n_processed": len(done), "n_existing": n - len(done),
            "n_skipped": len(skipped), "skipped_reasons": reason_counts(skipped.values()),
            "skipped": [{"item": f"image {lefts[k]}", "reason": why} for k, why in skipped.items()],
            "n_labelled": len(given), "labels_csv": str(lab_path) if lab_path else None,
            "labels_sha256": _digest(lab_path) if lab_path else None,
            "best_classifier": best.name if best else None,
            "classifiers": [{"name": s.name, "accuracy_mean": s.accuracy_mean, "accuracy_std": s.accuracy_std}
                            for s in scores],
            "maps": maps,
            "timings_s": {"images": t_images, "model": t_model, "classify": t_classify,
                          "worker_statistics": float(busy[0]), "worker_descriptors": float(busy[1])}}


def _digest(path: Path) -> str:
    """The labels file's content hash (seafloor classify refits when it changed in place)."""
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


STAGES = [
    # raw:* for the images, the calibration and the DVL altitudes; the labels: the default file, or the one named
    ("habitat", habitat, ["raw:*", "pairs", "slam.tum", f"raw:{DEFAULT_LABELS}?", "file:habitat.labels_csv"], OUTPUTS,
     HABITAT_SETTINGS),
]
