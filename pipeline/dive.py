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

from core.atomic import atomic_write_text
from core.dive_spec import DiveSpec, load_dive_spec, locate_dive_spec
from core.errors import DiveLayoutError, StageError

logger = logging.getLogger(__name__)

TRAJECTORIES = ("dead_reckoning", "slam_initial", "slam_pose_graph", "slam")
"""The trajectory products, each the left camera's world_T_cam at image times, in nav/<name>.{tum,csv,geojson}."""

LAYOUT: dict[str, str] = {
    # check
    "check": "check/check.json",
    "check_html": "check/check.html",
    "check_text": "check/check.txt",
    # navigation
    **{f"{t}.{ext}": f"nav/{t}.{ext}" for t in TRAJECTORIES for ext in ("tum", "csv", "geojson")},
    # the same poses as ACFR pose files (core.formats.acfr_pose): the left camera's and the vehicle's
    **{f"{t}.{kind}": f"nav/{t}_{kind}.data" for t in TRAJECTORIES for kind in ("stereo_pose_est", "vehicle_pose_est")},
    # the vehicle's poses as oplab's processed CSV (core.formats.oplab.write_oplab_nav_csv), for oplab users
    **{f"{t}.nav_standard": f"nav/{t}_nav_standard.csv" for t in TRAJECTORIES},
    "slam_initial_residuals": "nav/slam_initial_residuals.npz",
    # stereo
    "colour_model": "stereo/colour_model.npz",
    "pairs": "stereo/pairs",
    "loop_closures": "stereo/loop_closures.csv",
    "pose_graph": "stereo/pose_graph.npz",
    "registration_errors": "stereo/registration_errors.csv",
    "visual_odometry": "stereo/visual_odometry.npz",
    # meshing
    "pair_meshes": "meshing/pairs",
    "pairs_index": "meshing/pairs_index.json",
    "surfaces": "meshing/surfaces",
    "cells": "meshing/cells",
    "fused": "meshing/fused.ply",
    "model.ply": "meshing/model.ply",
    "model.obj": "meshing/model.obj",
    "model.mtl": "meshing/model.mtl",
    "model.glb": "meshing/model.glb",
    "model.crs.json": "meshing/model.crs.json",
    "model.prj": "meshing/model.prj",
    "tiles": "meshing/tiles",
    "tileset": "meshing/tiles/tileset.json",
    # maps
    "orthomosaic": "ortho/orthomosaic.tif",
    "bathymetry": "ortho/bathymetry.tif",
    "ortho_tiles": "ortho/tiles",
    "orthomosaic_assembly": "ortho/.orthomosaic.assembly.tif",
    "bathymetry_assembly": "ortho/.bathymetry.assembly.tif",
    # habitat classification
    "habitat_images": "habitat/images",
    "habitat_labels": "habitat/labels.csv",
    "class_map": "habitat/class_map.tif",
    "cluster_map": "habitat/cluster_map.tif",
    "habitat_classifiers": "habitat/classifiers.csv",
    "habitat_confusion": "habitat/confusion_matrices.csv",
    "habitat_confusion_png": "habitat/confusion_matrices.png",
    "habitat_track_png": "habitat/track_classes.png",
    "habitat_clusters_png": "habitat/clusters_pca.png",
    # evaluation against truth/ and the report
    "evaluation": "evaluation/truth.json",
    "evaluation_nav_html": "evaluation/navigation.html",
    "evaluation_nav": "evaluation/nav",
    # the camera-only mosaic (mosaic stage; seafloor mosaic writes the same names into its OUT folder)
    "mosaic_image": "mosaic/mosaic.png",
    "mosaic_tiff": "mosaic/mosaic.tif",
    "mosaic_geotiff": "mosaic/mosaic_geo.tif",
    "mosaic_transforms": "mosaic/transforms.csv",
    "mosaic_graph_png": "mosaic/match_graph.png",
    "mosaic_summary": "mosaic/mosaic.json",
    # the browser viewer (seafloor view)
    "viewer": "viewer/index.html",
    "viewer_manifest": "viewer/manifest.json",
    "report_nav": "report/nav",
    "report": "report.html",
    "report_files": "report",
    "reports": "reports",
    "logs": "logs",
    "cache": ".cache",
}
"""Every product by name -> its path relative to the products folder (docs/dive-folder.md). Stages declare their
inputs and outputs by these names; per-item products (a pair's, a cell's, a tile's) have their own methods."""

CELL_SUFFIXES = {"mesh": ".ply", "colour": ".colour.ply", "texture": ".tex.npz", "atlas": ".atlas.png",
                 "lod1": ".lod1.ply"}
"""The per-cell products under meshing/cells/ (fuse: mesh; texture: colour, texture, atlas; lod: lod1)."""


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

    layout: dict[str, str] = LAYOUT
    """Product name -> path relative to the products folder (a test's Dive may name its own products)."""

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

    def pair_image(self, stem: str, side: str = "left") -> Path | None:
        """The left or right image of the pair whose left image has this stem (the name of its pair products), from
        the dive's pairs; None for a stem that is not one. Images inside a bag have no file to find by name."""
        from pathlib import PurePosixPath

        from core.image_source import image_exists

        im = self.nav.images
        if im is None:
            return None
        index = self.__dict__.setdefault("_pair_stems", {PurePosixPath(l).stem: k for k, l in enumerate(im.left)})
        k = index.get(stem)
        path = None if k is None else self.image_path((im.left if side == "left" else im.right)[k])
        return path if path is not None and image_exists(path) else None

    @cached_property
    def nav(self):
        """NavMeasurements of the dive (readers of pipeline/formats)."""
        from core.formats.load import load_nav

        return load_nav(self.root, self.spec)

    @cached_property
    def calibration(self):
        from core.formats.load import load_calibration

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
        from core.frames import lever_arm_pose

        arms = self.spec.lever_arms
        return {name.removeprefix("body_T_"): lever_arm_pose(v[:3], v[3:])
                for name, v in vars(arms).items()}

    @cached_property
    def local_frame(self):
        """The dive's local NED frame at the origin of dive.yaml (core.geo.LocalFrame), for every georeference."""
        from core.geo import LocalFrame

        o = self.spec.origin
        return LocalFrame(o.latitude_deg, o.longitude_deg)

    # --- products, by name (LAYOUT) ---
    def path(self, name: str, *, make_parent: bool = True) -> Path:
        """The path of the product called `name` in LAYOUT (its folder is created unless make_parent is False)."""
        try:
            rel = self.layout[name]
        except KeyError:
            import difflib

            close = difflib.get_close_matches(name, self.layout, n=1)
            raise KeyError(f"no product named {name!r}" + (f"; did you mean {close[0]!r}?" if close else "")) from None
        return self._at(rel, make_parent)

    def _at(self, rel: str, make_parent: bool = True) -> Path:
        p = self.products / rel
        if make_parent:
            p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def require(self, name: str) -> Path:
        """The path of product `name`, which must exist (a StageError naming it and the stage to run if not)."""
        p = self.path(name, make_parent=False)
        if not p.exists():
            raise StageError(f"{p}: missing input product (run the stage that makes it, see `seafloor process --help`)")
        return p

    def trajectory(self, name: str, fmt: str = "tum") -> Path:
        """nav/<name>.<fmt>: a trajectory product (TRAJECTORIES) as TUM, CSV or GeoJSON, or as an ACFR pose file
        (fmt stereo_pose_est or vehicle_pose_est: nav/<name>_<fmt>.data)."""
        if name not in TRAJECTORIES:
            raise KeyError(f"no trajectory named {name!r} (trajectories: {', '.join(TRAJECTORIES)})")
        return self.path(f"{name}.{fmt}")

    def pair_product(self, stem: str) -> Path:
        """stereo/pairs/<stem>.npz: one stereo pair's points, features and skip reason (stereo_pairs)."""
        return self._at(f"{LAYOUT['pairs']}/{stem}.npz")

    def pair_mesh(self, stem: str) -> Path:
        """meshing/pairs/<stem>.ply: one pair's Delaunay mesh in the world frame (pair_meshes)."""
        return self._at(f"{LAYOUT['pair_meshes']}/{stem}.ply")

    def surface(self, stem: str) -> Path:
        """meshing/surfaces/<stem>.npz: one pair's surface for fusion (pair_meshes' dense or sparse depth)."""
        return self._at(f"{LAYOUT['surfaces']}/{stem}.npz")

    def cell_product(self, cell: str, kind: str = "mesh") -> Path:
        """meshing/cells/<cell><suffix>: a fusion cell's product of `kind` (CELL_SUFFIXES)."""
        return self._at(f"{LAYOUT['cells']}/{cell}{CELL_SUFFIXES[kind]}")

    def tile(self, cell: str, level: int) -> Path:
        """meshing/tiles/<cell>_L<level>.glb: a cell's GLB tile at a level of detail (lod)."""
        return self._at(f"{LAYOUT['tiles']}/{cell}_L{level}.glb")

    def ortho_tile(self, k: int) -> Path:
        """ortho/tiles/tile_<k>.npz: one tile of the orthomosaic and bathymetry grids (ortho)."""
        return self._at(f"{LAYOUT['ortho_tiles']}/tile_{k:05d}.npz")

    def habitat_image(self, stem: str) -> Path:
        """habitat/images/<stem>.npz: one left image's colour and texture statistics and RootSIFT descriptors
        (habitat)."""
        return self._at(f"{LAYOUT['habitat_images']}/{stem}.npz")

    def report_file(self, name: str) -> Path:
        """report/<name>: a figure or page of report.html."""
        return self._at(f"{LAYOUT['report_files']}/{name}")

    def stage_report(self, stage: str) -> Path:
        """reports/<stage>.json: what a stage did, with its settings and fingerprint."""
        return self._at(f"{LAYOUT['reports']}/{stage}.json")

    @property
    def reports_dir(self) -> Path:
        return self.path("reports", make_parent=False)

    @property
    def logs_dir(self) -> Path:
        return self.path("logs", make_parent=False)

    @property
    def cache_dir(self) -> Path:
        return self.path("cache", make_parent=False)

    def save_report(self, stage: str, report: dict) -> Path:
        path = self.stage_report(stage)
        atomic_write_text(path, json.dumps(report, indent=2, sort_keys=True, default=_json_default) + "\n")
        return path

    def load_report(self, stage: str) -> dict | None:
        path = self.stage_report(stage)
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
        from core.dataclass_yaml import to_dict

        return to_dict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
