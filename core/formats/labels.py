"""Habitat labels an expert gave to some images: a CSV of `image,class`.

    image,class
    PR_20080603_045307_123_LC16.tif,sand
    PR_20080603_045312_345_LC16,reef

* `image`: the left image's file name, or its stem (the name without its extension).
* `class`: the habitat class, free text (no commas unless the field is quoted); names are compared as written.

The header line is optional; blank lines and lines starting with `#` are skipped. The reader names `file:line` for
every malformed row (a wrong field count, an empty field, one image given two classes).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

from core.atomic import atomic_open
from core.errors import SensorDataError
from core.formats.textio import read_text

COLUMNS = ("image", "class")


@dataclass(frozen=True)
class Label:
    """One labelled image: its name as the file gives it, its class and the line it is on (for later errors)."""

    image: str
    label: str
    line: int

    @property
    def stem(self) -> str:
        """The image's name without its extension (how the stages name an image's products)."""
        return Path(self.image).stem if Path(self.image).suffix.lower() in _IMAGE_SUFFIXES else self.image


_IMAGE_SUFFIXES = {".tif", ".tiff", ".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".raw"}


def read_labels_csv(path: str | os.PathLike) -> list[Label]:
    """Every label of a labels CSV, in file order; a SensorDataError naming file:line for a malformed row."""
    text = read_text(path, SensorDataError, "labels CSV (image,class)")
    out: list[Label] = []
    seen: dict[str, Label] = {}
    for k, fields in enumerate(csv.reader(text.splitlines()), 1):
        if not fields or not "".join(fields).strip() or fields[0].lstrip().startswith("#"):
            continue
        cells = [f.strip() for f in fields]
        if not out and not seen and [c.lower() for c in cells] == list(COLUMNS):
            continue  # the header
        if len(cells) != 2:
            raise SensorDataError(f"{path}:{k}: {len(cells)} fields, expected 2 (image,class)")
        image, label = cells
        if not image or not label:
            raise SensorDataError(f"{path}:{k}: empty {'image' if not image else 'class'} field (image,class)")
        row = Label(image, label, k)
        before = seen.get(row.stem)
        if before is not None and before.label != label:
            raise SensorDataError(f"{path}:{k}: image {image} labelled {label!r} here and {before.label!r} on line "
                                  f"{before.line}")
        if before is None:
            seen[row.stem] = row
            out.append(row)
    return out


def write_labels_csv(path: str | os.PathLike, labels: list[tuple[str, str]]) -> None:
    """Write (image, class) rows with the header, atomically."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for image, label in labels:
            w.writerow([image, label])
