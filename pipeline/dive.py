"""The dive folder: the only code that builds paths (OpenSfM's DataSet).

A dive has read-only raw inputs (described by `dive.yaml`) and a products folder that seafloor writes
(`<dive>/products/` by default, or any `--out DIR`). See docs/dive-folder.md for the layout.
"""

from __future__ import annotations

import json
import logging
import os
from functools import cached_property
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_text
from pipeline.dive_spec import DiveSpec, load_dive_spec, locate_dive_spec
from pipeline.errors import DiveLayoutError, StageError

logger = logging.getLogger(__name__)


def read_only_reason(folder: str | os.PathLike) -> str | None:
    """Why `folder` must be treated as read-only (raw data as on a ship's drive), or None.

    Looks at the mode bits rather than trying a write: root ignores permissions, so a probe write would succeed
    on a folder its owner marked read-only, and it would have written into the raw data.
    """
    try:
        st = os.stat(folder)
    except OSError as e:
        return f"cannot be examined ({e.strerror})"
    if not st.st_mode & 0o222:
        return "is read-only (no write permission bits)"
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "is on a read-only file system"
    except (OSError, AttributeError):
        pass
    if not os.access(folder, os.W_OK):
        return "is not writable by this user"
    return None


class Dive:
    """Paths and lazily loaded inputs of one dive."""

    def __init__(self, root: str | os.PathLike, out: str | os.PathLike | None = None) -> None:
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise DiveLayoutError(f"{self.root}: no such dive folder")
        if out is None and (why := read_only_reason(self.root)):
            raise DiveLayoutError(f"{self.root}: {why}; pass --out DIR for the products (and `seafloor init DIVE "
                                  "--out DIR` writes dive.yaml there)")
        self.products = Path(out).resolve() if out else self.root / "products"

    def __repr__(self) -> str:
        return f"Dive({str(self.root)!r}, products={str(self.products)!r})"

    # --- inputs (read-only) ---
    @cached_property
    def spec_path(self) -> Path:
        """The dive.yaml in use: the products folder's when it has one, else the dive's (dive_spec.locate_dive_spec)."""
        return locate_dive_spec(self.root, self.products)

    @cached_property
    def spec(self) -> DiveSpec:
        return load_dive_spec(self.spec_path)

    def raw(self, rel: str | os.PathLike) -> Path:
        """A raw input path, relative to the dive folder. Raw inputs are never written."""
        return self.root / rel

    def raw_inputs(self) -> list[Path]:
        """Every raw input that dive.yaml names: itself (wherever it is), the nav logs, the image folder and the
        calibration."""
        spec = self.spec
        # Spelled from the dive folder even when it lies in the products folder: fingerprints name raw inputs
        # relative to the dive (pipeline/stages.py), and root/../out/dive.yaml is the same file.
        spec_path = self.root / os.path.relpath(self.spec_path, self.root)
        paths = [spec_path, self.image_dir, self.root / spec.calibration.file]
        paths += [self.root / f for f in spec.nav.files]
        if (self.root / "config.yaml").exists():
            paths.append(self.root / "config.yaml")
        return paths

    @property
    def truth_dir(self) -> Path | None:
        if self.spec.truth:
            p = self.root / self.spec.truth
            return p if p.is_dir() else None
        p = self.root / "truth"
        return p if p.is_dir() else None

    @property
    def image_dir(self) -> Path:
        return self.root / self.spec.images.folder

    def image_path(self, name: str) -> Path:
        return self.image_dir / name

    @cached_property
    def nav(self):
        """NavMeasurements of the dive (readers of pipeline/formats)."""
        from pipeline.formats.load import load_nav

        return load_nav(self.root, self.spec)

    @cached_property
    def calibration(self):
        from pipeline.formats.load import load_calibration

        return load_calibration(self.root, self.spec)

    @property
    def image_levels(self):
        """The cameras' black and white levels from dive.yaml (stereo.preprocess.Levels), for every image reader."""
        from stereo.preprocess import Levels

        im = self.spec.images
        return Levels(float(im.black_level), None if im.white_level is None else float(im.white_level))

    @property
    def bayer(self) -> str | None:
        """The left camera's Bayer pattern in lower case, None for demosaiced images."""
        b = str(self.spec.images.bayer)
        return None if b.lower() == "none" else b.lower()

    @cached_property
    def body_T_sensors(self) -> dict[str, Any]:
        """Lever arms from dive.yaml as 4x4 body_T_<sensor> arrays, keyed dvl, depth, attitude, usbl, cam_left."""
        from navigation.frames import lever_arm_pose

        arms = self.spec.lever_arms
        return {name.removeprefix("body_T_"): lever_arm_pose(v[:3], v[3:])
                for name, v in vars(arms).items()}

    # --- products ---
    def product(self, rel: str | os.PathLike) -> Path:
        """A product path (its folder is created)."""
        p = self.products / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def require(self, rel: str | os.PathLike) -> Path:
        p = self.products / rel
        if not p.exists():
            raise StageError(f"{p}: missing input product (run the stage that makes it, see `seafloor process --help`)")
        return p

    @property
    def reports_dir(self) -> Path:
        return self.products / "reports"

    @property
    def logs_dir(self) -> Path:
        return self.products / "logs"

    def save_report(self, stage: str, report: dict) -> Path:
        path = self.product(f"reports/{stage}.json")
        atomic_write_text(path, json.dumps(report, indent=2, sort_keys=True, default=_json_default) + "\n")
        return path

    def load_report(self, stage: str) -> dict | None:
        path = self.products / "reports" / f"{stage}.json"
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            logger.warning("%s: unreadable report, the stage will run again", path)
            return None


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        from pipeline.dataclass_yaml import to_dict

        return to_dict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
