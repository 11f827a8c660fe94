"""The habitat stage on the tiny dive (products, maps, item keys, labels errors) and, slow, its targets on the
`habitats` preset: 10 % of the images labelled from the truth, the rest scored against it."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

SMALL = ["run.workers=1", "stereo.features.n_features=400", "stereo.loops.max_iterations=2",
         "stereo.bundle.max_iterations=3"]
"""The stages up to bundle_adjust, quickly (as test_settings_read's SMALL)."""
HABITAT_SMALL = ["habitat.vocabulary_words=40", "habitat.topics=5", "habitat.clusters=3", "habitat.cv_folds=3",
                 "habitat.image_max_px=160", "habitat.map_resolution_m=0.25"]


def _cfg(root: Path, *extra: str):
    from pipeline.config import load_config

    return load_config("default", root, [*SMALL, *HABITAT_SMALL, *extra])


def _run(dive, cfg, *, stop: str = "habitat") -> dict:
    from pipeline.stages import all_stages, run_stages, select

    run_stages(dive, cfg, select(all_stages(), None, stop), client=None)
    return dive.load_report("habitat")


@pytest.fixture(scope="module")
def processed(tiny_dive, tmp_path_factory):
    """The tiny dive through bundle_adjust, then habitat without labels: (Dive, the habitat report)."""
    from pipeline.dive import Dive

    dive = Dive(tiny_dive, tmp_path_factory.mktemp("habitat") / "products")
    return dive, _run(dive, _cfg(dive.root))


def _rows(path: Path) -> list[dict]:
    with open(path, encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


def _labels_from_clusters(dive, path: Path) -> Path:
    """Half the images labelled with their cluster's name (a class the features can learn), as a labels CSV."""
    from core.formats.labels import write_labels_csv

    rows = [r for r in _rows(dive.path("habitat_labels")) if r["cluster"] != ""]
    sizes = {c: sum(r["cluster"] == c for r in rows) for c in {r["cluster"] for r in rows}}
    keep = [r for r in rows[::2] if sizes[r["cluster"]] >= 6]
    write_labels_csv(path, [(Path(r["image"]).stem, f"kind{r['cluster']}") for r in keep])
    return path


@pytest.mark.slow  # the tiny dive through bundle_adjust first: minutes
def test_products_without_labels(processed):
    import rasterio

    dive, report = processed
    res = report["result"]
    n = len(dive.nav.images)
    rows = _rows(dive.path("habitat_labels"))
    assert len(rows) == n == res["n_images"]
    assert all(r["class"] == "" and r["cluster"] != "" for r in rows)
    assert np.isfinite([float(r["latitude_deg"]) for r in rows]).all()
    with rasterio.open(dive.path("cluster_map")) as ds:
        assert ds.crs is not None and ds.crs.is_projected
        assert ds.dtypes[0] == "uint8" and ds.nodata == 255
        cmap = ds.colormap(1)
        band = ds.read(1)
        assert ds.tags()["class_0"] == "cluster 1"
    assert cmap[0][3] == 255 and cmap[255][3] == 0
    assert (band != 255).mean() > 0.2
    for name in ("habitat_clusters_png", "habitat_track_png"):
        assert dive.path(name).stat().st_size > 1000
    assert set(res["not_made"]) == {"class_map", "habitat_classifiers", "habitat_confusion",
                                    "habitat_confusion_png"}
    assert len(list(dive.path("habitat_images").glob("*.npz"))) == n


@pytest.mark.slow  # the tiny dive through bundle_adjust first: minutes
def test_classify_gives_classes_and_a_class_map_and_a_changed_classifier_setting_reads_no_image(
        processed, tmp_path, capsys):
    import rasterio

    from pipeline.cli import main

    dive, _ = processed
    labels = _labels_from_clusters(dive, tmp_path / "labels.csv")
    args = ["-q", "classify", str(dive.root), "--out", str(dive.products), "--labels", str(labels),
            "--workers", "1", *[a for s in SMALL + HABITAT_SMALL for a in ("--set", s)]]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "svm" in out and "applied to every image" in out and "class_map.tif" in out
    report = dive.load_report("habitat")
    res = report["result"]
    assert res["n_existing"] == res["n_images"] and res["n_processed"] == 0  # the images' products were kept
    assert res["n_labelled"] == len(_rows(labels)) and res["best_classifier"] in {"decision_tree", "lda", "knn", "svm"}
    table = _rows(dive.path("habitat_classifiers"))
    assert [r["classifier"] for r in table] == ["decision_tree", "lda", "knn", "svm"]
    assert all(0 <= float(r["accuracy_mean"]) <= 1 for r in table)
    rows = _rows(dive.path("habitat_labels"))
    assert all(r["class"].startswith("kind") for r in rows)
    assert sum(bool(r["labelled"]) for r in rows) == res["n_labelled"]
    with rasterio.open(dive.path("class_map")) as ds:
        assert ds.crs is not None
        assert ds.colormap(1)[0][3] == 255
        assert ds.tags()["classes"].startswith("0=kind")
    conf = _rows(dive.path("habitat_confusion"))
    assert sum(int(r["count"]) for r in conf) == 4 * res["n_labelled"]
    assert dive.path("habitat_confusion_png").stat().st_size > 1000

    keys = {p: p.stat().st_mtime_ns for p in dive.path("habitat_images").glob("*.npz")}
    report2 = _run(dive, _cfg(dive.root, f"habitat.labels_csv={labels}", "habitat.svm_c=3.5"))
    assert report2["fingerprint"] != report["fingerprint"]  # the classifiers ran again
    assert report2["result"]["n_processed"] == 0
    assert {p: p.stat().st_mtime_ns for p in keys} == keys  # and no image was read again


@pytest.mark.slow  # the tiny dive through bundle_adjust first: minutes
def test_labels_with_a_bad_line_name_it(processed, tmp_path):
    from core.errors import StageError

    dive, _ = processed
    stem = Path(dive.nav.images.left[0]).stem
    bad = tmp_path / "bad.csv"
    bad.write_text(f"image,class\n{stem},sand\n{stem}2,sand,extra\n")
    # the habitat stage fails with the line, and the job goes on without it
    with pytest.raises(StageError, match=r"habitat: SensorDataError: .*bad.csv:3: 3 fields, expected 2"):
        _run(dive, _cfg(dive.root, f"habitat.labels_csv={bad}"))
    unknown = tmp_path / "unknown.csv"
    unknown.write_text(f"{stem},sand\nno_such_image,reef\n")
    with pytest.raises(StageError, match=r"unknown.csv:2: image no_such_image is not a left image"):
        _run(dive, _cfg(dive.root, f"habitat.labels_csv={unknown}"))
    from pipeline.cli import main

    assert main(["-q", "classify", str(dive.root), "--out", str(dive.products), "--labels", str(bad)]) == 1


def test_read_labels_csv(tmp_path):
    from core.errors import SensorDataError
    from core.formats.labels import read_labels_csv, write_labels_csv

    p = tmp_path / "l.csv"
    write_labels_csv(p, [("a.tif", "sand"), ("b", "reef, live")])
    assert [(x.image, x.stem, x.label, x.line) for x in read_labels_csv(p)] == [
        ("a.tif", "a", "sand", 2), ("b", "b", "reef, live", 3)]
    p.write_text("# expert A\n\na,sand\na.tif,sand\n")  # no header; the same label twice is one
    assert [x.label for x in read_labels_csv(p)] == ["sand"]
    p.write_text("a,sand\na.tif,reef\n")
    with pytest.raises(SensorDataError, match=r"l.csv:2: image a.tif labelled 'reef' here and 'sand' on line 1"):
        read_labels_csv(p)
    p.write_text("a,\n")
    with pytest.raises(SensorDataError, match=r"l.csv:1: empty class field"):
        read_labels_csv(p)


def test_disabled_writes_nothing(tiny_dive, tmp_path):
    from pipeline.dive import Dive
    from pipeline.stages import Context
    from pipeline.stages_habitat import OUTPUTS, habitat

    dive = Dive(tiny_dive, tmp_path / "products")
    res = habitat(Context(dive=dive, cfg=_cfg(dive.root, "habitat.enabled=false"), stage="habitat"))
    assert set(res["not_made"]) == set(OUTPUTS)
    assert not (tmp_path / "products" / "habitat").exists()


# --- the targets, on the habitats preset ----------------------------------------------------------------------

def _stratified_labels(truth_csv: Path, share: float, seed: int, out: Path) -> Path:
    """`share` of each true class's images (at least 2), chosen with a seeded generator, as a labels CSV."""
    from core.formats.labels import write_labels_csv

    rows = _rows(truth_csv)
    rng = np.random.default_rng(seed)
    picked = []
    for c in sorted({r["class"] for r in rows}):
        of = [r for r in rows if r["class"] == c]
        k = max(2, int(round(share * len(of))))
        picked += [of[j] for j in sorted(rng.choice(len(of), size=min(k, len(of)), replace=False))]
    write_labels_csv(out, [(r["image"], r["class"]) for r in picked])
    return out


@pytest.mark.slow
def test_habitats_preset_meets_the_targets(tmp_path_factory):
    """Labels for 10 % of the images: every classifier's 10-fold accuracy reported, the best's on the unlabelled
    90 % >= 0.9, the K-means clusters' ARI >= 0.6, the class map's agreement with truth/habitat.tif reported."""
    import json

    from pipeline.cli import main
    from pipeline.dive import Dive

    root = Path(os.environ.get("SEAFLOOR_HABITATS_DIVE", ""))  # a dive simulated before, for manual runs
    if not (root / "truth" / "image_classes.csv").exists():
        root = tmp_path_factory.mktemp("habitats") / "dive"
        assert main(["-q", "simulate", "--preset", "habitats", "--seed", "1", str(root)]) == 0
    out = tmp_path_factory.mktemp("habitats_products")
    labels = _stratified_labels(root / "truth" / "image_classes.csv", 0.10, 0, out / "labels.csv")
    assert main(["-q", "classify", str(root), "--out", str(out / "products"), "--labels", str(labels)]) == 0
    assert main(["-q", "process", str(root), "--out", str(out / "products"), "--from", "evaluate", "--to",
                 "evaluate", "--set", f"habitat.labels_csv={labels}"]) == 0
    dive = Dive(root, out / "products")
    res = dive.load_report("habitat")["result"]
    figures = json.loads(dive.path("evaluation").read_text())["figures"]
    print("\nhabitats preset:", res["n_images"], "images,", res["n_labelled"], "labelled")
    for s in res["classifiers"]:
        print(f"  {s['name']:14s} {res['metrics']['folds']}-fold accuracy {s['accuracy_mean']:.3f} "
              f"+- {s['accuracy_std']:.3f}")
    for k in ("habitat_accuracy_unlabelled", "habitat_images_scored", "habitat_cluster_ari", "class_map_agreement",
              "class_map_cells_compared"):
        print(f"  {k}: {figures.get(k)}")
    assert len(res["classifiers"]) == 4 and res["metrics"]["folds"] == 10
    assert figures["habitat_accuracy_unlabelled"] >= 0.9
    assert figures["habitat_cluster_ari"] >= 0.6
    assert 0 < figures["class_map_agreement"] <= 1
