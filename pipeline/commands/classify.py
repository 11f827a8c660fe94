"""`seafloor classify DIVE --labels labels.csv`: train the habitat classifiers on expert labels and apply the best."""

from __future__ import annotations

import argparse
import logging

NAME = "classify"
HELP = "habitat classes of every image from expert labels (the habitat stage with habitat.labels_csv)"
DESCRIPTION = """Run the habitat stage on DIVE with the labels of LABELS (a CSV of image,class: the left image's
file name or stem, and its habitat class): the four classifiers (decision tree, linear discriminant analysis, K
nearest neighbours, support vector machine) are cross-validated on the labelled images and the best is applied to
every image, giving habitat/labels.csv, habitat/class_map.tif and the classifier table printed here. The stages the
habitat stage needs (up to bundle_adjust) run first when they are not fresh; each image's descriptors are kept from
an earlier run, so classifying again with other labels or settings re-fits the classifiers only."""

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pipeline.commands.process import add_common_arguments

    parser.add_argument("dive", metavar="DIVE", help="dive folder (with dive.yaml; see `seafloor init`)")
    parser.add_argument("--labels", required=True, metavar="CSV", help="expert labels: image,class per line")
    add_common_arguments(parser)


def _labels_digest(path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from core.errors import ConfigError
    from core.formats.labels import read_labels_csv
    from pipeline.dive import Dive
    from pipeline.runner import process_dive

    labels = Path(args.labels).expanduser().resolve()
    read_labels_csv(labels)  # a malformed file fails here, before any stage runs
    dive = Dive(args.dive, args.out)
    # The stage's fingerprint holds the labels file's path (a setting), not its content: a file edited in place
    # since the last fit makes the stage run again (its images' products are kept)
    digest = _labels_digest(labels)
    report = dive.load_report("habitat")
    if report and (report.get("result") or {}).get("labels_sha256") != digest:
        dive.stage_report("habitat").unlink(missing_ok=True)
    overrides = [*args.overrides, f"habitat.labels_csv={json.dumps(str(labels))}", "habitat.enabled=true"]
    if args.stop and args.stop != "habitat":
        raise ConfigError("classify runs up to the habitat stage; --to is not for it")
    process_dive(args.dive, out=args.out, preset=args.preset, overrides=overrides, start=args.start,
                 stop="habitat", force=args.force, scheduler=args.scheduler, workers=args.workers)
    report = dive.load_report("habitat") or {}
    res = report.get("result") or {}
    print(f"habitat: {res.get('summary', 'no result')}")
    rows = res.get("classifiers") or []
    if rows:
        print(f"{'classifier':16s} {'accuracy':>9s} {'std':>7s}   ({res.get('n_labelled')} labelled images, "
              f"{(res.get('metrics') or {}).get('folds')}-fold cross-validation)")
        for r in rows:
            mark = "  <- applied to every image" if r["name"] == res.get("best_classifier") else ""
            print(f"{r['name']:16s} {r['accuracy_mean']:9.1%} {r['accuracy_std']:7.1%}{mark}")
    print(f"per image: {dive.path('habitat_labels', make_parent=False)}")
    print(f"class map: {dive.path('class_map', make_parent=False)}")
    return 0
